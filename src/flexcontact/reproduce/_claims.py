"""Claims of Section 8 as data, checked on the trajectories: measured vs expected, and a
verdict.

A ``Claim`` holds the claim in words, the numbers it is checked against (``expected``:
the report's values, and the check's factors and tolerances, each written once here) and
the function that measures it. The claim's text and its expected outcome (``statement``)
are formatted from those numbers. A measuring function takes ``runs`` (run id -> ``StudyRun``)
and the claim's ``expected`` values, and returns a ``Measurement``; it raises ``NotRun``
when a run it needs is missing or too short (``--quick``). ``evaluate`` turns each claim
into a ``ClaimResult``, the form ``claims.json`` holds.
"""

from __future__ import annotations

import dataclasses
import math
import string
import types
from collections.abc import Callable, Mapping

import numpy as np

from .. import control
from .._results import Result

#: Table 1 of the report: V(tau_0^k) of the floor transitions of rounds 1-6 (round 5
#: perturbed).
REPORT_TABLE1 = (1.4017e-5, 1.0623e-8, 3.9964e-9, 3.6527e-9, 2.4575e-3, 3.1765e-7)
#: Table 2 of the report: joint stiffness K -> (H, lambda[I_3] in s).
REPORT_TABLE2 = {200.0: (0.304, 9.2e-2), 1000.0: (0.058, 3.9e-2), 2000.0: (0.024, 1.9e-2)}
#: Table 3 of the report: restitution e -> (impacts in I_1, impacts in I_2, H in m).
REPORT_TABLE3 = {0.5: (9, 7, 0.044), 0.7: (15, 11, 0.072), 0.9: (35, 30, 0.104)}
#: The round (1-based) whose free motion the report perturbs (Section 8.2, Table 1).
REPORT_PERTURBED_ROUND = 5
#: The first round of the authors' run (Section 8.1), s: the floor transition's start
#: tau_0, the first floor impact, the first wall impact and the corner stabilised.
REPORT_ROUND1 = {"tau0": 2.18, "first_impact": 2.50, "first_wall_impact": 4.15,
                 "corner_stabilised": 4.16}
#: The runs of Table 2 (K -> run id) and of Table 3 (e -> run id).
K_RUNS = {200.0: "flex-K200", 1000.0: "flex-K1000", 2000.0: "base"}
E_RUNS = {0.5: "e0.5", 0.7: "e0.7", 0.9: "e0.9"}
GAMMA_RUNS = {2: "e0.9-g2", 3: "e0.9-g3", 4: "e0.9-g4"}


class NotRun(Exception):
    """The claim cannot be checked on these runs (missing, or shortened by --quick)."""


class _Formatter(string.Formatter):
    """``str.format`` for the report's numbers.

    A list or tuple is written as its items joined by ", ", each with the field's format;
    the format ``sci`` writes a number in the report's scientific notation, the shortest
    mantissa and the exponent without padding (``9.2e-2``), and ``.Nsci`` with N decimals
    (``{x:.1sci}`` of 6.73e5 is ``6.7e5``).
    """

    def format_field(self, value, format_spec):
        if isinstance(value, (list, tuple)):
            return ", ".join(self.format_field(v, format_spec) for v in value)
        if format_spec.endswith("sci"):
            digits = format_spec[:-3]
            mantissa, exponent = format(value, (digits or ".12") + "e").split("e")
            if not digits:
                mantissa = mantissa.rstrip("0").rstrip(".")
            return f"{mantissa}e{int(exponent)}"
        return super().format_field(value, format_spec)


_FORMATTER = _Formatter()


def fill(template: str, values: Mapping) -> str:
    """``template`` with its ``{name}`` fields filled from ``values``.

    Args:
        template: text with ``str.format`` fields; a list or tuple value is written as its
            items joined by ", ", and the format ``sci`` (``.1sci``) writes a number as the
            report does (``9.2e-2``).
        values: name -> value for the fields.
    """
    return _FORMATTER.vformat(template, (), values)


@dataclasses.dataclass(frozen=True)
class Measurement:
    """What a claim's measuring function found on the runs."""

    measured: dict
    """The measured values, name -> number, list or text (JSON-ready)."""
    holds: bool
    """Whether the claim holds on these runs."""
    reason: str = ""
    """Why it does not hold (kept in the result only when it does not)."""
    conditions: dict = dataclasses.field(default_factory=dict)
    """Settings of the runs that the expected outcome names, name -> value (such as the
    round of the perturbation, shorter in ``--quick`` runs)."""

    def __post_init__(self):
        object.__setattr__(self, "holds", bool(self.holds))


