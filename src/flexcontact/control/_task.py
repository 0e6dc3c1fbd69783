"""A task of the form (5): the unconstrained desired motion and the sequence of
constraint sets the motion goes through, flattened into a static phase program.

A task is q_nc(t) (the desired motion in task coordinates, any JAX function of
time) and a cycle of events, each adding constraints (``Reach``: an impacting
transition I_k, then a constrained phase) or removing them (``Leave``: the
detachment of Section 6, the released coordinates on a (34) polynomial). The
cycle repeats. The report's Section 8 task, B = {}, {1}, {1, 2}, {2}, is

    Task(q_nc, [Reach([0]), Reach([1], earliest=0.5), Leave([0], when="now",
         duration="cycle_end"), Leave([1], when="cycle_end", duration=0.5)], period=10)

Phases of the flattened program (``MODE``): FREE (no active constraint), PRE (a
transition before its first impact), POST (after it), CONSTRAINED, RELEASE (some
coordinates on their take-off polynomial, the others constrained or free).
"""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Callable, Sequence
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._checks import ConfigError, check_positive
from .._modes import MODE


class EXIT(enum.IntEnum):
    """How a phase ends (the start rule of the next event, or the phase's own end)."""

    NEVER = 0
    """The phase never ends (the last phase of a task whose events end on a constrained
    set)."""
    APPROACH = 1
    """(25): every constraint of the exit set has q_nc,i <= ``Gains.nu1`` (in the units of
    F) and q_nc,i' < 0 (the path approaching the surface), after ``exit_arg`` s of the
    phase (``Reach.earliest``); this instant is tau_0^k."""
    TIME = 2
    """At ``exit_arg`` s into the cycle: t >= k P + ``exit_arg`` with k P the last
    multiple of the period P = ``Task.period`` at the phase's start (without a period,
    t >= ``exit_arg``)."""
    REENTRY = 3
    """The path re-enters the domain of the constraints to release: q_nc,i >= 0 and
    q_nc,i' > 0 on the exit set, after ``exit_arg`` s of the phase (``Leave.when =
    "reentry"``)."""
    NOW = 4
    """At once, after a dwell of ``exit_arg`` s in the phase (``when="now"``)."""
    CYCLE_END = 5
    """At the end of the current cycle (its start + ``Task.period``)."""
    FIRST_IMPACT = 6
    """PRE -> POST: the first positive impulse on a constraint being reached (t_0^k)."""
    PERSIST = 7
    """POST -> CONSTRAINED: ``Gains.persist_steps`` consecutive steps of positive contact
    force on the whole set (t_f^k, the end of the transition I_k)."""
    RELEASED = 8
    """RELEASE -> next: the take-off polynomial (34) has ended (t >= t_d^k + epsilon)."""


@dataclasses.dataclass(frozen=True)
class Reach:
    """Add the task constraints ``constraints`` (0-based indices into the task's constraints).

    when: "approach" (the report's (25), default), "now" (as soon as the phase before has
        reached its end of transition t_f, after ``earliest`` s: the constrained phase
        before is skipped) or a time within the cycle (s).
    duration: tau_1 - tau_0 of this transition's signal (22) (s); None: the gains'
        ``cubic_time``. With ``when="now"`` and a long duration, the new surface is
        aimed at from the phase before (the authors' corner: the desired x driven beyond
        the wall over P/5 from the floor's t_f on).
    earliest: the rule is not checked before this many seconds in the current phase.
    """

    constraints: Sequence[int]
    """0-based indices into the task's constraints (``TaskCoordinates.constraints``, the
    first m task coordinates) to add to the active set; a tuple of int after
    construction."""
    when: str | float = "approach"
    """What starts the transition: ``"approach"`` ((25), ``EXIT.APPROACH``), ``"now"``
    (``EXIT.NOW``) or a time within the cycle, s (``EXIT.TIME``)."""
    earliest: float = 0.0
    """Minimum time in the phase before the start rule is checked, s."""
    duration: float | None = None
    """tau_1^k - tau_0^k of this transition's signal (22), s; None: ``Gains.cubic_time``."""

    def __post_init__(self):
        object.__setattr__(self, "constraints", _index_tuple(self.constraints))


