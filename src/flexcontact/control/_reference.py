"""Desired signals: the unconstrained path q_nc and the polynomials of Sections 4.3 and 6."""

from __future__ import annotations

import math
from fractions import Fraction

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import jet

from .._checks import as_array, check_finite, check_positive, is_concrete


class Circle(eqx.Module):
    """p(t) = centre + radius (cos(2 pi t / period + phase), sin(2 pi t / period + phase)).

    The report's paths are the ``centre`` and ``radius`` parameters of the scenarios
    ``paper-8.1`` and ``paper-8.3``.
    """

    centre: jax.Array
    """The centre of the circle, m, shape ``(2,)``."""
    radius: jax.Array
    """The radius, m (scalar, > 0)."""
    period: jax.Array
    """Time of one turn, s (scalar, > 0)."""
    phase: jax.Array
    """The angle at t = 0, rad (scalar)."""

    def __init__(self, centre, radius, period, phase=0.0):
        if is_concrete(centre):
            check_finite("centre", as_array("centre", centre, (2,)))
        check_positive("radius", radius)
        check_positive("period", period)
        self.centre = jnp.asarray(centre, dtype=jnp.float64)
        self.radius = jnp.asarray(radius, dtype=jnp.float64)
        self.period = jnp.asarray(period, dtype=jnp.float64)
        self.phase = jnp.asarray(phase, dtype=jnp.float64)

    def __call__(self, t):
        """The point p(t) at time t (s, scalar), m, shape ``(2,)``."""
        a = 2 * jnp.pi * t / self.period + self.phase
        return self.centre + self.radius * jnp.stack([jnp.cos(a), jnp.sin(a)])


def unit_clip(s):
    """s clipped to [0, 1], with the derivative of the inside at s = 0 and s = 1 exactly.

    ``jnp.clip`` gives half the derivative at a tie (max/min split the tangent), and a
    segment is evaluated at exactly s = 0 on the step it starts: its rate would be halved
    there for one step.
    """
    return jnp.where(s < 0.0, 0.0, jnp.where(s > 1.0, 1.0, s))


def time_derivatives(fn, t, order: int = 2):
    """(f(t), f'(t), ..., f^(order)(t)) by Taylor-mode AD (``jax.experimental.jet``).

    One Taylor pass propagates all orders at once; nested ``jvp`` would re-trace the
    function for every order and double its size at every level. ``f`` may return a
    pytree of arrays (e.g. a tuple): each derivative then has that structure, and every
    part shares the one pass.
    """
    t = jnp.asarray(t, dtype=jnp.float64)
    if order == 0:
        return (fn(t),)
    series = [jnp.ones_like(t)] + [jnp.zeros_like(t)] * (order - 1)
    y0, ys = jet.jet(fn, (t,), (series,))
    tree = jax.tree_util.tree_structure(y0)
    terms = tree.flatten_up_to(ys)
    return (y0, *(tree.unflatten([s[k] for s in terms]) for k in range(order)))


def curve_derivatives(fn, primals, first, second):
    """(f, df/dt, d2f/dt2) of f(p(t)) for a curve with p, p', p'' given, by one Taylor pass."""
    series = [[a, b] for a, b in zip(first, second, strict=True)]
    y0, (y1, y2) = jet.jet(fn, tuple(primals), series)
    return y0, y1, y2


# ----- segments: q_i(t) = P_i(s) + W_i(s) q_nc,i(t), s = clip((t - t0) / T, 0, 1) --------------
# Every desired signal of the switching scheme (free path, cubic (22), frozen components,
# blends into the projected path, detachment and take-off polynomials) has this form, with
# polynomials P, W of degree 7 in s (``N_COEFFS`` coefficients). A phase change only
# rewrites the coefficients, so the function that AD differentiates (up to the 4th time
# derivative) has no branches. Degree 7 is what a segment needs to join its neighbours with
# position, velocity, acceleration and jerk continuous (C^3): theta_d' of (19) contains the
# third derivative of q_d, so a jump in the jerk of q_d is a jump of theta_d' and of V.

