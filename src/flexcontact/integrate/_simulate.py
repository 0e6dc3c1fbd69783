"""simulate(): the whole run as jitted ``lax.scan`` chunks over Moreau–Jean steps."""

from __future__ import annotations

import functools
import math
import sys
import warnings

import jax
import jax.numpy as jnp
import numpy as np
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

from .._checks import (
    ConfigError,
    as_array,
    check_finite,
    check_int,
    check_positive,
    check_scalar,
    check_spd,
)
from .._cprogram import CProgram
from .._linalg import largest_generalized_eigenvalue, small_solve
from .._warm import warm_jit
from ..model import ContactSystem
from ._cbackend import QUICK_STEPS, CBackendUnsupported, chunk_runner, resolve_backend
from ._controller import Controller, ZeroInput
from ._loop import _init_jit, _run_chunk_jit
from ._stepper import MoreauJean
from ._trajectory import Trajectory, prepended_points, trajectory_of_points

MAX_STEPS = 100_000_000
"""Longest run simulate() and simulate_batch() accept, in steps (1e8: about 80 GB of saved
states for paper-8.1 with save_every = 1, and hours of computing)."""

#: Tolerance on the initial gaps: an initial state may touch a constraint, not cross it.
INITIAL_GAP_TOLERANCE = 1e-9


def _initial_quantities(system, q0, v0, controller=None):
    mass = system.model.mass_matrix(q0)
    # The free acceleration (no input, no contact) and the gaps' second derivative along
    # it: the gaps' Taylor expansion g + g' t + g'' t^2 / 2 estimates when a first contact
    # comes (``time_to_contact``).
    acc = small_solve(mass, system.model.free_force(q0, v0))
    _, gap_acc = jax.jvp(lambda q, v: system.gap_jacobian(q) @ v, (q0, v0), (v0, acc))
    return dict(mass=mass, gap=system.gap(q0),
                normal_velocity=system.gap_jacobian(q0) @ v0, normal_acceleration=gap_acc,
                ke=system.model.kinetic_energy(q0, v0),
                stiffness=jax.hessian(system.model.potential_energy)(q0),
                control_rate=_control_rate_terms(controller, q0))


def _control_rate_terms(controller, q0):
    """What ``control_rate`` takes: the controller's ``loop_rate_terms(q0)`` (pairs of
    matrices, no LAPACK call in the program), else its ``loop_rate(q0)``, else NaN."""
    if hasattr(controller, "loop_rate_terms"):
        return controller.loop_rate_terms(q0)
    if hasattr(controller, "loop_rate"):
        return controller.loop_rate(q0)
    return jnp.asarray(jnp.nan)


def control_rate(terms) -> float:
    """The controller's loop rate at the initial state (1/s; NaN where it has none) from
    ``_control_rate_terms``: the rate itself, or the largest eigenvalue of A^-1 B over its
    pairs (A, B), by NumPy; NaN where an A is not positive definite (a singular
    configuration: no warning then, as with ``loop_rate``'s NaN) or a rate is NaN."""
    if isinstance(terms, (tuple, list)):
        rates = []
        for a, b in terms:
            try:
                rates.append(float(largest_generalized_eigenvalue(
                    np.asarray(a, float), np.asarray(b, float), np)))
            except np.linalg.LinAlgError:
                rates.append(math.nan)
        return float(np.max(rates)) if rates else math.nan  # NaN wins, as jnp.maximum
    return float(terms)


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
    try:
        top = float(largest_generalized_eigenvalue(np.asarray(mass, dtype=float),
                                                   np.asarray(stiffness, dtype=float), np))
    except np.linalg.LinAlgError:
        return 0.0
    return math.sqrt(top) if top > 0 and math.isfinite(top) else 0.0


def _warn_coarse_step(init, h: float) -> None:
    omega = fastest_mode(init["mass"], init["stiffness"])
    if omega * h > COARSE_STEP:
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
        i = int(np.argmin(np.where(coarse, t_c, np.inf)))
        names = system.constraint_names()
        warnings.warn(
            f"h = {h:g} s is coarse for the motion: the free motion from the initial state "
            f"reaches constraint {i + 1} ({names[i]}) after about {t_c[i]:.3g} s, fewer than "
            f"{1 / COARSE_CONTACT_STEP:g} steps; the impact then falls inside one step and the "
            f"contact point may sink by about h |v_n| (h <= {COARSE_CONTACT_STEP * t_c[i]:.2g}"
            " s resolves it)", RuntimeWarning, stacklevel=3)


