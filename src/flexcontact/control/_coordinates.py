"""Section 3: coordinates in which the constraints are coordinates (q_1 = F(X) >= 0).

For a planar arm whose constraints are half-planes on the end-effector p(X),
the map

    q = phi(X) = A p(X) - c,   rows of A: the constraint normals (completed by
                               tangential unit vectors when m < 2),

makes every constraint a coordinate, q_i = F_i(X) for i < m. Its inverse
X = psi(q) goes through the arm's inverse kinematics (one elbow branch), so it
is valid away from the kinematic singularities (full extension, folded arm).
The transformed rigid dynamics (13)

    M(q) = Pi(q)^T M(psi(q)) Pi(q),  Pi = d psi / dq,   V_q(q) = V(psi(q)),

are a ``RigidModel`` again, so C(q, q') and G(q) follow by AD as for any model.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._checks import ConfigError
from ..model import HalfPlane, PlanarArm, RigidModel


class TransformedModel(RigidModel):
    """The rigid link dynamics written in the coordinates q (equation (13))."""

    rigid: RigidModel
    coords: TaskCoordinates

    @property
    def ndof(self) -> int:
        return self.rigid.ndof

    def mass_matrix(self, q):
        pi = self.coords.jacobian_inverse(q)
        return pi.T @ self.rigid.mass_matrix(self.coords.to_links(q)) @ pi

    def potential_energy(self, q):
        return self.rigid.potential_energy(self.coords.to_links(q))


class TaskCoordinates(eqx.Module):
    """q = A p(X) - c for a 2-link planar arm; the first m coordinates are the constraints.

    Args:
        arm: the rigid ``PlanarArm`` (2 links).
        constraints: the half-planes of the task, in order (q_i = F_i).
        elbow: -1 or +1, the inverse-kinematics branch (sign of X2).
    """

    arm: PlanarArm
    a: jax.Array
    a_inv: jax.Array
    c: jax.Array
    elbow: float = eqx.field(static=True)
    m: int = eqx.field(static=True)

    def __init__(self, arm: PlanarArm, constraints, elbow: float = -1.0):
        if arm.ndof != 2:
            raise ConfigError(f"TaskCoordinates needs a 2-link arm; got {arm.ndof} links")
        rows, offs = [], []
        for i, con in enumerate(constraints):
            if not isinstance(con, HalfPlane):
                raise ConfigError(f"constraint {i + 1} must be an end-effector HalfPlane for "
                                  f"end-effector coordinates; got {type(con).__name__}")
            nrm = np.asarray(con.normal, dtype=float)
            rows.append(nrm)
            offs.append(float(con.offset))
        if len(rows) == 0 or len(rows) > 2:
            raise ConfigError(f"a task needs 1 or 2 half-plane constraints; got {len(rows)}")
        if len(rows) == 1:
            nrm = rows[0] / np.linalg.norm(rows[0])
            rows.append(np.array([nrm[1], -nrm[0]]))  # tangential direction
            offs.append(0.0)
        a = np.vstack(rows)
        if abs(np.linalg.det(a)) < 1e-9:
            raise ConfigError("the task's constraint normals are parallel: no coordinates q")
        self.arm = arm
        self.a = jnp.asarray(a)
        self.a_inv = jnp.asarray(np.linalg.inv(a))
        self.c = jnp.asarray(offs)
        self.elbow = float(elbow)
        self.m = len(constraints)

    def from_point(self, p):
        return self.a @ p - self.c

    def to_point(self, q):
        return self.a_inv @ (q + self.c)

    def from_links(self, x):
        """q = phi(X)."""
        return self.from_point(self.arm.end_effector(x))

    def to_links(self, q):
        """X = psi(q) (inverse kinematics)."""
        return self.arm.inverse_kinematics(self.to_point(q), elbow=self.elbow)

    def jacobian_inverse(self, q):
        """Pi(q) = d psi / d q (the Jacobian of Q in (12)-(13)), shape (n, n)."""
        return jax.jacfwd(self.to_links)(q)

    def transformed_model(self, rigid: RigidModel) -> TransformedModel:
        """The link dynamics (13) in q: M(q), and C(q, q'), G(q) by AD."""
        return TransformedModel(rigid, self)

    def reach_margin(self, p):
        """Signed distance of the point p to the boundary of the reachable annulus, m."""
        l1, l2 = self.arm.lengths
        r = jnp.linalg.norm(p)
        return jnp.minimum(l1 + l2 - r, r - jnp.abs(l1 - l2))

    def check_path(self, points: np.ndarray, times: np.ndarray, what: str,
                   margin: float = 1e-3) -> None:
        """Raise ``ConfigError`` if a desired point is out of reach or at a singularity."""
        pts = np.asarray(points)
        l1, l2 = (float(v) for v in self.arm.lengths)
        r = np.linalg.norm(pts, axis=1)
        out = (r > l1 + l2 - margin) | (r < abs(l1 - l2) + margin)
        if np.any(out):
            k = int(np.argmax(out))
            raise ConfigError(
                f"{what} leaves the arm's workspace at t = {times[k]:.4g} s: point "
                f"({pts[k, 0]:.4g}, {pts[k, 1]:.4g}) m is at distance {r[k]:.4g} m from the base; "
                f"reachable without singularity: {abs(l1 - l2) + margin:.4g} < r < "
                f"{l1 + l2 - margin:.4g} m")
