"""Projected Gauss–Seidel iteration for the LCP."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array, lax

from .. import _x64  # noqa: F401
from ._solution import (
    STATUS,
    LCPSolution,
    as_problem,
    check_max_iter,
    check_tol,
    finish,
    natural_residual,
    residual_ok,
    sanitize,
)

#: Default cap on PGS sweeps.
DEFAULT_MAX_SWEEPS = 10_000


# tol and cap are traced, not static: changing them must not recompile.
@jax.jit
def _pgs(M: Array, q: Array, tol: Array, cap: Array) -> LCPSolution:
    M_safe, q_safe, finite = sanitize(M, q)
    m = q.shape[0]
    diag = jnp.diagonal(M_safe)
    diag_ok = jnp.all(diag > 0)
    # Only used when diag_ok; the substitute keeps the traced division harmless.
    inv_diag = 1.0 / jnp.where(diag > 0, diag, 1.0)

    def residual(z):
        return natural_residual(z, M_safe @ z + q_safe)

    def update(i, z):
        zi = jnp.maximum(0.0, z[i] - (q_safe[i] + M_safe[i] @ z) * inv_diag[i])
        return z.at[i].set(zi)

    def converged(z, res):
        return residual_ok(M_safe, q_safe, z, res, tol)

    def cond(state):
        z, sweeps, res = state
        # A NaN residual must stop the loop too (reported as NONFINITE).
        return diag_ok & (sweeps < cap) & ~converged(z, res) & jnp.isfinite(res)

    def body(state):
        z, sweeps, _ = state
        z = lax.fori_loop(0, m, update, z)
        return z, sweeps + 1, residual(z)

    z = jnp.zeros(m, dtype=M.dtype)
    z, sweeps, res = lax.while_loop(cond, body, (z, jnp.int32(0), residual(z)))
    status = jnp.where(
        converged(z, res),
        jnp.int32(STATUS.SOLVED),
        jnp.where(diag_ok, jnp.int32(STATUS.MAX_ITERATIONS), jnp.int32(STATUS.NO_SOLUTION)),
    )
    return finish(M, q, z, status, sweeps, finite, tol)


def pgs(M, q, *, tol: float = 1e-12, max_iter: int | None = None) -> LCPSolution:
    """Solve LCP(M, q) by projected Gauss–Seidel, starting from z = 0.

    Each sweep updates, for i = 0, ..., m-1 in turn,
    ``z_i <- max(0, z_i - (q_i + M_i z) / M_ii)``, and stops once the natural
    residual passes the check described in the package docstring. It converges for symmetric
    positive definite M (it is coordinate descent on 0.5 z^T M z + q^T z over
    z >= 0), linearly at a rate that degrades with the condition number of M. For
    other matrices it may converge slowly, stall or diverge; prefer Lemke.

    Needs ``M_ii > 0`` for all i: otherwise status is NO_SOLUTION (meaning "PGS is
    not applicable", not a proof of infeasibility) and z = 0, unless z = 0 is
    already a solution.

    Args:
        M: (m, m) array-like, converted to float64.
        q: (m,) array-like, converted to float64.
        tol: relative residual tolerance (> 0).
        max_iter: sweep cap (default 10000); reaching it unconverged gives
            MAX_ITERATIONS. An iterate that overflows gives NONFINITE.

    Returns:
        LCPSolution; ``iterations`` is the number of sweeps.

    Raises:
        ConfigError (a ValueError): on bad shapes, ``tol <= 0`` or a bad ``max_iter``.
    """
    M, q = as_problem(M, q)
    tol = check_tol(tol)
    cap = check_max_iter(max_iter, default=DEFAULT_MAX_SWEEPS)
    return _pgs(M, q, jnp.float64(tol), jnp.int32(cap))
