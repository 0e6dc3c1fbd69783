"""Solve the linear system of one complementary basis with a fixed-size matrix."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from .. import _x64  # noqa: F401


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
