"""simulate(): the whole run as jitted ``lax.scan`` chunks over Moreau–Jean steps."""

from __future__ import annotations

import math
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._checks import (
    ConfigError,
    as_array,
    check_finite,
    check_int,
    check_positive,
    check_scalar,
    check_spd,
)
from ._cbackend import CBackendUnsupported, chunk_runner, resolve_backend, run_batch
from ._controller import ContactInfo, Controller, ZeroInput
from ._stepper import STEP_STATUS, MoreauJean, _tracing, moreau_jean_step, scalarized_call
from ._trajectory import Trajectory

MAX_STEPS = 100_000_000
"""Longest run simulate() and simulate_batch() accept, in steps (1e8: about 80 GB of saved
states for paper-8.1 with save_every = 1, and hours of computing)."""

#: Tolerance on the initial gaps: an initial state may touch a constraint, not cross it.
INITIAL_GAP_TOLERANCE = 1e-9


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
_init_jit = eqx.filter_jit(_initial_carry)


def _initial_quantities(system, q0, v0, controller=None):
    mass = system.model.mass_matrix(q0)
    # The free acceleration (no input, no contact) and the gaps' second derivative along
    # it: the gaps' Taylor expansion g + g' t + g'' t^2 / 2 estimates when a first contact
    # comes (``time_to_contact``).
    acc = jnp.linalg.solve(mass, system.model.free_force(q0, v0))
    _, gap_acc = jax.jvp(lambda q, v: system.gap_jacobian(q) @ v, (q0, v0), (v0, acc))
    return dict(mass=mass, gap=system.gap(q0),
                normal_velocity=system.gap_jacobian(q0) @ v0, normal_acceleration=gap_acc,
                ke=system.model.kinetic_energy(q0, v0),
                stiffness=jax.hessian(system.model.potential_energy)(q0),
                control_rate=(controller.loop_rate(q0) if hasattr(controller, "loop_rate")
                              else jnp.asarray(jnp.nan)))


#: ``simulate`` warns when h exceeds this fraction of the time to the first contact.
COARSE_CONTACT_STEP = 0.1


def time_to_contact(gap, normal_velocity, normal_acceleration) -> np.ndarray:
    """Per constraint, the first t > 0 at which g + g' t + g'' t^2 / 2 = 0 (inf if none,
    0 for a closed constraint): the time to the first contact of the free motion from
    a state, to second order."""
    g = np.asarray(gap, float)
    v = np.asarray(normal_velocity, float)
    a = np.asarray(normal_acceleration, float)
    out = np.full(g.shape, np.inf)
    for i, (gi, vi, ai) in enumerate(zip(g, v, a, strict=True)):
        if gi <= 0:
            out[i] = 0.0
            continue
        roots = np.roots([0.5 * ai, vi, gi]) if abs(ai) > 1e-300 else (
            np.array([-gi / vi]) if vi != 0 else np.array([]))
        real = [float(r.real) for r in np.atleast_1d(roots)
                if abs(r.imag) <= 1e-12 * max(1.0, abs(r.real)) and r.real > 0]
        if real:
            out[i] = min(real)
    return out


#: ``simulate`` warns when h omega_max exceeds this (omega_max: the fastest mode).
COARSE_STEP = 1.0


def fastest_mode(mass, stiffness) -> float:
    """omega_max (rad/s) of the linearized free system M x'' + H x = 0 at a state:
    the square root of the largest generalized eigenvalue of (H, M), H the Hessian of
    the potential energy (joint springs, gravity), M the inertia (0 if none is > 0)."""
    mass = np.asarray(mass, dtype=float)
    hess = np.asarray(stiffness, dtype=float)
    try:
        low = np.linalg.cholesky(mass)
    except np.linalg.LinAlgError:
        return 0.0
    inv = np.linalg.inv(low)
    lam = np.linalg.eigvalsh(inv @ (0.5 * (hess + hess.T)) @ inv.T)
    top = float(np.max(lam)) if lam.size else 0.0
    return math.sqrt(top) if top > 0 and math.isfinite(top) else 0.0