@dataclasses.dataclass(frozen=True)
class Claim:
    """One claim of Section 8: its words, the numbers it is checked against, its runs and
    the function that measures it."""

    id: str
    """Such as ``"8.1-first-floor-impact"``."""
    section: str
    """``"8.1"`` to ``"8.5"``."""
    text: str
    """The claim in words (with the report's numbers: Tables 1-3, Figures 1-19); given as
    a template, its ``{name}`` fields are filled from ``expected`` when the claim is
    made (``fill``)."""
    measure: Callable[[dict, Mapping], Measurement]
    """``measure(runs, expected) -> Measurement``; raises ``NotRun`` when a run it needs
    is missing or too short."""
    runs: tuple[str, ...]
    """The ids of the runs it needs."""
    expected: Mapping = dataclasses.field(default_factory=dict)
    """The numbers it is checked against, name -> number or tuple of numbers: the
    report's values and the check's factors and tolerances (read-only)."""
    statement: str | None = None
    """The expected outcome in words, a template filled from ``expected`` and the
    measurement's ``conditions``; None: the expected outcome is ``expected`` itself."""

    def __post_init__(self):
        object.__setattr__(self, "runs", tuple(self.runs))
        object.__setattr__(self, "expected", types.MappingProxyType(dict(self.expected)))
        object.__setattr__(self, "text", fill(self.text, self.expected))

    def expectation(self, conditions: Mapping | None = None) -> str | dict:
        """The expected outcome as ``claims.json`` gives it: ``statement`` filled in, or
        the ``expected`` values as a dict (tuples as lists) where there is no statement.

        Args:
            conditions: settings of the runs that the statement names (a measurement's
                ``conditions``).
        """
        if self.statement is None:
            return self._expected_json()
        return fill(self.statement, {**self.expected, **(conditions or {})})

    def to_dict(self) -> dict:
        """The claim as a JSON-ready dict: ``id``, ``section``, ``claim`` (the text),
        ``runs`` and ``expected`` (the values, tuples as lists)."""
        return {"id": self.id, "section": self.section, "claim": self.text,
                "runs": list(self.runs), "expected": self._expected_json()}

    def _expected_json(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in self.expected.items()}

    def evaluate(self, runs: dict) -> ClaimResult:
        """The claim checked on ``runs``: its verdict and what was measured.

        Args:
            runs: run id -> ``StudyRun``; runs the claim needs may be missing (verdict
                ``not-run``, the reason naming them).
        """
        quick = any(runs[r].quick for r in self.runs if r in runs)
        head = {"id": self.id, "section": self.section, "claim": self.text,
                "runs": self.runs, "quick": quick}
        try:
            m = self.measure(runs, self.expected)
            expected = self.expectation(m.conditions)
        except NotRun as exc:
            return ClaimResult(**head, measured=None, expected=None, verdict="not-run",
                               reason=str(exc))
        except Exception as exc:  # a claim must always produce a verdict
            return ClaimResult(**head, measured=None, expected=None, verdict="not-run",
                               reason=f"could not be evaluated: {type(exc).__name__}: {exc}")
        bad = {r: runs[r].status for r in self.runs if r in runs and not runs[r].ok}
        return ClaimResult(**head, measured=m.measured, expected=expected,
                           verdict="reproduced" if m.holds else "differs",
                           reason=None if m.holds else m.reason, run_status=bad or None)


@dataclasses.dataclass(frozen=True)
class ClaimResult(Result):
    """A claim checked on the runs: one entry of ``claims.json``.

    ``to_dict()`` is the JSON entry (``reason`` and ``run_status`` only where they are
    not None); the result also reads as that mapping (``result["verdict"]``, ``in``,
    iteration over its keys, ``get``).
    """

    id: str
    """The claim's id."""
    section: str
    """Its section, ``"8.1"`` to ``"8.5"``."""
    claim: str
    """The claim in words."""
    runs: tuple[str, ...]
    """The ids of the runs it needs."""
    quick: bool
    """Whether any of those runs was shortened by ``--quick``."""
    measured: dict | None
    """The measured values, or None when not run."""
    expected: str | dict | None
    """The expected outcome (in words, or the expected values), or None when not run."""
    verdict: str
    """``"reproduced"``, ``"differs"`` or ``"not-run"``."""
    reason: str | None = None
    """Why it differs or was not run; None when reproduced."""
    run_status: dict | None = None
    """Run id -> status for the runs it needs that did not run through, or None."""

    def to_dict(self) -> dict:
        """The JSON entry: the fields in order (``runs`` as a list), without ``reason``
        and ``run_status`` where they are None."""
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name in ("reason", "run_status") and v is None:
                continue
            out[f.name] = list(v) if f.name == "runs" else v
        return out


# ----- reading the runs ------------------------------------------------------------------
def need(runs, *ids):
    """The runs ``ids`` of ``runs``, in order; ``NotRun`` naming those missing."""
    missing = [i for i in ids if i not in runs]
    if missing:
        raise NotRun(f"run(s) {', '.join(missing)} not simulated (see --only)")
    return [runs[i] for i in ids]


def v_tau0(run, n=None):
    """V(tau_0) of the run's floor transitions; ``NotRun`` if there are fewer than ``n``."""
    vals = [tr["V_tau0"] for tr in run.floor_transitions()]
    if n is not None and len(vals) < n:
        raise NotRun(f"run {run.spec.id} has {len(vals)} floor transition(s), the claim needs "
                     f"{n} (t_final = {run.config['t_final']:g} s"
                     f"{', --quick' if run.quick else ''})")
    return vals


