"""Figures 2-4 of Section 8.1 from a closed-loop trajectory."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..control import MODE_SHORT_LABELS  # noqa: E402
from ..io import atomic_path  # noqa: E402

#: Legend of the shading of the modes (``flexcontact.control.MODE``), in mode order.
MODE_NAMES = [MODE_SHORT_LABELS[m] for m in sorted(MODE_SHORT_LABELS)]


def save_figure(fig, path) -> None:
    """Save a figure as PNG atomically and close it."""
    with atomic_path(path, ".png") as tmp:
        fig.savefig(tmp, dpi=120, format="png", bbox_inches="tight")
    plt.close(fig)


def _constraints(ax, wall_x=0.7):
    ax.axhline(0.0, color="k", lw=1.2)
    ax.axvline(wall_x, color="k", lw=1.2)
    ax.fill_between([-0.2, 1.3], -0.6, 0.0, color="0.85", zorder=0)
    ax.fill_betweenx([-0.6, 0.9], wall_x, 1.3, color="0.85", zorder=0)


def figure_2(traj, tip, period=10.0, wall_x=0.7):
    """End-effector path over all rounds with the constraints; V over the first round."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.8))
    _constraints(a, wall_x)
    th = np.linspace(0, 2 * np.pi, 400)
    a.plot(wall_x + 0.5 * np.cos(th), 0.5 * np.sin(th), "--", color="tab:gray", lw=1,
           label="q_nc (circle)")
    a.plot(tip[:, 0], tip[:, 1], color="tab:blue", lw=1, label="end-effector, all rounds")
    p_d = np.asarray(traj.records["p_d"])
    a.plot(p_d[:, 0], p_d[:, 1], color="tab:red", lw=0.8, alpha=0.8, label="q_d")
    a.set(xlabel="x (m)", ylabel="y (m)", title="End-effector path", xlim=(0.0, 1.0),
          ylim=(-0.15, 0.85), aspect="equal")
    a.legend(loc="upper left", fontsize=8)
    t = np.asarray(traj.t)
    sel = t <= period
    b.semilogy(t[sel], np.maximum(np.asarray(traj.records["V"])[sel], 1e-16), lw=1)
    b.set(xlabel="t (s)", ylabel="V (21)", title="Lyapunov function, first round")
    b.grid(True, which="both", alpha=0.3)
    return fig


def figure_3(traj, transitions, window=(-0.05, 0.6)):
    """Zoom on the floor transitions: y and y_d* against t - tau_0 for every round."""
    fig, ax = plt.subplots(figsize=(8, 4.8))
    t = np.asarray(traj.t)
    q_star = np.asarray(traj.records["q_star"])
    q_d = np.asarray(traj.records["q_d"])
    cmap = plt.get_cmap("viridis")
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


def figure_4(traj, period=10.0, motor=0):
    """The motor torque on theta_1 over the first round, with the phases shaded."""
    fig, ax = plt.subplots(figsize=(9, 4.2))
    t = np.asarray(traj.t)
    sel = t <= period
    u = np.asarray(traj.u)[sel, motor]
    ax.plot(t[sel], u, lw=0.8)
    mode = np.asarray(traj.records["mode"])[sel]
    phase = np.asarray(traj.records["phase"])[sel]
    colors = plt.get_cmap("Pastel1")
    start = 0
    for k in range(1, len(phase) + 1):
        if k == len(phase) or phase[k] != phase[start]:
            ax.axvspan(t[sel][start], t[sel][k - 1], color=colors(int(mode[start]) % 9),
                       alpha=0.5, lw=0)
            start = k
    handles = [plt.Rectangle((0, 0), 1, 1, color=colors(i % 9), alpha=0.5)
               for i in range(len(MODE_NAMES))]
    ax.legend(handles, MODE_NAMES, fontsize=7, ncol=3, loc="upper right")
    ax.set(xlabel="t (s)", ylabel=f"U_{motor + 1} (N m)",
           title=f"Motor torque on theta_{motor + 1}, first round")
    ax.grid(alpha=0.3)
    return fig
