"""Proposition 2 (weak stability) of RR-6739 checked on a sampled closed-loop run.

The four hypotheses (a)-(d) of Proposition 2 and its conclusion
``V(tau_0^k) <= delta(gamma, xi)`` are measured from the records ``V`` (the
Lyapunov function (21)) and ``mode`` of a closed-loop ``Trajectory``, its times
``t`` and its percussions ``impulses``. See ``docs/stability.md``.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._checks import ConfigError
from ..control import MODE
from ._basic import transition_end

#: Codes of the ``mode`` record.
MODE_PRE, MODE_POST, MODE_CONSTRAINED = MODE.PRE, MODE.POST, MODE.CONSTRAINED
_MODES = tuple(int(m) for m in MODE)

#: Default floor for (b), relative to max V (see ``weak_stability``).
V_FLOOR_REL = 1e-18


def _clean(value: Any) -> Any:
    """Plain JSON types: tuples to lists, NumPy scalars to Python, NaN/inf to None."""
    if isinstance(value, Mapping):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        f = float(value)
        return f if math.isfinite(f) else None
    return value


def _is_number(x: Any) -> bool:
    return (isinstance(x, numbers.Real) and not isinstance(x, (bool, np.bool_))
            and math.isfinite(float(x)))


class _Dict:
    def to_dict(self) -> dict:
        return _clean(dataclasses.asdict(self))


@dataclass(frozen=True)
class TransitionTimes(_Dict):
    """One transition I_k = [tau_0^k, t_f^k] found in the ``mode`` record.

    Times are None where the run ended first. ``impact`` is False when the
    transition left the pre-impact mode without a post-impact mode (then
    t_0 = t_inf = t_f is the first step after it).
    """

    k: int
    tau0: float
    t_impact: float | None
    t_inf: float | None
    t_f: float | None
    ended: bool
    impact: bool
    V_tau0: float
    V_inf: float | None


@dataclass(frozen=True)
class ConditionA(_Dict):
    """(a) every transition has a finite length t_f^k - tau_0^k."""

    lengths: tuple[float | None, ...]
    n_started: int
    n_ended: int
    max_length: float | None
    holds: bool


#: The smallest order p (the rise level falling as h^p) at which rises of V count as the
#: time-stepping's (a sampled loop with a held input: V's floor falls as h^2).
FLOOR_MIN_ORDER = 1.0


@dataclass(frozen=True)
class DiscretizationFloor(_Dict):
    """The level under which V stops decreasing, measured at two time steps.

    ``level`` (``level_refined``): the largest V at the end of a step on which V grew
    (outside the impact windows) in the run (in the run at the smaller step), at time
    ``t`` (``t_refined``); ``order`` = log(level / level_refined) / log(h / h_refined).
    ``accepted`` when ``order >= FLOOR_MIN_ORDER``: the rises fall with h, so they are
    the time-stepping's, and (b) is checked above ``level``. A jump of the design keeps
    its size when h is refined (order about 0) and is never put under the floor.
    """

    level: float | None
    level_refined: float | None
    t: float | None
    t_refined: float | None
    h: float
    h_refined: float
    order: float | None
    accepted: bool
    reason: str


@dataclass(frozen=True)
class ConditionB(_Dict):
    """(b) dV/dt <= -gamma V outside the impact accumulation phases [t_0^k, t_inf^k]."""

    gamma_hat: float | None
    worst_t: float | None
    worst_interval: tuple[float, float] | None
    worst_mode: int | None
    worst_mode_start: int | None
    frac_increasing: float | None
    n_checked: int
    n_impact_window: int
    n_below_floor: int
    v_floor: float
    gamma_theory: float | None
    theory_met: bool | None
    holds: bool
    floor: DiscretizationFloor | None = None
    """The discretization floor measured with ``weak_stability(..., refined=...)``
    (None without a refined run)."""


@dataclass(frozen=True)
class ConditionC(_Dict):
    """(c) V(tau_0^0) <= 1."""

    V_tau0: float | None
    tau0: float | None
    holds: bool


@dataclass(frozen=True)
class ConditionD(_Dict):
    """(d) V(t_inf^k) <= rho* V(tau_0^k) + xi for all k."""

    V_tau0: tuple[float, ...]
    V_inf: tuple[float, ...]
    t_inf: tuple[float, ...]
    rho_theorem: float | None
    xi_theorem: float | None
    rho_lp: float | None
    xi_lp: float | None
    holds: bool


@dataclass(frozen=True)
class WeakStability(_Dict):
    """The result of ``weak_stability``.

    ``delta`` = max_k exp(-gamma_hat (t_f^k - t_inf^k)) (rho* + xi) with the
    Theorem-2 pair (rho* = 1); ``delta_holds``: V(tau_0^k) <= delta for every
    k >= 1 (None when there is no k >= 1); ``R`` = sqrt(delta / rho_bar) when
    ``rho_bar`` was given.
    """

    a: ConditionA
    """Hypothesis (a): every transition has a finite length t_f^k - tau_0^k (``lengths``,
    s, ``n_started``, ``n_ended``, ``max_length``, ``holds``)."""
    b: ConditionB
    """Hypothesis (b): dV/dt <= -gamma V outside the impact accumulation phases
    [t_0^k, t_inf^k]; ``gamma_hat`` (1/s) is the smallest decay rate
    -d(log V)/dt measured over a step, with where it occurs (``worst_t``,
    ``worst_interval``, ``worst_mode``), ``holds`` when gamma_hat > 0."""
    c: ConditionC
    """Hypothesis (c): V(tau_0^0) <= 1 (``V_tau0``, ``tau0``, ``holds``)."""
    d: ConditionD
    """Hypothesis (d): V(t_inf^k) <= rho* V(tau_0^k) + xi, with the values per completed
    transition (``V_tau0``, ``V_inf``, ``t_inf``), the Theorem-2 pair (``rho_theorem`` = 1,
    ``xi_theorem`` = max_k (V(t_inf^k) - V(tau_0^k)), >= 0), the pair that minimises
    rho* + xi (``rho_lp``, ``xi_lp``); ``holds`` when some transition completed."""
    delta: float | None
    """delta(gamma, xi) = max_k exp(-gamma_hat (t_f^k - t_inf^k)) (rho* + xi), the bound
    Proposition 2 gives on V(tau_0^k), k >= 1 (None without a completed transition or
    without a checked step)."""
    delta_holds: bool | None
    """V(tau_0^k) <= delta for every k >= 1 (None when there is no k >= 1 or no delta)."""
    V_tau0_max_later: float | None
    """max over k >= 1 of V(tau_0^k) (None with fewer than two transitions)."""
    R: float | None
    """R = alpha^-1(delta) = sqrt(delta / rho_bar), the radius of practical weak stability
    of Proposition 2 with alpha(r) = rho_bar r^2, when ``rho_bar`` was given; else None."""
    verdict: str
    """One line: "Proposition 2 met (gamma = ..., xi = ...)" (with a note if delta does
    not hold), or "Proposition 2 not met: " and the hypotheses that fail."""
    transitions: tuple[TransitionTimes, ...]
    """The transitions I_k = [tau_0^k, t_f^k] found in the ``mode`` record, in order, with
    tau_0, t_0 (``t_impact``), t_inf and t_f (s) and V(tau_0^k), V(t_inf^k)."""
    checked_until: float | None = None
    """The time from which V is not finite (a failed run, checked up to there), s; None
    when the whole run was checked."""

    @property
    def delta_applicable(self) -> bool:
        """Whether Proposition 2's conclusion applies: a completed transition and
        gamma_hat > 0 (with gamma_hat <= 0 the bound delta does not exist)."""
        return self.delta is not None

    @property
    def holds(self) -> bool:
        """All four hypotheses of Proposition 2 hold on the run."""
        return self.a.holds and self.b.holds and self.c.holds and self.d.holds


# ---------------------------------------------------------------------------
# input


def _inputs(traj, impact_speed):
    for name in ("t", "impulses", "records"):
        if not hasattr(traj, name):
            raise ConfigError(f"weak_stability needs a trajectory with attribute {name!r}; "
                              f"got {type(traj).__name__} without it")
    rec = traj.records
    if not isinstance(rec, Mapping):
        raise ConfigError(f"traj.records must be a mapping name -> array; got {type(rec).__name__}")
    missing = [k for k in ("V", "mode") if k not in rec]
    if missing:
        raise ConfigError(f"traj.records lacks {', '.join(repr(m) for m in missing)} "
                          f"(a closed-loop run records 'V' and 'mode'); "
                          f"has {sorted(rec)}")
    try:
        t = np.asarray(traj.t, dtype=np.float64)
        v = np.asarray(rec["V"], dtype=np.float64)
        imp = np.asarray(traj.impulses, dtype=np.float64)
        mode_raw = np.asarray(rec["mode"])
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"t, impulses, records['V'] and records['mode'] must be numeric: "
                          f"{exc}") from exc
    if t.ndim != 1 or t.shape[0] < 2:
        raise ConfigError(f"traj.t must have shape (N+1,) with N >= 1; got shape {t.shape}")
    n1 = t.shape[0]
    if v.shape != (n1,):
        raise ConfigError(f"records['V'] must have shape ({n1},) like traj.t; got shape {v.shape}")
    if mode_raw.shape != (n1,):
        raise ConfigError(f"records['mode'] must have shape ({n1},) like traj.t; "
                          f"got shape {mode_raw.shape}")
    if imp.ndim != 2 or imp.shape[0] != n1:
        raise ConfigError(f"traj.impulses must have shape ({n1}, m); got shape {imp.shape}")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ConfigError("traj.t must be finite and strictly increasing")
    # A run that failed has a non-finite V (or impulse) from the failure on: the check
    # covers the run up to there, and the verdict names the time.
    bad = np.nonzero(~np.isfinite(v) | ~np.all(np.isfinite(imp), axis=1))[0]
    cut = None
    if bad.size:
        if bad[0] < 2:
            raise ConfigError(f"records['V'] must be finite; not at index {int(bad[0])} "
                              f"(t = {t[bad[0]]:.6g}): nothing to check")
        cut = float(t[bad[0]])
        n1 = int(bad[0])
        t, v, imp, mode_raw = t[:n1], v[:n1], imp[:n1], mode_raw[:n1]
    mode = mode_raw.astype(np.float64)
    if not np.all(np.isin(mode, _MODES)):
        odd = sorted({float(x) for x in mode[~np.isin(mode, _MODES)]})[:5]
        raise ConfigError(f"records['mode'] must take values in {list(_MODES)}; got {odd}")
    mode = mode.astype(np.int64)

    if impact_speed is None:
        hit = np.any(imp > 0, axis=1)
    else:
        if not (_is_number(impact_speed) and impact_speed >= 0):
            raise ConfigError(f"impact_speed must be a number >= 0 or None; got {impact_speed!r}")
        if getattr(traj, "normal_velocity", None) is None:
            raise ConfigError("impact_speed needs traj.normal_velocity (the gap velocities)")
        u = np.asarray(traj.normal_velocity, dtype=np.float64)
        if u.shape[1:] != imp.shape[1:] or u.shape[0] < n1:
            raise ConfigError(f"traj.normal_velocity must have shape {imp.shape} like "
                              f"traj.impulses; got shape {u.shape}")
        u = u[:n1]
        hit = np.zeros(n1, dtype=bool)
        hit[1:] = np.any((imp[1:] > 0) & (u[:-1] < -impact_speed), axis=1)
    return t, v, mode, hit, cut


# ---------------------------------------------------------------------------
# transitions


def _first(mask: np.ndarray, start: int) -> int | None:
    idx = np.nonzero(mask[start:])[0]
    return start + int(idx[0]) if idx.size else None


def _find_transitions(mode: np.ndarray, hit: np.ndarray) -> list[dict]:
    """Index form: start s, first impact i0, last impact ii, end f (None where absent)."""
    n1 = mode.shape[0]
    prev = np.r_[-1, mode[:-1]]
    # A transition starts on the first step of a run of PRE, or on a run of POST
    # not preceded by PRE (a PRE phase shorter than the saving interval).
    # A run of POST right after a constrained phase is a transition resumed (the contact
    # was lost after t_f, certified design): it continues the transition before it.
    starts = np.nonzero(((mode == MODE_PRE) & (prev != MODE_PRE))
                        | ((mode == MODE_POST) & (prev != MODE_PRE) & (prev != MODE_POST)
                           & (prev != MODE_CONSTRAINED)))[0]
    out = []
    for s in (int(x) for x in starts):
        impact = True
        if mode[s] == MODE_PRE:
            i0 = _first(mode != MODE_PRE, s)
            if i0 is not None and mode[i0] != MODE_POST:
                # Left PRE without an impact: a zero-length impact window at that step.
                out.append({"s": s, "i0": i0, "ii": i0, "f": i0, "impact": False})
                continue
        else:
            i0 = s
        if i0 is None:
            out.append({"s": s, "i0": None, "ii": None, "f": None, "impact": False})
            continue
        f = transition_end(mode, i0)  # past any resumption: t_f is the last one
        last = f if f is not None else n1 - 1
        hits = np.nonzero(hit[i0:last + 1])[0]
        ii = i0 + int(hits[-1]) if hits.size else i0
        out.append({"s": s, "i0": i0, "ii": ii, "f": f, "impact": impact})
    return out


# ---------------------------------------------------------------------------
# (d): the LP in (rho, xi)


def _lp_pair(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """min rho + xi subject to b_k <= rho a_k + xi, rho >= 0, xi >= 0 (a_k >= 0).

    xi*(rho) = max(0, max_k (b_k - rho a_k)) is convex and piecewise linear, so
    the optimum is at rho = 0 or at a breakpoint of xi*; all are evaluated
    (exactly, no solver tolerance). Among equal optima the smallest rho is kept.
    """
    cand = [0.0]
    pos = a > 0
    cand += list(b[pos] / a[pos])
    for i in range(a.size):
        for j in range(i + 1, a.size):
            if a[i] != a[j]:
                cand.append((b[i] - b[j]) / (a[i] - a[j]))
    cand = np.unique(np.array([c for c in cand if c >= 0 and math.isfinite(c)]))
    xi = np.maximum(0.0, np.max(b[None, :] - cand[:, None] * a[None, :], axis=1))
    obj = cand + xi
    best = int(np.nonzero(obj <= obj.min())[0][0])
    return float(cand[best]), float(xi[best])


# ---------------------------------------------------------------------------


def weak_stability(traj, *, v_floor: float | None = None, gamma_theory: float | None = None,
                   rho_bar: float | None = None, impact_speed: float | None = None,
                   refined=None) -> WeakStability:
    """Check the hypotheses (a)-(d) of Proposition 2 (RR-6739) on a closed-loop run.

    Args:
        traj: a ``Trajectory`` (or any object with ``t`` ``(N+1,)``, ``impulses``
            ``(N+1, m)`` and ``records`` holding ``V`` and ``mode``, both ``(N+1,)``).
        v_floor: steps where V is below it at either end are left out of (b). The
            default, 1e-18 max V, is where V is round-off: log(V_{j+1}/V_j) of two
            values at the noise level is noise, not a decay rate.
        gamma_theory: a theoretical rate to compare gamma_hat with (``b.theory_met``:
            gamma_hat >= gamma_theory to a relative 1e-9).
        rho_bar: min(lambda_min(M)/2, gamma1 gamma2) of Theorem 2's proof; gives
            ``R = sqrt(delta / rho_bar)``.
        impact_speed: None: a step of the post-impact phase with a positive impulse
            on any constraint is an impact (t_inf^k is the last one up to t_f^k).
            A number: it counts only when the gap velocity of that constraint at the
            step before was below -impact_speed (needs ``traj.normal_velocity``), so
            the persistent contact force that follows a plastic impact does not
            stretch [t_0^k, t_inf^k] to t_f^k.
        refined: the same run at a smaller time step (a ``Trajectory`` with ``h``, like
            ``traj``): the level where V stops decreasing is measured in both runs
            (``DiscretizationFloor``); when it falls with h at least as h^1, (b) is
            checked above it (``b.floor``), else as without it, and the floor is
            reported as refused.

    Returns:
        a ``WeakStability`` (``to_dict()`` for JSON, ``format_weak_stability`` to print).

    Raises:
        ConfigError: missing ``V``/``mode`` records, shapes that disagree, bad arguments.
    """
    t, v, mode, hit, cut = _inputs(traj, impact_speed)
    for name, val in (("v_floor", v_floor), ("gamma_theory", gamma_theory),
                      ("rho_bar", rho_bar)):
        if val is not None and not _is_number(val):
            raise ConfigError(f"{name} must be a finite number or None; got {val!r}")
    if v_floor is not None and v_floor < 0:
        raise ConfigError(f"v_floor must be >= 0; got {v_floor!r}")
    if rho_bar is not None and rho_bar <= 0:
        raise ConfigError(f"rho_bar must be > 0; got {rho_bar!r}")

    raw = _find_transitions(mode, hit)
    trans = _transition_times(raw, t, v)
    cond_a = _condition_a(trans)
    floor = None
    if refined is not None:
        floor = discretization_floor(traj, refined, impact_speed=impact_speed,
                                     v_floor=v_floor)
    cond_b = _condition_b(raw, t, v, mode, v_floor, gamma_theory, floor)
    cond_c = ConditionC(V_tau0=trans[0].V_tau0 if trans else None,
                        tau0=trans[0].tau0 if trans else None,
                        holds=bool(trans) and trans[0].V_tau0 <= 1.0)
    cond_d = _condition_d(trans)

    # Conclusion of Proposition 2.
    closed = [tr for tr in trans if tr.ended]
    gamma_hat = cond_b.gamma_hat
    delta = delta_holds = later_max = R = None
    # The conclusion needs the decay of (b): with gamma_hat <= 0 there is no delta (the
    # exponential would grow), and delta and R are "not applicable", not a number.
    if closed and gamma_hat is not None and gamma_hat > 0:
        decay = max(math.exp(-gamma_hat * (tr.t_f - tr.t_inf)) for tr in closed)
        delta = decay * (cond_d.rho_theorem + cond_d.xi_theorem)
    if len(trans) > 1:
        later_max = max(tr.V_tau0 for tr in trans[1:])
        if delta is not None:
            delta_holds = later_max <= delta
    if delta is not None and rho_bar is not None:
        R = math.sqrt(delta / rho_bar)

    verdict = _verdict(cond_a, cond_b, cond_c, cond_d, delta, delta_holds)
    if cut is not None:
        verdict += f" (V is not finite from t = {cut:.6g} s on: checked up to there)"
    return WeakStability(a=cond_a, b=cond_b, c=cond_c, d=cond_d, delta=delta,
                         delta_holds=delta_holds, V_tau0_max_later=later_max, R=R,
                         verdict=verdict, transitions=tuple(trans), checked_until=cut)


def _transition_times(raw, t, v) -> list[TransitionTimes]:
    """The switching instants and V values of each transition found by
    ``_find_transitions``."""
    n1 = t.shape[0]
    trans = []
    for k, r in enumerate(raw):
        s, i0, ii, f = r["s"], r["i0"], r["ii"], r["f"]
        v_inf = None if ii is None else float(v[min(ii + 1, n1 - 1)])
        trans.append(TransitionTimes(
            k=k, tau0=float(t[s]),
            t_impact=None if i0 is None else float(t[i0]),
            t_inf=None if ii is None else float(t[ii]),
            t_f=None if f is None else float(t[f]),
            ended=f is not None, impact=r["impact"],
            V_tau0=float(v[max(s - 1, 0)]), V_inf=v_inf))
    return trans


def _condition_a(trans) -> ConditionA:
    """(a): every transition finite (its length t_f - tau_0)."""
    lengths = tuple(None if tr.t_f is None else tr.t_f - tr.tau0 for tr in trans)
    done = [x for x in lengths if x is not None]
    return ConditionA(lengths=lengths, n_started=len(trans), n_ended=len(done),
                      max_length=max(done) if done else None, holds=len(done) == len(trans))


def _impact_window_steps(raw, n_steps: int) -> np.ndarray:
    """Steps j = [t_j, t_{j+1}] that touch an impact window [t_0^k, t_inf^k]."""
    in_window = np.zeros(n_steps, dtype=bool)
    for r in raw:
        if r["i0"] is not None:
            in_window[max(r["i0"] - 1, 0):r["ii"] + 1] = True
    return in_window


def _rise_level(traj, impact_speed, v_floor):
    """(the largest V at the end of a step on which V grew outside the impact windows
    and above the round-off floor, its time); (None, None) when V never grows."""
    t, v, mode, hit, _ = _inputs(traj, impact_speed)
    raw = _find_transitions(mode, hit)
    in_window = _impact_window_steps(raw, t.shape[0] - 1)
    floor = V_FLOOR_REL * float(np.max(v)) if v_floor is None else float(v_floor)
    above = (v >= floor) & (v > 0)
    rising = ~in_window & above[:-1] & above[1:] & (v[1:] > v[:-1])
    if not rising.any():
        return None, None
    j = np.nonzero(rising)[0]
    k = int(j[np.argmax(v[j + 1])])
    return float(v[k + 1]), float(t[k + 1])


def _step_of(traj, name):
    h = getattr(traj, "h", None)
    if not _is_number(h) or h <= 0:
        raise ConfigError(f"{name} needs its time step: a trajectory with a number h > 0; "
                          f"got h = {h!r}")
    return float(h) * int(getattr(traj, "save_every", 1) or 1)


def discretization_floor(traj, refined, *, impact_speed: float | None = None,
                         v_floor: float | None = None) -> DiscretizationFloor:
    """The level where V stops decreasing in ``traj`` and in ``refined`` (the same run at
    a smaller step), and the order at which it falls with h (see
    ``DiscretizationFloor``)."""
    h, hr = _step_of(traj, "traj"), _step_of(refined, "refined")
    if not hr < h:
        raise ConfigError(f"refined must have a smaller step than traj: h = {h:g} s and "
                          f"refined h = {hr:g} s")
    lv, tv = _rise_level(traj, impact_speed, v_floor)
    lr, tr = _rise_level(refined, impact_speed, v_floor)
    order = None
    if lv is None:
        accepted, reason = True, "V never grows outside the impact windows"
        lv = 0.0
    elif lr is None:
        accepted, reason = True, "V never grows in the refined run"
        order = math.inf
    else:
        order = math.log(lv / lr) / math.log(h / hr)
        accepted = order >= FLOOR_MIN_ORDER
        reason = (f"the rises fall as h^{order:.2g}" if accepted else
                  f"the rises do not fall with h (order {order:.2g} < {FLOOR_MIN_ORDER:g}: "
                  f"V = {lv:.3g} at t = {tv:.6g} s, {lr:.3g} at t = {tr:.6g} s refined)")
    return DiscretizationFloor(level=lv, level_refined=lr, t=tv, t_refined=tr, h=h,
                               h_refined=hr, order=order, accepted=accepted, reason=reason)


def _condition_b(raw, t, v, mode, v_floor, gamma_theory, disc=None) -> ConditionB:
    """(b): the largest gamma with dV/dt <= -gamma V on the steps outside the impact
    windows [t_0^k, t_inf^k] (step j is [t_j, t_{j+1}]; it is out when it touches a
    window) and above the floor of V (round-off, or the measured discretization floor
    ``disc`` when it was accepted)."""
    n_steps = t.shape[0] - 1
    in_window = _impact_window_steps(raw, n_steps)
    floor = V_FLOOR_REL * float(np.max(v)) if v_floor is None else float(v_floor)
    if disc is not None and disc.accepted and disc.level is not None:
        floor = max(floor, disc.level * (1.0 + 1e-12))
    above = (v >= floor) & (v > 0)
    ok_floor = above[:-1] & above[1:]
    checked = ~in_window & ok_floor
    n_checked = int(np.count_nonzero(checked))
    gamma_hat = worst_t = worst_int = worst_mode = worst_mode0 = frac = theory_met = None
    if n_checked:
        j_idx = np.nonzero(checked)[0]
        rates = -(np.log(v[j_idx + 1]) - np.log(v[j_idx])) / (t[j_idx + 1] - t[j_idx])
        w = int(np.argmin(rates))
        j = int(j_idx[w])
        gamma_hat = float(rates[w])
        worst_t, worst_int = float(t[j + 1]), (float(t[j]), float(t[j + 1]))
        worst_mode, worst_mode0 = int(mode[j + 1]), int(mode[j])
        frac = float(np.count_nonzero(v[j_idx + 1] > v[j_idx])) / n_checked
        if gamma_theory is not None:
            theory_met = bool(gamma_hat >= gamma_theory * (1 - 1e-9) if gamma_theory > 0
                              else gamma_hat >= gamma_theory)
    return ConditionB(
        gamma_hat=gamma_hat, worst_t=worst_t, worst_interval=worst_int, worst_mode=worst_mode,
        worst_mode_start=worst_mode0, frac_increasing=frac, n_checked=n_checked,
        n_impact_window=int(np.count_nonzero(in_window)),
        n_below_floor=int(np.count_nonzero(~in_window & ~ok_floor)), v_floor=floor,
        gamma_theory=None if gamma_theory is None else float(gamma_theory),
        theory_met=theory_met, holds=gamma_hat is not None and gamma_hat > 0, floor=disc)


def _condition_d(trans) -> ConditionD:
    """(d): rho* and xi with V(t_inf^k) <= rho* V(tau_0^k) + xi over the transitions whose
    impact window closed (Theorem 2's rho* = 1 and the smallest rho* + xi of an LP)."""
    closed = [tr for tr in trans if tr.ended]
    a_k = np.array([tr.V_tau0 for tr in closed])
    b_k = np.array([tr.V_inf for tr in closed])
    if closed:
        xi_thm = float(max(0.0, float(np.max(b_k - a_k))))
        rho_lp, xi_lp = _lp_pair(a_k, b_k)
        rho_thm = 1.0
    else:
        xi_thm = rho_lp = xi_lp = rho_thm = None
    return ConditionD(V_tau0=tuple(a_k.tolist()), V_inf=tuple(b_k.tolist()),
                      t_inf=tuple(tr.t_inf for tr in closed), rho_theorem=rho_thm,
                      xi_theorem=xi_thm, rho_lp=rho_lp, xi_lp=xi_lp, holds=bool(closed))


def _verdict(a, b, c, d, delta, delta_holds) -> str:
    failed = []
    if not a.holds:
        failed.append(f"(a) {a.n_started - a.n_ended} of {a.n_started} transitions unfinished")
    if not b.holds:
        failed.append("(b) no step to check" if b.gamma_hat is None else
                      f"(b) V grows at t = {b.worst_t:.6g} (mode {b.worst_mode})"
                      + ("" if b.floor is None or b.floor.accepted else
                         f"; the floor was refused: {b.floor.reason}"))
    if not c.holds:
        failed.append("(c) no transition" if c.V_tau0 is None else
                      f"(c) V(tau_0^0) = {c.V_tau0:.3g} > 1")
    if not d.holds:
        failed.append("(d) no completed transition")
    if failed:
        return "Proposition 2 not met: " + "; ".join(failed)
    text = f"Proposition 2 met (gamma = {b.gamma_hat:.4g}, xi = {d.xi_theorem:.4g})"
    if delta_holds is False:
        text += f"; but V(tau_0^k) > delta = {delta:.4g} for some k >= 1"
    return text


def _g(x: Any, fmt: str = ".4g") -> str:
    return "-" if x is None else format(x, fmt)


def format_weak_stability(result: WeakStability) -> str:
    """A few human-readable lines (for a command line)."""
    a, b, c, d = result.a, result.b, result.c, result.d

    def mark(ok):
        return "ok  " if ok else "FAIL"

    lines = [
        f"(a) {mark(a.holds)} {a.n_ended}/{a.n_started} transitions ended, "
        f"longest t_f - tau_0 = {_g(a.max_length)} s",
        f"(b) {mark(b.holds)} gamma_hat = {_g(b.gamma_hat)} 1/s over {b.n_checked} steps "
        f"(worst at t = {_g(b.worst_t, '.6g')} s, mode {_g(b.worst_mode, 'd')}; "
        f"{_g(None if b.frac_increasing is None else 100 * b.frac_increasing, '.3g')}% "
        f"with dV > 0)"
        + ("" if b.gamma_theory is None else
           f"; theory {_g(b.gamma_theory)} {'met' if b.theory_met else 'not met'}"),
        *([] if b.floor is None else [
            f"    floor of V measured at h = {b.floor.h:g} s and {b.floor.h_refined:g} s: "
            f"{_g(b.floor.level)} and {_g(b.floor.level_refined)}, "
            + (f"{b.floor.reason}: (b) checked above it" if b.floor.accepted else
               f"refused, {b.floor.reason}")]),
        f"(c) {mark(c.holds)} V(tau_0^0) = {_g(c.V_tau0)}",
        f"(d) {mark(d.holds)} rho* = 1: xi = {_g(d.xi_theorem)}; "
        f"min rho*+xi: rho* = {_g(d.rho_lp)}, xi = {_g(d.xi_lp)}",
        ("delta = not applicable (it needs gamma_hat > 0 and a completed transition)"
         if result.delta is None else f"delta = {_g(result.delta)}")
        + f", max V(tau_0^k>=1) = {_g(result.V_tau0_max_later)}"
        + ("" if result.delta_holds is None else
           f" ({'within' if result.delta_holds else 'ABOVE'} delta)")
        + ("" if result.R is None else f", R = {_g(result.R)}")
        + (", R = not applicable" if result.delta is None else ""),
        result.verdict,
    ]
    return "\n".join(lines)