def transition(run, index):
    """The transition I_index (1-based, in order of the run)."""
    trs = run.transitions
    if len(trs) < index or not trs[index - 1]["completed"]:
        raise NotRun(f"run {run.spec.id} has no completed transition I_{index} "
                     f"(t_final = {run.config['t_final']:g} s, status {run.status})")
    return trs[index - 1]


def rms(run, k):
    """The rms tracking error of round ``k`` (1-based), m."""
    if len(run.rounds) < k:
        raise NotRun(f"run {run.spec.id} has no round {k}")
    return run.rounds[k - 1]["rms_tracking_error"]


def rms_valid(run, t_max=None, t_min=None):
    """rms tracking error over the saved points before any failure (and t_min <= t <= t_max)."""
    t = run.t
    sel = run.valid & (t <= (t_max if t_max is not None else t[-1]))
    if t_min is not None:
        sel &= t >= t_min
    err = np.linalg.norm(run.tip[sel] - np.asarray(run.traj.records["p_d"])[sel], axis=1)
    return float(np.sqrt(np.mean(err**2)))


def round_fraction(run) -> float:
    """Fraction of a full round reached by the run (quick runs may be shorter)."""
    return float(run.t[-1] / run.period)


def first_round_max_u(run, motor=0):
    """max |u| of ``motor`` over round 1, N m."""
    return run.rounds[0]["max_abs_u"][motor]


def bounce_height(run, tr):
    """Table 3's H: the highest point of the tip between the first impact of ``tr`` and
    the next impact on the same surface (the height of the first bounce), m."""
    t0 = tr["first_impact"]
    later = [ev["t"] for ev in run.impacts if ev["t"] > t0 + 0.5 * run.traj.h
             and ev["constraint"] == 0]
    t1 = later[0] if later else tr["end"]
    sel = (run.t >= t0) & (run.t <= t1)
    return float(np.max(run.tip[sel, 1])) if np.any(sel) else 0.0


def increasing(vals):
    return all(b > a for a, b in zip(vals, vals[1:], strict=False))


def decreasing(vals):
    return all(b < a for a, b in zip(vals, vals[1:], strict=False))


# ----- 8.1 -------------------------------------------------------------------------------
def c_timeline(runs, x):
    (r,) = need(runs, "base")
    tr = transition(r, 1)
    tol = x["tolerance_s"]
    ok = abs(tr["tau0"] - x["tau0"]) <= tol and abs(tr["first_impact"] - x["first_impact"]) <= tol
    return Measurement(
        {"tau0": tr["tau0"], "first_impact": tr["first_impact"]}, ok,
        f"the first floor impact is more than {1000 * tol:.0f} ms from the authors' instant")


def c_corner(runs, x):
    """The authors' wall instant comes from their corner: the wall aimed at from the
    floor's t_f on. Measured on the run with that choice; the report's (25) on the wall
    coordinate (the base run) is given beside it."""
    aim, base = need(runs, "corner-aim", "base")
    tr = transition(aim, 2)
    tb = transition(base, 2)
    m = {"first_wall_impact": tr["first_impact"], "corner_stabilised": tr["end"],
         "first_wall_impact_by_25": tb["first_impact"]}
    ok = abs(tr["first_impact"] - x["first_wall_impact"]) <= x["tolerance_s"]
    return Measurement(m, ok, fill(
        "with the wall aimed at from the floor's t_f over P/5 (the authors' corner) the first "
        "wall impact is more than {tolerance_s:g} s from the authors' instant", x))


def c_tracking_after_round1(runs, x):
    (r,) = need(runs, "base")
    e1, e2 = rms(r, 1), rms(r, 2)
    return Measurement({"rms_round_1": e1, "rms_round_2": e2}, e2 < e1 / x["factor"],
                       "round 2 is not tracked much better than round 1")


# ----- 8.2 -------------------------------------------------------------------------------
def _perturbed_round(r):
    pert = r.config.get("perturbation") or {}
    return int(pert.get("round", REPORT_PERTURBED_ROUND))


def c_v_drop(runs, x):
    (r,) = need(runs, "perturbed")
    v = v_tau0(r, 2)
    dec = float(np.log10(v[0] / v[1]))
    return Measurement({"V_tau0_1": v[0], "V_tau0_2": v[1], "decades": dec},
                       dec >= x["decades"],
                       fill("V(tau_0) does not fall by {decades} decades after round 1", x))


def c_v_monotone(runs, x):
    (r,) = need(runs, "perturbed")
    k = _perturbed_round(r)
    v = v_tau0(r, k - 1)[: k - 1]
    if len(v) < 3:
        raise NotRun(f"needs V(tau_0) of rounds 1-{k - 1} >= 3 rounds before the perturbation "
                     "(full run)")
    later = v[1:]
    spread = (max(later) - min(later)) / max(min(later), 1e-300)
    reason = fill(
        "after round 2 V(tau_0) levels off at {level:.2g} and moves by {spread:.2g} % over "
        "rounds 2-{last}: it is the remainder of each round's impact and take-off, decayed "
        "over the free motion; the report's values go on decreasing slowly ({report:.1sci})",
        {"level": later[0], "spread": 100 * spread, "last": k - 1,
         "report": x["V_tau0"][1:]})
    return Measurement({"V_tau0": v}, decreasing(v), reason, {"last": k - 1})