@dataclasses.dataclass(frozen=True)
class Leave:
    """Release the task constraints ``constraints`` (Section 6).

    when: "reentry" (the path re-enters their domain, default), "now" (as soon as the
        phase before has begun, after ``earliest`` s), "cycle_end", or a time in the cycle.
    duration: length epsilon of the (34) polynomial (s), or "cycle_end" (until the end
        of the cycle). The desired force on constraints released "cycle_end" decreases
        linearly to zero over the phase before (the first line of (33) with C1 > 0).
    """

    constraints: Sequence[int]
    """0-based indices into the task's constraints to release (all active when the event
    starts); a tuple of int after construction."""
    when: str | float = "reentry"
    """What starts the release (t_d^k): ``"reentry"`` (``EXIT.REENTRY``), ``"now"``
    (``EXIT.NOW``), ``"cycle_end"`` (``EXIT.CYCLE_END``) or a time in the cycle, s
    (``EXIT.TIME``)."""
    duration: float | str = 0.5
    """Length epsilon of the take-off polynomial (34), s, or ``"cycle_end"`` (until the end
    of the cycle)."""
    earliest: float = 0.0
    """Minimum time in the phase before the start rule is checked, s."""

    def __post_init__(self):
        object.__setattr__(self, "constraints", _index_tuple(self.constraints))


def _index_tuple(idx) -> tuple[int, ...]:
    try:
        return tuple(int(i) for i in np.atleast_1d(np.asarray(idx)))
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"constraints = {idx!r}: expected a list of 0-based indices") from exc


@dataclasses.dataclass(frozen=True)
class Phase:
    """One phase of a task's flattened program (``Task.program``): its mode, its sets and
    how it ends.

    The masks are tuples of n bools over the task coordinates (the first m are the task
    constraints; the complementary coordinates are always False). The switching
    controller stores the program as static tables, indexed by the ``phase`` record.
    """

    mode: MODE
    """The kind of phase (``MODE``)."""
    active: tuple[bool, ...]
    """B_k of the phase, the constraints under force control, ``(n,)`` bools: in PRE the
    set before the transition, from POST on the set with the new constraints, in RELEASE
    the constraints that stay."""
    new: tuple[bool, ...]
    """The constraints being reached in this transition (PRE/POST), ``(n,)`` bools."""
    released: tuple[bool, ...]
    """The constraints on their take-off polynomial (34) (RELEASE), ``(n,)`` bools."""
    exit: EXIT
    """The rule that ends the phase (``EXIT``)."""
    exit_arg: float
    """The rule's argument: a minimum dwell in the phase (APPROACH, REENTRY, NOW) or a time
    within the cycle (TIME), s; 0 otherwise."""
    exit_set: tuple[bool, ...]
    """The constraints the exit rule looks at (the next event's, or the phase's own set),
    ``(n,)`` bools."""
    next: int
    """Index of the phase that follows in the program."""
    release_duration: float
    """For RELEASE: epsilon of (34), s, or -1 for "until the cycle end"; 0 otherwise."""
    ramp: tuple[bool, ...]
    """Constraints whose desired force decreases linearly to zero over the phase (those
    released at the cycle end: the C1 term of (33)), ``(n,)`` bools."""
    label: str
    """A readable description ("constrained on {floor}", ...)."""
    transition_time: float = -1.0
    """For PRE: tau_1^k - tau_0^k of (22), s (``Reach.duration``), or -1 for
    ``Gains.cubic_time``."""


