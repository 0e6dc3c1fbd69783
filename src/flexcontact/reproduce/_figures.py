"""Which figure comes from which run: figure number -> drawing function of ``runs``."""

from __future__ import annotations

import numpy as np

from .. import report


def _note(*rs):
    notes = [f"{r.spec.id}: {r.status}" for r in rs if not r.ok]
    notes += [f"{r.spec.id}: --quick, {r.config['t_final']:g} s" for r in rs if r.quick]
    return "; ".join(notes) or None


def _rec(r, name):
    return np.asarray(r.traj.records[name])


def _q_nc(r):
    t = r.t
    period = r.period
    a = 2 * np.pi * t / period + np.pi / 2
    return np.stack([0.7 + 0.5 * np.cos(a), 0.5 * np.sin(a)], axis=1)


def fig1(runs):
    r = runs["base"]
    trs = r.transitions
    t1 = trs[0] if trs else {}
    t2 = trs[1] if len(trs) > 1 else {}
    marks = {"A": t1.get("tau0"), "A'": t1.get("first_impact"), "A''": t1.get("end"),
             "C": t2.get("end")}
    return report.figure_1(r.t, r.tip, _rec(r, "p_d"), _q_nc(r), marks, r.period, _note(r))


def fig2(runs):
    r = runs["base"]
    return report.figure_2(r.traj, r.tip, r.period)


def fig3(runs):
    r = runs["base"]
    return report.figure_3(r.traj, r.transitions)


def fig4(runs):
    r = runs["base"]
    return report.figure_4(r.traj, r.period)


def fig5(runs):
    r = runs["perturbed"]
    return report.figure_5(r.tip, r.t, r.config["perturbation"]["t_on"], note=_note(r))


def fig6(runs):
    r = runs["perturbed"]
    return report.figure_6(r.rounds, note=_note(r))


def fig7(runs):
    r = runs["tangential"]
    p = r.config["params"]
    return report.figure_7(r.t, r.tip, _rec(r, "p_d"), p["centre"], p["radius"], _note(r))


def fig8(runs):
    r = runs["tangential"]
    return report.figure_8(r.t, _rec(r, "V"), note=_note(r))


def _coords(rid, title):
    def draw(runs):
        r = runs[rid]
        v = r.valid
        return report.figure_coordinates(r.t[v], r.tip[v], _rec(r, "p_d")[v], title, _note(r))
    return draw


def _torque(rid, title):
    def draw(runs):
        r = runs[rid]
        v = r.valid
        return report.figure_torque(r.t[v], np.asarray(r.traj.u)[v], r.period, title,
                                    note=_note(r))
    return draw


def fig14(runs):
    r = runs["e0.7"]
    return report.figure_14(r.t, r.tip[:, 1], _rec(r, "p_star")[:, 1], _rec(r, "p_d")[:, 1],
                            r.period, "y and y_d* over round 1 (e = 0.7)", _note(r))


def fig15(runs):
    r = runs["e0.9"]
    return report.figure_path_and(r.t, r.tip, None, r.period, "e = 0.9", "y", _note(r))


def fig16(runs):
    r = runs["e0.9-P20"]
    return report.figure_path_and(r.t, r.tip, np.asarray(r.traj.u), r.period,
                                  "e = 0.9, period 20 s", "u", _note(r))


GAMMA = [("e0.9-g2", "gamma2 = 2"), ("e0.9-g3", "gamma2 = 3"), ("e0.9-g4", "gamma2 = 4")]


def fig17(runs):
    cases = []
    for rid, label in GAMMA:
        r = runs[rid]
        taus = [tr["tau0"] for tr in r.floor_transitions()]
        cases.append((label, r.t, r.tip[:, 1], _rec(r, "p_star")[:, 1], taus))
    return report.figure_17(cases, note=_note(*[runs[i] for i, _ in GAMMA]))


def fig18(runs):
    cases = [(label, runs[rid].t, np.asarray(runs[rid].traj.u)) for rid, label in GAMMA]
    return report.figure_18(cases, runs[GAMMA[0][0]].period,
                            note=_note(*[runs[i] for i, _ in GAMMA]))


def fig19(runs):
    r = runs["e0.7"]
    tr = r.transitions[0] if r.transitions else None
    return report.figure_19(r.t, _rec(r, "V"), r.period, tr, _note(r))


#: figure number -> (runs needed, drawing function, caption)
FIGURES = {
    1: (("base",), fig1, "One simulated round: q_nc, q_d, the real path; A = tau_0, "
        "A' = t_0 (first impact), A'' = t_f, C = t_d (detachment after the corner)."),
    2: (("base",), fig2, "Left: the path over all rounds; right: V over the first round."),
    3: (("base",), fig3, "Zoom on the floor transitions I_k^1: q_d* and q_d of each round."),
    4: (("base",), fig4, "The control applied to theta_1 during the first round."),
    5: (("perturbed",), fig5, "The end-effector path; dashed after the velocity perturbation."),
    6: (("perturbed",), fig6, "Control magnitude per round (perturbed run)."),
    7: (("tangential",), fig7, "Tangential approach: the path and y near the floor."),
    8: (("tangential",), fig8, "Tangential approach: V, whole run and zooms."),
    9: (("rigid-K5000",), _coords("rigid-K5000", "rigid controller, K = 5000"),
        "End-effector coordinates with the rigid controller, K = 5000."),
    10: (("rigid-K200",), _coords("rigid-K200", "rigid controller, K = 200"),
         "End-effector coordinates with the rigid controller, K = 200."),
    11: (("rigid-K200",), _torque("rigid-K200", "rigid controller, K = 200: U_1, round 1"),
         "The rigid control applied to theta_1, K = 200."),
    12: (("flex-K200",), _coords("flex-K200", "this controller, K = 200"),
         "End-effector coordinates with the control (19)-(20), K = 200."),
    13: (("flex-K200",), _torque("flex-K200", "this controller, K = 200: U_1, round 1"),
         "The control (19)-(20) applied to theta_1, K = 200."),
    14: (("e0.7",), fig14, "y and y_d* during the first round (e = 0.7)."),
    15: (("e0.9",), fig15, "e = 0.9: the path and y."),
    16: (("e0.9-P20",), fig16, "e = 0.9, period 20 s: the path and U_1 over the first round."),
    17: (tuple(i for i, _ in GAMMA), fig17, "Zoom on the floor transitions for gamma2 = 2, 3, 4 "
         "(e = 0.9)."),
    18: (tuple(i for i, _ in GAMMA), fig18, "U_1 over the first round for gamma2 = 2, 3, 4 "
         "(e = 0.9)."),
    19: (("e0.7",), fig19, "e = 0.7: V over a round; zoom on the first transition."),
}