def _warn_coarse_step(init, h: float) -> None:
    omega = fastest_mode(init["mass"], init["stiffness"])
    if omega * h > COARSE_STEP:
        import warnings

        warnings.warn(
            f"h = {h:g} s is coarse for this system: its fastest mode at the initial state "
            f"has omega = {omega:.4g} rad/s (period {2 * math.pi / omega:.3g} s), so "
            f"h omega = {omega * h:.3g} > {COARSE_STEP:g}; the Moreau-Jean scheme damps or "
            f"distorts that mode (h <= {COARSE_STEP / omega:.2g} s keeps h omega <= "
            f"{COARSE_STEP:g})", RuntimeWarning, stacklevel=3)


def _warn_coarse_contact(system, init, h: float) -> None:
    t_c = time_to_contact(init["gap"], init["normal_velocity"], init["normal_acceleration"])
    coarse = (t_c > 0) & np.isfinite(t_c) & (h > COARSE_CONTACT_STEP * t_c)
    if np.any(coarse):
        import warnings

        i = int(np.argmin(np.where(coarse, t_c, np.inf)))
        names = system.constraint_names()
        warnings.warn(
            f"h = {h:g} s is coarse for the motion: the free motion from the initial state "
            f"reaches constraint {i + 1} ({names[i]}) after about {t_c[i]:.3g} s, fewer than "
            f"{1 / COARSE_CONTACT_STEP:g} steps; the impact then falls inside one step and the "
            f"contact point may sink by about h |v_n| (h <= {COARSE_CONTACT_STEP * t_c[i]:.2g}"
            " s resolves it)", RuntimeWarning, stacklevel=3)


def _warn_coarse_control(controller, init, h: float) -> None:
    """Warn when h exceeds 1 / the controller's fastest loop rate at the initial state
    (its ``loop_rate(q0)``, 1/s, where it has one): the input is held over each step."""
    rate = float(init["control_rate"])
    # strictly beyond the limit (flexible-joint-stop's defaults sit at 1.0, stable to 1.2)
    if math.isfinite(rate) and rate * h > COARSE_STEP * (1.0 + 1e-9):
        import warnings

        warnings.warn(
            f"h = {h:g} s is coarse for the controller: its fastest loop decays at "
            f"{rate:.4g} 1/s ({type(controller).__name__}.loop_rate), so h x rate = "
            f"{rate * h:.3g} > {COARSE_STEP:g}; the input is held over each step and the "
            f"sampled loop can diverge (h <= {COARSE_STEP / rate:.2g} s keeps it below "
            f"{COARSE_STEP:g})", RuntimeWarning, stacklevel=3)


# One compiled call instead of a few hundred dispatched operations per simulate().
_initial_quantities_jit = eqx.filter_jit(_initial_quantities)


def check_initial_state(system, q0, v0):
    """Check an initial state before a run: shapes, finiteness, an SPD inertia and
    admissible gaps (>= -1e-9).

    Args:
        system: the ``ContactSystem``.
        q0: initial positions, ``(ndof,)``.
        v0: initial velocities, ``(ndof,)``.

    Returns:
        ``(q0, v0)`` as float64 NumPy arrays.

    Raises:
        ConfigError: naming the first check that failed.
    """
    q0, v0, _ = _check_initial_state(system, q0, v0)
    return q0, v0


def _check_initial_state(system, q0, v0, controller=None):
    """``check_initial_state`` that also returns the quantities at (q0, v0) it computed."""
    n = system.ndof
    q0 = as_array("q0 (initial positions)", q0, (n,))
    v0 = as_array("v0 (initial velocities)", v0, (n,))
    if not np.all(np.isfinite(q0)):
        raise ConfigError(f"q0 (initial positions) must be finite; got {q0}")
    if not np.all(np.isfinite(v0)):
        raise ConfigError(f"v0 (initial velocities) must be finite; got {v0}")
    init = jax.tree_util.tree_map(
        np.asarray, _initial_quantities_jit(system, jnp.asarray(q0), jnp.asarray(v0),
                                            controller))
    check_spd("mass matrix M(q0) at the initial state", init["mass"])
    if not np.isfinite(init["ke"]):
        raise ConfigError(f"the kinetic energy at the initial state (q0, v0) must be finite; "
                          f"got {float(init['ke'])} (v0 = {v0})")
    if system.n_constraints:
        gaps = init["gap"]
        names = system.constraint_names()
        for i, g in enumerate(gaps):
            if not np.isfinite(g):
                raise ConfigError(f"the gap of constraint {i + 1} ({names[i]}) at the initial "
                                  f"state must be finite; got F = {g}")
            if not g >= -INITIAL_GAP_TOLERANCE:
                raise ConfigError(
                    f"initial state violates constraint {i + 1} ({names[i]}): F = {g:.6g}; "
                    f"an initial state must satisfy F(X(0)) >= 0")
    return jnp.asarray(q0), jnp.asarray(v0), init


