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
    """What the controller may measure of the contacts at the end of the last step.

    Attributes:
        impulse: percussion P over the last step, shape ``(m,)`` (N s).
        force: P / h, the mean contact force over the last step, shape ``(m,)`` (N).
        active: constraints in the index set of the last step, shape ``(m,)`` bool.
        gap: F(X) at the current positions, shape ``(m,)``.
    """

    impulse: jax.Array
    force: jax.Array
    active: jax.Array
    gap: jax.Array


class Controller(eqx.Module):
    """Base class: ``u, state, record = controller(t, q, v, state, contact)``."""

    def init(self, t0: jax.Array, q0: jax.Array, v0: jax.Array, system) -> Any:
        """Initial controller state (any pytree of arrays)."""
        return ()

    def __call__(self, t, q, v, state, contact: ContactInfo):
        raise NotImplementedError

    def n_inputs(self, system) -> int:
        return system.model.n_inputs


class ZeroInput(Controller):
    """No input: u = 0."""

    def init(self, t0, q0, v0, system):
        return jnp.zeros((system.model.n_inputs,))

    def __call__(self, t, q, v, state, contact):
        return state, state, {}


class FunctionInput(Controller):
    """u = fn(t, q, v) (a stateless feedback or a time signal)."""

    fn: Callable[[jax.Array, jax.Array, jax.Array], jax.Array] = eqx.field(static=True)

    def __call__(self, t, q, v, state, contact):
        return jnp.asarray(self.fn(t, q, v), dtype=jnp.float64), state, {}