def c_perturbation_jump(runs, x):
    (r,) = need(runs, "perturbed")
    k = _perturbed_round(r)
    v = v_tau0(r, k)
    ratio = v[k - 1] / v[k - 2]
    return Measurement(
        {"V_tau0_before": v[k - 2], "V_tau0_perturbed": v[k - 1], "ratio": ratio},
        ratio >= 10 ** x["decades"],
        fill("the perturbation does not raise V(tau_0) by {decades} decades", x), {"k": k})


def c_recovery(runs, x):
    (r,) = need(runs, "perturbed")
    k = _perturbed_round(r)
    v = v_tau0(r, k + 1)
    ratio = v[k] / v[k - 1]
    return Measurement({"V_tau0_perturbed": v[k - 1], "V_tau0_next": v[k], "ratio": ratio},
                       ratio <= 1 / x["factor"],
                       "V(tau_0) does not recover in the round after the perturbation")


def c_table1_magnitudes(runs, x):
    (r,) = need(runs, "perturbed")
    n = len(x["V_tau0"])
    v = v_tau0(r, n)[:n]
    ratios = [a / b for a, b in zip(v, x["V_tau0"], strict=True)]
    ok = all(1 / x["factor"] <= q <= x["factor"] for q in ratios)
    return Measurement({"ratios_ours_over_report": ratios}, ok, fill(
        "round 1: V(0) = 3.3 with X(0) = (1.5, -0.9) decays like exp(-2 gamma2 t) to 4e-2 at "
        "tau_0 = {tau0:.2f} s; started with the tip on the path V(tau_0^1) is 2.6e-4 "
        "(experiments/section8_differences.py table1); later rows depend on the take-off "
        "polynomial and desired force the report does not give", REPORT_ROUND1))


def c_control_decreases(runs, x):
    """Read on the base run, or on the perturbed run where the base run is missing."""
    r = runs.get("base") or runs.get("perturbed")
    if r is None:
        need(runs, "base", "perturbed")  # both missing: NotRun naming them
    if len(r.rounds) < 2:
        raise NotRun("needs two rounds")
    u1, u2 = r.rounds[0]["max_abs_u"], r.rounds[1]["max_abs_u"]
    return Measurement({"max_abs_u_round_1": u1, "max_abs_u_round_2": u2},
                       u2[0] < u1[0] and u2[1] < u1[1],
                       "the control magnitude does not decrease after round 1")


# ----- 8.3 -------------------------------------------------------------------------------
def _tangential_reason(r):
    tr = r.transitions[0] if r.transitions else None
    if tr is None or tr["first_impact"] is None:
        return "no transition"
    k = int(np.searchsorted(r.t, tr["first_impact"] - 1e-12))
    vn = np.asarray(r.traj.normal_velocity)
    j = max(k - 1, 0)
    speed = float(-np.min(vn[j])) if vn.ndim > 1 else float(-vn[j])
    return (f"the tip reaches the floor at t = {tr['first_impact']:.3f} s, "
            f"{tr['first_impact'] - tr['tau0']:.3f} s after tau_0 = {tr['tau0']:.2f} s, "
            f"approaching at {speed:.2g} m/s: once q_d is at rest on the floor the error "
            "decays at the slow rate gamma2 of theta~ and crosses zero (docs/reproduction.md, "
            "8.3)")


def c_no_impact(runs, x):
    (r,) = need(runs, "tangential")
    first = r.impacts[0]["t"] if r.impacts else None
    t_final = float(r.t[-1])
    return Measurement({"impacts": len(r.impacts), "first_impact_t": first, "t_final": t_final},
                       not r.impacts, _tangential_reason(r), {"t_final": t_final})


def c_stuck(runs, x):
    (r,) = need(runs, "tangential")
    mode = int(np.asarray(r.traj.records["mode"])[-1])
    name = control.MODE_LABELS[control.MODE(mode)]
    return Measurement({"final_phase": name}, mode == control.MODE.PRE,
                       "a consequence of the impact: the floor transition ended and the arm is "
                       "constrained on the floor; " + _tangential_reason(r))


def c_v_to_zero(runs, x):
    (r,) = need(runs, "tangential")
    trs = r.transitions
    if not trs:
        raise NotRun("the run never started its transition")
    v_final = float(np.asarray(r.traj.records["V"])[-1])
    return Measurement({"V_tau0": trs[0]["V_tau0"], "V_final": v_final},
                       v_final < trs[0]["V_tau0"] / x["factor"],
                       fill("V does not decrease by a factor {factor}", x))


