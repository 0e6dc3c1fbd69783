"""Section 3: coordinates in which the task's constraints are coordinates.

For a rigid model with configuration X (n coordinates) and m task constraints
F_1 .. F_m, the task coordinates are

    q = Q(X) = S^-1 (F_1(X), ..., F_m(X), c(X)),

with c(X) n - m complementary coordinates chosen so that dQ/dX is invertible on
the region the task visits, and S = diag(scale) the unit in which each coordinate
is counted (default 1). The report's change of coordinates (12) is the special
case Q(X) = (X_1 - xi(X_2), X_2): coordinates in the units of X, with
dQ/dX unit upper triangular: one unit of the constraint coordinate q_1 moves the
links by one radian (the first column of Pi = dX/dq is e_1). With F in metres and
X in radians, K (q - theta) of (17)-(18) compares metres with radians;
``scale="links"`` counts each coordinate in the units of the links as (12) does:
scale_i = 1 / |Pi e_i| at a reference configuration, so that every column of Pi
has unit norm there (docs/theory.md, "Units of the task coordinates").
Everything the controller needs of the change is computed from X, where the model
is given:

- Pi = dX/dq = (dQ/dX)^-1 (the report's Pi), and its time derivative
  Pi' = -Pi (dQ/dX)' Pi;
- the transformed model (13), M(q) = Pi^T M(X) Pi, C(q, q') = Pi^T (C(X, X') Pi + M Pi'),
  G(q) = Pi^T G(X);
- the inverse X = psi(q) by Newton's method warm-started from a given X (only
  needed for desired configurations: records, path checks), and the time
  derivatives of X(t) = psi(q(t)) by implicit differentiation, order by order.

No closed-form inverse kinematics is needed.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import jet

from .._checks import ConfigError
from .._linalg import small_solve
from ..model import Constraint, HalfPlane, PlanarArm, RigidModel
from ._reference import TipPath

#: Condition bound of dQ/dX beyond which a step of the controller counts as failed.
SINGULAR_CONDITION = 1e8


def _tip_half_planes(rigid, constraints) -> bool:
    return isinstance(rigid, PlanarArm) and all(
        isinstance(c, HalfPlane) and c.point is not None and hasattr(c.point, "end_effector")
        for c in constraints)


class PlanarArmComplement(eqx.Module):
    """Default complementary coordinates of a planar arm whose task constraints are
    half-planes on its tip: with one constraint, the tip's coordinate along the surface
    (t . p, t = (n_y, -n_x) / |n|); then the absolute angles of the links beyond the
    second (link 3 onwards)."""

    arm: PlanarArm
    """The planar arm whose tip the half-planes constrain."""
    tangent: jax.Array | None
    """t = (n_y, -n_x) / |n| of the single constraint's normal n, shape ``(2,)``; None with
    more than one constraint."""
    size: int = eqx.field(static=True)
    """n - m, the number of complementary coordinates (static)."""

    def __init__(self, arm: PlanarArm, constraints):
        n, m = arm.ndof, len(constraints)
        if m == 1 and n >= 2:
            nrm = np.asarray(constraints[0].normal, dtype=float)
            nrm = nrm / np.linalg.norm(nrm)
            self.tangent = jnp.asarray([nrm[1], -nrm[0]])
        else:
            self.tangent = None
        self.arm = arm
        self.size = n - m

    def __call__(self, x):
        """c(X), shape ``(n - m,)``: t . p(X) (m, one constraint), then the absolute angles
        X_1 + ... + X_j of links j = 3..n (rad)."""
        parts = []
        if self.tangent is not None:
            parts.append(jnp.reshape(self.tangent @ self.arm.end_effector(x), (1,)))
        parts.append(jnp.cumsum(x)[2:])
        out = jnp.concatenate(parts) if parts else jnp.zeros((0,))
        return out[: self.size]


class TaskCoordinates(eqx.Module):
    """q = Q(X) = (F_task(X), c(X)) for any rigid model and m <= n task constraints.

    Args:
        rigid: the rigid link model (``RigidModel``), n degrees of freedom.
        constraints: the task's constraints, in order (each a ``Constraint`` of the
            system: ``HalfPlane``, ``FunctionConstraint``, ...); q_i = F_i(X), i < m.
        complement: ``c(X) -> (n - m,)``, the complementary coordinates; default for a
            ``PlanarArm`` with tip half-planes: the tip's coordinate along the surface
            (one constraint) and the absolute angles of links 3..n. Not needed when m = n.
        names: optional names of the n coordinates (for records and plots).
        scale: the unit of each coordinate, q_i = (F_i(X) or c_i(X)) / scale_i: None (1),
            a positive number or shape (n,), or ``"links"``: 1 / |column i of
            d(X)/d(F, c)| at ``reference`` (link angles, shape (n,)), so that a unit of
            q_i moves the links by one unit there. Desired motions,
            distances (nu1, the target depth) and forces stay in the units of F; the
            law (19)-(21) and V are evaluated in the scaled coordinates.
        reference: the configuration X at which ``scale="links"`` is evaluated.
    """

    rigid: RigidModel
    """The rigid link model (M(X), G(X) of (1)); n = ``rigid.ndof``."""
    constraints: tuple[Constraint, ...]
    """The task's constraints F_1..F_m, in order: q_i = F_i(X) / scale_i, i < m."""
    complement: Callable | None
    """c(X) -> ``(n - m,)``, the complementary coordinates (the last n - m entries of q);
    None when m = n."""
    scale: jax.Array
    """S = diag(scale), shape ``(n,)``: the unit of each coordinate, q = S^-1 (F(X), c(X))
    (1 by default; ``"links"``: 1 / |Pi e_i| at the reference configuration)."""
    n: int = eqx.field(static=True)
    """Number of coordinates n (= degrees of freedom of the links) (static)."""
    m: int = eqx.field(static=True)
    """Number of task constraints m <= n, the first m coordinates (static)."""
    names: tuple[str, ...] = eqx.field(static=True)
    """Names of the n coordinates (default ``F1..Fm``, ``c1..c(n-m)``) (static)."""

    def __init__(self, rigid: RigidModel, constraints, complement: Callable | None = None,
                 names=None, scale=None, reference=None):
        if not isinstance(rigid, RigidModel):
            raise ConfigError(f"TaskCoordinates needs a RigidModel (the links); got "
                              f"{type(rigid).__name__}")
        constraints = tuple(constraints)
        for i, c in enumerate(constraints):
            if not isinstance(c, Constraint):
                raise ConfigError(f"task constraint {i + 1} must be a flexcontact Constraint; "
                                  f"got {c!r}")
        n = rigid.ndof
        m = sum(c.size for c in constraints)
        if m == 0:
            raise ConfigError("a task needs at least one constraint; got none")
        if m > n:
            raise ConfigError(f"constraints: the task has {m} constraints for {n} degrees of "
                              f"freedom; at most n = {n} can be coordinates")
        if complement is None and m < n:
            if not _tip_half_planes(rigid, constraints):
                raise ConfigError(
                    f"complement: the task has m = {m} constraints for n = {n} degrees of "
                    f"freedom; give complement=fn(X) returning the {n - m} complementary "
                    "coordinates (a default exists only for a PlanarArm with half-planes on "
                    "its tip)")
            complement = PlanarArmComplement(rigid, constraints)
        self.rigid = rigid
        self.constraints = constraints
        self.complement = complement if m < n else None
        self.n = n
        self.m = m
        if names is None:
            names = tuple(f"F{i + 1}" for i in range(m)) + tuple(
                f"c{j + 1}" for j in range(n - m))
        names = tuple(str(s) for s in names)
        if len(names) != n:
            raise ConfigError(f"names: expected {n} names; got {len(names)}")
        self.names = names
        self.scale = jnp.ones(n)
        self._check_shapes()
        self.scale = jnp.asarray(self._resolve_scale(scale, reference), jnp.float64)

    def _resolve_scale(self, scale, reference):
        n = self.n
        if scale is None:
            return np.ones(n)
        if isinstance(scale, str):
            if scale != "links":
                raise ConfigError(f"scale = {scale!r}: expected None, a positive number, "
                                  f"{n} positive numbers or 'links'")
            if reference is None:
                raise ConfigError("scale = 'links' needs reference=X (link angles, shape "
                                  f"({n},)) at which Pi is evaluated")
            ref = np.asarray(reference, dtype=float)
            if ref.shape != (n,) or not np.all(np.isfinite(ref)):
                raise ConfigError(f"reference: expected {n} finite link angles; got "
                                  f"{np.array2string(ref, precision=4)}")
            jac = np.asarray(self.jacobian(jnp.asarray(ref)))
            try:
                cols = np.linalg.norm(np.linalg.inv(jac), axis=0)
            except np.linalg.LinAlgError:
                cols = np.full(n, np.inf)
            if not np.all(np.isfinite(cols)) or not np.all(cols > 0):
                raise ConfigError(f"scale = 'links': the task coordinates are singular at the "
                                  f"reference X = {ref} (dQ/dX not invertible)")
            return 1.0 / cols
        try:
            arr = np.broadcast_to(np.asarray(scale, dtype=float), (n,)).copy()
        except (ValueError, TypeError) as exc:
            raise ConfigError(f"scale: expected a positive number or {n} of them; got "
                              f"{scale!r}") from exc
        if not np.all(np.isfinite(arr)) or not np.all(arr > 0):
            raise ConfigError(f"scale: every entry must be finite and > 0; got {arr}")
        return arr

    def _check_shapes(self):
        x = jnp.full((self.n,), 0.1)
        if self.complement is not None:
            try:
                c = jax.eval_shape(self.complement, x)
            except Exception as exc:  # noqa: BLE001  (report the user's function)
                raise ConfigError(f"complement: calling it on X of shape ({self.n},) failed: "
                                  f"{exc}") from exc
            if getattr(c, "shape", None) != (self.n - self.m,):
                raise ConfigError(
                    f"complement: must return shape ({self.n - self.m},) (n - m = {self.n} - "
                    f"{self.m}); got {getattr(c, 'shape', c)}")

    # ----- the map and its Jacobians ---------------------------------------------------
    def raw(self, x):
        """(F(X), c(X)) before the scale, shape (n,)."""
        parts = [c(x) for c in self.constraints]
        if self.complement is not None:
            parts.append(jnp.reshape(self.complement(x), (self.n - self.m,)))
        return jnp.concatenate(parts)

    def __call__(self, x):
        """q = Q(X) = (F(X), c(X)) / scale, shape (n,)."""
        return self.raw(x) / self.scale

    def jacobian(self, x):
        """dQ/dX, shape (n, n)."""
        return jax.jacfwd(self.__call__)(x)

    def pi(self, x):
        """Pi = dX/dq = (dQ/dX)^-1 at q = Q(X)."""
        return small_solve(self.jacobian(x), jnp.eye(self.n))

    def condition(self, x):
        """||dQ/dX||_F ||Pi||_F: an upper bound of the condition number of dQ/dX (inf or
        NaN where it is singular). The controller reports a step whose bound exceeds
        ``SINGULAR_CONDITION`` as ``STEP_STATUS.CONTROLLER_FAILED``."""
        jac = self.jacobian(x)
        pi = small_solve(jac, jnp.eye(self.n))
        return jnp.sqrt(jnp.sum(jac**2)) * jnp.sqrt(jnp.sum(pi**2))

    def velocity(self, x, xdot):
        """q' = (dQ/dX) X'."""
        return jax.jvp(self.__call__, (x,), (xdot,))[1]

    def pi_and_rate(self, x, xdot):
        """(Pi, Pi') along the motion (X, X'): Pi' = -Pi (dQ/dX)' Pi."""
        a, adot = jax.jvp(self.jacobian, (x,), (xdot,))
        pi = small_solve(a, jnp.eye(self.n))
        return pi, -pi @ adot @ pi

    # ----- the inverse X = psi(q) -------------------------------------------------------
    def to_links(self, q, x0, tol: float = 1e-12, max_iter: int = 30):
        """X = psi(q): Newton's method on Q(X) = q from the warm start ``x0``.

        Returns X after convergence (|Q(X) - q|_inf <= tol) or ``max_iter`` iterations;
        use ``inverse_residual`` to check. Q and dQ/dX at an iterate are one evaluation
        (``value_and_jacobian``), carried to the next iteration: the iterates are those of
        ``X - (dQ/dX)^-1 (Q(X) - q)`` with Q evaluated once per iterate.
        """
        q = jnp.asarray(q, jnp.float64)

        def cond(c):
            _, r, _, k = c
            return (jnp.max(jnp.abs(r)) > tol) & (k < max_iter)

        def body(c):
            x, r, jac, k = c
            x = x - small_solve(jac, r)
            value, jac = self.value_and_jacobian(x)
            return x, value - q, jac, k + 1

        x0 = jnp.asarray(x0, jnp.float64)
        value, jac = self.value_and_jacobian(x0)
        x, _, _, _ = jax.lax.while_loop(cond, body, (x0, value - q, jac, jnp.asarray(0)))
        return x

    def value_and_jacobian(self, x):
        """(Q(X), dQ/dX) from one forward-mode pass (Q's primal values, its trigonometric
        functions for instance, are computed once for both)."""
        def twice(x):
            value = self(x)
            return value, value

        jac, value = jax.jacfwd(twice, has_aux=True)(x)
        return value, jac

    def inverse_residual(self, q, x):
        """|Q(X) - q|_inf: how far ``x`` (shape ``(n,)``) is from solving Q(X) = q (shape
        ``(n,)``), in the units of q; use it to check ``to_links``."""
        return jnp.max(jnp.abs(self(x) - q))

    def inverse_series(self, x, q_derivs):
        """Time derivatives of X(t) = psi(q(t)) at a point where Q(X) = q(t).

        ``q_derivs`` = (q', q'', ..., q^(k)); returns (X', X'', ..., X^(k)) by implicit
        differentiation of Q(X(t)) = q(t), one order at a time: with the lower orders
        known, the Taylor coefficient of order j of Q(X(t)) is A X^(j) + (terms of lower
        orders), A = dQ/dX, so X^(j) = A^-1 (q^(j) - lower terms). The lower terms are
        the j-th Taylor coefficient of Q along the curve with X^(j) set to zero.
        """
        a = self.jacobian(x)
        xs: list = []
        for j, qj in enumerate(q_derivs, start=1):
            if j == 1:
                rest = jnp.zeros(self.n)
            else:
                series = [*xs, jnp.zeros(self.n)]
                _, coeffs = jet.jet(self.__call__, (x,), (series,))
                rest = coeffs[j - 1]
            xs.append(small_solve(a, qj - rest))
        return tuple(xs)

    # ----- the transformed rigid model (13) ---------------------------------------------
    def transformed(self, x, xdot):
        """(q, q', M(q), C(q, q'), G(q), Pi) of (13) at the link state (X, X')."""
        pi, pidot = self.pi_and_rate(x, xdot)
        mass_x = self.rigid.mass_matrix(x)
        mq = pi.T @ mass_x @ pi
        cq = pi.T @ (self.rigid.coriolis_matrix(x, xdot) @ pi + mass_x @ pidot)
        gq = pi.T @ self.rigid.gravity_force(x)
        return self(x), self.velocity(x, xdot), mq, cq, gq, pi

    def tip_path(self, point_path, rest=None):
        """The desired motion q_nc(t) of a tip path p(t) (a function of time, shape (2,)),
        for coordinates whose first entries are affine in the tip: the task's half-planes
        on the tip and (one constraint) the tip's coordinate along the surface. ``rest``
        gives the remaining coordinates (absolute angles of links 3..n) as a function of
        time (e.g. ``ConstantPath``)."""
        if not _tip_half_planes(self.rigid, self.constraints):
            raise ConfigError("tip_path needs half-plane constraints on a planar arm's tip; "
                              "give q_nc in task coordinates instead")
        rows = [np.asarray(c.normal, float) for c in self.constraints]
        offs = [float(c.offset) for c in self.constraints]
        comp = self.complement
        if comp is not None and comp.tangent is not None:
            rows.append(np.asarray(comp.tangent, float))
            offs.append(0.0)
        k = len(rows)
        extra = self.n - k
        if extra > 0 and rest is None:
            raise ConfigError(f"rest: the task has {extra} coordinates beyond the tip "
                              "(absolute angles of links 3..n); give rest=fn(t)")
        if extra == 0:
            rest = None
        scale = np.asarray(self.scale)
        return TipPath(point_path, jnp.asarray(np.vstack(rows) / scale[:k, None]),
                       jnp.asarray(np.asarray(offs) / scale[:k]), rest,
                       None if extra == 0 else jnp.asarray(scale[k:]))

    # ----- checks before a run ----------------------------------------------------------
    def check_invertible(self, xs: np.ndarray, times: np.ndarray, what: str,
                         rcond: float = 1e-8, jac: np.ndarray | None = None) -> None:
        """Raise ``ConfigError`` where dQ/dX is (nearly) singular at the sampled X
        (``jac``: dQ/dX at ``xs`` when already computed)."""
        if jac is None:
            jac = jax.jit(jax.vmap(self.jacobian))(jnp.asarray(xs))
        jac = np.asarray(jac)
        sv = np.linalg.svd(jac, compute_uv=False)
        ratio = sv[:, -1] / np.maximum(sv[:, 0], 1e-300)
        bad = ~np.isfinite(ratio) | (ratio < rcond)
        if np.any(bad):
            k = int(np.argmax(bad))
            raise ConfigError(
                f"{what}: the task coordinates are singular at t = {times[k]:.4g} s, "
                f"X = {np.array2string(xs[k], precision=4)}: dQ/dX has condition number "
                f"{1 / max(ratio[k], 1e-300):.3g} (the constraint gradients and the "
                "complementary coordinates must be independent)")
