"""Exact LCP solution by enumerating complementary bases (small problems only)."""

from __future__ import annotations

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from .. import _x64  # noqa: F401
from .._checks import ConfigError
from ._principal import principal_solve, principal_solves_unrolled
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

MAX_ENUMERATION_SIZE = 12
"""Largest m accepted by [`enumeration`][] (2**12 = 4096 linear solves of size 12)."""

#: Up to this m the 2**m principal solves are unrolled into scalar code (no LAPACK
#: calls; about 30 times cheaper for m = 2), above it they are a vmapped ``solve``.
UNROLL_MAX_SIZE = 4


@functools.cache
def _supports(m: int) -> np.ndarray:
    """All 2**m subsets of range(m) as a (2**m, m) bool array, by size then index order.

    Size order makes the empty set (z = 0) come first, so ``q >= 0`` yields
    ``z = 0``, and sparser solutions win when the solution is not unique.
    """
    rows = []
    for k in range(m + 1):
        for subset in itertools.combinations(range(m), k):
            row = np.zeros(m, dtype=bool)
            row[list(subset)] = True
            rows.append(row)
    out = np.stack(rows)
    out.setflags(write=False)
    return out


# tol and cap are traced, not static: changing them must not recompile.
@jax.jit
def _enumerate(M: Array, q: Array, tol: Array, cap: Array) -> LCPSolution:
    n_subsets = 2 ** q.shape[0]
    n_checked = jnp.minimum(cap, n_subsets)
    supports = jnp.asarray(_supports(q.shape[0]))

    M_safe, q_safe, finite = sanitize(M, q)
    if q.shape[0] <= UNROLL_MAX_SIZE:
        Z = principal_solves_unrolled(M_safe, q_safe, _supports(q.shape[0]))
    else:
        Z = jax.vmap(principal_solve, in_axes=(None, None, 0))(M_safe, q_safe, supports)
    W = Z @ M_safe.T + q_safe
    res = jax.vmap(natural_residual)(Z, W)
    # NaN residuals (singular M[S, S]) compare False, so they are never feasible.
    accepted = jax.vmap(residual_ok, in_axes=(None, None, 0, 0, None))(M_safe, q_safe, Z, res, tol)
    within_cap = jnp.arange(n_subsets) < n_checked
    feasible = jnp.all(jnp.isfinite(Z), axis=1) & accepted & within_cap
    found = jnp.any(feasible)
    first = jnp.argmax(feasible)
    # Without a solution, report the least-infeasible candidate rather than
    # nothing; the empty set (index 0) is always finite, so this is well defined.
    closest = jnp.argmin(jnp.where(jnp.isfinite(res) & within_cap, res, jnp.inf))
    z = Z[jnp.where(found, first, closest)]

    exhausted = jnp.where(
        n_checked == n_subsets, jnp.int32(STATUS.NO_SOLUTION), jnp.int32(STATUS.MAX_ITERATIONS)
    )
    status = jnp.where(found, jnp.int32(STATUS.SOLVED), exhausted)
    iterations = jnp.where(found, first + 1, n_checked)
    return finish(M, q, z, status, iterations, finite, tol)


def enumeration(M, q, *, tol: float = 1e-12, max_iter: int | None = None) -> LCPSolution:
    """Solve LCP(M, q) exactly by trying every complementary basis.

    For each support S (all 2**m subsets, ordered by size), solve
    ``M[S, S] z[S] = -q[S]`` with ``z = 0`` elsewhere and accept the first ``z``
    whose natural residual passes the check described in the package docstring
    (``flexcontact.lcp``). Candidates from singular principal submatrices are
    rejected because their solve is non-finite or fails that residual check.
    The cost is 2**m linear solves of size m (time and memory), so m is
    limited to ``MAX_ENUMERATION_SIZE`` = 12. Works for any M (no P-matrix
    assumption). If no support passes, status is NO_SOLUTION: no complementary
    basis with a nonsingular principal submatrix yields a solution. For P-matrices
    that proves infeasibility; in general a solution that lives only on singular
    bases could be missed.

    Args:
        M: (m, m) array-like, converted to float64.
        q: (m,) array-like, converted to float64.
        tol: relative acceptance tolerance (> 0).
        max_iter: examine at most this many supports (default: all 2**m). If the
            cap stops the search early without a solution, status is MAX_ITERATIONS.

    Returns:
        LCPSolution; ``iterations`` is the number of supports examined up to the
        accepted one (all examined when none is accepted). Without a solution, ``z``
        is the candidate with the smallest residual (at worst z = 0).

    Raises:
        ConfigError (a ValueError): on bad shapes, ``m > 12``, ``tol <= 0`` or a bad ``max_iter``.
    """
    M, q = as_problem(M, q)
    m = q.shape[0]
    if m > MAX_ENUMERATION_SIZE:
        raise ConfigError(
            f"method 'enumeration' costs 2**m linear solves and allows m <= "
            f"{MAX_ENUMERATION_SIZE}; got m={m} (M.shape={tuple(M.shape)}); use 'lemke'"
        )
    tol = check_tol(tol)
    cap = check_max_iter(max_iter, default=2**m)
    return _enumerate(M, q, jnp.float64(tol), jnp.int32(cap))
