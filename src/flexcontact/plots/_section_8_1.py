"""Section 8.1, Figures 2-4: the path over the rounds and V, the floor transitions, the
motor torque with the modes shaded."""

from __future__ import annotations

import numpy as np
from matplotlib.patches import Rectangle

from ._common import (
    MODE_NAMES,
    colormap,
    draw_circle,
    log_y,
    phase_spans,
    plane_axes,
    shade_spans,
    subplots,
    tip_path_of,
    wall_of,
)


def figure_2(traj, tip, period, wall_x=None, path=None):
    """End-effector path over all rounds with the constraints and the desired circle;
    V over the first round.

    Args:
        traj: the closed-loop ``Trajectory`` (records ``p_d``, ``V``).
        tip: the end effector at the saved points, m, ``(N, 2)``.
        period: the task's period, s.
        wall_x: the wall's x, or None (the floor only).
        path: the tip path summary (``Scenario.meta()["task"]["tip_path"]``), or None.
    """
    fig, (a, b) = subplots(1, 2, figsize=(12, 4.8))
    plane_axes(a, "End-effector path", wall_x)
    draw_circle(a, path, label="q_nc (circle)")
    a.plot(tip[:, 0], tip[:, 1], color="tab:blue", lw=1, label="end-effector, all rounds")
    p_d = np.asarray(traj.records["p_d"])
    a.plot(p_d[:, 0], p_d[:, 1], color="tab:red", lw=0.8, alpha=0.8, label="q_d")
    a.legend(loc="upper left", fontsize=8)
    t = np.asarray(traj.t)
    sel = t <= period
    b.plot(t[sel], np.maximum(np.asarray(traj.records["V"])[sel], 1e-16), lw=1)
    log_y(b)
    b.set(xlabel="t (s)", ylabel="V (21)", title="Lyapunov function, first round")
    b.grid(True, which="both", alpha=0.3)
    return fig


def figure_3(traj, transitions, window=(-0.05, 0.6)):
    """Zoom on the floor transitions: y_d* (solid) and y_d (dotted) against t - tau_0 for
    every round. ``transitions``: those of ``flexcontact.analysis.transitions``; the ones
    that add the system's constraint 1 alone are drawn."""
    fig, ax = subplots(figsize=(8, 4.8))
    t = np.asarray(traj.t)
    q_star = np.asarray(traj.records["q_star"])
    q_d = np.asarray(traj.records["q_d"])
    cmap = colormap("viridis")
    firsts = [tr for tr in transitions if tr["constraints"] == [1]]
    for i, tr in enumerate(firsts):
        sel = (t >= tr["tau0"] + window[0]) & (t <= tr["tau0"] + window[1])
        c = cmap(i / max(1, len(firsts) - 1))
        ax.plot(t[sel] - tr["tau0"], q_star[sel, 0], color=c, lw=1.2,
                label=f"round {tr['round']}: y_d*, V(tau0) = {tr['V_tau0']:.2e}")
        ax.plot(t[sel] - tr["tau0"], q_d[sel, 0], color=c, lw=0.8, ls=":")
    ax.axhline(0, color="k", lw=1)
    ax.set(xlabel="t - tau_0 (s)", ylabel="y (m)",
           title="Transitions I_k onto the floor: q_d* (solid), q_d (dotted)")
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3)
    return fig


def figure_4(traj, period, motor=0):
    """The torque of one motor over the first round, with the phases shaded by mode."""
    fig, ax = subplots(figsize=(9, 4.2))
    t = np.asarray(traj.t)
    sel = t <= period
    ax.plot(t[sel], np.asarray(traj.u)[sel, motor], lw=0.8)
    mode = np.asarray(traj.records["mode"])[sel]
    colors = colormap("Pastel1")
    shade_spans(ax, [(lo, hi, colors(int(mode[k]) % 9)) for lo, hi, k in
                     phase_spans(t[sel], np.asarray(traj.records["phase"])[sel])], alpha=0.5)
    handles = [Rectangle((0, 0), 1, 1, color=colors(i % 9), alpha=0.5)
               for i in range(len(MODE_NAMES))]
    ax.legend(handles, MODE_NAMES, fontsize=7, ncol=3, loc="upper right")
    ax.set(xlabel="t (s)", ylabel=f"U_{motor + 1} (N m)",
           title=f"Motor torque on theta_{motor + 1}, first round")
    ax.grid(alpha=0.3)
    return fig


def figure_2_of(run):
    """Figure 2 of a run (``traj``, ``tip``, ``period``), the wall and the circle from its
    run context."""
    return figure_2(run.traj, run.tip, run.period, wall_of(run), tip_path_of(run))


def figure_3_of(run):
    """Figure 3 of a run (``traj``, ``transitions``)."""
    return figure_3(run.traj, run.transitions)


def figure_4_of(run):
    """Figure 4 of a run (``traj``, ``period``)."""
    return figure_4(run.traj, run.period)
