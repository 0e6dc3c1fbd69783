"""Flexible joints (K, J) on top of any rigid model: system (1)/(6) of the report.

State q = (X, theta): X the n link coordinates of the rigid model, theta the n
motor shaft angles. Block matrices of Section 2.2:

    M(q) = [[M(X), 0], [0, J]],   C = [[C(X, X'), 0], [0, 0]],
    K    = [[K, -K], [-K, K]],    G = (G(X), 0),   E = (0, I_n).

The off-diagonal link/motor inertia coupling is neglected, as in (1).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .._checks import ConfigError, as_array, check_spd, is_concrete
from ._lagrangian import MechanicalModel, RigidModel


class FlexibleJointModel(MechanicalModel):
    """The 2n-dimensional flexible-joint system built on ``rigid``.

    Args:
        rigid: the link model (n coordinates).
        stiffness: joint stiffness K, shape ``(n, n)`` or ``(n,)`` for a diagonal,
            symmetric positive definite (N m / rad).
        motor_inertia: J, shape ``(n, n)`` or ``(n,)`` for a diagonal, symmetric
            positive definite (kg m^2).
    """

    rigid: RigidModel
    """The rigid link model M(X), V(X) (n coordinates X)."""
    stiffness: jax.Array
    """Joint stiffness K, shape ``(n, n)``, symmetric positive definite, N m / rad."""
    motor_inertia: jax.Array
    """Motor inertia J, shape ``(n, n)``, symmetric positive definite, kg m^2."""

    def __init__(self, rigid: RigidModel, stiffness, motor_inertia):
        if not isinstance(rigid, RigidModel):
            raise ConfigError(f"rigid must be a rigid link model (a RigidModel such as "
                              f"LagrangianModel or PlanarArm); got {rigid!r:.200}")
        n = rigid.ndof
        self.rigid = rigid
        self.stiffness = _as_matrix("stiffness K", stiffness, n)
        self.motor_inertia = _as_matrix("motor_inertia J", motor_inertia, n)

    @property
    def n(self) -> int:
        """Number of links n (half of ``ndof``)."""
        return self.rigid.ndof

    @property
    def ndof(self) -> int:
        """2n: the link angles X, then the motor angles theta."""
        return 2 * self.rigid.ndof

    @property
    def n_inputs(self) -> int:
        """n: one motor torque u per joint (through E = (0, I_n))."""
        return self.rigid.ndof

    def links(self, q: jax.Array) -> jax.Array:
        """The link coordinates X = q[:n], shape ``(n,)``."""
        return q[: self.n]

    def motors(self, q: jax.Array) -> jax.Array:
        """The motor angles theta = q[n:], shape ``(n,)``."""
        return q[self.n :]

    def configuration(self, q):
        """The link coordinates X, shape ``(n,)``: the constraints F(X) act on them."""
        return q[: self.n]

    @property
    def n_configuration(self) -> int:
        """n: constraints see the links only."""
        return self.n

    def mass_matrix(self, q):
        """Block inertia diag(M(X), J), shape ``(2n, 2n)`` (Section 2.2; no link/motor
        coupling, as in (1)).
        """
        n = self.n
        top = jnp.concatenate([self.rigid.mass_matrix(q[:n]), jnp.zeros((n, n))], axis=1)
        bottom = jnp.concatenate([jnp.zeros((n, n)), self.motor_inertia], axis=1)
        return jnp.concatenate([top, bottom], axis=0)

    def spring_torque(self, q):
        """K (theta - X): the torque the joint springs apply to the links."""
        n = self.n
        return self.stiffness @ (q[n:] - q[:n])

    def free_force(self, q, v):
        """(-C(X, X') X' - G(X) + K (theta - X), -K (theta - X)), shape ``(2n,)``: the
        non-input forces of (1).
        """
        n = self.n
        spring = self.spring_torque(q)
        link = self.rigid.free_force(q[:n], v[:n]) + spring
        return jnp.concatenate([link, -spring])

    def potential_energy(self, q):
        """V(X) + 1/2 (X - theta)^T K (X - theta), scalar, J."""
        n = self.n
        d = q[:n] - q[n:]
        return self.rigid.potential_energy(q[:n]) + 0.5 * d @ self.stiffness @ d

    def input_matrix(self):
        """E = (0, I_n), shape ``(2n, n)``: the torques act on the motors."""
        n = self.n
        return jnp.concatenate([jnp.zeros((n, n)), jnp.eye(n)], axis=0)


def _as_matrix(name: str, value, n: int) -> jax.Array:
    arr = jnp.asarray(as_array(name, value) if is_concrete(value) else value, dtype=jnp.float64)
    if arr.ndim == 1:
        if arr.shape != (n,):
            _raise_shape(name, arr.shape, n)
        arr = jnp.diag(arr)
    elif arr.shape != (n, n):
        _raise_shape(name, arr.shape, n)
    if is_concrete(arr):
        check_spd(name, arr)
    return arr


def _raise_shape(name, shape, n):
    raise ConfigError(f"{name} must have shape ({n},) or ({n}, {n}); got shape {tuple(shape)}")