def _batch_initial_values(system, q0, v0):
    return dict(mass=system.model.mass_matrix(q0), gap=system.gap(q0),
                ke=system.model.kinetic_energy(q0, v0))


# One compiled program per structure and batch size (vmapped over the members).
_batch_initial_jit = eqx.filter_jit(eqx.filter_vmap(_batch_initial_values))


def _check_batch_initial_state(systems, q0, v0) -> None:
    """``check_initial_state`` for every member of a batch (finite q0 and v0, an SPD
    inertia, a finite kinetic energy, admissible gaps); the message names the member."""
    qn, vn = np.asarray(q0), np.asarray(v0)
    for name, arr in (("q0 (initial positions)", qn), ("v0 (initial velocities)", vn)):
        bad = ~np.all(np.isfinite(arr), axis=1)
        if np.any(bad):
            i = int(np.argmax(bad))
            raise ConfigError(f"{name} of batch member {i} must be finite; got {arr[i]}")
    vals = jax.tree_util.tree_map(np.asarray, _batch_initial_jit(systems, q0, v0))
    member = _batch_member(systems)
    names = member.constraint_names()
    for i in range(qn.shape[0]):
        check_spd(f"mass matrix M(q0) of batch member {i} at its initial state",
                  vals["mass"][i])
        if not np.isfinite(vals["ke"][i]):
            raise ConfigError(f"the kinetic energy of batch member {i} at its initial state "
                              f"must be finite; got {float(vals['ke'][i])} (v0 = {vn[i]})")
        for j, g in enumerate(vals["gap"][i]):
            if not g >= -INITIAL_GAP_TOLERANCE:
                raise ConfigError(
                    f"q0 of batch member {i}: the initial state violates constraint {j + 1} "
                    f"({names[j]}): F = {g:.6g}; an initial state must satisfy F(X(0)) >= 0")


def resolve_steps(stepper: MoreauJean, t_final=None, n_steps=None, save_every: int = 1) -> int:
    """The number of steps of a run (``n_steps``, or ``t_final / h`` rounded), checked:
    at least one, at most ``MAX_STEPS``, a multiple of ``save_every``."""
    save_every = check_int("save_every", save_every, maximum=MAX_STEPS)
    h = float(stepper.h)
    if n_steps is None:
        if t_final is None:
            raise ConfigError("give t_final (s) or n_steps")
        check_scalar("t_final", t_final)
        check_positive("t_final", t_final)
        ratio = float(t_final) / h
        if not ratio <= MAX_STEPS:  # also inf (t_final / h overflows)
            raise ConfigError(f"t_final = {float(t_final):g} s is {ratio:.3g} steps of h = {h:g} "
                              f"s; at most {MAX_STEPS:,} steps are allowed (MAX_STEPS): "
                              f"shorten the run or raise h")
        n_steps = int(round(ratio))
        if n_steps < 1:
            raise ConfigError(f"t_final = {t_final} is shorter than one step h = {h}")
    n_steps = check_int("n_steps", n_steps, maximum=MAX_STEPS)
    if n_steps % save_every:
        raise ConfigError(f"n_steps = {n_steps} must be a multiple of save_every = {save_every}")
    return n_steps


def _check_t0(t0, n_steps: int, h: float) -> None:
    check_scalar("t0", t0)
    check_finite("t0", t0)
    if not math.isfinite(float(t0) + n_steps * h):
        raise ConfigError(f"t0 = {float(t0):g} s: the final time t0 + n_steps h is not finite")


