"""Planar serial arms with revolute joints, and the report's two-link preset.

Joint angles are relative (q_i is the angle of link i with respect to link
i-1), gravity acts along -y. The inertia matrix is assembled from the Jacobians
of the centres of mass (by AD):

    M(q) = sum_i m_i Jc_i(q)^T Jc_i(q) + I_i w_i w_i^T,   w_i = (1, ..., 1, 0, ..., 0),

so the model needs only the kinematics.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._checks import (
    ConfigError,
    as_array,
    check_int,
    check_positive,
    check_scalar,
    is_concrete,
)
from ._flexible import FlexibleJointModel
from ._lagrangian import RigidModel

PAPER_ARM = {
    "lengths": (0.5, 0.5),
    "masses": (1.0, 1.0),
    "com": (0.25, 0.25),
    "inertias": (0.5, 0.5),
    "gravity": 9.8,
    "motor_inertia": (0.1, 0.1),
    "stiffness": (2000.0, 2000.0),
}
"""Numbers of the report's arm (Section 8 and the scenario notes), SI units: link lengths
(m), masses (kg), centre-of-mass distances (m), link inertias (kg m^2), gravity (m/s^2),
motor inertias (kg m^2) and joint stiffnesses (N m / rad), two of each."""


class PlanarArm(RigidModel):
    """Planar n-link arm.

    Args:
        lengths: link lengths l_i, m, shape ``(n,)``, > 0.
        masses: link masses m_i, kg, shape ``(n,)``, > 0.
        com: distance from joint i to the centre of mass of link i, m, shape ``(n,)``, >= 0.
        inertias: link inertias about their centre of mass, kg m^2, shape ``(n,)``, >= 0.
        gravity: gravitational acceleration along -y, m/s^2, >= 0.
    """

    lengths: jax.Array
    """Link lengths l_i, shape ``(n,)``, m."""
    masses: jax.Array
    """Link masses m_i, shape ``(n,)``, kg."""
    com: jax.Array
    """Distance from joint i to the centre of mass of link i, shape ``(n,)``, m."""
    inertias: jax.Array
    """Link inertias about their centres of mass, shape ``(n,)``, kg m^2."""
    gravity: jax.Array
    """Gravitational acceleration along -y, scalar, m/s^2."""

    def __init__(self, lengths, masses, com=None, inertias=None, gravity=9.81):
        if is_concrete((lengths, masses, com, inertias, gravity)):
            lengths_np = np.atleast_1d(as_array("lengths", lengths))
            n = lengths_np.shape[0]
            if lengths_np.ndim != 1 or n < 1:
                raise ConfigError(
                    f"lengths must be a non-empty vector; got shape {lengths_np.shape}")
            masses_np = as_array("masses", masses, (n,))
            com_np = lengths_np / 2 if com is None else as_array("com", com, (n,))
            inert_np = np.zeros(n) if inertias is None else as_array("inertias", inertias, (n,))
            check_positive("lengths", lengths_np)
            check_positive("masses", masses_np)
            check_positive("com", com_np, strict=False)
            check_positive("inertias", inert_np, strict=False)
            check_scalar("gravity", gravity)  # a vector would give a vector potential
            check_positive("gravity", gravity, strict=False)
            lengths, masses, com, inertias = lengths_np, masses_np, com_np, inert_np
        self.lengths = jnp.asarray(lengths, dtype=jnp.float64)
        self.masses = jnp.asarray(masses, dtype=jnp.float64)
        self.com = jnp.asarray(com, dtype=jnp.float64)
        self.inertias = jnp.asarray(inertias, dtype=jnp.float64)
        self.gravity = jnp.asarray(gravity, dtype=jnp.float64)

    @property
    def ndof(self) -> int:
        """Number of links (and joint angles) n."""
        return self.lengths.shape[0]

    def absolute_angles(self, q):
        """Angles of the links to the x axis, cumsum(q), shape ``(n,)``, rad."""
        return jnp.cumsum(q)

    def joint_positions(self, q):
        """Positions of the joints and of the tip, shape ``(n + 1, 2)`` (base first)."""
        a = self.absolute_angles(q)
        steps = self.lengths[:, None] * jnp.stack([jnp.cos(a), jnp.sin(a)], axis=1)
        return jnp.concatenate([jnp.zeros((1, 2)), jnp.cumsum(steps, axis=0)], axis=0)

    def com_positions(self, q):
        """Centres of mass of the links, shape ``(n, 2)``."""
        a = self.absolute_angles(q)
        joints = self.joint_positions(q)[:-1]
        return joints + self.com[:, None] * jnp.stack([jnp.cos(a), jnp.sin(a)], axis=1)

    def end_effector(self, q):
        """Tip position (x, y), shape ``(2,)``."""
        return self.joint_positions(q)[-1]

    def end_effector_jacobian(self, q):
        """d(x, y)/dq, shape ``(2, n)``."""
        return jax.jacfwd(self.end_effector)(q)

    def end_effector_velocity(self, q, v):
        """Tip velocity (dx/dt, dy/dt) = J(q) v, shape ``(2,)``, m/s."""
        return jax.jvp(self.end_effector, (q,), (v,))[1]

    def mass_matrix(self, q):
        """M(q) = sum_i m_i Jc_i^T Jc_i + I_i w_i w_i^T, shape ``(n, n)`` (module docstring)."""
        n = self.ndof
        jc = jax.jacfwd(self.com_positions)(q)  # (n, 2, n)
        w = jnp.tril(jnp.ones((n, n)))  # row i: link i turns with joints 0..i
        trans = jnp.einsum("i,ikj,ikl->jl", self.masses, jc, jc)
        rot = jnp.einsum("i,ij,il->jl", self.inertias, w, w)
        return trans + rot

    def christoffel(self, q):
        """Gamma[i, j, k] of (9) from the centres of mass: sum_a m_a dc_a/dq_i .
        d2c_a/(dq_j dq_k), the Jacobian and the Hessian of the centres by AD.

        The same tensor as ``RigidModel.christoffel`` (which differentiates M): for
        M = sum_a m_a Jc_a^T Jc_a + I_a w_a w_a^T with constant w_a, the half sum of the
        derivatives of M in (9) reduces to this product. About half the operations.
        """
        jc = jax.jacfwd(self.com_positions)(q)  # (n, 2, n)
        hc = jax.jacfwd(jax.jacfwd(self.com_positions))(q)  # (n, 2, n, n)
        return jnp.einsum("a,aci,acjk->ijk", self.masses, jc, hc)

    def coriolis_force(self, q, v):
        """C(q, v) v from the centres of mass: sum_i m_i Jc_i^T (d^2 c_i / dt^2 at zero
        acceleration), both by AD.

        The same vector as ``RigidModel.coriolis_force`` (Christoffel symbols (9)
        contracted twice with v): with T = 1/2 sum_i m_i |Jc_i v|^2 + 1/2 sum_i I_i (w_i . v)^2
        and w_i constant, d/dt (dT/dv) - dT/dq = M v' + sum_i m_i Jc_i^T (dJc_i/dt) v. Here
        it is one second-order forward pass and one reverse pass over the kinematics, about
        a third of the operations of the general form, which differentiates M (three
        times the operations of M itself on the report's arm).
        """
        def velocity(x):
            return jax.jvp(self.com_positions, (x,), (v,))[1]

        _, centripetal = jax.jvp(velocity, (q,), (v,))  # (n, 2): d2 c_i/dq2 [v, v]
        _, pull = jax.vjp(self.com_positions, q)
        return pull(self.masses[:, None] * centripetal)[0]

    def potential_energy(self, q):
        """Gravity potential g sum_i m_i y_i of the centres of mass, scalar, J."""
        return self.gravity * jnp.sum(self.masses * self.com_positions(q)[:, 1])

    def inverse_kinematics(self, point, elbow: float = -1.0):
        """Joint angles of a 2-link arm reaching ``point`` (x, y).

        ``elbow`` = -1 picks q2 < 0 (the branch of the report's initial states).
        Only defined for n = 2; raises ``ConfigError`` when the point is out of reach.
        """
        if self.ndof != 2:
            raise ConfigError(
                f"inverse_kinematics is defined for 2-link arms; this arm has {self.ndof}")
        l1, l2 = self.lengths
        x, y = point[0], point[1]
        c2 = (x**2 + y**2 - l1**2 - l2**2) / (2 * l1 * l2)
        # arccos written with atan2 (same value; Taylor-mode AD knows atan2 and sqrt).
        q2 = elbow * jnp.arctan2(jnp.sqrt(jnp.maximum(1.0 - c2**2, 0.0)), c2)
        q1 = jnp.arctan2(y, x) - jnp.arctan2(l2 * jnp.sin(q2), l1 + l2 * jnp.cos(q2))
        return jnp.stack([q1, q2])


def paper_arm(gravity: float | None = None) -> PlanarArm:
    """The report's rigid two-link arm (l = 0.5 m, m = 1 kg, I = 0.5 kg m^2, g = 9.8)."""
    p = PAPER_ARM
    return PlanarArm(p["lengths"], p["masses"], p["com"], p["inertias"],
                     p["gravity"] if gravity is None else gravity)


def paper_arm_mjcf(gravity: float | None = None) -> str:
    """The report's rigid two-link arm as MJCF text (for ``from_mjcf``), with the numbers
    of ``PAPER_ARM``: motion in the x-y plane, hinges about +z (q_i the angle of link i
    relative to link i-1, counter-clockwise, as in ``PlanarArm``), links along +x at
    q = 0, gravity along -y, a site ``tip`` at the end of link 2. Only I_zz matters."""
    p = PAPER_ARM
    g = p["gravity"] if gravity is None else gravity
    (l1, l2), (m1, m2) = p["lengths"], p["masses"]
    (c1, c2), (i1, i2) = p["com"], p["inertias"]
    return f"""
<mujoco model="paper-arm">
  <option gravity="0 {-g} 0"/>
  <worldbody>
    <body name="link1">
      <joint name="q1" type="hinge" axis="0 0 1"/>
      <inertial pos="{c1} 0 0" mass="{m1}" diaginertia="{i1} {i1} {i1}"/>
      <body name="link2" pos="{l1} 0 0">
        <joint name="q2" type="hinge" axis="0 0 1"/>
        <inertial pos="{c2} 0 0" mass="{m2}" diaginertia="{i2} {i2} {i2}"/>
        <site name="tip" pos="{l2} 0 0"/>
      </body>
    </body>
  </worldbody>
</mujoco>"""


def paper_flexible_arm(stiffness=None, motor_inertia=None, gravity: float | None = None
                       ) -> FlexibleJointModel:
    """The report's flexible two-link arm: K = diag(2000, 2000), J = diag(0.1, 0.1)."""
    p = PAPER_ARM
    k = p["stiffness"] if stiffness is None else stiffness
    j = p["motor_inertia"] if motor_inertia is None else motor_inertia
    if np.ndim(k) == 0:
        k = (float(k), float(k))
    return FlexibleJointModel(paper_arm(gravity), k, j)


class PointMass(RigidModel):
    """A point mass in the plane (or in d dimensions) under gravity along -y.

    Coordinates q = (x, y[, ...]); ``gravity`` acts along the second coordinate.
    """

    mass: jax.Array
    """Mass, scalar, kg."""
    gravity: jax.Array
    """Gravitational acceleration along -q[1], scalar, m/s^2."""
    dim: int = eqx.field(static=True)
    """Number of coordinates (>= 2; static)."""

    def __init__(self, mass=1.0, gravity=9.81, dim: int = 2):
        check_scalar("mass", mass)  # a vector would silently give M = diag(mass)
        check_scalar("gravity", gravity)
        check_positive("mass", mass)
        check_positive("gravity", gravity, strict=False)
        dim = check_int("dim", dim, minimum=2)
        self.mass = jnp.asarray(mass, dtype=jnp.float64)
        self.gravity = jnp.asarray(gravity, dtype=jnp.float64)
        self.dim = dim

    @property
    def ndof(self) -> int:
        """``dim``."""
        return self.dim

    def mass_matrix(self, q):
        """m I, shape ``(dim, dim)``."""
        return self.mass * jnp.eye(self.dim)

    def potential_energy(self, q):
        """m g q[1], scalar, J."""
        return self.mass * self.gravity * q[1]
