"""Solve the linear system of one complementary basis with a fixed-size matrix."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from .. import _x64  # noqa: F401
from .._linalg import scalar_solve


def principal_solve(M: Array, q: Array, support: Array) -> Array:
    """Solve ``M[S, S] z[S] = -q[S]`` with ``z = 0`` off ``S``.

    The principal submatrix has a data-dependent size, which ``jit`` cannot
    express, so it is embedded in an (m, m) system whose rows and columns outside
    ``S`` are those of the identity (right-hand side 0 there). A singular
    ``M[S, S]`` gives a singular embedded system and hence a non-finite (or
    residual-failing) ``z``; callers must check.

    Args:
        M: (m, m) float64.
        q: (m,) float64.
        support: (m,) bool, the set S.

    Returns:
        z: (m,) float64, exactly zero off ``S``.
    """
    m = q.shape[0]
    both = support[:, None] & support[None, :]
    A = jnp.where(both, M, jnp.eye(m, dtype=M.dtype))
    b = jnp.where(support, -q, 0.0)
    z = jnp.linalg.solve(A, b)
    return jnp.where(support, z, 0.0)


def principal_solves_unrolled(M: Array, q: Array, supports) -> Array:
    """``principal_solve`` for every row of a *static* (K, m) bool array of supports.

    Each support's principal system ``M[S, S] z[S] = -q[S]`` is solved on its own
    (|S| x |S|, unrolled), which equals the embedded solve of
    :func:`principal_solve` up to round-off: the identity rows of the embedded
    system never become pivots of the columns in S.

    Returns:
        (K, m) float64.
    """
    m = q.shape[0]
    Ms = [[M[i, j] for j in range(m)] for i in range(m)]
    qs = [q[i] for i in range(m)]
    zero = jnp.zeros((), dtype=M.dtype)
    out = []
    for sup in supports:
        S = [i for i in range(m) if sup[i]]
        z = [zero] * m
        if S:
            zs = scalar_solve([[Ms[i][j] for j in S] for i in S], [[-qs[i]] for i in S])
            for k, i in enumerate(S):
                z[i] = zs[k][0]
        out.append(jnp.stack(z))
    return jnp.stack(out)