def _check_arguments(system, stepper, controller, meta=None, *, what="target") -> None:
    """The types of simulate's arguments, before they are used (a wrong one would fail
    with an AttributeError deep inside the run)."""
    from ..model import ContactSystem

    if not isinstance(system, ContactSystem):
        raise ConfigError(f"{what} must be a flexcontact Scenario or a ContactSystem (a model "
                          f"with its constraints); got {type(system).__name__} {system!r:.200}")
    if not isinstance(stepper, MoreauJean):
        raise ConfigError(f"stepper must be a MoreauJean (or None for the default); got "
                          f"{type(stepper).__name__} {stepper!r:.200}")
    if not (callable(controller) and callable(getattr(controller, "init", None))):
        raise ConfigError(f"controller must be a flexcontact Controller (init and __call__, "
                          f"see flexcontact.integrate.Controller) or None; got "
                          f"{type(controller).__name__} {controller!r:.200}")
    if meta is not None and not isinstance(meta, dict):
        raise ConfigError(f"meta must be a dict (or None); got {type(meta).__name__} "
                          f"{meta!r:.200}")


def simulate(target, q0=None, v0=None, *, stepper: MoreauJean | None = None, t_final=None,
             n_steps=None, controller: Controller | None = None, t0: float = 0.0,
             save_every: int = 1, progress: bool | None = None, chunk: int | None = None,
             meta: dict | None = None, backend: str | None = None) -> Trajectory:
    """Simulate a ``ContactSystem`` (or a ``Scenario``) with the Moreau–Jean scheme.

    Args:
        target: a ``flexcontact.scenarios.Scenario`` or a ``ContactSystem``.
        q0: initial positions, ``(ndof,)`` (from the scenario if omitted).
        v0: initial velocities, ``(ndof,)`` (from the scenario if omitted).
        stepper: ``MoreauJean`` parameters (default h = 1e-3, theta = 0.500001).
        t_final: length of the run in s (give it or ``n_steps``; a scenario gives its own).
        n_steps: length of the run in steps, at most ``MAX_STEPS`` = 1e8 (or ``t_final``).
        controller: the input hook (default: no input).
        t0: time at the start (finite).
        save_every: keep one point every ``save_every`` steps.
        progress: show a progress bar (default: when more than 20,000 steps).
        chunk: saved points per compiled chunk (progress granularity).
        meta: entries added to ``Trajectory.meta`` (over the scenario's own).
        backend: "c" (the step emitted as C and compiled by the system C compiler,
            docs/performance.md), "xla" (compiled by JAX), or "auto" (C on a CPU with a
            C compiler, XLA otherwise; also where the step uses something the C emitter
            does not support). Default: ``$FLEXCONTACT_BACKEND``, else "auto".

    Returns:
        a ``Trajectory``. A step that fails (LCP not solved, Newton not converged,
        non-finite state) is recorded in ``status``; see ``Trajectory.failure_message``.
    """
    system, q0, v0, stepper, controller, t_final, meta = _resolve_target(
        target, q0, v0, stepper, controller, t_final, n_steps, meta)
    if q0 is None or v0 is None:
        raise ConfigError("give the initial state q0 and v0")
    n_steps = resolve_steps(stepper, t_final, n_steps, save_every)
    _check_t0(t0, n_steps, float(stepper.h))
    requested = backend
    backend = resolve_backend(backend)
    q0, v0, init = _check_initial_state(system, q0, v0, controller)
    _warn_coarse_step(init, float(stepper.h))
    _warn_coarse_contact(system, init, float(stepper.h))
    _warn_coarse_control(controller, init, float(stepper.h))
    n_saved = n_steps // save_every
    if progress is None:
        progress = n_steps > 20_000
    # One window more than the saved points: its first controller call, at t_N with the
    # state left as it is, gives the last record and input.
    windows = n_saved + 1
    if chunk is None:
        chunk = windows if not progress else max(1, math.ceil(windows / 50))
    chunk = check_int("chunk", chunk)
    t0a = jnp.asarray(t0, dtype=jnp.float64)
    k_end = jnp.asarray(n_steps, dtype=jnp.int64)
    carry = _init_jit(system, stepper, controller, t0a, q0, v0)
    run_chunk, used = _chunk_runner(system, stepper, controller, t0a, carry, k_end, chunk,
                                    save_every, backend, requested)
    saved, u_all, records = _run_windows(run_chunk, carry, windows, chunk, save_every,
                                         n_steps, progress)
    saved = {k: v[:n_saved] for k, v in saved.items()}
    return assemble_trajectory(
        t0, float(stepper.h), save_every, q0, v0, init["gap"], init["normal_velocity"],
        init["ke"], saved, u_all, records, {**(meta or {}), **used})