def _warn_coarse_control(controller, init, h: float, t_end: float = math.inf) -> None:
    """Warn when h exceeds 1 / the controller's fastest loop rate (its ``loop_rate``, 1/s,
    where it has one): the input is held over each step. The rate is taken at the
    initial state and, for a controller whose path was checked (``check_path``), at each
    of that check's samples up to ``t_end`` (the end of the run; ``control._loop_rate``);
    the warning names the worst, its time and the largest gamma1 that keeps h x rate
    within ``COARSE_STEP`` there (the rate is proportional to gamma1)."""
    rate0 = control_rate(init["control_rate"])
    path = _checked_path_rates(controller)
    worst = None if path is None else _loop_rate.worst_rate(path, t_end)
    rate, where = rate0, "at the initial state"
    if worst is not None and not worst[1] <= rate0:  # (also where rate0 is NaN)
        rate = worst[1]
        where = (f"at t = {worst[0]:.4g} s of the desired path (the samples of check_path; "
                 f"{rate0:.4g} 1/s at the initial state, h x rate = {rate0 * h:.3g})")
    # strictly beyond the limit (flexible-joint-stop's defaults sit at 1.0, stable to 1.2)
    if math.isfinite(rate) and rate * h > COARSE_STEP * (1.0 + 1e-9):
        gamma1 = path.gamma1 if path is not None else getattr(
            getattr(controller, "gains", None), "gamma1", None)
        fix = f"h <= {_round_down(COARSE_STEP / rate):.4g} s"
        if gamma1 is not None:
            fix += (f" or gamma1 <= {_round_down(_gamma1_within(gamma1, rate, h)):.4g} "
                    f"(now {float(gamma1):.4g})")
        span = " along the path" if path is not None else ""
        warnings.warn(
            f"h = {h:g} s is coarse for the controller: its fastest loop decays at "
            f"{rate:.4g} 1/s ({type(controller).__name__}.loop_rate) {where}, so h x rate = "
            f"{rate * h:.3g} > {COARSE_STEP:g}; the input is held over each step and the "
            f"sampled loop can diverge (it did from about 1.5 in the runs measured); "
            f"{fix} keeps it within {COARSE_STEP:g}{span}", RuntimeWarning, stacklevel=3)


def _checked_path_rates(controller):
    """The loop rates ``check_path`` kept for ``controller`` (None where it has none;
    nothing is imported where no path was checked in this process)."""
    global _loop_rate
    if _loop_rate is None:
        _loop_rate = sys.modules.get("flexcontact.control._loop_rate")
        if _loop_rate is None:
            return None
    return _loop_rate.path_rates_of(controller)


_loop_rate = None  # flexcontact.control._loop_rate once imported (control imports integrate)


def _gamma1_within(gamma1, rate: float, h: float) -> float:
    """The largest gamma1 with h x rate <= ``COARSE_STEP``, for a rate computed with
    ``gamma1``. ``SwitchingController``'s rate is proportional to gamma1: every B of its
    ``loop_rate_terms`` is gamma1 times a matrix that does not depend on it (I, Pi^T Pi
    with ``damping="links"``, I on the motors), neither do the A's (M(q), J) nor the
    path's configurations, so the largest eigenvalue of A^-1 B scales with gamma1 and no
    search is needed: gamma1 COARSE_STEP / (h rate)."""
    return float(gamma1) * COARSE_STEP / (h * rate)


def _round_down(x: float, digits: int = 3) -> float:
    """``x`` > 0 rounded down to ``digits`` significant digits: a printed limit that keeps
    within it."""
    if not x > 0 or not math.isfinite(x):
        return x
    scale = 10.0 ** (math.floor(math.log10(x)) - digits + 1)
    return math.floor(x / scale * (1 + 1e-12)) * scale


# One compiled call instead of a few hundred dispatched operations per simulate().
_initial_quantities_jit = warm_jit(_initial_quantities)
# The same on the C backend: a small C object instead of an XLA program (_cprogram).
_initial_quantities_c = CProgram(_initial_quantities, xla=_initial_quantities_jit)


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
    q0, v0 = _check_state_arrays(system, q0, v0)
    init = _initial_quantities_jit(system, q0, v0, controller)
    return q0, v0, _check_initial_values(system, v0, init)


def _check_state_arrays(system, q0, v0):
    """(q0, v0) as JAX arrays, after the checks of their shapes and values."""
    n = system.ndof
    q0 = as_array("q0 (initial positions)", q0, (n,))
    v0 = as_array("v0 (initial velocities)", v0, (n,))
    if not np.all(np.isfinite(q0)):
        raise ConfigError(f"q0 (initial positions) must be finite; got {q0}")
    if not np.all(np.isfinite(v0)):
        raise ConfigError(f"v0 (initial velocities) must be finite; got {v0}")
    return jnp.asarray(q0), jnp.asarray(v0)


