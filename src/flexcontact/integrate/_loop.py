"""The simulation loop: the carry from step to step, one step (controller call,
Moreau–Jean step, gaps), a saving window of steps and a chunk of windows.

Shared by ``simulate`` and ``simulate_batch`` (``_run_chunk`` as one XLA program,
vmapped for a batch) and by the C backend (``_one_step`` traced and emitted as C).
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp

from .._warm import warm_jit
from ._controller import ContactInfo
from ._stepper import STEP_STATUS, moreau_jean_step, scalarized_call


class _Carry(eqx.Module):
    k: jax.Array
    q: jax.Array
    v: jax.Array
    cstate: Any
    contact: ContactInfo


def _initial_carry(system, stepper, controller, t0, q0, v0):
    m = system.n_constraints
    contact = ContactInfo(jnp.zeros((m,)), jnp.zeros((m,)), jnp.zeros((m,), bool),
                          system.gap(q0))
    cstate = controller.init(t0, q0, v0, system)
    return _Carry(jnp.asarray(0, jnp.int64), q0, v0, cstate, contact)


def _control(controller, t, c: _Carry):
    """The controller's call, re-emitted as a scalar program (see ``scalarized_call``):
    its many tiny array operations (Taylor-mode derivatives, 2 x 2 solves) would each
    cost an XLA dispatch otherwise."""
    return scalarized_call(lambda t_, q, v, cs, ci: controller(t_, q, v, cs, ci),
                           t, c.q, c.v, c.cstate, c.contact)


def _one_step(system, stepper, controller, t0, c: _Carry, k_end):
    """One step from the carry: (new carry, (u, records, impulse, active, Newton
    iterations, status)). A step at k >= ``k_end`` leaves the carry as it is: its
    controller call still gives the record and input at t_(k_end)."""
    h = stepper.h
    t = t0 + c.k * h
    u, cstate, rec = _control(controller, t, c)
    res = moreau_jean_step(system, stepper, c.q, c.v, u)
    contact = ContactInfo(res.impulse, res.impulse / h, res.active,
                          scalarized_call(system.gap, res.q))
    new = _Carry(c.k + 1, res.q, res.v, cstate, contact)
    go = c.k < k_end
    new = jax.tree_util.tree_map(lambda a, b: jnp.where(go, a, b), new, c)
    status = res.status
    if isinstance(rec, dict) and "controller_status" in rec:
        status = jnp.maximum(status, rec["controller_status"].astype(status.dtype))
    return new, (u, rec, res.impulse, res.active, res.newton_iterations, status)


def _window(system, stepper, controller, t0, carry: _Carry, save_every: int, k_end):
    """``save_every`` steps; returns the new carry and one saved record.

    Steps at k >= ``k_end`` leave the carry as it is (see ``_one_step``), so the last
    record of a run comes out of the same compiled program as the others.
    """
    def one(c: _Carry, _):
        return _one_step(system, stepper, controller, t0, c, k_end)

    carry_end, outs = jax.lax.scan(one, carry, None, length=save_every)
    u, rec, imp, act, it, st = outs
    first = lambda x: x[0]  # noqa: E731  (input and records at the window's start)
    saved = dict(
        u=u[0], rec=jax.tree_util.tree_map(first, rec), impulse=jnp.sum(imp, axis=0),
        active=jnp.any(act, axis=0), iterations=jnp.max(it), status=jnp.max(st),
        q=carry_end.q, v=carry_end.v, gap=carry_end.contact.gap,
    )
    return carry_end, saved


def _state_records(system, q, v):
    """Normal velocities and kinetic energy at saved states (vmapped over points)."""
    def one(qk, vk):
        return system.gap_jacobian(qk) @ vk, system.model.kinetic_energy(qk, vk)

    return jax.vmap(lambda qk, vk: scalarized_call(one, qk, vk))(q, v)


def _run_chunk(system, stepper, controller, t0, carry, n_saved: int, save_every: int, k_end):
    def body(c, _):
        return _window(system, stepper, controller, t0, c, save_every, k_end)

    carry, saved = jax.lax.scan(body, carry, None, length=n_saved)
    # Computed after the loop, for all saved points at once: inside the loop they
    # cost about as much as the step itself.
    saved["normal_velocity"], saved["ke"] = _state_records(system, saved["q"], saved["v"])
    # The step flags a non-finite state itself; a finite state can still give a
    # non-finite energy, gap or gap velocity (overflow): that point is NONFINITE too.
    finite = (jnp.isfinite(saved["ke"]) & jnp.all(jnp.isfinite(saved["gap"]), axis=-1)
              & jnp.all(jnp.isfinite(saved["normal_velocity"]), axis=-1))
    status = saved["status"]
    saved["status"] = jnp.where((status == STEP_STATUS.OK) & ~finite,
                                jnp.asarray(STEP_STATUS.NONFINITE, status.dtype), status)
    return carry, saved


_run_chunk_jit = eqx.filter_jit(_run_chunk)
_init_jit = warm_jit(_initial_carry)