# ----- 8.4 -------------------------------------------------------------------------------
def c_rigid_stiff(runs, x):
    rig, base = need(runs, "rigid-K5000", "base")
    t_max = min(rig.t[-1], base.t[-1])
    er, ef = rms_valid(rig, t_max), rms_valid(base, t_max)
    return Measurement({"rms_rigid_K5000": er, "rms_this_K2000": ef, "status": rig.status},
                       rig.ok and er <= x["factor"] * ef,
                       fill("the rigid controller fails or tracks much worse at K = {K_rigid}",
                            x))


def _rms_after_round_1(run, t_max):
    """rms tracking error from the start of round 2 to t_max (all valid points if the
    run ends in round 1): round 1 is dominated by the initial error for every law."""
    t = run.t
    if (run.valid & (t <= t_max) & (t >= run.period)).sum() < 10:
        return rms_valid(run, t_max)
    return rms_valid(run, t_max, t_min=run.period)


def c_rigid_soft(runs, x):
    rig, flex = need(runs, "rigid-K200", "flex-K200")
    t_max = min(rig.t[rig.valid][-1], flex.t[-1])
    er, ef = _rms_after_round_1(rig, t_max), _rms_after_round_1(flex, t_max)
    reason = fill(
        "the rigid controller (fed with the motor angles) still tracks at K = {K}: its error "
        "after round 1 is {ratio:.1f} times this controller's, not {factor}x; fed with the "
        "link angles it diverges at every K tried (docs/reproduction.md, 8.4)",
        {**x, "ratio": er / ef})
    return Measurement({"rms_rigid_K200": er, "rms_this_K200_same_interval": ef,
                        "ratio": er / ef, "status": rig.status, "failed_at_s": rig.t_fail},
                       (not rig.ok) or er >= x["factor"] * ef, reason)


def _torque_rate_after_first_impact(run, window=1.0):
    """rms of dU/dt over ``window`` s after the run's first impact (N m / s), or None."""
    if not run.impacts:
        return None
    t = run.t
    t0 = run.impacts[0]["t"]
    sel = run.valid & (t > t0) & (t <= t0 + window)
    if sel.sum() < 3:
        return None
    u = np.asarray(run.traj.u)[sel]
    return float(np.sqrt(np.mean((np.diff(u, axis=0) / np.diff(t[sel])[:, None]) ** 2)))


def c_rigid_oscillates_after_impact(runs, x):
    rig, flex = need(runs, "rigid-K200", "flex-K200")
    rr, rf = _torque_rate_after_first_impact(rig), _torque_rate_after_first_impact(flex)
    first = rig.impacts[0]["t"] if rig.impacts else None
    ok = rr is not None and rf is not None and rr >= x["factor"] * rf
    if first is None:
        reason = (f"the rigid controller fails at t = {rig.t_fail:.3f} s before any impact"
                  if rig.t_fail is not None else "no impact before the end of the run")
    elif rr is not None and rf is not None:
        reason = fill("rms dU/dt in the second after the first impact: rigid {rr:.3g}, this "
                      "controller {rf:.3g} N m/s (ratio {ratio:.2f}, expected >= {factor})",
                      {**x, "rr": rr, "rf": rf, "ratio": rr / rf})
    else:
        reason = "too few points after the impact"
    return Measurement({"first_impact": first, "failed_at_s": rig.t_fail,
                        "torque_rate_rms_rigid": rr, "torque_rate_rms_this": rf}, ok, reason)


def c_this_soft(runs, x):
    (flex,) = need(runs, "flex-K200")
    e = rms(flex, 2) if len(flex.rounds) >= 2 and round_fraction(flex) >= 2 else rms_valid(flex)
    return Measurement({"rms_round_2_or_all": e, "status": flex.status},
                       flex.ok and e <= x["rms_cm"] / 100,
                       fill("this controller does not track at K = {K}", x))


def _table2(runs):
    """(K, I_3) of the runs of Table 2."""
    rs = need(runs, *K_RUNS.values())
    return [(k, transition(r, 3)) for k, r in zip(K_RUNS, rs, strict=True)]


def c_h_decreases(runs, x):
    rows = _table2(runs)
    h = [tr["first_jump"] for _, tr in rows]
    return Measurement({"K": [k for k, _ in rows], "H": h}, decreasing(h),
                       "H does not decrease monotonically with K")


def c_duration_decreases(runs, x):
    rows = _table2(runs)
    d = [tr["duration"] for _, tr in rows]
    s = [tr["stabilization"] for _, tr in rows]
    return Measurement(
        {"K": [k for k, _ in rows], "duration_tau0_to_tf": d, "first_impact_to_tf": s},
        decreasing(d),
        "our I_3 = [tau_0, t_f] is dominated by the 0.7 s cubic approach (22), the same for "
        "every K; only the part after the first impact depends on K")


# ----- 8.5 -------------------------------------------------------------------------------
def _table3(runs):
    """(e, impacts in I_1, impacts in I_2, first bounce height) of the runs of Table 3."""
    rows = []
    for e, r in zip(E_RUNS, need(runs, *E_RUNS.values()), strict=True):
        t1, t2 = transition(r, 1), transition(r, 2)
        rows.append((e, t1["impacts"], t2["impacts"], bounce_height(r, t1)))
    return rows