N_COEFFS = 8
SMOOTHSTEP = (0.0, 0.0, 0.0, 10.0, -15.0, 6.0, 0.0, 0.0)


def _exact_inverse(rows):
    """The inverse of a small integer matrix by Gauss-Jordan elimination over the
    rationals, rounded once to float64 (a floating-point inverse of the matrix below is
    off by up to 1e-12, and by a different amount on each LAPACK build)."""
    n = len(rows)
    aug = [[Fraction(x) for x in row] + [Fraction(int(i == j)) for j in range(n)]
           for i, row in enumerate(rows)]
    for col in range(n):
        pivot = next(r for r in range(col, n) if aug[r][col] != 0)
        aug[col], aug[pivot] = aug[pivot], aug[col]
        lead = aug[col][col]
        aug[col] = [x / lead for x in aug[col]]
        for r in range(n):
            if r != col and aug[r][col] != 0:
                f = aug[r][col]
                aug[r] = [x - f * y for x, y in zip(aug[r], aug[col], strict=True)]
    return np.array([[float(x) for x in row[n:]] for row in aug])


def _hermite_tail():
    """The matrix giving c_4..c_7 of a degree-7 polynomial from its end derivatives."""
    return _exact_inverse([[math.factorial(j) // math.factorial(j - k) for j in range(4, 8)]
                           for k in range(4)])


_HERMITE_INV = _hermite_tail()
_FALLING = np.array([[math.factorial(j) / math.factorial(j - k) if j >= k else 0.0
                      for j in range(4)] for k in range(4)])


def poly_eval(coeffs, s):
    """Evaluate polynomials with coefficients ``coeffs[..., :]`` (ascending powers) at s."""
    out = coeffs[..., -1]
    for k in range(coeffs.shape[-1] - 2, -1, -1):
        out = out * s + coeffs[..., k]
    return out


def constant_coeffs(p):
    p = jnp.asarray(p)
    return jnp.concatenate([p[..., None], jnp.zeros(p.shape + (N_COEFFS - 1,))], axis=-1)


def cubic22_coeffs(start, target):
    """Coefficients of (22)-(23) in s = t': a0 + a2 s^2 + a3 s^3."""
    amp = start - target
    z = jnp.zeros_like(start)
    return jnp.stack([start, z, -3.0 * amp, 2.0 * amp, z, z, z, z], axis=-1)


def hermite_coeffs(dt, start, end):
    """Coefficients in s = (t - t0)/dt of the degree-7 polynomial whose value and first
    three time derivatives are ``start`` = (p, v, a, j) at t0 and ``end`` at t0 + dt.

    Shorter tuples are padded with zeros (a quintic's (p, v, a) ends with zero jerk).
    """
    start = tuple(start) + (0.0,) * (4 - len(start))
    end = tuple(end) + (0.0,) * (4 - len(end))
    shape = jnp.broadcast_shapes(*(jnp.shape(x) for x in start + end))
    scale = [dt**k for k in range(4)]
    d0 = [jnp.broadcast_to(start[k] * scale[k], shape) for k in range(4)]
    d1 = [jnp.broadcast_to(end[k] * scale[k], shape) for k in range(4)]
    head = [d0[k] / math.factorial(k) for k in range(4)]
    rhs = [d1[k] - sum(_FALLING[k, j] * head[j] for j in range(4)) for k in range(4)]
    tail = [sum(_HERMITE_INV[i, k] * rhs[k] for k in range(4)) for i in range(4)]
    return jnp.stack(head + tail, axis=-1)


def segment_value(t, t0, duration, p_coeffs, w_coeffs, path_value):
    s = unit_clip((t - t0) / duration)
    return poly_eval(p_coeffs, s) + poly_eval(w_coeffs, s) * path_value


# ----- the same curves as plain functions of time (for users and plots) ----------------------
def impacting_cubic(t, tau0, tau1, start, target):
    """Equation (22)-(23): from ``start`` (zero slope) at tau0 to ``target`` at tau1, then flat.

    ``target`` is -nu V^(1/3)(tau0); a3 = 2 (start - target), a2 = -3 (start - target).
    """
    start, target = jnp.broadcast_arrays(jnp.asarray(start), jnp.asarray(target))
    return poly_eval(cubic22_coeffs(start, target), unit_clip((t - tau0) / (tau1 - tau0)))


def smoothstep5(s):
    """0 -> 1 with zero first and second derivatives at both ends."""
    return poly_eval(jnp.asarray(SMOOTHSTEP), unit_clip(s))


def hermite(t, t0, t1, start, end):
    """The degree-7 polynomial from ``start`` = (p, v, a, j) at t0 to ``end`` at t1 (each
    tuple may be shorter: missing derivatives are zero), constant outside [t0, t1]."""
    return poly_eval(hermite_coeffs(t1 - t0, start, end), unit_clip((t - t0) / (t1 - t0)))


# ----- desired motions in task coordinates --------------------------------------------------
class TipPath(eqx.Module):
    """q_nc(t) = (A p(t) - c, rest(t)): a point path p(t) of a planar tip mapped to task
    coordinates that are affine in the tip (half-planes and the tip's coordinate along a
    surface), followed by the remaining coordinates ``rest(t) / rest_scale`` (None: none).

    ``TaskCoordinates.tip_path`` builds it from the coordinates' own rows.
    """

    point: object
    """The tip's path, t (s) -> p(t), shape ``(2,)``, m (e.g. ``Circle``)."""
    a: jax.Array
    """A, shape ``(k, 2)``: row i maps the tip to task coordinate i (a half-plane's normal,
    or the tangent of the surface), divided by the coordinate's scale."""
    c: jax.Array
    """c, shape ``(k,)``: the half-planes' offsets divided by the scale (0 for the
    tangential coordinate), so that A p - c is the first k task coordinates."""
    rest: object = None
    """The remaining n - k coordinates, t (s) -> ``(n - k,)`` (absolute link angles, rad,
    e.g. ``ConstantPath``), or None when k = n."""
    rest_scale: jax.Array | None = None
    """The scale of the remaining coordinates, shape ``(n - k,)``, or None (1)."""

    def __call__(self, t):
        """q_nc(t) = (A p(t) - c, rest(t) / rest_scale) at time t (s, scalar), shape
        ``(n,)`` (``(k,)`` without ``rest``)."""
        q = self.a @ self.point(t) - self.c
        if self.rest is None:
            return q
        rest = jnp.atleast_1d(self.rest(t))
        if self.rest_scale is not None:
            rest = rest / self.rest_scale
        return jnp.concatenate([q, rest])


class ConstantPath(eqx.Module):
    """q(t) = value (for coordinates held constant along a task)."""

    value: jax.Array
    """The constant value, shape ``(k,)`` (at least one dimension), in the coordinates'
    units."""

    def __init__(self, value):
        self.value = jnp.atleast_1d(jnp.asarray(value, jnp.float64))

    def __call__(self, t):
        """``value`` at time t (s, scalar), shape ``(k,)``."""
        return self.value + 0.0 * t


class Harmonic(eqx.Module):
    """q(t) = offset + a cos(2 pi t / period) + b sin(2 pi t / period), per coordinate."""

    offset: jax.Array
    """The mean value per coordinate, shape ``(k,)``, in the coordinates' units."""
    a: jax.Array
    """The cosine amplitudes, shape ``(k,)`` (broadcast from a scalar)."""
    b: jax.Array
    """The sine amplitudes, shape ``(k,)`` (broadcast from a scalar)."""
    period: jax.Array
    """The period, s (scalar, > 0)."""

    def __init__(self, offset, a, b, period):
        check_positive("period", period)
        self.offset = jnp.atleast_1d(jnp.asarray(offset, jnp.float64))
        self.a = jnp.broadcast_to(jnp.asarray(a, jnp.float64), self.offset.shape)
        self.b = jnp.broadcast_to(jnp.asarray(b, jnp.float64), self.offset.shape)
        self.period = jnp.asarray(period, jnp.float64)

    def __call__(self, t):
        """q(t) at time t (s, scalar), shape ``(k,)``."""
        w = 2 * jnp.pi * t / self.period
        return self.offset + self.a * jnp.cos(w) + self.b * jnp.sin(w)