def _resolve_target(target, q0, v0, stepper, controller, t_final, n_steps, meta):
    """What ``simulate`` runs: the system, initial state, stepper, controller, length and
    run context of a ``Scenario`` (where not given) or of a bare ``ContactSystem``."""
    sc = None
    if hasattr(target, "system") and hasattr(target, "q0"):
        sc = target
        system = sc.system
        q0 = sc.q0 if q0 is None else q0
        v0 = sc.v0 if v0 is None else v0
        stepper = sc.stepper if stepper is None else stepper
        controller = sc.controller if controller is None else controller
        if t_final is None and n_steps is None:
            t_final = sc.t_final
    else:
        system = target
    stepper = MoreauJean() if stepper is None else stepper
    controller = ZeroInput() if controller is None else controller
    _check_arguments(system, stepper, controller, meta)
    if sc is not None:
        meta = {**sc.meta(), **(meta or {})}
    return system, q0, v0, stepper, controller, t_final, meta


def _chunk_runner(system, stepper, controller, t0a, carry, k_end, chunk: int,
                  save_every: int, backend: str, requested):
    """``run_chunk(carry) -> (carry, saved)`` on the backend that applies, and what was
    used (``backend``, ``backend_note``)."""
    used = {"backend": "xla"}
    if backend == "c":
        try:
            runner = chunk_runner(system, stepper, controller, t0a, carry, k_end)
        except CBackendUnsupported as exc:
            if requested == "c":
                raise ConfigError(f"backend = 'c': {exc}") from exc
            used["backend_note"] = f"the C backend does not apply ({exc}); XLA used"
        else:
            used["backend"] = "c"
            params = runner.parameters_of(system, stepper, controller, t0a, k_end)

            def run_c(c):
                return runner.run(params, c, chunk, save_every)

            return run_c, used

    def run_xla(c):
        c, saved = _run_chunk_jit(system, stepper, controller, t0a, c, chunk, save_every,
                                  k_end)
        return c, jax.tree_util.tree_map(np.asarray, saved)

    return run_xla, used


def _run_windows(run_chunk, carry, windows: int, chunk: int, save_every: int, n_steps: int,
                 progress: bool):
    """Run every chunk (with the progress bar); the saved windows (``windows`` rows each),
    the input and the records."""
    pieces = []
    bar = _progress_bar(progress, n_steps)
    try:
        for _ in range(math.ceil(windows / chunk)):
            carry, saved = run_chunk(carry)
            pieces.append(saved)
            if bar is not None:
                bar.advance(min(chunk * save_every, n_steps))
    finally:
        if bar is not None:
            bar.close()
    saved = {k: _concat([p[k] for p in pieces], windows) for k in pieces[0] if k != "rec"}
    records = jax.tree_util.tree_map(lambda *xs: _concat(xs, windows),
                                     *[p["rec"] for p in pieces])
    u_all = saved.pop("u")
    return saved, u_all, records


