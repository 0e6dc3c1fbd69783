"""Result type, status codes, input checks and the residual shared by all LCP solvers.

An LCP(M, q) asks for ``z`` with ``z >= 0``, ``w = M z + q >= 0`` and ``z^T w = 0``.
The library does not attach physical units to ``M`` and ``q``; in contact problems
``z`` is typically an impulse and ``w`` a velocity, so ``M`` has units of
velocity per impulse and ``q`` of velocity.
"""

from __future__ import annotations

import enum
import math
import numbers

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jax import Array

from .. import _x64  # noqa: F401  (float64 even when this module is imported directly)
from .._checks import ConfigError, is_concrete


class STATUS(enum.IntEnum):
    """Termination status stored (as an int32 array) in [`LCPSolution.status`][]."""

    SOLVED = 0
    """``z`` passed the residual check against the original ``M`` and ``q``."""
    NO_SOLUTION = 1
    """The method proved or concluded that it cannot produce a solution: Lemke's ray
    termination, no feasible complementary basis among the subsets enumerated, PGS asked
    to iterate on a matrix whose diagonal is not positive, or a method that terminated
    but whose answer failed the residual check.
    """
    MAX_ITERATIONS = 2
    """The iteration cap (``max_iter``) was reached before the residual check passed."""
    NONFINITE = 3
    """``M`` or ``q`` contains NaN/inf, or the iterate became non-finite."""


class LCPSolution(eqx.Module):
    """Outcome of an LCP solve. All fields are JAX arrays, so the result can be
    returned from ``jax.jit`` and batched by ``jax.vmap`` (each field then gains the
    leading batch dimensions).
    """

    z: Array
    """Shape (m,), float64: the complementary variable (units of ``z``)."""
    w: Array
    """Shape (m,), float64: ``M @ z + q`` recomputed from the *original* data (units of
    ``q``), never taken from a solver's internal state.
    """
    status: Array
    """int32 scalar, a [`STATUS`][] value."""
    residual: Array
    """float64 scalar, the natural-map residual ``max_i |min(z_i, w_i)|`` (see
    [`natural_residual`][]). NaN when the input was non-finite.
    """
    iterations: Array
    """int32 scalar. Method-specific count: pivots for Lemke, sweeps for PGS, subsets
    examined for enumeration.
    """


def as_problem(M, q) -> tuple[Array, Array]:
    """Convert ``M`` (m, m) and ``q`` (m,) to float64 JAX arrays and check shapes.

    Only shapes are inspected, so this works on tracers inside ``jit``/``vmap``.

    Raises:
        ConfigError (a ValueError): if ``M`` or ``q`` is not numeric, or the shapes are
            not (m, m) and (m,) with m >= 1.
    """
    M = _as_float_array("M", M)
    q = _as_float_array("q", q)
    m = q.shape[0] if q.ndim == 1 else None
    if q.ndim != 1 or M.shape != (m, m) or m < 1:
        raise ConfigError(
            "M must be a square matrix of shape (m, m) matching q of shape (m,) with "
            f"m >= 1; got M.shape={tuple(M.shape)}, q.shape={tuple(q.shape)}"
        )
    return M, q


def _as_float_array(name: str, value) -> Array:
    """``value`` as a float64 JAX array; ``ConfigError`` naming ``name`` if it is not numeric.

    Tracers pass through (their dtype is known); anything else goes through NumPy so a
    string or a ragged list fails here and not inside JAX.
    """
    if not is_concrete(value):
        return jnp.asarray(value, dtype=jnp.float64)
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise ConfigError(f"{name} must be a numeric array; got {value!r:.200}") from None
    return jnp.asarray(arr)


def check_tol(tol) -> float:
    """Return ``tol`` as a Python float; it must be concrete, finite and > 0.

    ``tol`` is static (it shapes no array but is baked into the compiled loop), so a
    traced value is rejected rather than silently concretised.
    """
    try:
        if isinstance(tol, bool):
            raise TypeError
        value = float(tol)
    except (TypeError, ValueError) as err:
        raise ConfigError(
            f"tol must be a concrete positive finite number (not a traced array); got tol={tol!r}"
        ) from err
    if not (math.isfinite(value) and value > 0.0):
        raise ConfigError(f"tol must be a positive finite number; got tol={tol!r}")
    return value