class Task(eqx.Module):
    """The desired motion and its constraint events (see the module docstring).

    Args:
        q_nc: t -> (n,) desired motion in task coordinates (a JAX function of time; an
            ``equinox.Module`` whose parameters are arrays keeps parameter changes from
            recompiling).
        events: a cycle of ``Reach`` / ``Leave`` events; the first must be a ``Reach``.
        period: length of one cycle (s), needed for "cycle_end" and times in the cycle;
            None: the events happen once (no repetition).
        names: names of the task constraints (for labels), optional.
        stall_time: how long a transition may take from tau_0 to its constrained phase
            (s, > 0) before the run is flagged ``STEP_STATUS.TRANSITION_STALLED``; None:
            half the period, or 10 s for a task without one.
    """

    q_nc: Any
    """The desired unconstrained motion, t (s) -> ``(n,)`` in task coordinates (the
    q^nc(t) of Section 4.3; the first m entries are the constraint coordinates, in the
    units of F, or of the scaled coordinates when ``TaskCoordinates.scale`` is not 1)."""
    events: tuple = eqx.field(static=True)
    """The cycle of ``Reach`` / ``Leave`` events, in order (static)."""
    period: jax.Array | None
    """Length of one cycle, s (a float64 scalar), or None (the events happen once)."""
    names: tuple | None = eqx.field(static=True)
    """Names of the task constraints (for phase labels), or None (static)."""
    stall_time: jax.Array
    """The longest a transition may take, tau_0 to t_f, before it counts as stalled, s."""

    @property
    def periodic(self) -> bool:
        """Whether the task repeats (``period`` is not None)."""
        return self.period is not None

    def __init__(self, q_nc: Callable, events: Sequence[Reach | Leave], period: float | None = None,
                 names: Sequence[str] | None = None, stall_time: float | None = None):
        if not callable(q_nc):
            raise ConfigError(f"q_nc must be a function of time; got {q_nc!r}")
        events = list(events)
        if not events:
            raise ConfigError("events: a task needs at least one Reach event; got none")
        for i, ev in enumerate(events):
            if not isinstance(ev, (Reach, Leave)):
                raise ConfigError(f"events[{i}] must be Reach or Leave; got {ev!r}")
        if not isinstance(events[0], Reach):
            raise ConfigError("events[0] must be a Reach (a task starts in free motion)")
        if period is not None:
            try:
                pf = float(period)
            except (TypeError, ValueError) as exc:
                raise ConfigError(f"period = {period!r}: expected a number > 0 (s)") from exc
            if not np.isfinite(pf) or pf <= 0:
                raise ConfigError(f"period = {period!r}: expected a finite number > 0 (s)")
            period = jnp.asarray(pf, jnp.float64)
        if stall_time is None:
            stall_time = 0.5 * float(period) if period is not None else 10.0
        else:
            check_positive("stall_time", stall_time)
        self.stall_time = jnp.asarray(float(stall_time), jnp.float64)
        self.q_nc = q_nc
        self.events = tuple(events)
        self.period = period
        self.names = None if names is None else tuple(str(s) for s in names)

    # ----- the flattened phase program ------------------------------------------------
    def _check_events(self, m: int) -> None:
        """Each event's constraints, ``when`` and ``duration`` (``ConfigError`` naming the
        event and the field)."""
        for k, ev in enumerate(self.events):
            idx = [int(i) for i in ev.constraints]
            if not idx:
                raise ConfigError(f"events[{k}].constraints is empty")
            for i in idx:
                if not 0 <= i < m:
                    raise ConfigError(f"events[{k}].constraints: index {i} is not a task "
                                      f"constraint (0 <= index < {m})")
            when = ev.when
            if isinstance(when, str):
                allowed = ("approach", "now") if isinstance(ev, Reach) else (
                    "reentry", "now", "cycle_end")
                if when not in allowed:
                    raise ConfigError(f"events[{k}].when = {when!r}: expected one of "
                                      f"{', '.join(allowed)} or a time in the cycle (s)")
            if (when == "cycle_end" or not isinstance(when, str)) and not self.periodic:
                raise ConfigError(f"events[{k}].when = {when!r} needs the task's period")
            if isinstance(ev, Reach) and ev.duration is not None:
                d = ev.duration
                if isinstance(d, (str, bool)) or not np.isfinite(float(d)) or float(d) <= 0:
                    raise ConfigError(f"events[{k}].duration = {d!r}: expected a time > 0 (s) "
                                      "or None (the gains' cubic_time)")
            if isinstance(ev, Leave):
                d = ev.duration
                if d == "cycle_end":
                    if not self.periodic:
                        raise ConfigError(f"events[{k}].duration = 'cycle_end' needs a period")
                elif isinstance(d, str) or not np.isfinite(float(d)) or float(d) <= 0:
                    raise ConfigError(f"events[{k}].duration = {d!r}: expected a time > 0 (s) "
                                      "or 'cycle_end'")

    def _exit_rule(self, k: int, n: int):
        """(EXIT, arg, set) that starts event k."""
        zeros = (False,) * n
        if k >= len(self.events):
            return EXIT.NEVER, 0.0, zeros
        ev = self.events[k]
        s = _mask(ev.constraints, n)
        if ev.when == "approach":
            return EXIT.APPROACH, float(ev.earliest), s
        if ev.when == "reentry":
            return EXIT.REENTRY, float(ev.earliest), s
        if ev.when == "now":
            return EXIT.NOW, float(ev.earliest), s
        if ev.when == "cycle_end":
            return EXIT.CYCLE_END, 0.0, s
        return EXIT.TIME, float(ev.when), s

    def _ramp_for(self, k: int, n: int):
        """The constraints whose desired force ramps to zero before event k (a Leave at the
        cycle's end), as a mask of n."""
        if k < len(self.events) and isinstance(self.events[k], Leave) and \
                self.events[k].when == "cycle_end":
            return _mask(self.events[k].constraints, n)
        return (False,) * n

    def program(self, n: int, m: int, names: Sequence[str] | None = None) -> list[Phase]:
        """The phases of one cycle, in order; phase 0 is free motion."""
        names = tuple(names or self.names or (f"F{i + 1}" for i in range(m)))
        zeros = (False,) * n

        def label(s):
            return "{" + ", ".join(names[i] for i in range(m) if s[i]) + "}"

        self._check_events(m)
        exit_rule = lambda k: self._exit_rule(k, n)  # noqa: E731
        ramp_for = lambda k: self._ramp_for(k, n)  # noqa: E731

        phases: list[Phase] = []
        starts: list[int] = []  # phase index at which event k's trigger is checked
        current = zeros
        ex, arg, es = exit_rule(0)
        phases.append(Phase(MODE.FREE, zeros, zeros, zeros, ex, arg, es, 1, 0.0, zeros,
                            "free motion"))
        for k, ev in enumerate(self.events):
            s = _mask(ev.constraints, n)
            starts.append(len(phases) - 1)
            nxt_ex, nxt_arg, nxt_set = exit_rule(k + 1)
            if isinstance(ev, Reach):
                both = tuple(a or b for a, b in zip(current, s, strict=True))
                new = tuple(b and not a for a, b in zip(current, s, strict=True))
                if not any(new):
                    raise ConfigError(f"events[{k}]: Reach of constraints already active")
                base = len(phases)
                tt = -1.0 if ev.duration is None else float(ev.duration)
                phases.append(Phase(MODE.PRE, current, new, zeros, EXIT.FIRST_IMPACT, 0.0,
                                    new, base + 1, 0.0, zeros,
                                    f"transition to {label(both)}, before its first impact",
                                    transition_time=tt))
                phases.append(Phase(MODE.POST, both, new, zeros, EXIT.PERSIST, 0.0, both,
                                    base + 2, 0.0, zeros,
                                    f"transition to {label(both)}, after its first impact"))
                phases.append(Phase(MODE.CONSTRAINED, both, zeros, zeros, nxt_ex, nxt_arg,
                                    nxt_set, base + 3, 0.0, ramp_for(k + 1),
                                    f"constrained on {label(both)}"))
                current = both
            else:
                if not all(current[i] for i in range(n) if s[i]):
                    raise ConfigError(f"events[{k}]: Leave of constraints that are not active")
                rest = tuple(a and not b for a, b in zip(current, s, strict=True))
                dur = -1.0 if ev.duration == "cycle_end" else float(ev.duration)
                base = len(phases)
                phases.append(Phase(MODE.RELEASE, rest, zeros, s, EXIT.RELEASED, 0.0, s,
                                    base + 1, dur, ramp_for(k + 1),
                                    f"leaving {label(s)}" + (f", on {label(rest)}"
                                                             if any(rest) else "")))
                if any(rest):
                    phases.append(Phase(MODE.CONSTRAINED, rest, zeros, zeros, nxt_ex, nxt_arg,
                                        nxt_set, base + 2, 0.0, ramp_for(k + 1),
                                        f"constrained on {label(rest)}"))
                elif k + 1 < len(self.events):
                    phases.append(Phase(MODE.FREE, zeros, zeros, zeros, nxt_ex, nxt_arg,
                                        nxt_set, base + 2, 0.0, zeros, "free motion"))
                current = rest
        # Close the cycle: after the last event's phases, back to phase 0 when the task
        # ends free; a task that ends constrained stays there.
        last = phases[-1]
        if any(current):
            phases[-1] = dataclasses.replace(last, exit=EXIT.NEVER, next=len(phases) - 1)
        else:
            phases[-1] = dataclasses.replace(last, next=0)
        return _drop_empty_phases(phases)


def _mask(idx, n: int) -> tuple:
    """The n-mask with True at the indices ``idx``."""
    out = [False] * n
    for i in idx:
        out[i] = True
    return tuple(out)


def _drop_empty_phases(phases: list[Phase]) -> list[Phase]:
    """Remove the constrained phases that have zero length by construction: one left "now"
    (no dwell), and one after a release that lasts to the cycle end whose own exit is the
    cycle end. The phase before goes straight to the one after."""
    def empty(k):
        ph = phases[k]
        if ph.mode != MODE.CONSTRAINED or k == 0:
            return False
        if ph.exit == EXIT.NOW and ph.exit_arg == 0.0:
            return True
        prev = phases[k - 1]
        return (ph.exit == EXIT.CYCLE_END and prev.mode == MODE.RELEASE
                and prev.release_duration < 0 and prev.next == k)

    drop = [k for k in range(len(phases)) if empty(k)]
    if not drop:
        return phases
    target = {k: phases[k].next for k in drop}

    def resolve(k):
        while k in target:
            k = target[k]
        return k

    keep = [k for k in range(len(phases)) if k not in target]
    index = {k: i for i, k in enumerate(keep)}
    return [dataclasses.replace(phases[k], next=index[resolve(phases[k].next)]) for k in keep]