def assemble_trajectory(t0, h, save_every, q0, v0, gap0, normal_velocity0, ke0, saved, u,
                        records, meta) -> Trajectory:
    """The ``Trajectory`` of one run from its initial state and its saved windows (the
    one assembly of ``simulate`` and of the sweeps' batch members).

    Args:
        t0: start time, s.
        h: the step, s.
        save_every: steps per saved point.
        q0: the initial positions.
        v0: the initial velocities.
        gap0: the gaps at the initial state.
        normal_velocity0: the normal (gap) velocities there.
        ke0: the kinetic energy there.
        saved: the window arrays ``q``, ``v``, ``impulse``, ``gap``, ``normal_velocity``,
            ``active``, ``ke``, ``iterations``, ``status`` (n_saved rows each: the state at
            each window's end).
        u: the input at each saved point, n_saved + 1 rows (at each window's start, then
            at the end of the run).
        records: the controller's records, as ``u``.
        meta: the run context (``Scenario.meta``) and what the run used.

    With every step saved, points whose penetration exceeds ``penetration_bound`` get
    ``STEP_STATUS.PENETRATION``.
    """
    saved = {k: np.asarray(v) for k, v in saved.items()}
    n_saved = saved["q"].shape[0]
    m = np.asarray(gap0).shape[0]
    t = float(t0) + h * save_every * np.arange(n_saved + 1)
    gaps = np.concatenate([np.asarray(gap0)[None], saved["gap"]])
    normal_velocity = np.concatenate([np.asarray(normal_velocity0)[None],
                                      saved["normal_velocity"]])
    return Trajectory(
        t=t,
        q=np.concatenate([np.asarray(q0)[None], saved["q"]]),
        v=np.concatenate([np.asarray(v0)[None], saved["v"]]),
        impulses=np.concatenate([np.zeros((1, m)), saved["impulse"]]),
        gaps=gaps,
        normal_velocity=normal_velocity,
        active=np.concatenate([np.zeros((1, m), bool), saved["active"].astype(bool)]),
        kinetic_energy=np.concatenate([[float(ke0)], saved["ke"]]),
        newton_iterations=np.concatenate([[0], saved["iterations"]]).astype(np.int32),
        status=_penetration_status(np.concatenate([[0], saved["status"]]).astype(np.int32),
                                   gaps, normal_velocity, h, save_every).astype(np.int32),
        u=np.asarray(u),
        records=records,
        h=h,
        save_every=save_every,
        meta=meta,
    )


#: Penetration allowed beyond 10 h |v_n| (m, or the constraint function's unit).
PENETRATION_TOLERANCE = 1e-6


def penetration_bound(gaps, normal_velocity, h: float):
    """The penetration a Moreau–Jean run may show, per saved point and constraint:
    ``PENETRATION_TOLERANCE`` + 10 h |v_n| with |v_n| the largest normal speed since the
    constraint was last open (gap > 0), i.e. the approach speed of the impact that
    closed it. The scheme is velocity-level: the penetration an impact leaves, of the
    order of h |v_n^-|, stays while the contact persists."""
    gaps = np.asarray(gaps, dtype=float)
    vn = np.abs(np.asarray(normal_velocity, dtype=float))
    speed = vn.copy()  # open points: their own speed
    for i in range(vn.shape[1]):
        closed = np.concatenate([[False], gaps[:, i] <= 0, [False]])
        starts = np.flatnonzero(~closed[:-1] & closed[1:])
        ends = np.flatnonzero(closed[:-1] & ~closed[1:])
        for a, b in zip(starts, ends, strict=True):  # each contact episode
            run = vn[a:b, i].copy()
            if a > 0:
                run[0] = max(run[0], vn[a - 1, i])  # the approach before it closed
            speed[a:b, i] = np.maximum.accumulate(run)
    return PENETRATION_TOLERANCE + 10.0 * h * speed


def _penetration_status(status, gaps, normal_velocity, h, save_every=1):
    """``status`` with PENETRATION where a constraint is beyond its bound (OK points
    only: a worse status stays). Only with every step saved (``save_every == 1``): the
    bound needs the approach speed of the impact that closed the contact, and an impact
    between two saved points leaves no trace of it in the saved normal velocities (an
    e = 0 ball at rest on the floor would be flagged for the h |v_n| it sank at impact)."""
    gaps = np.asarray(gaps, dtype=float)
    if gaps.ndim != 2 or gaps.shape[1] == 0 or save_every != 1:
        return status
    bound = penetration_bound(gaps, normal_velocity, h)
    deep = np.any(-gaps > bound, axis=1)
    return np.where((status == STEP_STATUS.OK) & deep, int(STEP_STATUS.PENETRATION), status)


