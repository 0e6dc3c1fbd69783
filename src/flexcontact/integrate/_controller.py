"""The input hook of the time-stepper.

A controller is evaluated once per step, at the start of the step, from the
state (t_k, q_k, v_k) and the contact information of the step that just ended;
its output u_k is held constant over [t_k, t_k + h] (zero-order hold, as a
digital controller would). It may carry its own state (a phase supervisor, a
memory of switching instants) and return a dictionary of values to record at
every step.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp


class ContactInfo(eqx.Module):
    """What the controller may measure of the contacts at the end of the last step."""

    impulse: jax.Array
    """Percussion P over the last step, shape ``(m,)``, N s."""
    force: jax.Array
    """P / h, the mean contact force over the last step, shape ``(m,)``, N."""
    active: jax.Array
    """Constraints in the index set of the last step, shape ``(m,)``, bool."""
    gap: jax.Array
    """F(X) at the current positions, shape ``(m,)`` (m for a half-plane of unit normal)."""


class Controller(eqx.Module):
    """Base class: ``u, state, record = controller(t, q, v, state, contact)``.

    Called once per step at t_k; u (shape ``(n_inputs,)``) is held over [t_k, t_k + h],
    ``state`` is the controller's own pytree (from ``init``), ``record`` a dict of arrays
    saved at every point into ``Trajectory.records``.
    """

    def init(self, t0: jax.Array, q0: jax.Array, v0: jax.Array, system) -> Any:
        """Initial controller state (any pytree of arrays)."""
        return ()

    def __call__(self, t, q, v, state, contact: ContactInfo):
        """The law: ``(u, new_state, record)`` from the time (s), q, v, the state and the
        contacts of the last step."""
        raise NotImplementedError

    def n_inputs(self, system) -> int:
        """Length of u: ``system.model.n_inputs`` (the motor torques of a flexible-joint model)."""
        return system.model.n_inputs


class ZeroInput(Controller):
    """No input: u = 0."""

    def init(self, t0, q0, v0, system):
        """Its state is the zero input itself, shape ``(n_inputs,)``."""
        return jnp.zeros((system.model.n_inputs,))

    def __call__(self, t, q, v, state, contact):
        """u = 0, the state unchanged, no record."""
        return state, state, {}


class FunctionInput(Controller):
    """u = fn(t, q, v) (a stateless feedback or a time signal)."""

    fn: Callable[[jax.Array, jax.Array, jax.Array], jax.Array] = eqx.field(static=True)
    """``fn(t, q, v)``: the input u, shape ``(n_inputs,)`` (static)."""

    def __call__(self, t, q, v, state, contact):
        """u = fn(t, q, v); no state, no record."""
        return jnp.asarray(self.fn(t, q, v), dtype=jnp.float64), state, {}
