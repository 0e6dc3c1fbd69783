"""Experiments behind the `differs` verdicts of Section 8 (docs/reproduction.md).

    python experiments/section8_differences.py table1       # Table 1: V(tau_0^1), initial state
    python experiments/section8_differences.py tangential   # 8.3: why our tip touches the floor
    python experiments/section8_differences.py rigid        # 8.4: the rigid controller at K = 5000
    python experiments/section8_differences.py table2       # Table 2: H against the depth of (22)
    python experiments/section8_differences.py table3       # Table 3: impacts in I_2 and H
    python experiments/section8_differences.py all

Each experiment states a hypothesis, runs the simulations that test it, prints a table
and writes ``experiments/results/<name>.json`` (atomically).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import flexcontact as fc
from flexcontact.analysis import end_effector_path, impact_events, transitions
from flexcontact.io import write_json

RESULTS = Path(__file__).resolve().parent / "results"


def _run(name, controller=None, **params):
    sc = fc.scenarios.load(name, **params)
    t0 = time.perf_counter()
    traj = fc.simulate(sc, controller=controller, progress=False).to_numpy()
    wall = time.perf_counter() - t0
    tip = end_effector_path(traj, sc.system.model.rigid)
    fail = traj.first_failure()
    return sc, traj, tip, {"wall_s": round(wall, 2),
                           "status": "ok" if fail is None else traj.failure_message(),
                           "t_fail": None if fail is None else float(traj.t[fail[0]])}


# ---------------------------------------------------------------------------------------
def tangential() -> dict:
    """8.3. Hypothesis: with nu = 0 the cubic (22) brings y_d to 0 with zero slope, and
    whether the tip then touches the floor is decided by the sign of the tracking error
    when y_d reaches 0: a tip below y_d (e_y < 0) reaches y = 0 with a small velocity. The
    report's outcome (no impact in 30 s, V -> 0, stuck in the transition) is the case
    e_y > 0: the tip converges to the floor from above. Test: measure e_y during the
    cubic and at the first contact, over variants that change the tracking error (gains,
    stiffness, a slower path: a smaller velocity jump at tau_0, a longer cubic: a smaller
    acceleration jump) and with a start of the transition that keeps q_d C^2
    (smooth_start: q_d, q_d', q_d'' continuous at tau_0)."""
    variants = [
        ("report values", {}),
        ("cubic 1.5 s", {"cubic_time": 1.5}),
        ("cubic 3 s", {"cubic_time": 3.0}),
        ("gamma2 = 3", {"gamma2": 3.0}),
        ("gamma1 = 30", {"gamma1": 30.0}),
        ("K = 20000", {"K": 20000.0}),
        ("period 20 s", {"period": 20.0, "t_final": 60.0}),
        ("period 40 s", {"period": 40.0, "t_final": 120.0}),
        ("period 80 s", {"period": 80.0, "t_final": 240.0}),
        ("smooth start", {"smooth_start": True}),
        ("smooth start, K = 200", {"smooth_start": True, "K": 200.0}),
        ("smooth start, cubic 0.2 s", {"smooth_start": True, "cubic_time": 0.2}),
    ]
    rows = []
    for label, params in variants:
        sc, traj, tip, info = _run("paper-8.3", **params)
        rec = traj.records
        t = np.asarray(traj.t)
        phase = np.asarray(rec["phase"])
        p_d = np.asarray(rec["p_d"])
        pre = np.nonzero(phase == 1)[0]
        tau0 = float(t[pre[0]]) if pre.size else None
        tau1 = tau0 + float(sc.params["cubic_time"]) if tau0 is not None else None
        k1 = int(np.searchsorted(t, tau1)) if tau1 is not None else None
        ev = [e for e in impact_events(traj) if e["constraint"] == 0]
        touch = np.nonzero(np.asarray(traj.impulses)[:, 0] > 0)[0]
        k_touch = int(touch[0]) if touch.size else None
        ey = tip[:, 1] - p_d[:, 1]
        win = slice(pre[0], (k_touch or len(t) - 1) + 1) if pre.size else slice(0, 0)
        rows.append({
            "variant": label, "params": params, **info, "tau0": tau0,
            "V_tau0": float(rec["v_tau0"][pre[0]]) if pre.size else None,
            "e_y_at_tau1_mm": None if k1 is None else 1e3 * float(ey[min(k1, len(t) - 1)]),
            "min_e_y_before_touch_mm": 1e3 * float(ey[win].min()) if pre.size else None,
            "first_contact_t": None if k_touch is None else float(t[k_touch]),
            "first_contact_after_tau0_s": None if (k_touch is None or tau0 is None)
            else float(t[k_touch]) - tau0,
            "approach_velocity_mm_s": None if k_touch is None else
            1e3 * float(np.asarray(traj.normal_velocity)[k_touch - 1, 0]),
            "impacts_30s": len(ev),
            "left_transition": bool(np.any(phase >= 2)),
            "V_end": float(np.asarray(rec["V"])[-1]),
            "min_tip_y_mm": 1e3 * float(tip[:, 1].min()),
        })
        r = rows[-1]
        print(f"{label:>14}: tau0 {r['tau0']:.2f} s  e_y(tau1) {r['e_y_at_tau1_mm']:+.3f} mm  "
              f"first contact {r['first_contact_after_tau0_s']} s after tau0  "
              f"impacts {r['impacts_30s']}  left transition {r['left_transition']}  "
              f"V_end {r['V_end']:.2e}  [{r['status']}]", flush=True)
    return {"hypothesis": tangential.__doc__, "rows": rows}


# ---------------------------------------------------------------------------------------
def _on_path_x0():
    """Link angles (elbow as in X(0) = (1.5, -0.9)) that put the tip on q_nc(0) = (0.7, 0.5)."""
    arm = fc.model.paper_arm()
    x0 = np.asarray(arm.inverse_kinematics(np.array([0.7, 0.5]), elbow=-1.0))
    assert np.allclose(np.asarray(arm.end_effector(x0)), [0.7, 0.5], atol=1e-12)
    return [float(v) for v in x0]


def rigid() -> dict:
    """8.4. Hypothesis: a rigid controller that feeds back the link angles X (a non-collocated
    measurement across the springs). U_r then puts no damping on the fast spring mode
    theta - X (frequency about sqrt(K / J)), which the coupling destabilises, at K = 5000
    as at K = 200. The report's rigid controller, which behaves well at K = 5000, is
    consistent with a rigid law fed with the motor angles (collocated): the spring mode
    is then damped by the motor-side velocity feedback. Test: the spring deflection before
    the failure (growth rate, frequency); the same law started on the path; the rigid law
    on the motor angles at K = 5000 and K = 200."""
    x0_path = _on_path_x0()
    variants = [
        ("links, K = 5000", {"K": 5000.0}, "links"),
        ("links, K = 5000, start on path", {"K": 5000.0, "X0": x0_path}, "links"),
        ("links, K = 50000", {"K": 50000.0}, "links"),
        ("motors, K = 5000", {"K": 5000.0}, "motors"),
        ("motors, K = 200", {"K": 200.0}, "motors"),
        ("motors, K = 2000", {"K": 2000.0}, "motors"),
        ("this controller, K = 200", {"K": 200.0}, None),
        ("this controller, K = 5000", {"K": 5000.0}, None),
    ]
    rows = []
    for label, params, motor in variants:
        law = {"rigid": False} if motor is None else {"rigid": True, "rigid_feedback": motor}
        sc, traj, tip, info = _run("paper-8.1", rounds=2, **law, **params)
        t = np.asarray(traj.t)
        q = np.asarray(traj.q)
        ok = np.ones(len(t), bool)
        if info["t_fail"] is not None:
            ok = t < info["t_fail"]
        defl = q[ok, 2:] - q[ok, :2]  # theta - X
        # Growth of the spring oscillation: envelope of theta - X minus its slow part.
        fast = defl - _moving_mean(defl, 25)
        amp = np.abs(fast).max(axis=1)
        t_ok = t[ok]
        rate, freq = _growth_and_frequency(t_ok, fast[:, 0], amp)
        p_d = np.asarray(traj.records["p_d"])[ok]
        err = np.linalg.norm(tip[ok] - p_d, axis=1)
        r2 = (t_ok >= 10.0) & (t_ok < 20.0)
        u = np.asarray(traj.u)[ok]
        after = t_ok > 10.0 + 2.6  # round 2, after its first floor impact (about 12.6 s)
        rows.append({"variant": label, "params": params, "rigid_feedback": motor, **info,
                     "rms_tracking_m": float(np.sqrt(np.mean(err**2))),
                     "rms_tracking_round2_m": float(np.sqrt(np.mean(err[r2]**2)))
                     if r2.any() else None,
                     "torque_rate_rms_round2_Nm_s": float(np.sqrt(np.mean(
                         (np.diff(u[after], axis=0) / float(sc.stepper.h))**2)))
                     if after.sum() > 2 else None,
                     "max_spring_oscillation_rad": float(amp.max()),
                     "spring_oscillation_growth_1_s": rate,
                     "spring_oscillation_frequency_rad_s": freq,
                     "sqrt_K_over_J_rad_s": float(np.sqrt(params["K"] / 0.1))})
        r = rows[-1]
        print(f"{label:>30}: {r['status'][:40]:40}  rms {r['rms_tracking_m']:.3g} m "
              f"(round 2: {r['rms_tracking_round2_m']})  "
              f"spring osc. max {r['max_spring_oscillation_rad']:.2e} rad, growth "
              f"{r['spring_oscillation_growth_1_s']} 1/s, freq "
              f"{r['spring_oscillation_frequency_rad_s']} rad/s (sqrt(K/J) "
              f"{r['sqrt_K_over_J_rad_s']:.0f})", flush=True)
    return {"hypothesis": rigid.__doc__, "rows": rows}


def _moving_mean(x, w):
    kernel = np.ones(w) / w
    return np.stack([np.convolve(x[:, j], kernel, mode="same") for j in range(x.shape[1])],
                    axis=1)


def _growth_and_frequency(t, signal, amp):
    """Exponential growth rate of the envelope over the last second before the end, and
    the dominant angular frequency of ``signal`` there (zero crossings)."""
    sel = t >= t[-1] - 1.0
    if sel.sum() < 50:
        return None, None
    tt, aa = t[sel], np.maximum(amp[sel], 1e-300)
    rate = float(np.polyfit(tt, np.log(aa), 1)[0])
    s = signal[sel]
    crossings = np.nonzero(np.diff(np.signbit(s)))[0]
    if crossings.size < 4:
        return round(rate, 2), None
    period = 2 * np.mean(np.diff(tt[crossings]))
    return round(rate, 2), round(float(2 * np.pi / period), 1)


# ---------------------------------------------------------------------------------------
def table3() -> dict:
    """Table 3. Hypotheses: (a) our N_i^2 counts every impact in I_2, on the floor as well
    as on the wall; the report counts the impacts of the new constraint (the wall) only;
    (b) the report's H ("height of the first jump of the trajectory") is the height of
    the first bounce of the tip in y. Its 0.044-0.104 m needs an impact velocity of
    sqrt(2 g H) / e ~ 1.9-1.6 m/s, set by the approach of (22): ours impacts at the
    velocity of the 0.7 s cubic to a 0.1 m capped depth. Test: split the impacts of I_2
    by constraint; measure the impact velocity and bounce height, and the same with the
    report's 0.2 s cubic and the depth nu V^(1/3)(tau_0) uncapped (max_depth large)."""
    rows = []
    variants = [(e, label, params) for e in (0.5, 0.7, 0.9) for label, params in [
        ("scenario defaults", {}),
        ("cubic 0.2 s", {"cubic_time": 0.2}),
    ]]
    for e, label, params in variants:
        sc, traj, tip, info = _run("paper-8.1", e=e, rounds=1, **params)
        trs = transitions(traj, 10.0)
        ev = impact_events(traj)
        row = {"e": e, "variant": label, "params": params, **info}
        for k, tr in enumerate(trs[:2], start=1):
            lo, hi = tr["tau0"], tr["end"] if tr["end"] is not None else float(traj.t[-1])
            inside = [x for x in ev if lo <= x["t"] <= hi]
            row[f"N{k}_all"] = len(inside)
            row[f"N{k}_floor"] = sum(1 for x in inside if x["constraint"] == 0)
            row[f"N{k}_wall"] = sum(1 for x in inside if x["constraint"] == 1)
        first = next((x for x in ev if x["constraint"] == 0), None)
        if first is not None:
            k0 = int(np.searchsorted(np.asarray(traj.t), first["t"]))
            # first bounce: highest tip y between the first impact and the next floor impact
            nxt = next((x for x in ev if x["constraint"] == 0 and x["t"] > first["t"]), None)
            k1 = int(np.searchsorted(np.asarray(traj.t), nxt["t"])) if nxt else k0 + 1
            row["first_impact_velocity_m_s"] = first["approach_velocity"]
            row["first_bounce_m"] = float(tip[k0:max(k1, k0 + 1), 1].max())
            row["V_first_jump"] = trs[0]["first_jump"] if trs else None
        rows.append(row)
        print(f"e = {e} {label:>18}: N1 {row.get('N1_all')} (floor {row.get('N1_floor')})  "
              f"N2 {row.get('N2_all')} (floor {row.get('N2_floor')}, wall {row.get('N2_wall')})"
              f"  v_imp {row.get('first_impact_velocity_m_s', float('nan')):.3f} m/s  "
              f"bounce {row.get('first_bounce_m', float('nan')):.4f} m  "
              f"V jump {row.get('V_first_jump')}  [{row['status']}]", flush=True)
    return {"hypothesis": table3.__doc__, "report": {"N1": [9, 15, 35], "N2": [7, 11, 30],
                                                     "H": [0.044, 0.072, 0.104]},
            "rows": rows}


def table2() -> dict:
    """Table 2. Hypothesis: H (the jump of V at the first impact of I_3) is set by the
    impact velocity, i.e. by the depth nu V^(1/3)(tau_0^3) of the target of (22). Ours is
    4.1 cm (V(tau_0^3) = 7e-8), the report's 2.2 cm (V = 1.06e-8): with nu scaled so that
    our depth is the report's (nu = 10 x 2.2 / 4.1 = 5.4), H should come down to the
    report's values for every K, and the decrease of H with K should remain."""
    rows = []
    for nu in (10.0, 5.4):
        for k in (200.0, 1000.0, 2000.0):
            sc, traj, tip, info = _run("paper-8.1", rounds=2, K=k, nu=nu)
            trs = transitions(traj, 10.0)
            tr = trs[2] if len(trs) >= 3 else None
            ev = impact_events(traj)
            first = next((x for x in ev if tr and x["t"] >= tr["tau0"]), None)
            rows.append({"K": k, "nu": nu, **info,
                         "V_tau0": tr["V_tau0"] if tr else None,
                         "depth_m": min(nu * tr["V_tau0"] ** (1 / 3), 0.1) if tr else None,
                         "H": tr["first_jump"] if tr else None,
                         "impact_velocity_m_s": first["approach_velocity"] if first else None})
            r = rows[-1]
            print(f"nu = {nu:4.1f}  K = {k:6.0f}: V(tau0) {r['V_tau0']:.3e}  depth "
                  f"{r['depth_m']:.4f} m  v_imp {r['impact_velocity_m_s']:.3f} m/s  "
                  f"H {r['H']:.4f}  [{r['status']}]", flush=True)
    return {"hypothesis": table2.__doc__, "report": {"K": [200, 1000, 2000],
                                                     "H": [0.304, 0.058, 0.024]},
            "rows": rows}


def table1() -> dict:
    """Table 1, round 1. Hypothesis: V(tau_0^1) is 3e3 times the report's because of the
    initial state: X(0) = (1.5, -0.9) puts the tip 0.38 m from q_nc(0), and V decays like
    exp(-2 gamma2 t) in free motion, so V(0) = 3.3 leaves 4e-2 at tau_0 = 2.18 s. Test:
    start on the path (tip on q_nc(0), at rest): V(tau_0^1) should fall to the report's
    order (1.4e-5) or below; the later rounds should not change much. Rounds 2-4: V(tau_0^k)
    is what the previous round's corner, wall and take-off phases leave, decayed over the
    free motion; it should move with choices the report does not give (the desired
    contact force nu_p of (27), the start of (22))."""
    rows = []
    variants = [("X(0) = (1.5, -0.9)", {}), ("X(0) on the path", {"X0": _on_path_x0()}),
                # rounds 2-4: choices the report does not give
                ("desired force 0.5 N", {"contact_force": 0.5}),
                ("desired force 8 N", {"contact_force": 8.0}),
                ("smooth start", {"smooth_start": True})]
    for label, params in variants:
        sc, traj, tip, info = _run("paper-8.1", rounds=4, **params)
        trs = [tr for tr in transitions(traj, 10.0) if tr["constraints"] == [1]]
        v0 = float(np.asarray(traj.records["V"])[0])
        rows.append({"variant": label, "params": params, **info, "V_0": v0,
                     "V_tau0": [tr["V_tau0"] for tr in trs]})
        print(f"{label:>20}: V(0) {v0:.3e}  V(tau_0^k) "
              + ", ".join(f"{v:.3e}" for v in rows[-1]["V_tau0"]) + f"  [{info['status']}]",
              flush=True)
    return {"hypothesis": table1.__doc__,
            "report": [1.4017e-5, 1.0623e-8, 3.9964e-9, 3.6527e-9], "rows": rows}


EXPERIMENTS = {"table1": table1, "tangential": tangential, "rigid": rigid, "table2": table2,
               "table3": table3}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("which", choices=[*EXPERIMENTS, "all"])
    args = ap.parse_args(argv)
    names = list(EXPERIMENTS) if args.which == "all" else [args.which]
    for name in names:
        print(f"== {name}", flush=True)
        res = EXPERIMENTS[name]()
        res["flexcontact_version"] = fc.__version__
        RESULTS.mkdir(parents=True, exist_ok=True)
        write_json(RESULTS / f"{name}.json", json.loads(json.dumps(res, default=float)))
        print(f"wrote {RESULTS / (name + '.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