def check_max_iter(max_iter, default: int) -> int:
    """Return ``max_iter`` (or ``default`` when it is None) as a positive Python int."""
    if max_iter is None:
        return int(default)
    if isinstance(max_iter, bool) or not isinstance(max_iter, numbers.Integral):
        raise ConfigError(
            f"max_iter must be None or a positive integer; got max_iter={max_iter!r} "
            f"of type {type(max_iter).__name__}"
        )
    if not 1 <= int(max_iter) <= 2**31 - 1:
        raise ConfigError(
            f"max_iter must be None or an integer in [1, 2**31 - 1]; got max_iter={max_iter!r}"
        )
    return int(max_iter)


def natural_residual(z: Array, w: Array) -> Array:
    """Natural-map residual ``max_i |min(z_i, w_i)|`` (float64 scalar).

    It is zero exactly when ``z >= 0``, ``w >= 0`` and ``z_i w_i = 0`` for all i, so
    it measures both infeasibility and lack of complementarity with one number.
    ``z`` and ``w`` are compared directly, so it mixes their units; rescale the
    problem if they differ wildly in magnitude.
    """
    return jnp.max(jnp.abs(jnp.minimum(z, w)))


def residual_ok(M: Array, q: Array, z: Array, residual: Array, tol) -> Array:
    """Whether a candidate ``z`` with natural residual ``residual`` counts as solved.

    Two bounds must both hold (bool scalar result; NaN gives False):

    * backward error: ``residual <= tol * (1 + max_i (|q_i| + (|M| |z|)_i))``.
      Round-off in ``M z + q`` grows with ``|M| |z|``, so this is what a
      backward-stable solve achieves; it means ``z`` solves a problem whose data
      are perturbed relatively by about ``tol``.
    * absolute: ``residual <= sqrt(tol) * (1 + max|q|)``. Without it, a huge ``z``
      from a numerically singular basis could pass the first bound only because
      it inflates ``|M| |z|``, while not satisfying the equations at all.
    """
    q_scale = 1.0 + jnp.max(jnp.abs(q))
    backward_scale = q_scale + jnp.max(jnp.abs(M) @ jnp.abs(z))
    return (residual <= tol * backward_scale) & (residual <= jnp.sqrt(tol) * q_scale)


def sanitize(M: Array, q: Array) -> tuple[Array, Array, Array]:
    """Replace a non-finite problem by the trivial one (M = I, q = 0).

    Loops then stop at once instead of spinning on NaN comparisons (under ``vmap``
    one such batch member would otherwise keep the whole batch iterating).
    Returns ``(M_safe, q_safe, finite)`` with ``finite`` a bool scalar.
    """
    finite = jnp.all(jnp.isfinite(M)) & jnp.all(jnp.isfinite(q))
    m = q.shape[0]
    M_safe = jnp.where(finite, M, jnp.eye(m, dtype=M.dtype))
    q_safe = jnp.where(finite, q, jnp.zeros_like(q))
    return M_safe, q_safe, finite


def finish(
    M: Array,
    q: Array,
    z: Array,
    status: Array,
    iterations: Array,
    finite_input: Array,
    tol,
) -> LCPSolution:
    """Build the :class:`LCPSolution` from a solver's ``z`` and provisional status.

    ``w`` and the residual are recomputed from the original ``M`` and ``q``, and
    a provisional SOLVED that fails :func:`residual_ok` is demoted to
    NO_SOLUTION, so SOLVED always means the returned ``z`` was verified.
    """
    w = M @ z + q
    residual = natural_residual(z, w)
    ok = residual_ok(M, q, z, residual, tol)
    status = jnp.asarray(status, dtype=jnp.int32)
    status = jnp.where((status == STATUS.SOLVED) & ~ok, jnp.int32(STATUS.NO_SOLUTION), status)
    result_finite = jnp.all(jnp.isfinite(z)) & jnp.all(jnp.isfinite(w))
    status = jnp.where(finite_input & result_finite, status, jnp.int32(STATUS.NONFINITE))
    nan = jnp.full_like(z, jnp.nan)
    z = jnp.where(finite_input, z, nan)
    w = jnp.where(finite_input, w, nan)
    residual = jnp.where(finite_input, residual, jnp.nan)
    iterations = jnp.where(finite_input, jnp.asarray(iterations, dtype=jnp.int32), 0)
    return LCPSolution(
        z=z,
        w=w,
        status=status.astype(jnp.int32),
        residual=residual,
        iterations=iterations.astype(jnp.int32),
    )