def c_impacts_i1(runs, x):
    rows = _table3(runs)
    n = [row[1] for row in rows]
    return Measurement({"e": [row[0] for row in rows], "N1": n}, increasing(n),
                       "the impact count in I_1 does not grow with e")


def c_impacts_i2(runs, x):
    rows = _table3(runs)
    n = [row[2] for row in rows]
    return Measurement({"e": [row[0] for row in rows], "N2": n}, increasing(n),
                       "the impact count in I_2 does not grow with e")


def c_bounce_grows(runs, x):
    rows = _table3(runs)
    h = [row[3] for row in rows]
    return Measurement({"e": [row[0] for row in rows], "H_bounce_m": h}, increasing(h),
                       "the first bounce does not grow with e")


def c_e09_tracks(runs, x):
    (r,) = need(runs, "e0.9")
    e1, e2 = rms(r, 1), rms(r, 2) if round_fraction(r) >= 2 else None
    if e2 is None:
        raise NotRun(fill("needs round 2 of the e = {e} run (full run)", x))
    return Measurement({"rms_round_1": e1, "rms_round_2": e2, "status": r.status},
                       r.ok and e2 <= x["rms_cm"] / 100,
                       fill("round 2 of e = {e} is not tracked within {rms_cm} cm", x))


def c_period20(runs, x):
    r10, r20 = need(runs, "e0.9", "e0.9-P20")
    n10, n20 = transition(r10, 1), transition(r20, 1)
    m = {"V_tau0_P10": n10["V_tau0"], "V_tau0_P20": n20["V_tau0"],
         "impacts_I1_P10": n10["impacts"], "impacts_I1_P20": n20["impacts"]}
    ok = n20["V_tau0"] < n10["V_tau0"] and n20["impacts"] <= n10["impacts"]
    return Measurement(m, ok, "the longer period does not improve the first transition")


def _gamma_runs(runs):
    return need(runs, *GAMMA_RUNS.values())


def c_gamma_accuracy(runs, x):
    rs = _gamma_runs(runs)
    v = [transition(r, 1)["V_tau0"] for r in rs]
    t_max = min(r.t[-1] for r in rs)
    e = [rms_valid(r, t_max) for r in rs]
    return Measurement({"gamma2": list(x["gamma2"]), "rms_error": e, "V_tau0_1": v,
                        "over_s": t_max}, decreasing(e),
                       "the tracking error does not decrease with gamma2")


def c_gamma_control(runs, x):
    rs = _gamma_runs(runs)
    u = [first_round_max_u(r) for r in rs]
    return Measurement(
        {"gamma2": list(x["gamma2"]), "max_abs_U1_round_1": u}, increasing(u),
        "the peak torque of round 1 is set by the first impacts and the initial error, and "
        "does not grow monotonically with gamma2")


def c_v_multiple_jumps(runs, x):
    (r,) = need(runs, "e0.7")
    tr = transition(r, 1)
    v = np.asarray(r.traj.records["V"])
    sel = (r.t >= tr["first_impact"] - 1e-9) & (r.t <= tr["end"] + 1e-9)
    imps = {ev["step"] for ev in r.impacts if tr["first_impact"] - 1e-9 <= ev["t"] <= tr["end"]}
    steps = np.nonzero(sel)[0]
    jumps = [float(v[k] - v[k - 1]) for k in steps if k * r.traj.save_every in imps]
    pos = sum(1 for j in jumps if j > 0)
    return Measurement({"impacts_in_I1": len(imps), "positive_V_jumps_at_impacts": pos},
                       pos >= x["jumps"], "V jumps up at most once in the first transition")


def c_v_almost_decreasing(runs, x):
    (r,) = need(runs, "e0.7")
    v = v_tau0(r, 2)
    return Measurement({"V_tau0_1": v[0], "V_tau0_2": v[1]}, v[1] < v[0],
                       "V(tau_0) grows from round 1 to round 2")


def _column(table, i):
    """Column ``i`` of one of the report's tables (key -> row), in the order of its keys."""
    return tuple(row[i] for row in table.values())


_T1 = REPORT_TABLE1
_P = REPORT_PERTURBED_ROUND
_R1 = REPORT_ROUND1

