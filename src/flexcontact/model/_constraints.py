"""Frictionless unilateral constraints F(X) >= 0 and the complementarity system.

A constraint is any differentiable function of the configuration coordinates X
(the link angles of a flexible-joint model). Its gradient, the rows of the
contact Jacobian, comes from JAX. ``ContactSystem`` ties a model, its
constraints and the restitution coefficients together: it is system (1)/(6).
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._checks import (
    ConfigError,
    as_array,
    check_finite,
    check_interval,
    check_scalar,
    is_concrete,
)
from ._lagrangian import MechanicalModel


class Constraint(eqx.Module):
    """One or more scalar constraints F_i(X) >= 0."""

    @property
    @abc.abstractmethod
    def size(self) -> int:
        """Number of scalar constraints (gaps) this object gives."""

    @abc.abstractmethod
    def __call__(self, x: jax.Array) -> jax.Array:
        """Gap values, shape ``(size,)``; >= 0 is admissible."""

    def describe(self) -> str:
        """A name for summaries and records (the class name by default)."""
        return type(self).__name__

    def gap_units(self) -> tuple[str, ...]:
        """The unit of each gap, ``size`` strings: the subclass's ``unit`` field ("m" for
        a distance, "rad" for an angle such as a joint stop), "m" where it has none. The
        contact force conjugate to a gap follows it (N for m, N m for rad)."""
        return (str(getattr(self, "unit", "m")),) * self.size


class FunctionConstraint(Constraint):
    """F(X) given by a user function ``fn(X, params) -> (m,)``."""

    fn: Callable[[jax.Array, Any], jax.Array] = eqx.field(static=True)
    """``fn(X, params)``: the gaps F(X), m values (any shape reshaped to ``(m,)``; static)."""
    m: int = eqx.field(static=True)
    """Number of scalar constraints (static)."""
    params: Any = None
    """Pytree of arrays passed to ``fn`` (traced)."""
    name: str = eqx.field(static=True, default="constraint")
    """Name in summaries and records (static)."""
    unit: str = eqx.field(static=True, default="m")
    """The unit of the gaps F, e.g. "m" (a distance, the default) or "rad" (an angle);
    the contact force is then in N or N m (static)."""

    def __check_init__(self):
        _check_unit(self.unit)

    @property
    def size(self) -> int:
        """``m``."""
        return self.m

    def __call__(self, x):
        """F(X) = ``fn(X, params)``, shape ``(m,)``; >= 0 is admissible."""
        return jnp.reshape(self.fn(x, self.params), (self.m,))

    def describe(self) -> str:
        """``name``."""
        return self.name


class HalfPlane(Constraint):
    """normal . p(X) - offset >= 0 for a point p(X).

    ``point`` maps the configuration to the constrained point: a callable or a
    model with an ``end_effector`` method; ``None`` means p(X) = X[:d].
    """

    normal: jax.Array
    """Normal n of the half-plane, shape ``(d,)``, pointing to the admissible side (any
    non-zero length: the gap is then in units of |n| m).
    """
    offset: jax.Array
    """Offset c of n . p >= c, scalar, m (times |n|)."""
    point: Any = None
    """The constrained point p(X): a callable, a model with ``end_effector`` (its tip),
    or None for p(X) = X[:d].
    """
    name: str = eqx.field(static=True, default="half-plane")
    """Name in summaries and records (static)."""
    unit: str = eqx.field(static=True, default="m")
    """The unit of the gap: "m" (the default: p a position in metres) or, when p(X) is
    an angle (``point=None`` on joint angles, e.g. a joint stop), "rad"; the contact
    force is then in N or N m (static)."""

    def __init__(self, normal, offset, point=None, name: str = "half-plane",
                 unit: str = "m"):
        if is_concrete((normal, offset)):
            nrm = as_array("normal", normal)
            if nrm.ndim != 1 or not np.all(np.isfinite(nrm)) or np.linalg.norm(nrm) == 0:
                raise ConfigError(f"normal must be a finite non-zero vector; got {normal!r}")
            as_array("offset", offset, ())
            check_finite("offset", offset)
        self.normal = jnp.asarray(normal, dtype=jnp.float64)
        self.offset = jnp.asarray(offset, dtype=jnp.float64)
        self.point = point
        self.name = name
        self.unit = _check_unit(unit)

    @property
    def size(self) -> int:
        """1: one scalar gap."""
        return 1

    def _point(self, x):
        if self.point is None:
            return x[: self.normal.shape[0]]
        if hasattr(self.point, "end_effector"):
            return self.point.end_effector(x)
        return self.point(x)

    def __call__(self, x):
        """The gap n . p(X) - c, shape ``(1,)``; >= 0 is admissible."""
        return jnp.reshape(self.normal @ self._point(x) - self.offset, (1,))

    def describe(self) -> str:
        """``name``."""
        return self.name


def floor(point=None, height: float = 0.0, name: str = "floor y >= 0") -> HalfPlane:
    """y >= height for the point (the report's Sigma_1 for height 0)."""
    check_scalar("floor height", height)
    check_finite("floor height", height)
    return HalfPlane(jnp.array([0.0, 1.0]), height, point, name=name)


def wall(point=None, x_max: float = 0.7, name: str = "wall x <= 0.7") -> HalfPlane:
    """x <= x_max, written x_max - x >= 0 (the report's Sigma_2 for x_max = 0.7)."""
    check_scalar("wall x_max", x_max)
    check_finite("wall x_max", x_max)
    return HalfPlane(jnp.array([-1.0, 0.0]), -x_max, point, name=name)


class ContactSystem(eqx.Module):
    """A mechanical model with unilateral constraints and Newton restitution.

    Args:
        model: any ``MechanicalModel`` (rigid or flexible-joint).
        constraints: sequence of ``Constraint`` acting on ``model.configuration(q)``.
        restitution: e in [0, 1], scalar or one per scalar constraint.
    """

    model: MechanicalModel
    """The mechanical model (rigid or flexible-joint) the constraints act on."""
    constraints: tuple[Constraint, ...]
    """The constraints, acting on ``model.configuration(q)``; their gaps are
    concatenated in this order.
    """
    restitution: jax.Array
    """Newton's restitution coefficients e, one per scalar constraint, shape ``(m,)``, in
    [0, 1].
    """

    def __init__(self, model: MechanicalModel, constraints: Sequence[Constraint] = (),
                 restitution=0.0):
        if not isinstance(model, MechanicalModel):
            raise ConfigError(f"model must be a flexcontact MechanicalModel; got {model!r:.200}")
        self.model = model
        if isinstance(constraints, (Constraint, str, bytes)) or not isinstance(
                constraints, Iterable):
            raise ConfigError(f"constraints must be a list (or tuple) of flexcontact "
                              f"Constraint objects, e.g. [floor()]; got {constraints!r:.200}")
        self.constraints = tuple(constraints)
        for i, c in enumerate(self.constraints):
            if not isinstance(c, Constraint):
                raise ConfigError(f"constraints[{i}] must be a flexcontact Constraint; got {c!r}")
            if is_concrete(c):
                _check_constraint(i, c, model.n_configuration)
        m = sum(c.size for c in self.constraints)
        if is_concrete(restitution):
            restitution = as_array("restitution e", restitution)
        e = jnp.asarray(restitution, dtype=jnp.float64)
        if e.ndim == 0:
            e = jnp.full((m,), e)
        elif e.shape != (m,):
            raise ConfigError(
                f"restitution e must be a scalar or have shape ({m},); got shape {e.shape}")
        check_interval("restitution e", e, 0.0, 1.0)
        self.restitution = e

    @property
    def ndof(self) -> int:
        """Number of generalized coordinates of the model."""
        return self.model.ndof

    @property
    def n_constraints(self) -> int:
        """m: the number of scalar constraints (the length of ``gap(q)``)."""
        return sum(c.size for c in self.constraints)

    def constraint_names(self) -> list[str]:
        """One name per scalar constraint, in the order of ``gap(q)`` (``name[j]`` for a
        constraint of several gaps).
        """
        names = []
        for c in self.constraints:
            names += [c.describe()] * c.size if c.size == 1 else [
                f"{c.describe()}[{j}]" for j in range(c.size)]
        return names

    def constraint_units(self) -> list[str]:
        """The unit of each scalar constraint's gap, in the order of ``gap(q)``
        (``Constraint.gap_units``: "m" unless a constraint says otherwise)."""
        return [u for c in self.constraints for u in c.gap_units()]

    def gap(self, q: jax.Array) -> jax.Array:
        """F(X(q)), shape ``(m,)``."""
        if not self.constraints:
            return jnp.zeros((0,))
        x = self.model.configuration(q)
        return jnp.concatenate([c(x) for c in self.constraints])

    def gap_jacobian(self, q: jax.Array) -> jax.Array:
        """dF/dq, shape ``(m, ndof)``: row i is grad F_i^T (zero on motor coordinates)."""
        if not self.constraints:
            return jnp.zeros((0, self.ndof))
        return jax.jacfwd(self.gap)(q)


def _check_unit(unit) -> str:
    if not isinstance(unit, str) or not unit.strip():
        raise ConfigError(f"unit must be a non-empty string such as 'm' or 'rad'; got {unit!r}")
    return unit


def _check_constraint(i: int, c: Constraint, n: int) -> None:
    """Trace constraint ``c`` once at a test configuration of shape (n,) (shapes only,
    nothing computed or compiled): it must give ``c.size`` gaps."""
    name = f"constraints[{i}] ({c.describe()})"
    try:
        out = jax.eval_shape(c, jax.ShapeDtypeStruct((n,), jnp.float64))
    except Exception as exc:  # noqa: BLE001  (any failure of the user's function)
        raise ConfigError(f"{name} fails at a test configuration X of shape ({n},): "
                          f"{type(exc).__name__}: {exc}") from exc
    if getattr(out, "shape", None) != (c.size,):
        raise ConfigError(f"{name} must return {c.size} gap value(s) for X of shape ({n},); "
                          f"got {out!r:.200}")
