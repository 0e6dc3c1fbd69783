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


#: Largest order solved by :func:`unrolled_solve` callers in this package.
UNROLL_MAX_ORDER = 8


def _scalar_solve(a: list, b: list) -> list:
    """Gaussian elimination with partial pivoting on lists of 0-d arrays.

    ``a`` is a k x k list of lists, ``b`` a list of k right-hand-side rows (each a
    list of scalars). The pivot of column c is the first row of largest magnitude
    at or below c (LAPACK's rule); rows are exchanged with ``where``, so the whole
    elimination is straight-line elementwise code that XLA fuses.
    """
    n = len(a)
    rows = [list(a[i]) + list(b[i]) for i in range(n)]
    width = len(rows[0]) if rows else 0
    for c in range(n):
        if c + 1 < n:
            best = jnp.abs(rows[c][c])
            idx = jnp.asarray(c)
            for i in range(c + 1, n):
                mag = jnp.abs(rows[i][c])
                better = mag > best
                best = jnp.where(better, mag, best)
                idx = jnp.where(better, i, idx)
            pivot = list(rows[c])
            for i in range(c + 1, n):
                take = idx == i
                pivot = [jnp.where(take, rows[i][j], pivot[j]) for j in range(width)]
                rows[i] = [jnp.where(take, rows[c][j], rows[i][j]) for j in range(width)]
            rows[c] = pivot
        pivot = rows[c]
        for i in range(c + 1, n):
            factor = rows[i][c] / pivot[c]
            rows[i] = rows[i][: c + 1] + [rows[i][j] - factor * pivot[j]
                                          for j in range(c + 1, width)]
    x = [None] * n
    for i in reversed(range(n)):
        xi = []
        for j in range(n, width):
            s = rows[i][j]
            for t in range(i + 1, n):
                s = s - rows[i][t] * x[t][j - n]
            xi.append(s / rows[i][i])
        x[i] = xi
    return x


def unrolled_solve(a: Array, b: Array) -> Array:
    """Solve ``a x = b`` for a small square ``a`` by fully unrolled elimination.

    Same algorithm as LAPACK's ``getrf``/``getrs`` (partial pivoting), so the
    result agrees with ``jnp.linalg.solve`` up to round-off, but written as
    O(n^3) scalar operations that compile to a few fused loops: for n of a few
    units this is far cheaper than a LAPACK call (and keeps the enclosing loop
    free of custom calls). A singular ``a`` gives non-finite entries.

    Args:
        a: (n, n) float64, n small (the cost and the compile time grow as n^3).
        b: (n,) or (n, k) float64.

    Returns:
        x with the shape of ``b``.
    """
    n = a.shape[0]
    vector = b.ndim == 1
    bm = b[:, None] if vector else b
    x = _scalar_solve([[a[i, j] for j in range(n)] for i in range(n)],
                      [[bm[i, j] for j in range(bm.shape[1])] for i in range(n)])
    out = jnp.stack([jnp.stack(row) for row in x]) if n else jnp.zeros_like(bm)
    return out[:, 0] if vector else out


def small_solve(a: Array, b: Array) -> Array:
    """``jnp.linalg.solve(a, b)`` for the small systems of models and controllers:
    unrolled elimination up to order ``UNROLL_MAX_ORDER`` (no LAPACK call, which costs
    microseconds on a 2 x 2 system), LAPACK above."""
    if a.shape[0] <= UNROLL_MAX_ORDER:
        return unrolled_solve(a, b)
    return jnp.linalg.solve(a, b)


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
            zs = _scalar_solve([[Ms[i][j] for j in S] for i in S], [[-qs[i]] for i in S])
            for k, i in enumerate(S):
                z[i] = zs[k][0]
        out.append(jnp.stack(z))
    return jnp.stack(out)