def _check_initial_values(system, v0, init):
    """The checks of the quantities at the initial state (an SPD inertia, a finite
    energy, admissible gaps); ``init`` as NumPy arrays."""
    init = jax.tree_util.tree_map(np.asarray, init)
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
    return init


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
    q0, v0 = _check_state_arrays(system, q0, v0)
    # The quantities at the initial state compile in the background while the step is
    # traced (and emitted, for the C backend); they are checked before the step compiles.
    pending, by_c = _initial_quantities_c.start_or_xla(system, q0, v0, controller,
                                                       c=backend == "c")
    check_initial = functools.cache(lambda: _check_initial_values(system, v0,
                                                                  pending.result()))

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
    run, used = _chunk_runner(system, stepper, controller, t0a, carry, k_end, save_every,
                              backend, requested, check_initial)
    init = check_initial()
    if by_c and used["backend"] != "c":  # the step fell back to XLA: so does its first point
        init = _check_initial_values(system, v0,
                                     _initial_quantities_jit(system, q0, v0, controller))
    # (here, so that they name the caller's line)
    _warn_coarse_step(init, float(stepper.h))
    _warn_coarse_contact(system, init, float(stepper.h))
    _warn_coarse_control(controller, init, float(stepper.h),
                         float(t0) + n_steps * float(stepper.h))
    start = dict(q=np.asarray(q0), v=np.asarray(v0), gap=np.asarray(init["gap"]),
                 normal_velocity=np.asarray(init["normal_velocity"]),
                 ke=np.asarray(init["ke"]))
    bar = _progress_bar(progress, n_steps)
    try:
        points, u_all, records = run(carry, windows, chunk, start,
                                     None if bar is None else bar.advance)
    finally:
        if bar is not None:
            bar.close()
    return trajectory_of_points(t0, float(stepper.h), save_every, points, u_all, records,
                                {**(meta or {}), **used})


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


def _chunk_runner(system, stepper, controller, t0a, carry, k_end, save_every: int,
                  backend: str, requested, before_build=None):
    """``run(carry, windows, chunk, start, advance) -> (points, u, records)`` on the backend
    that applies (``windows`` windows of ``save_every`` steps, ``chunk`` windows per
    call, ``advance(steps)`` after each; the points of ``trajectory_of_points`` from the
    initial values ``start``), and what was used (``backend``, ``backend_note``);
    ``before_build()`` is called before a C object is compiled."""
    used = {"backend": "xla"}
    if backend == "c":
        try:
            runner = chunk_runner(system, stepper, controller, t0a, carry, k_end,
                                  quick=int(k_end) < QUICK_STEPS, before_build=before_build)
        except CBackendUnsupported as exc:
            if requested == "c":
                raise ConfigError(f"backend = 'c': {exc}") from exc
            used["backend_note"] = f"the C backend does not apply ({exc}); XLA used"
        else:
            used["backend"] = "c"
            params = runner.parameters_of(system, stepper, controller, t0a, k_end)

            def run_c(c, windows, chunk, start, advance):
                saved = runner.run_fields(params, c, windows, save_every, chunk, start,
                                          advance)
                return saved, saved.pop("u"), saved.pop("rec")

            return run_c, used

    def run_chunk(c, chunk):
        c, saved = _run_chunk_jit(system, stepper, controller, t0a, c, chunk, save_every,
                                  k_end)
        return c, jax.tree_util.tree_map(np.asarray, saved)

    def run_xla(c, windows, chunk, start, advance):
        saved, u_all, records = _run_windows(run_chunk, c, windows, chunk, save_every,
                                             advance)
        saved = {k: v[:windows - 1] for k, v in saved.items()}
        return prepended_points(start["q"], start["v"], start["gap"],
                                start["normal_velocity"], start["ke"], saved), u_all, records

    return run_xla, used


def _run_windows(run_chunk, carry, windows: int, chunk: int, save_every: int, advance):
    """Run every chunk (``advance(steps)`` after each); the saved windows (``windows`` rows
    each), the input and the records."""
    pieces = []
    for _ in range(math.ceil(windows / chunk)):
        carry, saved = run_chunk(carry, chunk)
        pieces.append(saved)
        if advance is not None:
            advance(chunk * save_every)
    saved = {k: _concat([p[k] for p in pieces], windows) for k in pieces[0] if k != "rec"}
    records = jax.tree_util.tree_map(lambda *xs: _concat(xs, windows),
                                     *[p["rec"] for p in pieces])
    u_all = saved.pop("u")
    return saved, u_all, records


def _concat(xs, n):
    if len(xs) == 1:  # one chunk: its arrays as they are (no copy; an XLA buffer is)
        a = np.asarray(xs[0])[:n]
        return a if a.flags.writeable else a.copy()
    return np.concatenate([np.asarray(x) for x in xs], axis=0)[:n]


class _Bar:
    def __init__(self, total):
        self._p = Progress(TextColumn("simulating"), BarColumn(),
                           TextColumn("{task.completed:,}/{task.total:,} steps"),
                           TimeRemainingColumn(), transient=False)
        self._p.start()
        self._task = self._p.add_task("sim", total=total)
        self._total, self._done = total, 0

    def advance(self, n):  # (the last window's frozen steps beyond the end not counted)
        self._done = min(self._done + n, self._total)
        self._p.update(self._task, completed=self._done)

    def close(self):
        self._p.update(self._task, completed=self._total)
        self._p.stop()


def _progress_bar(enabled: bool, total: int):
    return _Bar(total) if enabled else None


