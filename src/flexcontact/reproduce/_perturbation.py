"""A velocity perturbation: a short motor-torque pulse added to a controller's output."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..integrate import Controller


class TorquePulse(Controller):
    """``inner``'s input plus ``torque`` on ``[t_on, t_on + duration)`` while in free motion.

    The report (Section 8.2) perturbs "the generalized velocities during the free-motion
    phase of the 5th round". A torque pulse of length ``duration`` on the motors changes
    the motor velocities by about ``J^-1 torque duration`` (and, through the springs, the
    link velocities) without touching the simulator's state directly.

    The pulse only acts while the inner controller reports phase 0 (free motion). With
    ``torque = 0`` the wrapper is an exact pass-through; every run of the reproduction
    uses it so that perturbed and unperturbed runs share one compiled program.
    The added torque is recorded as ``records["perturbation"]``.
    """

    inner: Controller
    """The wrapped controller (its state, inputs and records are passed through)."""
    t_on: jax.Array
    """Start of the pulse, s (scalar)."""
    duration: jax.Array
    """Length of the pulse, s (scalar; 0: no pulse)."""
    torque: jax.Array
    """Torque added to the motors during the pulse, N m, shape ``(n_inputs,)``."""

    def __init__(self, inner: Controller, t_on=0.0, duration=0.0, torque=(0.0, 0.0)):
        self.inner = inner
        self.t_on = jnp.asarray(t_on, jnp.float64)
        self.duration = jnp.asarray(duration, jnp.float64)
        self.torque = jnp.asarray(torque, jnp.float64)

    def init(self, t0, q0, v0, system):
        """The inner controller's initial state."""
        return self.inner.init(t0, q0, v0, system)

    def n_inputs(self, system) -> int:
        """The inner controller's number of inputs."""
        return self.inner.n_inputs(system)

    def loop_rate(self, q):
        """The inner controller's ``loop_rate`` (NaN where it has none): the pulse adds no
        feedback."""
        if hasattr(self.inner, "loop_rate"):
            return self.inner.loop_rate(q)
        return jnp.asarray(jnp.nan)

    def loop_rate_terms(self, q):
        """The inner controller's ``loop_rate_terms`` where it has them, else its
        ``loop_rate`` (``simulate`` takes either)."""
        if hasattr(self.inner, "loop_rate_terms"):
            return self.inner.loop_rate_terms(q)
        return self.loop_rate(q)

    def __call__(self, t, q, v, state, contact):
        """``(u + du, state, record)``: the inner controller's output with du = ``torque``
        on [t_on, t_on + duration) while its ``phase`` record is 0 (free motion; always
        without a ``phase`` record), 0 otherwise, recorded as ``record["perturbation"]``,
        shape ``(n_inputs,)``."""
        u, state, rec = self.inner(t, q, v, state, contact)
        free = rec["phase"] == 0 if "phase" in rec else True
        on = (t >= self.t_on) & (t < self.t_on + self.duration) & free
        du = jnp.where(on, self.torque, 0.0)
        return u + du, state, {**rec, "perturbation": du}
