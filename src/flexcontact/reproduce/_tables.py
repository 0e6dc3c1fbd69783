"""Tables 1-3: ours beside the report's, with the ratio ours / report."""

from __future__ import annotations

import csv
import io as _io

import numpy as np

from ..io import atomic_path
from ._claims import (
    E_RUNS,
    K_RUNS,
    REPORT_PERTURBED_ROUND,
    REPORT_TABLE1,
    REPORT_TABLE2,
    REPORT_TABLE3,
    bounce_height,
)


def _ratio(a, b):
    return None if a is None or b in (None, 0) else a / b


def table1(runs) -> dict | None:
    r = runs.get("perturbed")
    if r is None:
        return None
    base = runs.get("base")
    v = [tr["V_tau0"] for tr in r.floor_transitions()]
    vb = [tr["V_tau0"] for tr in base.floor_transitions()] if base is not None else []
    k_pert = (r.config.get("perturbation") or {}).get("round")
    rows = []
    for k, rep in enumerate(REPORT_TABLE1, start=1):
        ours = v[k - 1] if k <= len(v) else None
        rows.append({"round": k, "report": rep, "flexcontact": ours, "ratio": _ratio(ours, rep),
                     "flexcontact_unperturbed": vb[k - 1] if k <= len(vb) else None,
                     "note": ("perturbed (ours and the report's)"
                              if k == REPORT_PERTURBED_ROUND else "")
                     + (f"; ours perturbed in round {k_pert} (--quick)"
                        if k_pert != REPORT_PERTURBED_ROUND and k == k_pert else "")})
    return {"title": "Table 1: V(tau_0^k) of the floor transitions", "rows": rows}


def table2(runs) -> dict | None:
    rows = []
    for k, rid in K_RUNS.items():
        r = runs.get(rid)
        trs = r.transitions if r is not None else []
        tr = trs[2] if len(trs) >= 3 and trs[2]["completed"] else None
        h_rep, l_rep = REPORT_TABLE2[k]
        h = tr["first_jump"] if tr else None
        d = tr["duration"] if tr else None
        rows.append({"K": k, "H_report": h_rep, "H_flexcontact": h, "H_ratio": _ratio(h, h_rep),
                     "lambda_report_s": l_rep, "lambda_flexcontact_s": d,
                     "lambda_ratio": _ratio(d, l_rep),
                     "first_impact_to_tf_s": tr["stabilization"] if tr else None,
                     "note": "" if tr else f"no completed I_3 in run {rid}"})
    if all(row["H_flexcontact"] is None for row in rows) and not any(
            rid in runs for rid in K_RUNS.values()):
        return None
    return {"title": "Table 2: first transition of round 2 (I_3): H (first jump of V) and "
                     "lambda[I_3] (ours: tau_0 to t_f)", "rows": rows}


def table3(runs) -> dict | None:
    if not any(rid in runs for rid in E_RUNS.values()):
        return None
    rows = []
    for e, rid in E_RUNS.items():
        r = runs.get(rid)
        trs = r.transitions if r is not None else []
        t1 = trs[0] if len(trs) >= 1 and trs[0]["completed"] else None
        t2 = trs[1] if len(trs) >= 2 and trs[1]["completed"] else None
        n1r, n2r, hr = REPORT_TABLE3[e]
        n1 = t1["impacts"] if t1 else None
        n2 = t2["impacts"] if t2 else None
        h = bounce_height(r, t1) if t1 else None
        rows.append({"e": e, "N1_report": n1r, "N1_flexcontact": n1, "N1_ratio": _ratio(n1, n1r),
                     "N2_report": n2r, "N2_flexcontact": n2, "N2_ratio": _ratio(n2, n2r),
                     "H_report": hr, "H_flexcontact": h, "H_ratio": _ratio(h, hr)})
    return {"title": "Table 3: impacts in I_1, I_2 and the first bounce height H (m)",
            "rows": rows}


def _tracking_after_round_1(r):
    """rms and max of the tip's error against p_d after the first round (m)."""
    t = r.t
    sel = (t > r.period) & r.valid
    if not sel.any() or "p_d" not in r.traj.records:
        return None, None
    err = np.linalg.norm(r.tip[sel] - np.asarray(r.traj.records["p_d"])[sel], axis=1)
    return float(np.sqrt(np.mean(err**2))), float(np.max(err))


def table_certified(runs) -> dict | None:
    """The report's design and the certified one on the same runs (``CERTIFIED``)."""
    from .. import analysis
    from ..analysis._basic import IMPACT_SPEED
    from ._runs import CERTIFIED

    rows = []
    for rid in CERTIFIED:
        for design, key in (("report", rid), ("certified", f"{rid}-certified")):
            r = runs.get(key)
            if r is None:
                continue
            refined = runs.get(f"{rid}-certified-h2") if design == "certified" else None
            ws = analysis.weak_stability(r.traj, impact_speed=IMPACT_SPEED,
                                         refined=None if refined is None else refined.traj)
            rms, mx = _tracking_after_round_1(r)
            floor = ws.b.floor
            trs = r.transitions
            i3 = trs[2] if len(trs) >= 3 and trs[2]["completed"] else None
            rows.append({
                "run": rid, "design": design, "status": r.status,
                "tracking_rms_after_round_1_m": rms, "tracking_max_after_round_1_m": mx,
                "V_tau0_floor_transitions": [float(f"{tr['V_tau0']:.3g}")
                                             for tr in r.floor_transitions()],
                "impacts": len(r.impacts),
                "H_I3": i3["first_jump"] if i3 else None,
                "lambda_I3_s": i3["duration"] if i3 else None,
                "gamma_hat": ws.b.gamma_hat,
                "floor_order": None if floor is None else floor.order,
                "prop2": ws.verdict})
    if not rows:
        return None
    return {"title": "The report's design and the certified design on the same runs",
            "rows": rows}


def write_csv(table: dict, path) -> None:
    rows = table["rows"]
    buf = _io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    for row in rows:
        w.writerow({k: ("" if v is None else (f"{v:.6g}" if isinstance(v, float) else v))
                    for k, v in row.items()})
    with atomic_path(path, ".csv") as tmp:
        tmp.write_text(buf.getvalue())
