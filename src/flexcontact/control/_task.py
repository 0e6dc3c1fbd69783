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

from .._checks import ConfigError


class MODE(enum.IntEnum):
    FREE = 0
    PRE = 1
    POST = 2
    CONSTRAINED = 3
    RELEASE = 4


MODE_LABELS = {
    MODE.FREE: "free motion",
    MODE.PRE: "transition, before its first impact",
    MODE.POST: "transition, after its first impact",
    MODE.CONSTRAINED: "constrained",
    MODE.RELEASE: "release (detached coordinates on their take-off polynomial)",
}


class EXIT(enum.IntEnum):
    """How a phase ends (the start rule of the next event, or the phase's own end)."""

    NEVER = 0
    APPROACH = 1      # (25): the path comes within nu1 of the new surfaces, approaching
    TIME = 2          # at a given time within the cycle (t - cycle start >= arg)
    REENTRY = 3       # the path re-enters the domain of the released constraints
    NOW = 4           # at once (arg: minimum dwell, s)
    CYCLE_END = 5     # at the end of the cycle (cycle start + period)
    FIRST_IMPACT = 6  # PRE -> POST
    PERSIST = 7       # POST -> CONSTRAINED (t_f: persistent contact)
    RELEASED = 8      # RELEASE -> next (the polynomial has ended)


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
    when: str | float = "approach"
    earliest: float = 0.0
    duration: float | None = None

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
    when: str | float = "reentry"
    duration: float | str = 0.5
    earliest: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "constraints", _index_tuple(self.constraints))


def _index_tuple(idx) -> tuple[int, ...]:
    try:
        return tuple(int(i) for i in np.atleast_1d(np.asarray(idx)))
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"constraints = {idx!r}: expected a list of 0-based indices") from exc


@dataclasses.dataclass(frozen=True)
class Phase:
    mode: MODE
    active: tuple[bool, ...]      # B of the phase (task coordinates under force control)
    new: tuple[bool, ...]         # coordinates being reached (PRE/POST)
    released: tuple[bool, ...]    # coordinates on their release polynomial (RELEASE)
    exit: EXIT
    exit_arg: float
    exit_set: tuple[bool, ...]    # coordinates the exit rule looks at
    next: int
    release_duration: float       # for RELEASE: epsilon (s), or -1 for "until the cycle end"
    ramp: tuple[bool, ...]        # force decreasing to zero at the cycle end
    label: str
    transition_time: float = -1.0  # for PRE: tau_1 - tau_0 (s), or -1 for the gains' value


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
    """

    q_nc: Any
    events: tuple = eqx.field(static=True)
    period: jax.Array | None
    names: tuple | None = eqx.field(static=True)

    @property
    def periodic(self) -> bool:
        return self.period is not None

    def __init__(self, q_nc: Callable, events: Sequence[Reach | Leave], period: float | None = None,
                 names: Sequence[str] | None = None):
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
        self.q_nc = q_nc
        self.events = tuple(events)
        self.period = period
        self.names = None if names is None else tuple(str(s) for s in names)

    # ----- the flattened phase program ------------------------------------------------
    def program(self, n: int, m: int, names: Sequence[str] | None = None) -> list[Phase]:
        """The phases of one cycle, in order; phase 0 is free motion."""
        names = tuple(names or self.names or (f"F{i + 1}" for i in range(m)))
        zeros = (False,) * n

        def mask(idx):
            out = [False] * n
            for i in idx:
                out[i] = True
            return tuple(out)

        def label(s):
            return "{" + ", ".join(names[i] for i in range(m) if s[i]) + "}"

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

        def exit_rule(k):
            """(EXIT, arg, set) that starts event k."""
            if k >= len(self.events):
                return EXIT.NEVER, 0.0, zeros
            ev = self.events[k]
            s = mask(ev.constraints)
            if ev.when == "approach":
                return EXIT.APPROACH, float(ev.earliest), s
            if ev.when == "reentry":
                return EXIT.REENTRY, float(ev.earliest), s
            if ev.when == "now":
                return EXIT.NOW, float(ev.earliest), s
            if ev.when == "cycle_end":
                return EXIT.CYCLE_END, 0.0, s
            return EXIT.TIME, float(ev.when), s

        def ramp_for(k):
            if k < len(self.events) and isinstance(self.events[k], Leave) and \
                    self.events[k].when == "cycle_end":
                return mask(self.events[k].constraints)
            return zeros

        phases: list[Phase] = []
        starts: list[int] = []  # phase index at which event k's trigger is checked
        current = zeros
        ex, arg, es = exit_rule(0)
        phases.append(Phase(MODE.FREE, zeros, zeros, zeros, ex, arg, es, 1, 0.0, zeros,
                            "free motion"))
        for k, ev in enumerate(self.events):
            s = mask(ev.constraints)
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