def _concat(xs, n):
    return np.concatenate([np.asarray(x) for x in xs], axis=0)[:n]


class _Bar:
    def __init__(self, total):
        from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

        self._p = Progress(TextColumn("simulating"), BarColumn(),
                           TextColumn("{task.completed:,}/{task.total:,} steps"),
                           TimeRemainingColumn(), transient=False)
        self._p.start()
        self._task = self._p.add_task("sim", total=total)
        self._total = total

    def advance(self, n):
        self._p.advance(self._task, n)

    def close(self):
        self._p.update(self._task, completed=self._total)
        self._p.stop()


def _progress_bar(enabled: bool, total: int):
    return _Bar(total) if enabled else None


def stack_trees(trees):
    """Stack a list of pytrees with identical structure along a new leading axis.

    ``stack_trees([system_1, ..., system_B])`` gives the batched ``ContactSystem`` of
    ``simulate_batch`` (array leaves ``(B, ...)``; static fields must agree).
    """
    return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *trees)


def _batch_member(systems):
    """The first member of a batch built by ``stack_trees`` (array leaves indexed [0])."""
    return jax.tree_util.tree_map(lambda x: x[0] if eqx.is_array(x) else x, systems)


def _batched_run(system, stepper, controller, t0, q0, v0, n_steps, save_every):
    carry = _initial_carry(system, stepper, controller, t0, q0, v0)
    carry, saved = _run_chunk(system, stepper, controller, t0, carry, n_steps // save_every,
                              save_every, jnp.asarray(n_steps, jnp.int64))
    return carry, saved


_BATCHED_INIT = {
    batched_controller: eqx.filter_jit(eqx.filter_vmap(
        _initial_carry, in_axes=(0, None, 0 if batched_controller else None, None, 0, 0)))
    for batched_controller in (False, True)
}

_BATCHED = {
    batched_controller: eqx.filter_jit(eqx.filter_vmap(
        _batched_run,
        in_axes=(0, None, 0 if batched_controller else None, None, 0, 0, None, None)))
    for batched_controller in (False, True)
}


def simulate_batch(systems, q0, v0, *, stepper: MoreauJean | None = None, n_steps: int,
                   controllers: Controller | None = None, batched_controller: bool = False,
                   t0: float = 0.0, save_every: int | None = None,
                   backend: str | None = None):
    """Run a batch of simulations with ``vmap``: one compiled program for the whole batch.

    Args:
        systems: a ``ContactSystem`` whose array leaves carry a leading batch axis
            (build it with ``stack_trees([system_1, ..., system_B])``).
        q0: initial positions, ``(B, ndof)``.
        v0: initial velocities, ``(B, ndof)``.
        stepper: shared by the whole batch.
        n_steps: number of steps of every run, at most ``MAX_STEPS``.
        controllers: one controller for all runs, or (``batched_controller=True``) one
            whose array leaves carry the batch axis.
        batched_controller: whether ``controllers`` carries the batch axis.
        t0: time at the start (finite), shared by the batch.
        save_every: keep one point every ``save_every`` steps (default: only the end).
        backend: as for ``simulate``; with "c" (or "auto" on a CPU with a C compiler)
            each member runs as a C loop, the members split over the cores.

    Returns:
        (final carry, dict of saved arrays with leading axes ``(B, n_saved)``).
    """
    stepper = MoreauJean() if stepper is None else stepper
    controllers = ZeroInput() if controllers is None else controllers
    _check_arguments(systems, stepper, controllers, what="systems")
    n_steps = check_int("n_steps", n_steps, maximum=MAX_STEPS)
    save_every = n_steps if save_every is None else save_every
    n_steps = resolve_steps(stepper, None, n_steps, save_every)
    _check_t0(t0, n_steps, float(stepper.h))
    concrete = not _tracing((q0, v0))
    if concrete:
        q0 = as_array("q0 (initial positions)", q0)
        v0 = as_array("v0 (initial velocities)", v0)
    q0 = jnp.asarray(q0, jnp.float64)
    v0 = jnp.asarray(v0, jnp.float64)
    # ``systems.ndof`` may read the shape of a batched leaf (e.g. the link lengths of
    # a stacked arm), so ask one member of the batch.
    ndof = _batch_member(systems).ndof
    if q0.ndim != 2 or q0.shape != v0.shape or q0.shape[1] != ndof:
        raise ConfigError(f"q0 and v0 must have shape (B, {ndof}); "
                          f"got {q0.shape} and {v0.shape}")
    if concrete and not _tracing(systems):
        _check_batch_initial_state(systems, q0, v0)
    batched_controller = bool(batched_controller)
    fn = _BATCHED[batched_controller]
    t0 = jnp.asarray(t0, jnp.float64)
    n_batch = q0.shape[0]
    requested = backend
    backend = resolve_backend(backend)
    tracing = _tracing((systems, controllers, q0, v0))
    if backend == "c" and not tracing:
        init = _BATCHED_INIT[batched_controller]
        carries = init(systems, stepper, controllers, t0, q0, v0)
        try:
            return run_batch(systems, stepper, controllers, batched_controller, t0, carries,
                             n_steps, save_every, _n_workers())
        except CBackendUnsupported as exc:
            if requested == "c":
                raise ConfigError(f"backend = 'c': {exc}") from exc
    # Threads only for concrete inputs (a call traced inside the caller's jit stays one).
    n_parts = 1 if tracing else _n_parts(n_batch)
    if n_parts == 1:
        return fn(systems, stepper, controllers, t0, q0, v0, n_steps, save_every)
    return _run_parts(fn, n_parts, systems, stepper, controllers, batched_controller, t0, q0,
                      v0, n_steps, save_every)


