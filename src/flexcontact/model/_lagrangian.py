"""Rigid Lagrangian models: an inertia matrix M(q) and a potential V(q).

Everything else the dynamics needs (Coriolis/centripetal matrix C(q, q') from the
Christoffel symbols, equation (9) of the report; the conservative force
G(q) = dV/dq) is obtained by automatic differentiation.

The mechanical interface shared by every model in this package, and used by the
time-stepper, is

    mass_matrix(q) v' = free_force(q, v) + input_matrix() u + W(q) lambda

with ``free_force = -(C(q, v) v + G(q) + stiffness terms)``.
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp

from .._checks import ConfigError, check_int, is_concrete


class MechanicalModel(eqx.Module):
    """Abstract mechanical model with ``ndof`` generalized coordinates.

    ``n_inputs`` generalized forces enter through ``input_matrix()`` (shape
    ``(ndof, n_inputs)``). ``configuration(q)`` returns the coordinates that
    unilateral constraints are written in (the link angles of a flexible-joint
    model, all coordinates of a rigid one).
    """

    @property
    @abc.abstractmethod
    def ndof(self) -> int:
        """Number of generalized coordinates q."""

    @property
    def n_inputs(self) -> int:
        """Number of inputs u (columns of ``input_matrix()``); ``ndof`` unless overridden."""
        return self.ndof

    @abc.abstractmethod
    def mass_matrix(self, q: jax.Array) -> jax.Array:
        """Generalized inertia matrix, shape ``(ndof, ndof)``."""

    @abc.abstractmethod
    def free_force(self, q: jax.Array, v: jax.Array) -> jax.Array:
        """All non-input, non-contact generalized forces, shape ``(ndof,)``."""

    @abc.abstractmethod
    def potential_energy(self, q: jax.Array) -> jax.Array:
        """Total potential energy (gravity and springs), scalar, J."""

    def input_matrix(self) -> jax.Array:
        """E, shape ``(ndof, n_inputs)``: how the inputs u enter the dynamics (identity here)."""
        return jnp.eye(self.ndof)

    def configuration(self, q: jax.Array) -> jax.Array:
        """The coordinates X the constraints act on, shape ``(n_configuration,)`` (q here)."""
        return q

    @property
    def n_configuration(self) -> int:
        """Length of ``configuration(q)``."""
        return self.ndof

    def kinetic_energy(self, q: jax.Array, v: jax.Array) -> jax.Array:
        """Kinetic energy 1/2 v^T M(q) v, scalar, J."""
        return 0.5 * v @ self.mass_matrix(q) @ v

    def total_energy(self, q: jax.Array, v: jax.Array) -> jax.Array:
        """Kinetic plus potential energy, scalar, J (the energy of (1); conserved without input,
        damping or impacts).
        """
        return self.kinetic_energy(q, v) + self.potential_energy(q)


class RigidModel(MechanicalModel):
    """A rigid Lagrangian system given by M(q) and its potential energy.

    Subclasses implement ``mass_matrix`` and ``potential_energy``; the Coriolis
    matrix (Christoffel symbols of the first kind, (9)) and the gravity vector
    follow by automatic differentiation.
    """

    def christoffel(self, q: jax.Array) -> jax.Array:
        """Gamma[i, j, k] = 1/2 (dM_ij/dq_k + dM_ik/dq_j - dM_kj/dq_i), equation (9)."""
        dm = jax.jacfwd(self.mass_matrix)(q)  # dm[i, j, k] = dM_ij / dq_k
        return 0.5 * (dm + jnp.swapaxes(dm, 1, 2) - jnp.transpose(dm, (2, 1, 0)))

    def coriolis_matrix(self, q: jax.Array, v: jax.Array) -> jax.Array:
        """C(q, v) with C_ij = sum_k Gamma_ijk v_k, shape ``(n, n)``."""
        return self.christoffel(q) @ v

    def coriolis_force(self, q: jax.Array, v: jax.Array) -> jax.Array:
        """C(q, v) v without building the Christoffel tensor.

        C(q, v) v = (dM/dt) v - 1/2 d(v^T M v)/dq, both terms by forward AD.
        """
        _, mdot = jax.jvp(self.mass_matrix, (q,), (v,))
        dkin = jax.grad(lambda x: 0.5 * v @ self.mass_matrix(x) @ v)(q)
        return mdot @ v - dkin

    def coriolis_product(self, q: jax.Array, v: jax.Array, w: jax.Array) -> jax.Array:
        """C(q, v) w = 1/2 [(dM/dq . v) w + (dM/dq . w) v - d(w^T M v)/dq], without Gamma.

        Equal to ``coriolis_matrix(q, v) @ w`` ((9) contracted with w), at the cost of two
        forward and one reverse derivative of M instead of a full Jacobian.
        """
        _, mv = jax.jvp(self.mass_matrix, (q,), (v,))
        _, mw = jax.jvp(self.mass_matrix, (q,), (w,))
        dq = jax.grad(lambda x: w @ self.mass_matrix(x) @ v)(q)
        return 0.5 * (mv @ w + mw @ v - dq)

    def gravity_force(self, q: jax.Array) -> jax.Array:
        """G(q) = dV/dq, shape ``(n,)``."""
        return jax.grad(self.potential_energy)(q)

    def free_force(self, q: jax.Array, v: jax.Array) -> jax.Array:
        """-(C(q, v) v + G(q)), shape ``(n,)``: Coriolis/centripetal and gravity forces of (1)."""
        return -(self.coriolis_force(q, v) + self.gravity_force(q))


class LagrangianModel(RigidModel):
    """A rigid model from two user functions of ``(q, params)``.

    For example:

        def mass(q, p):
            return jnp.diag(p["m"])
        def potential(q, p):
            return p["m"][1] * 9.81 * q[1]
        model = LagrangianModel(mass, potential, n=2, params={"m": jnp.array([1.0, 1.0])})

    ``params`` is a pytree of arrays (traced, so one compiled program serves
    every value); the two functions are static.
    """

    mass_fn: Callable[[jax.Array, Any], jax.Array] = eqx.field(static=True)
    """``mass_fn(q, params)``: the inertia matrix M(q), shape ``(n, n)``, symmetric positive
    definite (static).
    """
    potential_fn: Callable[[jax.Array, Any], jax.Array] = eqx.field(static=True)
    """``potential_fn(q, params)``: the potential energy V(q), scalar, J (static); gravity
    G(q) = dV/dq is its gradient.
    """
    n: int = eqx.field(static=True)
    """Number of coordinates q (static)."""
    params: Any = None
    """Pytree of arrays passed to both functions (traced: changing a value does not
    recompile).
    """

    def __check_init__(self):
        check_int("LagrangianModel n (number of coordinates)", self.n)
        for field, fn in (("mass_fn", self.mass_fn), ("potential_fn", self.potential_fn)):
            if not callable(fn):
                raise ConfigError(f"LagrangianModel {field} must be a function of (q, params); "
                                  f"got {fn!r:.200}")
        if is_concrete(self.params):
            _check_returns(self.mass_fn, "mass function", self.n, self.params, (self.n, self.n))
            _check_returns(self.potential_fn, "potential function", self.n, self.params, ())

    @property
    def ndof(self) -> int:
        """Number of coordinates, ``n``."""
        return self.n

    def mass_matrix(self, q):
        """M(q) = ``mass_fn(q, params)``, shape ``(n, n)``."""
        return self.mass_fn(q, self.params)

    def potential_energy(self, q):
        """V(q) = ``potential_fn(q, params)``, scalar, J."""
        return self.potential_fn(q, self.params)


def _check_returns(fn, what: str, n: int, params, shape: tuple) -> None:
    """Trace ``fn(q, params)`` once at a test point q of shape (n,) (shapes only, nothing is
    computed or compiled) and check that it returns a float array of ``shape``."""
    name = f"{what} {getattr(fn, '__qualname__', repr(fn))}"
    allowed = "a scalar" if shape == () else f"an array of shape {shape}"
    try:
        out = jax.eval_shape(fn, jax.ShapeDtypeStruct((n,), jnp.float64), params)
    except Exception as exc:  # noqa: BLE001  (any failure of the user's function)
        raise ConfigError(f"LagrangianModel: the {name} fails at a test point q of shape "
                          f"({n},): {type(exc).__name__}: {exc}") from exc
    if not isinstance(out, jax.ShapeDtypeStruct):
        raise ConfigError(f"LagrangianModel: the {name} must return {allowed} (n = {n}); "
                          f"got {out!r:.200}")
    if tuple(out.shape) != shape:
        raise ConfigError(f"LagrangianModel: the {name} must return {allowed} (n = {n}); "
                          f"got shape {tuple(out.shape)}")
    if not (jnp.issubdtype(out.dtype, jnp.floating) or jnp.issubdtype(out.dtype, jnp.integer)):
        raise ConfigError(f"LagrangianModel: the {name} must return real numbers "
                          f"(n = {n}); got dtype {out.dtype}")
