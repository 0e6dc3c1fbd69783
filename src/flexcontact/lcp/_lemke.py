"""Lemke's complementary pivoting method with a lexicographic anti-cycling rule."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array, lax

from .. import _x64  # noqa: F401
from ._principal import principal_solve
from ._solution import (
    STATUS,
    LCPSolution,
    as_problem,
    check_max_iter,
    check_tol,
    finish,
    natural_residual,
    sanitize,
)

# Internal marker for "still pivoting"; never escapes this module.
_RUNNING = -1


def default_max_iter(m: int) -> int:
    """Default pivot cap for an m-dimensional problem: 50 (m + 1)."""
    return 50 * (m + 1)


def _lex_argmin(rows: Array, divisor: Array, candidates: Array, tol: Array, prefer: Array) -> Array:
    """Row index minimising ``rows[i] / divisor[i]`` lexicographically among ``candidates``.

    Keys are compared column by column. Values within
    ``tol * (|min| + max_i |rows[i, k]| / max_i |divisor_i|)`` of the column minimum
    count as ties: exact ties of a degenerate problem come out of different
    pivot sequences differing by round-off, and the floor is the size of that
    round-off in key units. (Scaling by the largest candidate *ratio* instead
    would let one tiny divisor inflate the tolerance and merge distinct ratios.)
    If a ``prefer`` row is among the ties of the first column it is chosen
    outright (for Lemke: letting z0 leave ends the method, which cannot cycle).

    Args:
        rows: (m, K) float64, the lexicographic keys before division.
        divisor: (m,) float64, positive on ``candidates``.
        candidates: (m,) bool, rows allowed; if none, the result is arbitrary.
        tol: relative tie tolerance.
        prefer: (m,) bool.
    """
    safe = jnp.where(candidates, divisor, 1.0)
    keys = rows / safe[:, None]
    floors = jnp.max(jnp.abs(rows), axis=0) / jnp.max(jnp.abs(safe))

    def narrow(cand: Array, k) -> Array:
        key = keys[:, k]
        kmin = jnp.min(jnp.where(cand, key, jnp.inf))
        return cand & (key <= kmin + tol * (jnp.abs(kmin) + floors[k]))

    first = narrow(candidates, 0)
    last = lax.fori_loop(1, keys.shape[1], lambda k, c: narrow(c, k), first)
    preferred = first & prefer
    return jnp.where(jnp.any(preferred), jnp.argmax(preferred), jnp.argmax(last))


def _pivot(T: Array, row: Array, col: Array) -> Array:
    """Gauss–Jordan pivot of tableau ``T`` on entry (row, col)."""
    prow = T[row] / T[row, col]
    T = T - jnp.outer(T[:, col], prow)
    return T.at[row].set(prow)


# tol and cap are traced, not static: changing them must not recompile.
@jax.jit
def _lemke(M: Array, q: Array, tol: Array, cap: Array) -> LCPSolution:
    M_safe, q_safe, finite = sanitize(M, q)
    m = q.shape[0]
    z0_col = 2 * m
    rhs_col = 2 * m + 1
    d = jnp.ones(m, dtype=M.dtype)

    # Tableau of  w - M z - d z0 = q  with columns [w | z | z0 | rhs]. Its w block
    # always holds B^{-1} for the current basis B, which is what the
    # lexicographic rule compares after the right-hand side.
    T = jnp.concatenate([jnp.eye(m, dtype=M.dtype), -M_safe, -d[:, None], q_safe[:, None]], axis=1)
    lex_cols = jnp.concatenate([jnp.array([rhs_col]), jnp.arange(m)])
    basis = jnp.arange(m)  # variable index per row: w_i = i, z_i = m + i, z0 = 2m

    trivial = jnp.all(q_safe >= 0)

    # z0 enters at the level that makes every w nonnegative; among rows tied at
    # min q_i/d_i the lexicographic choice keeps all rows lexicographically positive.
    r0 = _lex_argmin(T[:, lex_cols], d, jnp.ones(m, bool), tol, jnp.zeros(m, bool))
    T = _pivot(T, r0, z0_col)
    entering = basis[r0] + m  # complement of the w that left
    basis = basis.at[r0].set(z0_col)

    def cond(state):
        _, _, _, it, status = state
        return (status == _RUNNING) & (it < cap)

    def body(state):
        T, basis, entering, it, _ = state
        col = T[:, entering]
        positive = col > tol * jnp.max(jnp.abs(col))
        ray = ~jnp.any(positive)
        r = _lex_argmin(T[:, lex_cols], col, positive, tol, basis == z0_col)
        leaving = basis[r]
        T_next = _pivot(T, r, entering)
        basis_next = basis.at[r].set(entering)
        status = jnp.where(
            ray,
            jnp.int32(STATUS.NO_SOLUTION),
            jnp.where(leaving == z0_col, jnp.int32(STATUS.SOLVED), jnp.int32(_RUNNING)),
        )
        complement = jnp.where(leaving < m, leaving + m, leaving - m)
        return (
            jnp.where(ray, T, T_next),
            jnp.where(ray, basis, basis_next),
            jnp.where(ray, entering, complement),
            it + jnp.where(ray, 0, 1),
            status,
        )

    start_status = jnp.where(trivial, jnp.int32(STATUS.SOLVED), jnp.int32(_RUNNING))
    T, basis, _, it, status = lax.while_loop(
        cond, body, (T, basis, entering, jnp.int32(1), start_status)
    )
    status = jnp.where(status == _RUNNING, jnp.int32(STATUS.MAX_ITERATIONS), status)

    is_z = (basis >= m) & (basis < 2 * m)
    z_index = jnp.where(is_z, basis - m, m)  # m is out of range: dropped
    z_tab = jnp.zeros(m, dtype=M.dtype).at[z_index].set(T[:, rhs_col], mode="drop")
    # The tableau has accumulated round-off over all pivots; re-solving the final
    # complementary basis from the original data is usually far more accurate.
    support = jnp.zeros(m, bool).at[z_index].set(True, mode="drop")
    z_pol = principal_solve(M_safe, q_safe, support)
    res_tab = natural_residual(z_tab, M_safe @ z_tab + q_safe)
    res_pol = natural_residual(z_pol, M_safe @ z_pol + q_safe)
    use_pol = (status == STATUS.SOLVED) & jnp.all(jnp.isfinite(z_pol)) & (res_pol <= res_tab)
    z = jnp.where(use_pol, z_pol, z_tab)

    z = jnp.where(trivial, jnp.zeros_like(z), z)
    it = jnp.where(trivial, 0, it)
    return finish(M, q, z, status, it, finite, tol)


def lemke(M, q, *, tol: float = 1e-12, max_iter: int | None = None) -> LCPSolution:
    """Solve LCP(M, q) with Lemke's complementary pivoting method.

    Uses the covering vector d = (1, ..., 1) and a lexicographic minimum-ratio
    test (ratios of the right-hand side, then of the rows of B^{-1}), so the
    method terminates on degenerate problems too. Runs on a fixed (m, 2m + 2)
    tableau inside ``lax.while_loop`` and is ``jit``/``vmap``-compatible.
    If ``q >= 0`` the answer is z = 0 with zero pivots.

    Guarantees: for a P-matrix M (e.g. positive definite, symmetric or not) Lemke
    always finds the unique solution. For copositive-plus M (including all
    positive semidefinite M), ray termination proves that the LCP has no solution.
    For other M, ray termination (status NO_SOLUTION) only means the method failed.

    The final ``z`` is recomputed by solving the final complementary basis from
    the original data (kept only if its residual is no worse than the tableau's),
    and then verified: SOLVED is reported only if the natural residual passes the
    check described in the package docstring, otherwise NO_SOLUTION.

    Args:
        M: (m, m) array-like, converted to float64.
        q: (m,) array-like, converted to float64.
        tol: relative tolerance (> 0) for pivot entries (entries at most ``tol``
            times the column's largest magnitude count as zero), for ties in the
            ratio test, and for accepting the solution.
        max_iter: pivot cap including the first pivot of z0 (default 50 (m + 1));
            reaching it gives MAX_ITERATIONS.

    Returns:
        LCPSolution; ``iterations`` is the number of pivots.

    Raises:
        ConfigError (a ValueError): on bad shapes, ``tol <= 0`` or a bad ``max_iter``.
    """
    M, q = as_problem(M, q)
    tol = check_tol(tol)
    cap = check_max_iter(max_iter, default=default_max_iter(q.shape[0]))
    return _lemke(M, q, jnp.float64(tol), jnp.int32(cap))
