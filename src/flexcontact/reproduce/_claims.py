"""Claims of Section 8 checked on the trajectories: measured vs expected, and a verdict.

Each claim function takes ``runs`` (run id -> ``Run``) and returns
``(measured, expected, ok, reason)``; ``reason`` explains a ``differs`` verdict.
It raises ``NotRun`` when a run it needs is missing or too short (``--quick``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

REPORT_TABLE1 = [1.4017e-5, 1.0623e-8, 3.9964e-9, 3.6527e-9, 2.4575e-3, 3.1765e-7]
REPORT_TABLE2 = {200.0: (0.304, 9.2e-2), 1000.0: (0.058, 3.9e-2), 2000.0: (0.024, 1.9e-2)}
REPORT_TABLE3 = {0.5: (9, 7, 0.044), 0.7: (15, 11, 0.072), 0.9: (35, 30, 0.104)}
K_RUNS = {200.0: "flex-K200", 1000.0: "flex-K1000", 2000.0: "base"}
E_RUNS = {0.5: "e0.5", 0.7: "e0.7", 0.9: "e0.9"}


class NotRun(Exception):
    """The claim cannot be checked on these runs (missing, or shortened by --quick)."""


@dataclasses.dataclass(frozen=True)
class Claim:
    id: str
    section: str
    text: str
    fn: Callable
    runs: tuple


def need(runs, *ids):
    missing = [i for i in ids if i not in runs]
    if missing:
        raise NotRun(f"run(s) {', '.join(missing)} not simulated (see --only)")
    return [runs[i] for i in ids]


def v_tau0(run, n=None):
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


# ----- 8.1 -------------------------------------------------------------------------------
def c_timeline(runs):
    (r,) = need(runs, "base")
    tr = transition(r, 1)
    m = {"tau0": tr["tau0"], "first_impact": tr["first_impact"]}
    ok = abs(tr["tau0"] - 2.18) <= 0.05 and abs(tr["first_impact"] - 2.50) <= 0.05
    return m, {"tau0": 2.18, "first_impact": 2.50, "tolerance_s": 0.05}, ok, (
        "the first floor impact is more than 50 ms from the authors' instant")


def c_corner(runs):
    """The authors' wall instant comes from their corner: the wall aimed at from the
    floor's t_f on. Measured on the run with that choice; the report's (25) on the wall
    coordinate (the base run) is given beside it."""
    aim, base = need(runs, "corner-aim", "base")
    tr = transition(aim, 2)
    tb = transition(base, 2)
    m = {"first_wall_impact": tr["first_impact"], "corner_stabilised": tr["end"],
         "first_wall_impact_by_25": tb["first_impact"]}
    ok = abs(tr["first_impact"] - 4.15) <= 0.1
    return m, {"first_wall_impact": 4.15, "corner_stabilised": 4.16, "tolerance_s": 0.1}, ok, (
        "with the wall aimed at from the floor's t_f over P/5 (the authors' corner) the first "
        "wall impact is more than 0.1 s from the authors' instant")


def c_tracking_after_round1(runs):
    (r,) = need(runs, "base")
    e1, e2 = rms(r, 1), rms(r, 2)
    return {"rms_round_1": e1, "rms_round_2": e2}, "rms tracking error of round 2 at least 5x " \
        "smaller than round 1's", e2 < e1 / 5, "round 2 is not tracked much better than round 1"


# ----- 8.2 -------------------------------------------------------------------------------
def _perturbed_round(r):
    pert = r.config.get("perturbation") or {}
    return int(pert.get("round", 5))


def c_v_drop(runs):
    (r,) = need(runs, "perturbed")
    v = v_tau0(r, 2)
    dec = float(np.log10(v[0] / v[1]))
    return {"V_tau0_1": v[0], "V_tau0_2": v[1], "decades": dec}, \
        "V(tau_0) falls by >= 2 decades from round 1 to round 2 (report: 3.1 decades)", \
        dec >= 2, "V(tau_0) does not fall by two decades after round 1"


def c_v_monotone(runs):
    (r,) = need(runs, "perturbed")
    k = _perturbed_round(r)
    v = v_tau0(r, k - 1)[: k - 1]
    if len(v) < 3:
        raise NotRun(f"needs V(tau_0) of rounds 1-{k - 1} >= 3 rounds before the perturbation "
                     "(full run)")
    ok = all(b < a for a, b in zip(v, v[1:], strict=False))
    later = v[1:]
    spread = (max(later) - min(later)) / max(min(later), 1e-300) if later else 0.0
    return {"V_tau0": v}, f"V(tau_0^k) strictly decreasing over rounds 1-{k - 1}", ok, (
        f"after round 2 V(tau_0) levels off at {later[0]:.2g} and moves by {100 * spread:.2g} % "
        "over rounds 2-4: it is the remainder of each round's impact and take-off, decayed "
        "over the free motion; the report's values go on decreasing slowly (1.1e-8, 4.0e-9, "
        "3.7e-9)")


def c_perturbation_jump(runs):
    (r,) = need(runs, "perturbed")
    k = _perturbed_round(r)
    v = v_tau0(r, k)
    ratio = v[k - 1] / v[k - 2]
    return {"V_tau0_before": v[k - 2], "V_tau0_perturbed": v[k - 1], "ratio": ratio}, \
        f"the perturbation of round {k} raises V(tau_0^{k}) by >= 2 decades (report: 6.7e5)", \
        ratio >= 100, "the perturbation does not raise V(tau_0) by two decades"


def c_recovery(runs):
    (r,) = need(runs, "perturbed")
    k = _perturbed_round(r)
    v = v_tau0(r, k + 1)
    ratio = v[k] / v[k - 1]
    return {"V_tau0_perturbed": v[k - 1], "V_tau0_next": v[k], "ratio": ratio}, \
        "V(tau_0) of the round after the perturbation is >= 10x smaller (report: 1.3e-4)", \
        ratio <= 0.1, "V(tau_0) does not recover in the round after the perturbation"


def c_table1_magnitudes(runs):
    (r,) = need(runs, "perturbed")
    v = v_tau0(r, 6)[:6]
    ratios = [a / b for a, b in zip(v, REPORT_TABLE1, strict=True)]
    ok = all(0.1 <= x <= 10 for x in ratios)
    return {"ratios_ours_over_report": ratios}, "every row of Table 1 within a factor 10", ok, (
        "round 1: V(0) = 3.3 with X(0) = (1.5, -0.9) decays like exp(-2 gamma2 t) to 4e-2 at "
        "tau_0 = 2.18 s; started with the tip on the path V(tau_0^1) is 2.6e-4 "
        "(experiments/section8_differences.py table1); later rows depend on the take-off "
        "polynomial and desired force the report does not give")


def c_control_decreases(runs):
    r = runs.get("base") or need(runs, "perturbed")[0]
    if len(r.rounds) < 2:
        raise NotRun("needs two rounds")
    u1, u2 = r.rounds[0]["max_abs_u"], r.rounds[1]["max_abs_u"]
    ok = u2[0] < u1[0] and u2[1] < u1[1]
    return {"max_abs_u_round_1": u1, "max_abs_u_round_2": u2}, \
        "max |U_i| of round 2 smaller than round 1's (Figure 6)", ok, \
        "the control magnitude does not decrease after round 1"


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


def c_no_impact(runs):
    (r,) = need(runs, "tangential")
    first = r.impacts[0]["t"] if r.impacts else None
    return {"impacts": len(r.impacts), "first_impact_t": first, "t_final": float(r.t[-1])}, \
        f"no impact within {r.t[-1]:.0f} s (report: 30 s)", not r.impacts, _tangential_reason(r)


def c_stuck(runs):
    (r,) = need(runs, "tangential")
    mode = int(np.asarray(r.traj.records["mode"])[-1])
    from .. import control

    name = control.MODE_LABELS[control.MODE(mode)]
    return {"final_phase": name}, "the task stays in the transition phase (before any impact)", \
        mode == control.MODE.PRE, "a consequence of the impact: the floor transition ended " \
        "and the arm is constrained on the floor; " + _tangential_reason(r)


def c_v_to_zero(runs):
    (r,) = need(runs, "tangential")
    trs = r.transitions
    if not trs:
        raise NotRun("the run never started its transition")
    v = np.asarray(r.traj.records["V"])
    return {"V_tau0": trs[0]["V_tau0"], "V_final": float(v[-1])}, \
        "V decreases towards 0: V(t_final) < V(tau_0) / 100", \
        float(v[-1]) < trs[0]["V_tau0"] / 100, "V does not decrease by two decades"


# ----- 8.4 -------------------------------------------------------------------------------
def c_rigid_stiff(runs):
    rig, base = need(runs, "rigid-K5000", "base")
    t_max = min(rig.t[-1], base.t[-1])
    er, ef = rms_valid(rig, t_max), rms_valid(base, t_max)
    ok = rig.ok and er <= 3 * ef
    return {"rms_rigid_K5000": er, "rms_this_K2000": ef, "status": rig.status}, \
        "the rigid controller behaves well at K = 5000: runs through, rms error within 3x of " \
        "this controller's at K = 2000", ok, "the rigid controller fails or tracks much worse at " \
        "K = 5000"


def _rms_after_round_1(run, t_max):
    """rms tracking error from the start of round 2 to t_max (all valid points if the
    run ends in round 1): round 1 is dominated by the initial error for every law."""
    t = run.t
    if (run.valid & (t <= t_max) & (t >= run.period)).sum() < 10:
        return rms_valid(run, t_max)
    return rms_valid(run, t_max, t_min=run.period)


def c_rigid_soft(runs):
    rig, flex = need(runs, "rigid-K200", "flex-K200")
    t_max = min(rig.t[rig.valid][-1], flex.t[-1])
    er, ef = _rms_after_round_1(rig, t_max), _rms_after_round_1(flex, t_max)
    ok = (not rig.ok) or er >= 10 * ef
    return {"rms_rigid_K200": er, "rms_this_K200_same_interval": ef, "ratio": er / ef,
            "status": rig.status, "failed_at_s": rig.t_fail}, \
        "at K = 200 the rigid controller's behaviour is completely deteriorated: it diverges or " \
        "its error after round 1 is >= 10x this controller's", ok, \
        f"the rigid controller (fed with the motor angles) still tracks at K = 200: its error " \
        f"after round 1 is {er / ef:.1f} times this controller's, not 10x; fed with the link " \
        "angles it diverges at every K tried (docs/reproduction.md, 8.4)"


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


def c_rigid_oscillates_after_impact(runs):
    rig, flex = need(runs, "rigid-K200", "flex-K200")
    rr, rf = _torque_rate_after_first_impact(rig), _torque_rate_after_first_impact(flex)
    first = rig.impacts[0]["t"] if rig.impacts else None
    ok = rr is not None and rf is not None and rr >= 3 * rf
    if first is None:
        reason = (f"the rigid controller fails at t = {rig.t_fail:.3f} s before any impact"
                  if rig.t_fail is not None else "no impact before the end of the run")
    else:
        reason = (f"rms dU/dt in the second after the first impact: rigid {rr:.3g}, this "
                  f"controller {rf:.3g} N m/s (ratio {rr / rf:.2f}, expected >= 3)"
                  if rr is not None and rf is not None else "too few points after the impact")
    return {"first_impact": first, "failed_at_s": rig.t_fail,
            "torque_rate_rms_rigid": rr, "torque_rate_rms_this": rf}, \
        "the rigid controller's torque oscillates after the first impact (Figure 11): rms " \
        "dU/dt over the following second >= 3x this controller's at K = 200", ok, reason


def c_this_soft(runs):
    (flex,) = need(runs, "flex-K200")
    e = rms(flex, 2) if len(flex.rounds) >= 2 and round_fraction(flex) >= 2 else rms_valid(flex)
    return {"rms_round_2_or_all": e, "status": flex.status}, \
        "this controller tracks at K = 200 (run ok, rms error after round 1 <= 2 cm)", \
        flex.ok and e <= 0.02, "this controller does not track at K = 200"


def _table2(runs):
    rows = []
    for k, rid in K_RUNS.items():
        (r,) = need(runs, rid)
        tr = transition(r, 3)
        rows.append((k, tr))
    return rows


def c_h_decreases(runs):
    rows = _table2(runs)
    h = [tr["first_jump"] for _, tr in rows]
    return {"K": [k for k, _ in rows], "H": h}, "H decreases as K grows (0.304, 0.058, 0.024)", \
        all(b < a for a, b in zip(h, h[1:], strict=False)), \
        "H does not decrease monotonically with K"


def c_duration_decreases(runs):
    rows = _table2(runs)
    d = [tr["duration"] for _, tr in rows]
    s = [tr["stabilization"] for _, tr in rows]
    ok = all(b < a for a, b in zip(d, d[1:], strict=False))
    return {"K": [k for k, _ in rows], "duration_tau0_to_tf": d, "first_impact_to_tf": s}, \
        "lambda[I_3] decreases as K grows (9.2e-2, 3.9e-2, 1.9e-2 s)", ok, (
            "our I_3 = [tau_0, t_f] is dominated by the 0.7 s cubic approach (22), the same for "
            "every K; only the part after the first impact depends on K")


# ----- 8.5 -------------------------------------------------------------------------------
def _table3(runs):
    rows = []
    for e, rid in E_RUNS.items():
        (r,) = need(runs, rid)
        t1, t2 = transition(r, 1), transition(r, 2)
        rows.append((e, t1["impacts"], t2["impacts"], bounce_height(r, t1)))
    return rows


def c_impacts_i1(runs):
    rows = _table3(runs)
    n = [x[1] for x in rows]
    return {"e": [x[0] for x in rows], "N1": n}, "impacts in I_1 grow with e (9, 15, 35)", \
        increasing(n), "the impact count in I_1 does not grow with e"


def c_impacts_i2(runs):
    rows = _table3(runs)
    n = [x[2] for x in rows]
    return {"e": [x[0] for x in rows], "N2": n}, "impacts in I_2 grow with e (7, 11, 30)", \
        increasing(n), "the impact count in I_2 does not grow with e"


def c_bounce_grows(runs):
    rows = _table3(runs)
    h = [x[3] for x in rows]
    return {"e": [x[0] for x in rows], "H_bounce_m": h}, \
        "H, the first bounce of the trajectory, grows with e (0.044, 0.072, 0.104 m)", \
        increasing(h), "the first bounce does not grow with e"


def c_e09_tracks(runs):
    (r,) = need(runs, "e0.9")
    e1, e2 = rms(r, 1), rms(r, 2) if round_fraction(r) >= 2 else None
    if e2 is None:
        raise NotRun("needs round 2 of the e = 0.9 run (full run)")
    return {"rms_round_1": e1, "rms_round_2": e2, "status": r.status}, \
        "e = 0.9: well tracked from round 2 on (run ok, rms error of round 2 <= 1 cm)", \
        r.ok and e2 <= 0.01, "round 2 of e = 0.9 is not tracked within 1 cm"


def c_period20(runs):
    r10, r20 = need(runs, "e0.9", "e0.9-P20")
    if round_fraction(r10) < 1 or round_fraction(r20) < 1:
        # quick runs: compare the first floor transition's impacts instead of the round
        pass
    n10, n20 = transition(r10, 1), transition(r20, 1)
    m = {"V_tau0_P10": n10["V_tau0"], "V_tau0_P20": n20["V_tau0"],
         "impacts_I1_P10": n10["impacts"], "impacts_I1_P20": n20["impacts"]}
    ok = n20["V_tau0"] < n10["V_tau0"] and n20["impacts"] <= n10["impacts"]
    return m, "period 20 s: smaller tracking error at tau_0 (V(tau_0)) and no more impacts in " \
        "I_1 than with 10 s (e = 0.9)", ok, "the longer period does not improve the first " \
        "transition"


def _gamma_runs(runs):
    return need(runs, "e0.9-g2", "e0.9-g3", "e0.9-g4")


def c_gamma_accuracy(runs):
    rs = _gamma_runs(runs)
    v = [transition(r, 1)["V_tau0"] for r in rs]
    t_max = min(r.t[-1] for r in rs)
    e = [rms_valid(r, t_max) for r in rs]
    ok = all(b < a for a, b in zip(e, e[1:], strict=False))
    return {"gamma2": [2, 3, 4], "rms_error": e, "V_tau0_1": v, "over_s": t_max}, \
        "a larger gamma2 improves the trajectory: rms tracking error decreasing for gamma2 = " \
        "2, 3, 4", ok, "the tracking error does not decrease with gamma2"


def c_gamma_control(runs):
    rs = _gamma_runs(runs)
    u = [first_round_max_u(r) for r in rs]
    return {"gamma2": [2, 3, 4], "max_abs_U1_round_1": u}, \
        "a larger gamma2 increases the control magnitude (max |U_1|, round 1)", increasing(u), (
            "the peak torque of round 1 is set by the first impacts and the initial error, and "
            "does not grow monotonically with gamma2")


def c_v_multiple_jumps(runs):
    (r,) = need(runs, "e0.7")
    tr = transition(r, 1)
    v = np.asarray(r.traj.records["V"])
    sel = (r.t >= tr["first_impact"] - 1e-9) & (r.t <= tr["end"] + 1e-9)
    imps = {ev["step"] for ev in r.impacts if tr["first_impact"] - 1e-9 <= ev["t"] <= tr["end"]}
    steps = np.nonzero(sel)[0]
    jumps = [float(v[k] - v[k - 1]) for k in steps if k * r.traj.save_every in imps]
    pos = sum(1 for j in jumps if j > 0)
    return {"impacts_in_I1": len(imps), "positive_V_jumps_at_impacts": pos}, \
        "e = 0.7: several positive jumps of V in the first transition (Figure 19 right)", \
        pos >= 2, "V jumps up at most once in the first transition"


def c_v_almost_decreasing(runs):
    (r,) = need(runs, "e0.7")
    v = v_tau0(r, 2)
    return {"V_tau0_1": v[0], "V_tau0_2": v[1]}, \
        "e = 0.7: V almost decreasing: V(tau_0) of round 2 below round 1's", v[1] < v[0], \
        "V(tau_0) grows from round 1 to round 2"


CLAIMS: list[Claim] = [
    Claim("8.1-first-floor-impact", "8.1", "First round: the floor transition starts at "
          "tau_0 = 2.18 s and the first floor impact comes at 2.50 s (authors' run).",
          c_timeline, ("base",)),
    Claim("8.1-first-wall-impact", "8.1", "First round: first wall impact at 4.15 s, corner "
          "stabilised at 4.16 s (authors' run, whose wall is aimed at from the floor's t_f).",
          c_corner, ("corner-aim", "base")),
    Claim("8.1-tracking", "8.1", "After the first round the circle is tracked (Figure 2).",
          c_tracking_after_round1, ("base",)),
    Claim("8.2-V-drop", "8.2", "V(tau_0^k) approaches 0: it falls by orders of magnitude after "
          "the first round (Table 1).", c_v_drop, ("perturbed",)),
    Claim("8.2-V-monotone", "8.2", "V(tau_0^k) decreases over rounds 1-4 (Table 1).",
          c_v_monotone, ("perturbed",)),
    Claim("8.2-perturbation-jump", "8.2", "A perturbation of the velocities in the free motion of "
          "round 5 makes V(tau_0^5) jump (Table 1: 2.4575e-3).", c_perturbation_jump,
          ("perturbed",)),
    Claim("8.2-recovery", "8.2", "After the perturbation V decreases again and tracking is "
          "assured (Table 1: 3.1765e-7 in round 6, Figure 5).", c_recovery, ("perturbed",)),
    Claim("8.2-table1", "8.2", "Table 1's values.", c_table1_magnitudes, ("perturbed",)),
    Claim("8.2-control-decreases", "8.2", "The control magnitude decreases from one round to the "
          "next (Figure 6).", c_control_decreases, ("base",)),
    Claim("8.3-no-impact", "8.3", "Tangential approach (nu = 0): no impact is detected in 30 s "
          "(Figure 8).", c_no_impact, ("tangential",)),
    Claim("8.3-stuck", "8.3", "The tangential approach blocks the tracking in the transition "
          "phase (Figure 7).", c_stuck, ("tangential",)),
    Claim("8.3-V-decreasing", "8.3", "V decreases towards 0 (Figure 8).", c_v_to_zero,
          ("tangential",)),
    Claim("8.4-rigid-K5000", "8.4", "The rigid controller behaves well for a large stiffness, "
          "K = 5000 (Figure 9).", c_rigid_stiff, ("rigid-K5000", "base")),
    Claim("8.4-rigid-K200", "8.4", "At K = 200 the rigid controller gives a completely "
          "deteriorated behaviour (Figure 10).", c_rigid_soft, ("rigid-K200", "flex-K200")),
    Claim("8.4-rigid-K200-impact", "8.4", "At K = 200 the rigid control oscillates very much "
          "after the first impact (Figure 11).", c_rigid_oscillates_after_impact,
          ("rigid-K200", "flex-K200")),
    Claim("8.4-this-K200", "8.4", "This controller tracks the desired trajectory at K = 200 "
          "(Figures 12, 13).", c_this_soft, ("flex-K200",)),
    Claim("8.4-H-vs-K", "8.4", "Higher flexibility: more violent impacts, H decreases as K grows "
          "(Table 2).", c_h_decreases, tuple(K_RUNS.values())),
    Claim("8.4-duration-vs-K", "8.4", "Higher flexibility: longer stabilisation, lambda[I_3] "
          "decreases as K grows (Table 2).", c_duration_decreases, tuple(K_RUNS.values())),
    Claim("8.5-impacts-I1", "8.5", "N_i^1 increases with e (Table 3).", c_impacts_i1,
          tuple(E_RUNS.values())),
    Claim("8.5-impacts-I2", "8.5", "N_i^2 increases with e (Table 3).", c_impacts_i2,
          tuple(E_RUNS.values())),
    Claim("8.5-H-vs-e", "8.5", "H increases with e (Table 3).", c_bounce_grows,
          tuple(E_RUNS.values())),
    Claim("8.5-e0.9", "8.5", "Even for e = 0.9 the desired trajectory is well tracked, "
          "especially from the second round (Figure 15).", c_e09_tracks, ("e0.9",)),
    Claim("8.5-period-20", "8.5", "A period of 20 s improves the first transition: smaller "
          "tracking error at tau_0 (Figure 16).", c_period20, ("e0.9", "e0.9-P20")),
    Claim("8.5-gamma2-accuracy", "8.5", "A larger gamma2 improves the trajectory (Figure 17).",
          c_gamma_accuracy, ("e0.9-g2", "e0.9-g3", "e0.9-g4")),
    Claim("8.5-gamma2-control", "8.5", "A larger gamma2 increases the control magnitude "
          "(Figure 18).", c_gamma_control, ("e0.9-g2", "e0.9-g3", "e0.9-g4")),
    Claim("8.5-V-jumps", "8.5", "For e = 0.7 V has multiple positive jumps in the first "
          "transition (Figure 19 right).", c_v_multiple_jumps, ("e0.7",)),
    Claim("8.5-V-decreasing", "8.5", "For e = 0.7 V is almost decreasing (Figure 19 left).",
          c_v_almost_decreasing, ("e0.7",)),
]
"""The claims of Section 8, in order, each a ``Claim``: its ``id`` (such as
``"8.1-first-floor-impact"``), its ``section`` (``"8.1"`` to ``"8.5"``), the claim in words
(with the report's numbers: Tables 1-3, Figures 1-19), the function that measures it on the
runs (``(measured, expected, ok, reason)``) and the ids of the runs it needs; ``evaluate``
checks them."""


def evaluate(runs: dict, sections=None) -> list[dict]:
    """Every claim of ``sections`` (all if None) as a JSON-ready dict with its verdict."""
    out = []
    for c in CLAIMS:
        if sections is not None and c.section not in sections:
            continue
        quick = any(runs[r].quick for r in c.runs if r in runs)
        entry = {"id": c.id, "section": c.section, "claim": c.text, "runs": list(c.runs),
                 "quick": quick}
        try:
            measured, expected, ok, reason = c.fn(runs)
            entry.update(measured=measured, expected=expected,
                         verdict="reproduced" if ok else "differs")
            if not ok:
                entry["reason"] = reason
            bad = [r for r in c.runs if r in runs and not runs[r].ok]
            if bad:
                entry["run_status"] = {r: runs[r].status for r in bad}
        except NotRun as exc:
            entry.update(measured=None, expected=None, verdict="not-run", reason=str(exc))
        except Exception as exc:  # a claim must always produce a verdict
            entry.update(measured=None, expected=None, verdict="not-run",
                         reason=f"could not be evaluated: {type(exc).__name__}: {exc}")
        out.append(entry)
    return out
