"""Section 8.4, Figures 9-13: the end-effector coordinates and the torque on theta_1
with the rigid-joint controller and with the report's controller."""

from __future__ import annotations

import numpy as np

from ._common import add_note, record, round_mask, subplots


def figure_coordinates(t, tip, p_d, title, note=None):
    """x(t), y(t) of the end effector beside x_d, y_d (Figures 9, 10, 12)."""
    fig, (a, b) = subplots(1, 2, figsize=(12, 4.2))
    for ax, i, name in ((a, 0, "x"), (b, 1, "y")):
        ax.plot(t, p_d[:, i], color="tab:red", lw=0.8, label=f"{name}_d")
        ax.plot(t, tip[:, i], color="tab:blue", lw=0.8, label=name)
        ax.set(xlabel="t (s)", ylabel=f"{name} (m)", title=f"{title}: {name}")
        ax.legend(fontsize=8, loc="upper right")
        ax.grid(alpha=0.3)
    add_note(fig, note)
    return fig


def figure_torque(t, u, period, title, motor=0, note=None, ax=None):
    """The torque of one motor over the first round (Figures 11, 13, 16 right, 18); drawn
    on ``ax`` when given (then None is returned), else on a new figure."""
    fig = None
    if ax is None:
        fig, ax = subplots(figsize=(9, 4.2))
    sel = round_mask(t, period)
    ax.plot(t[sel], u[sel, motor], lw=0.7)
    ax.set(xlabel="t (s)", ylabel=f"U_{motor + 1} (N m)", title=title)
    ax.grid(alpha=0.3)
    if fig is not None:
        add_note(fig, note)
    return fig


def figure_coordinates_of(run, title):
    """The coordinates figure of a run, up to its first failed step."""
    v = run.valid
    return figure_coordinates(run.t[v], run.tip[v], record(run, "p_d")[v], title, run.note)


def figure_torque_of(run, title):
    """The torque figure of a run, up to its first failed step."""
    v = run.valid
    return figure_torque(run.t[v], np.asarray(run.traj.u)[v], run.period, title,
                         note=run.note)