def _run_parts(fn, n_parts: int, systems, stepper, controllers, batched_controller: bool, t0,
               q0, v0, n_steps: int, save_every: int):
    """The XLA batch in ``n_parts`` parts on threads, the outputs concatenated.

    The members are independent, so the batch is cut into equal parts (the last one
    padded with copies of the last member) that run concurrently, one per core: a
    vmapped step runs on one thread, and a part of a few hundred members also stays in
    cache. Every part has the same shape, so one compiled program serves them all.
    """
    n_batch = q0.shape[0]
    size = -(-n_batch // n_parts)

    def part(i):
        index = np.minimum(np.arange(i * size, (i + 1) * size), n_batch - 1)
        take = lambda tree: jax.tree_util.tree_map(  # noqa: E731
            lambda x: x[index] if eqx.is_array(x) else x, tree)
        ctrl = take(controllers) if batched_controller else controllers
        return take(systems), stepper, ctrl, t0, q0[index], v0[index], n_steps, save_every

    def run(args):
        return jax.block_until_ready(fn(*args))

    parts = [part(i) for i in range(n_parts)]
    key = _signature(batched_controller, parts[0])
    with _COMPILED_LOCK:
        if key is None or key not in _COMPILED:
            fn.lower(*parts[0]).compile()  # fills the cache the calls below use
        if key is not None:
            _COMPILED.add(key)
    with ThreadPoolExecutor(max_workers=_n_workers()) as pool:
        outs = list(pool.map(run, parts))
    return jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs)[:n_batch], *outs)


#: Smallest number of members per part worth a thread of its own.
_MIN_PART = 32
#: Largest part (beyond a few hundred members the working set leaves the cache).
_MAX_PART = 256
# Signatures already compiled: a new one is compiled once before the parts run, so that
# concurrent parts do not compile the same program twice.
_COMPILED: set = set()
_COMPILED_LOCK = threading.Lock()


def _n_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _n_parts(n_batch: int) -> int:
    if jax.default_backend() != "cpu":  # an accelerator takes the whole batch at once
        return 1
    workers = min(_n_workers(), n_batch // _MIN_PART)
    if workers <= 1:
        return 1
    per_worker = max(1, -(-n_batch // (workers * _MAX_PART)))
    return workers * per_worker


def _signature(batched_controller, args):
    leaves, treedef = jax.tree_util.tree_flatten(args)
    shapes = tuple((np.shape(x), str(getattr(x, "dtype", type(x).__name__)))
                   if eqx.is_array(x) else x for x in leaves)
    try:
        key = (batched_controller, treedef, shapes)
        hash(key)
    except TypeError:
        return None
    return key
