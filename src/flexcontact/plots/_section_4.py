"""Section 4.2, Figure 1: one round of the two-constraint task, with the instants that
define the phases (tau_0, t_0, t_f, t_d)."""

from __future__ import annotations

import numpy as np

from ._common import (
    add_note,
    circle_points,
    plane_axes,
    record,
    round_mask,
    subplots,
    tip_path_of,
    wall_of,
)

_MARK_NAMES = {"A": "A = tau_0", "A'": "A' = t_0", "A''": "A'' = t_f", "C": "C = t_d"}


def figure_1(t, tip, p_d, q_nc, marks, period, note=None, wall_x=None):
    """One simulated round: q_nc, q_d and the real path, with A (tau_0), A' (t_0),
    A'' (t_f) and C (t_d) marked; right: y and y_d against time with the same instants.

    Args:
        t: saved times, s, ``(N,)``.
        tip: the end effector, m, ``(N, 2)``.
        p_d: the desired tip q_d, m, ``(N, 2)``.
        q_nc: the unconstrained desired tip, m, ``(N, 2)``, or None (not drawn).
        marks: {"A": t, "A'": t, "A''": t, "C": t}, None where the run has no such instant.
        period: the task's period, s (the first round is drawn).
        note: a line below the figure, or None.
        wall_x: the wall's x for the shading, or None (the floor only).
    """
    fig, (a, b) = subplots(1, 2, figsize=(12, 4.8))
    sel = round_mask(t, period)
    plane_axes(a, "One round: q_nc, q_d and the real path", wall_x)
    if q_nc is not None:
        a.plot(q_nc[sel, 0], q_nc[sel, 1], "--", color="tab:gray", lw=1, label="q_nc")
        b.plot(t[sel], q_nc[sel, 1], "--", color="tab:gray", lw=1, label="y_nc")
    a.plot(p_d[sel, 0], p_d[sel, 1], color="tab:red", lw=1, label="q_d")
    a.plot(tip[sel, 0], tip[sel, 1], color="tab:blue", lw=1, label="end-effector")
    b.plot(t[sel], p_d[sel, 1], color="tab:red", lw=1, label="y_d")
    b.plot(t[sel], tip[sel, 1], color="tab:blue", lw=1, label="y")
    for key, tk in marks.items():
        if tk is None:
            continue
        k = int(np.argmin(np.abs(t - tk)))
        a.plot(*tip[k], "o", color="k", ms=5)
        a.annotate(key, tip[k], textcoords="offset points", xytext=(6, 6), fontsize=10)
        b.axvline(tk, color="k", lw=0.7, ls=":")
        b.annotate(_MARK_NAMES[key], (tk, 0.5), rotation=90, fontsize=8, va="top", ha="right")
    a.legend(loc="upper left", fontsize=8)
    b.axhline(0, color="k", lw=1)
    b.set(xlabel="t (s)", ylabel="y (m)", title="Height and the switching instants")
    b.legend(fontsize=8, loc="upper right")
    b.grid(alpha=0.3)
    add_note(fig, note)
    return fig


def figure_1_of(run):
    """Figure 1 of a run of the two-constraint task (``run``: ``t``, ``tip``, ``traj``,
    ``transitions``, ``period``, ``note``): A, A', A'' from its first transition, C from
    the end of its second; q_nc from the run context's tip path."""
    trs = run.transitions
    t1 = trs[0] if trs else {}
    t2 = trs[1] if len(trs) > 1 else {}
    marks = {"A": t1.get("tau0"), "A'": t1.get("first_impact"), "A''": t1.get("end"),
             "C": t2.get("end")}
    path = tip_path_of(run)
    q_nc = circle_points(path, run.t) if path and path.get("type") == "Circle" else None
    return figure_1(run.t, run.tip, record(run, "p_d"), q_nc, marks, run.period, run.note,
                    wall_of(run))
