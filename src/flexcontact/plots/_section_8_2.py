"""Section 8.2, Figures 5 and 6: the path with a perturbation, the control magnitude
per round."""

from __future__ import annotations

import numpy as np

from ._common import add_note, draw_circle, plane_axes, subplots, tip_path_of, wall_of


def figure_5(tip, t, t_pert, wall_x=None, path=None, note=None):
    """End-effector path, dashed after the perturbation at ``t_pert`` (s); the desired
    circle of the tip path summary ``path`` (or None)."""
    fig, ax = subplots(figsize=(6.5, 5.5))
    plane_axes(ax, "End-effector path; dashed: after the perturbation", wall_x)
    draw_circle(ax, path)
    before = t < t_pert
    ax.plot(tip[before, 0], tip[before, 1], color="tab:blue", lw=0.8, label="before")
    ax.plot(tip[~before, 0], tip[~before, 1], "--", color="tab:red", lw=0.8,
            label=f"after the perturbation (t >= {t_pert:g} s)")
    ax.legend(loc="upper left", fontsize=8)
    add_note(fig, note)
    return fig


def figure_6(rounds, note=None):
    """Max |U_1|, |U_2| per round (the control magnitude); ``rounds`` as given by
    ``flexcontact.analysis.rounds``."""
    fig, ax = subplots(figsize=(7, 4.2))
    k = np.array([r["round"] for r in rounds])
    u = np.array([r["max_abs_u"] for r in rounds], dtype=float)
    w = 0.38
    ax.bar(k - w / 2, u[:, 0], w, label="max |U_1|")
    ax.bar(k + w / 2, u[:, 1], w, label="max |U_2|")
    ax.set(xlabel="round k", ylabel="N m", title="Control magnitude per round", xticks=k)
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3, axis="y")
    add_note(fig, note)
    return fig


def figure_5_of(run):
    """Figure 5 of a run with a perturbation (``run.config["perturbation"]["t_on"]``)."""
    return figure_5(run.tip, run.t, run.config["perturbation"]["t_on"], wall_of(run),
                    tip_path_of(run), run.note)


def figure_6_of(run):
    """Figure 6 of a run (``rounds``, ``note``)."""
    return figure_6(run.rounds, run.note)
