"""Small dense linear algebra shared by the models, the LCP solvers, the stepper and the
controller: unrolled Gaussian elimination for the systems of a few unknowns that every
step solves (no LAPACK call, straight-line code that XLA fuses and the C backend emits)."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from . import _x64  # noqa: F401


def largest_generalized_eigenvalue(a, b, xp=jnp):
    """The largest eigenvalue of ``a^-1 b`` for ``a`` symmetric positive definite and
    ``b`` symmetric: that of ``L^-1 b L^-T`` with ``a = L L^T`` (``b`` symmetrised).
    ``xp``: ``jax.numpy`` (jittable; LAPACK calls) or ``numpy``. -inf for 0 x 0."""
    li = xp.linalg.inv(xp.linalg.cholesky(a))
    lam = xp.linalg.eigvalsh(li @ (0.5 * (b + b.T)) @ li.T)
    return xp.max(lam) if lam.size else -xp.inf


#: Largest order solved by :func:`unrolled_solve` callers in this package.
UNROLL_MAX_ORDER = 8


def scalar_solve(a: list, b: list) -> list:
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
    x = scalar_solve([[a[i, j] for j in range(n)] for i in range(n)],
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