CLAIMS: list[Claim] = [
    Claim("8.1-first-floor-impact", "8.1", "First round: the floor transition starts at "
          "tau_0 = {tau0:.2f} s and the first floor impact comes at {first_impact:.2f} s "
          "(authors' run).", c_timeline, ("base",),
          expected={"tau0": _R1["tau0"], "first_impact": _R1["first_impact"],
                    "tolerance_s": 0.05}),
    Claim("8.1-first-wall-impact", "8.1", "First round: first wall impact at "
          "{first_wall_impact:.2f} s, corner stabilised at {corner_stabilised:.2f} s (authors' "
          "run, whose wall is aimed at from the floor's t_f).", c_corner, ("corner-aim", "base"),
          expected={"first_wall_impact": _R1["first_wall_impact"],
                    "corner_stabilised": _R1["corner_stabilised"], "tolerance_s": 0.1}),
    Claim("8.1-tracking", "8.1", "After the first round the circle is tracked (Figure 2).",
          c_tracking_after_round1, ("base",), expected={"factor": 5},
          statement="rms tracking error of round 2 at least {factor}x smaller than round 1's"),
    Claim("8.2-V-drop", "8.2", "V(tau_0^k) approaches 0: it falls by orders of magnitude after "
          "the first round (Table 1).", c_v_drop, ("perturbed",),
          expected={"decades": 2, "report_decades": math.log10(_T1[0] / _T1[1])},
          statement="V(tau_0) falls by >= {decades} decades from round 1 to round 2 (report: "
                    "{report_decades:.1f} decades)"),
    Claim("8.2-V-monotone", "8.2", "V(tau_0^k) decreases over rounds 1-{rounds} (Table 1).",
          c_v_monotone, ("perturbed",),
          expected={"rounds": _P - 1, "V_tau0": _T1[:_P - 1]},
          statement="V(tau_0^k) strictly decreasing over rounds 1-{last}"),
    Claim("8.2-perturbation-jump", "8.2", "A perturbation of the velocities in the free motion of "
          "round {round} makes V(tau_0^{round}) jump (Table 1: {V_tau0:sci}).",
          c_perturbation_jump, ("perturbed",),
          expected={"round": _P, "V_tau0": _T1[_P - 1], "decades": 2,
                    "report_ratio": _T1[_P - 1] / _T1[_P - 2]},
          statement="the perturbation of round {k} raises V(tau_0^{k}) by >= {decades} decades "
                    "(report: {report_ratio:.1sci})"),
    Claim("8.2-recovery", "8.2", "After the perturbation V decreases again and tracking is "
          "assured (Table 1: {V_tau0:sci} in round {round}, Figure 5).", c_recovery,
          ("perturbed",),
          expected={"round": _P + 1, "V_tau0": _T1[_P], "factor": 10,
                    "report_ratio": _T1[_P] / _T1[_P - 1]},
          statement="V(tau_0) of the round after the perturbation is >= {factor}x smaller "
                    "(report: {report_ratio:.1sci})"),
    Claim("8.2-table1", "8.2", "Table 1's values.", c_table1_magnitudes, ("perturbed",),
          expected={"V_tau0": _T1, "factor": 10},
          statement="every row of Table 1 within a factor {factor}"),
    Claim("8.2-control-decreases", "8.2", "The control magnitude decreases from one round to the "
          "next (Figure 6).", c_control_decreases, ("base",),
          statement="max |U_i| of round 2 smaller than round 1's (Figure 6)"),
    Claim("8.3-no-impact", "8.3", "Tangential approach (nu = 0): no impact is detected in "
          "{within_s:.0f} s (Figure 8).", c_no_impact, ("tangential",),
          expected={"within_s": 30.0},
          statement="no impact within {t_final:.0f} s (report: {within_s:.0f} s)"),
    Claim("8.3-stuck", "8.3", "The tangential approach blocks the tracking in the transition "
          "phase (Figure 7).", c_stuck, ("tangential",),
          statement="the task stays in the transition phase (before any impact)"),
    Claim("8.3-V-decreasing", "8.3", "V decreases towards 0 (Figure 8).", c_v_to_zero,
          ("tangential",), expected={"factor": 100},
          statement="V decreases towards 0: V(t_final) < V(tau_0) / {factor}"),
    Claim("8.4-rigid-K5000", "8.4", "The rigid controller behaves well for a large stiffness, "
          "K = {K_rigid} (Figure 9).", c_rigid_stiff, ("rigid-K5000", "base"),
          expected={"K_rigid": 5000, "K_this": 2000, "factor": 3},
          statement="the rigid controller behaves well at K = {K_rigid}: runs through, rms error "
                    "within {factor}x of this controller's at K = {K_this}"),
    Claim("8.4-rigid-K200", "8.4", "At K = {K} the rigid controller gives a completely "
          "deteriorated behaviour (Figure 10).", c_rigid_soft, ("rigid-K200", "flex-K200"),
          expected={"K": 200, "factor": 10},
          statement="at K = {K} the rigid controller's behaviour is completely deteriorated: it "
                    "diverges or its error after round 1 is >= {factor}x this controller's"),
    Claim("8.4-rigid-K200-impact", "8.4", "At K = {K} the rigid control oscillates very much "
          "after the first impact (Figure 11).", c_rigid_oscillates_after_impact,
          ("rigid-K200", "flex-K200"), expected={"K": 200, "factor": 3},
          statement="the rigid controller's torque oscillates after the first impact (Figure "
                    "11): rms dU/dt over the following second >= {factor}x this controller's at "
                    "K = {K}"),
    Claim("8.4-this-K200", "8.4", "This controller tracks the desired trajectory at K = {K} "
          "(Figures 12, 13).", c_this_soft, ("flex-K200",), expected={"K": 200, "rms_cm": 2},
          statement="this controller tracks at K = {K} (run ok, rms error after round 1 <= "
                    "{rms_cm} cm)"),
    Claim("8.4-H-vs-K", "8.4", "Higher flexibility: more violent impacts, H decreases as K grows "
          "(Table 2).", c_h_decreases, tuple(K_RUNS.values()),
          expected={"K": tuple(REPORT_TABLE2), "H": _column(REPORT_TABLE2, 0)},
          statement="H decreases as K grows ({H})"),
    Claim("8.4-duration-vs-K", "8.4", "Higher flexibility: longer stabilisation, lambda[I_3] "
          "decreases as K grows (Table 2).", c_duration_decreases, tuple(K_RUNS.values()),
          expected={"K": tuple(REPORT_TABLE2),
                    "lambda_s": _column(REPORT_TABLE2, 1)},
          statement="lambda[I_3] decreases as K grows ({lambda_s:sci} s)"),
    Claim("8.5-impacts-I1", "8.5", "N_i^1 increases with e (Table 3).", c_impacts_i1,
          tuple(E_RUNS.values()),
          expected={"e": tuple(REPORT_TABLE3), "N1": _column(REPORT_TABLE3, 0)},
          statement="impacts in I_1 grow with e ({N1})"),
    Claim("8.5-impacts-I2", "8.5", "N_i^2 increases with e (Table 3).", c_impacts_i2,
          tuple(E_RUNS.values()),
          expected={"e": tuple(REPORT_TABLE3), "N2": _column(REPORT_TABLE3, 1)},
          statement="impacts in I_2 grow with e ({N2})"),
    Claim("8.5-H-vs-e", "8.5", "H increases with e (Table 3).", c_bounce_grows,
          tuple(E_RUNS.values()),
          expected={"e": tuple(REPORT_TABLE3), "H": _column(REPORT_TABLE3, 2)},
          statement="H, the first bounce of the trajectory, grows with e ({H} m)"),
    Claim("8.5-e0.9", "8.5", "Even for e = {e} the desired trajectory is well tracked, "
          "especially from the second round (Figure 15).", c_e09_tracks, ("e0.9",),
          expected={"e": 0.9, "rms_cm": 1},
          statement="e = {e}: well tracked from round 2 on (run ok, rms error of round 2 <= "
                    "{rms_cm} cm)"),
    Claim("8.5-period-20", "8.5", "A period of {period_s} s improves the first transition: "
          "smaller tracking error at tau_0 (Figure 16).", c_period20, ("e0.9", "e0.9-P20"),
          expected={"period_s": 20, "base_period_s": 10, "e": 0.9},
          statement="period {period_s} s: smaller tracking error at tau_0 (V(tau_0)) and no more "
                    "impacts in I_1 than with {base_period_s} s (e = {e})"),
    Claim("8.5-gamma2-accuracy", "8.5", "A larger gamma2 improves the trajectory (Figure 17).",
          c_gamma_accuracy, tuple(GAMMA_RUNS.values()), expected={"gamma2": tuple(GAMMA_RUNS)},
          statement="a larger gamma2 improves the trajectory: rms tracking error decreasing for "
                    "gamma2 = {gamma2}"),
    Claim("8.5-gamma2-control", "8.5", "A larger gamma2 increases the control magnitude "
          "(Figure 18).", c_gamma_control, tuple(GAMMA_RUNS.values()),
          expected={"gamma2": tuple(GAMMA_RUNS)},
          statement="a larger gamma2 increases the control magnitude (max |U_1|, round 1)"),
    Claim("8.5-V-jumps", "8.5", "For e = {e} V has multiple positive jumps in the first "
          "transition (Figure 19 right).", c_v_multiple_jumps, ("e0.7",),
          expected={"e": 0.7, "jumps": 2},
          statement="e = {e}: several positive jumps of V in the first transition (Figure 19 "
                    "right)"),
    Claim("8.5-V-decreasing", "8.5", "For e = {e} V is almost decreasing (Figure 19 left).",
          c_v_almost_decreasing, ("e0.7",), expected={"e": 0.7},
          statement="e = {e}: V almost decreasing: V(tau_0) of round 2 below round 1's"),
]
"""The claims of Section 8, in order, each a ``Claim``: its ``id`` (such as
``"8.1-first-floor-impact"``), its ``section`` (``"8.1"`` to ``"8.5"``), the claim in words,
the function that measures it on the runs, the ids of the runs it needs and the numbers it
is checked against; ``evaluate`` checks them."""


def evaluate(runs: dict, sections=None) -> list[ClaimResult]:
    """Every claim of ``sections`` checked on ``runs``, in order.

    Args:
        runs: run id -> ``StudyRun``.
        sections: the sections to check (such as ``{"8.1", "8.4"}``), or None for all.

    Returns:
        One ``ClaimResult`` per claim (``to_dict()`` is its entry of ``claims.json``).
    """
    return [c.evaluate(runs) for c in CLAIMS if sections is None or c.section in sections]
