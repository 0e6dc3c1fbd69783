"""The jumps of V (21) at the switching instants of a closed-loop run, split by term.

    python experiments/switching_jumps.py paper-8.1 --set rounds=2
    python experiments/switching_jumps.py three-link-floor --design report --refine 3

Hypothesis: a jump of V that the design causes (a desired signal or a law that switches
with a discontinuity) keeps its size when the step h is halved; a change over one step
that the time-stepping causes shrinks with h. Each run is made at h, h/2, h/4 (``--refine``
sets how many), every step saved; at every mode change the step's change of V is split
into the terms of (21):

    s1: s1' M s1 / 2      s2: s2' J s2 / 2      q~: gamma1 gamma2 |q~|^2 (or gamma2 q~' G1 q~)
    theta~: gamma1 gamma2 |theta~|^2             spring: (q~ - theta~)' K (q~ - theta~) / 2

and compared with the same change at the finer steps. The instant's name follows the
modes (``MODE``): tau0 (free or constrained -> before impact), t0 (first impact),
t_f (-> constrained / release after the impacts), t_d (constrained -> release),
take-off end (release -> free / constrained). Writes experiments/results/jumps_<name>.json.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import flexcontact as fc
from flexcontact.io import write_json

RESULTS = Path(__file__).resolve().parent / "results"
TERMS = ("s1", "s2", "q~", "theta~", "spring")
NAMES = {(0, 1): "tau0", (3, 1): "tau0 (corner)", (1, 2): "t0 (impact)", (2, 3): "t_f",
         (2, 4): "t_f + t_d", (3, 4): "t_d", (4, 0): "take-off end", (4, 3): "take-off end",
         (1, 0): "no impact", (1, 3): "no impact"}


def v_terms(traj, sc) -> dict[str, np.ndarray]:
    """The terms of (21) at every saved step, from the run's records."""
    r = {k: np.asarray(v) for k, v in traj.records.items()}
    g = sc.controller.gains
    g1, g2 = float(g.gamma1), float(g.gamma2)
    kmat = np.asarray(sc.system.model.stiffness)
    jmat = np.asarray(sc.system.model.motor_inertia)
    th, th1 = r["theta_tilde"], r["theta_tilde_dot"]
    s2 = th1 + g2 * th
    scale = np.asarray(sc.controller.coords.scale)
    qt = r["q_tilde"] / scale
    d = qt - th
    out = {"s1": r["V1"], "s2": 0.5 * np.einsum("ti,ij,tj->t", s2, jmat, s2),
           "theta~": g1 * g2 * np.sum(th * th, axis=1),
           "spring": 0.5 * np.einsum("ti,ij,tj->t", d, kmat, d)}
    out["q~"] = r["V"] - sum(out.values())
    return out


def jumps(name: str, design: str | None, h: float, sets: dict) -> list[dict]:
    params = dict(sets, h=h)
    if design is not None:
        params["design"] = design
    sc = fc.scenarios.load(name, **params)
    traj = fc.simulate(sc, progress=False).to_numpy()
    mode = np.asarray(traj.records["mode"])
    V = np.asarray(traj.records["V"])
    terms = v_terms(traj, sc)
    rows = []
    for j in np.nonzero(np.diff(mode))[0] + 1:
        a, b = int(mode[j - 1]), int(mode[j])
        row = {"t": float(traj.t[j]), "from": a, "to": b, "instant": NAMES.get((a, b), f"{a}->{b}"),
               "V_before": float(V[j - 1]), "dV": float(V[j] - V[j - 1]),
               "dV_rel": float((V[j] - V[j - 1]) / max(V[j - 1], 1e-300)),
               # the step before, for scale: what one step changes V by there
               "dV_prev_step": float(V[j - 1] - V[j - 2])}
        row.update({f"d_{k}": float(terms[k][j] - terms[k][j - 1]) for k in TERMS})
        rows.append(row)
    return rows, traj.failure_message() if traj.first_failure() else "ok"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario")
    ap.add_argument("--design", default=None, help="report or certified (default: the scenario's)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--refine", type=int, default=3, help="runs at h, h/2, ... (default 3)")
    args = ap.parse_args(argv)
    sets = fc.scenarios.parse_set_options(args.set)  # as `flexcontact run --set`
    h0 = float(fc.scenarios.load(args.scenario, **sets).params["h"])
    runs = {}
    for r in range(args.refine):
        h = h0 / 2**r
        rows, status = jumps(args.scenario, args.design, h, sets)
        runs[f"{h:g}"] = {"status": status, "jumps": rows}
        print(f"h = {h:g} s ({status}): {len(rows)} switching instants")
        print(f"  {'t':>8} {'instant':<14} {'V before':>10} {'dV':>10} {'prev step':>10} "
              + " ".join(f"{k:>10}" for k in TERMS))
        for row in rows:
            print(f"  {row['t']:8.3f} {row['instant']:<14} {row['V_before']:10.3e} "
                  f"{row['dV']:10.3e} {row['dV_prev_step']:10.3e} "
                  + " ".join(f"{row['d_' + k]:10.3e}" for k in TERMS))
    design = args.design or sets.get("design") or "default"
    write_json(RESULTS / f"jumps_{args.scenario}_{design}.json",
               {"scenario": args.scenario, "design": design, "set": sets, "runs": runs})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
