"""Linear complementarity problems: find z >= 0 with w = M z + q >= 0 and z^T w = 0.

Methods (all ``jit``- and ``vmap``-compatible, float64, failures reported as
[`STATUS`][] codes rather than exceptions):

``"lemke"`` (default)
    Complementary pivoting; exact up to round-off, robust on degenerate problems.
``"enumeration"``
    Tries all 2**m complementary bases; m <= 12; a reference for small problems.
``"pgs"``
    Projected Gauss–Seidel; cheap per sweep, converges for symmetric positive
    definite M.

Every method verifies its answer against the original data. The reported
``residual = max_i |min(z_i, w_i)|`` (natural-map residual, zero iff z solves the
LCP; units of z and w) and SOLVED requires both

* ``residual <= tol * (1 + max_i (|q_i| + (|M| |z|)_i))`` (backward error: round-off
  in ``M z + q`` scales with ``|M| |z|``), and
* ``residual <= sqrt(tol) * (1 + max|q|)`` (so that a huge z from a numerically
  singular basis cannot pass the first bound by inflating it).
"""

from __future__ import annotations

import jax

from .. import _x64  # noqa: F401
from .._checks import ConfigError
from ._enumeration import MAX_ENUMERATION_SIZE, UNROLL_MAX_SIZE, enumeration
from ._lemke import lemke
from ._pgs import pgs
from ._solution import STATUS, LCPSolution, natural_residual

__all__ = [
    "DEFAULT_METHOD",
    "LCPSolution",
    "MAX_ENUMERATION_SIZE",
    "METHODS",
    "STATUS",
    "UNROLL_MAX_SIZE",
    "enumeration",
    "lemke",
    "natural_residual",
    "pgs",
    "solve",
]

METHODS = ("enumeration", "lemke", "pgs")
"""Names accepted by [`solve`][]'s ``method`` argument."""

DEFAULT_METHOD = "lemke"
"""Method used when ``method=None``: the most robust for general M."""

_SOLVERS = {"enumeration": enumeration, "lemke": lemke, "pgs": pgs}


def solve(M, q, method: str | None = None, *, tol: float = 1e-12, max_iter: int | None = None):
    """Solve LCP(M, q) with the named method.

    Args:
        M: (m, m) array-like (NumPy or JAX), converted to float64.
        q: (m,) array-like, converted to float64.
        method: one of [`METHODS`][], or None for [`DEFAULT_METHOD`][] ("lemke"),
            falling back to enumeration (m <= ``MAX_ENUMERATION_SIZE``) where Lemke ends
            on a ray without a solution: then NO_SOLUTION means that none exists.
        tol: relative tolerance (> 0); see the method's docstring.
        max_iter: method-specific cap (pivots, sweeps or supports examined), or
            None for the method's default.

    ``tol`` and ``max_iter`` must be concrete Python/NumPy numbers (they are
    checked eagerly), but they enter the compiled solver as traced values, so
    changing them does not trigger recompilation.

    Returns:
        [`LCPSolution`][] with ``z`` (m,), ``w = M z + q`` (m,), ``status``,
        ``residual`` and ``iterations``.

    Raises:
        ConfigError (a ValueError): for an unknown method, bad shapes, ``tol <= 0``, a bad
            ``max_iter``, or m > 12 with "enumeration". Raised while tracing, before
            anything is compiled.
    """
    fallback = method is None
    if method is None:
        method = DEFAULT_METHOD
    if not isinstance(method, str) or method not in _SOLVERS:
        raise ConfigError(f"method must be None or one of {METHODS}; got method={method!r}")
    sol = _SOLVERS[method](M, q, tol=tol, max_iter=max_iter)
    m = sol.z.shape[-1]
    if not fallback or m > MAX_ENUMERATION_SIZE or m == 0:
        return sol
    # Lemke's ray termination proves nothing for a general M (it does for P- and
    # copositive-plus matrices): where it ends without a solution, enumeration decides.
    # Its max_iter is left at its own default (all 2**m bases).
    def enumerate_(_):
        return enumeration(M, q, tol=tol)

    def keep(_):
        return sol

    return jax.lax.cond(sol.status == STATUS.NO_SOLUTION, enumerate_, keep, None)
