"""Section 8.5, Figures 14-19: restitution coefficients in (0, 1), the period and the
gain gamma2."""

from __future__ import annotations

import numpy as np

from ._common import (
    add_note,
    colormap,
    draw_circle,
    log_y,
    plane_axes,
    record,
    round_mask,
    subplots,
    tip_path_of,
    wall_of,
)
from ._section_8_4 import figure_torque


def figure_14(t, y, y_star, y_d, period, title="", note=None):
    """y, y_d* and y_d over round 1."""
    fig, ax = subplots(figsize=(9, 4.2))
    sel = round_mask(t, period)
    ax.plot(t[sel], y[sel], color="tab:red", lw=1, label="y")
    ax.plot(t[sel], y_star[sel], color="tab:green", lw=1, label="y_d*")
    ax.plot(t[sel], y_d[sel], color="0.4", lw=0.8, ls=":", label="y_d")
    ax.axhline(0, color="k", lw=1)
    ax.set(xlabel="t (s)", ylabel="y (m)", title=title or "y and y_d* over round 1")
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3)
    add_note(fig, note)
    return fig


def figure_path_and(t, tip, right, period, title, right_kind="y", note=None, wall_x=None,
                    path=None):
    """Left: the path over all rounds (with the desired circle of ``path``); right: y(t)
    (``right_kind="y"``) or the torque ``right`` on theta_1 over round 1 (``"u"``)."""
    fig, (a, b) = subplots(1, 2, figsize=(12, 4.8))
    plane_axes(a, title, wall_x)
    draw_circle(a, path)
    a.plot(tip[:, 0], tip[:, 1], lw=0.8, color="tab:blue")
    if right_kind == "y":
        b.plot(t, tip[:, 1], lw=0.8)
        b.axhline(0, color="k", lw=1)
        b.set(xlabel="t (s)", ylabel="y (m)", title="y")
        b.grid(alpha=0.3)
    else:
        figure_torque(t, right, period, "U_1, first round", ax=b)
    add_note(fig, note)
    return fig


def figure_17(cases, window=(-0.05, 1.5), note=None):
    """Zoom on the floor transitions for several gamma2: ``cases`` = [(label, t, y, y_star,
    taus)]; y (solid) and y_d* (dashed) against t - tau_0 for each round."""
    fig, axes = subplots(1, len(cases), figsize=(4.5 * len(cases), 4), sharey=True)
    cmap = colormap("viridis")
    for ax, (label, t, y, y_star, taus) in zip(np.atleast_1d(axes), cases, strict=True):
        for i, tau in enumerate(taus):
            c = cmap(i / max(1, len(taus) - 1))
            sel = (t >= tau + window[0]) & (t <= tau + window[1])
            ax.plot(t[sel] - tau, y[sel], color=c, lw=1, label=f"round {i + 1}: y")
            ax.plot(t[sel] - tau, y_star[sel], color=c, lw=0.8, ls="--")
        ax.axhline(0, color="k", lw=1)
        ax.set(xlabel="t - tau_0 (s)", title=label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    np.atleast_1d(axes)[0].set_ylabel("y (m); dashed: y_d*")
    add_note(fig, note)
    return fig


def figure_18(cases, period, note=None):
    """Torque on theta_1 over round 1 for several gamma2: ``cases`` = [(label, t, u)]."""
    fig, axes = subplots(1, len(cases), figsize=(4.5 * len(cases), 4), sharey=True)
    for ax, (label, t, u) in zip(np.atleast_1d(axes), cases, strict=True):
        figure_torque(t, u, period, label, ax=ax)
    add_note(fig, note)
    return fig


def figure_19(t, v, period, transition, note=None):
    """V over one round (log) and a zoom on its first transition, from its first impact
    to its end t_f (``transition`` of ``flexcontact.analysis.transitions``, or None)."""
    fig, (a, b) = subplots(1, 2, figsize=(12, 4.2))
    sel = round_mask(t, period)
    a.plot(t[sel], np.maximum(v[sel], 1e-16), lw=0.8)
    log_y(a)
    a.set(xlabel="t (s)", ylabel="V (21)", title="V over round 1")
    a.grid(True, which="both", alpha=0.3)
    if transition is not None:
        lo = transition["first_impact"] or transition["tau0"]
        hi = transition["end"] or lo + 0.5
        lo, hi = lo - 0.02, hi + 0.05
        z = (t >= lo) & (t <= hi)
        b.plot(t[z], v[z], lw=0.8, marker=".", ms=2)
        b.set(title="zoom on the first transition (from its first impact)")
    b.set(xlabel="t (s)", ylabel="V (21)")
    b.grid(alpha=0.3)
    add_note(fig, note)
    return fig


def _notes(runs):
    return "; ".join(r.note for r in runs if r.note) or None


def figure_14_of(run, title):
    """Figure 14 of a run: the tip's y, y_d* (record ``p_star``) and y_d over round 1."""
    return figure_14(run.t, run.tip[:, 1], record(run, "p_star")[:, 1],
                     record(run, "p_d")[:, 1], run.period, title, run.note)


def figure_path_and_of(run, title, right_kind="y"):
    """Figures 15 (``right_kind="y"``) and 16 (``"u"``) of a run."""
    right = None if right_kind == "y" else np.asarray(run.traj.u)
    return figure_path_and(run.t, run.tip, right, run.period, title, right_kind, run.note,
                           wall_of(run), tip_path_of(run))


def figure_17_of(cases):
    """Figure 17 from ``cases`` = [(label, run)]: each run's floor transitions."""
    data = [(label, r.t, r.tip[:, 1], record(r, "p_star")[:, 1],
             [tr["tau0"] for tr in r.floor_transitions()]) for label, r in cases]
    return figure_17(data, note=_notes(r for _, r in cases))


def figure_18_of(cases):
    """Figure 18 from ``cases`` = [(label, run)]."""
    data = [(label, r.t, np.asarray(r.traj.u)) for label, r in cases]
    return figure_18(data, cases[0][1].period, note=_notes(r for _, r in cases))


def figure_19_of(run):
    """Figure 19 of a run: V over round 1 and its first transition."""
    tr = run.transitions[0] if run.transitions else None
    return figure_19(run.t, record(run, "V"), run.period, tr, run.note)
