"""Figures 1 and 5-19 of Section 8 (report numbering) from closed-loop trajectories.

Every function takes NumPy arrays / ``Trajectory`` objects and returns a Matplotlib
figure; ``save_figure`` writes it. A run that failed is drawn up to its failure.
"""

from __future__ import annotations

import numpy as np

from ._figures import _constraints, plt


def _round(t, period, k=1):
    return (t >= (k - 1) * period) & (t <= k * period)


def _circle(ax, centre=(0.7, 0.0), radius=0.5, **kw):
    th = np.linspace(0, 2 * np.pi, 400)
    ax.plot(centre[0] + radius * np.cos(th), centre[1] + radius * np.sin(th), "--",
            color="tab:gray", lw=1, **kw)


def _xy(ax, title, wall_x=0.7):
    if wall_x is not None:
        _constraints(ax, wall_x)
    else:
        ax.axhline(0.0, color="k", lw=1.2)
        ax.fill_between([-0.2, 1.3], -0.6, 0.0, color="0.85", zorder=0)
    ax.set(xlabel="x (m)", ylabel="y (m)", title=title, xlim=(0.0, 1.0), ylim=(-0.15, 0.85),
           aspect="equal")


def _note(fig, note):
    if note:
        fig.text(0.5, -0.02, note, ha="center", va="top", fontsize=8, color="tab:red")


def figure_1(t, tip, p_d, q_nc, marks, period=10.0, note=None):
    """One simulated round: q_nc, q_d and the real path, with A (tau_0), A' (t_0),
    A'' (t_f) and C (t_d) marked; right: y and y_d against time with the same instants.

    ``marks``: {"A": t, "A'": t, "A''": t, "C": t} (None where the run has no such instant).
    """
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.8))
    sel = _round(t, period)
    _xy(a, "One round: q_nc, q_d and the real path")
    a.plot(q_nc[sel, 0], q_nc[sel, 1], "--", color="tab:gray", lw=1, label="q_nc")
    a.plot(p_d[sel, 0], p_d[sel, 1], color="tab:red", lw=1, label="q_d")
    a.plot(tip[sel, 0], tip[sel, 1], color="tab:blue", lw=1, label="end-effector")
    b.plot(t[sel], q_nc[sel, 1], "--", color="tab:gray", lw=1, label="y_nc")
    b.plot(t[sel], p_d[sel, 1], color="tab:red", lw=1, label="y_d")
    b.plot(t[sel], tip[sel, 1], color="tab:blue", lw=1, label="y")
    names = {"A": "A = tau_0", "A'": "A' = t_0", "A''": "A'' = t_f", "C": "C = t_d"}
    for key, tk in marks.items():
        if tk is None:
            continue
        k = int(np.argmin(np.abs(t - tk)))
        a.plot(*tip[k], "o", color="k", ms=5)
        a.annotate(key, tip[k], textcoords="offset points", xytext=(6, 6), fontsize=10)
        b.axvline(tk, color="k", lw=0.7, ls=":")
        b.annotate(names[key], (tk, 0.5), rotation=90,
                   fontsize=8, va="top", ha="right")
    a.legend(loc="upper left", fontsize=8)
    b.axhline(0, color="k", lw=1)
    b.set(xlabel="t (s)", ylabel="y (m)", title="Height and the switching instants")
    b.legend(fontsize=8, loc="upper right")
    b.grid(alpha=0.3)
    _note(fig, note)
    return fig


def figure_5(tip, t, t_pert, wall_x=0.7, note=None):
    """End-effector path, dashed after the perturbation at ``t_pert``."""
    fig, ax = plt.subplots(figsize=(6.5, 5.5))
    _xy(ax, "End-effector path; dashed: after the perturbation", wall_x)
    _circle(ax)
    before = t < t_pert
    ax.plot(tip[before, 0], tip[before, 1], color="tab:blue", lw=0.8, label="before")
    ax.plot(tip[~before, 0], tip[~before, 1], "--", color="tab:red", lw=0.8,
            label=f"after the perturbation (t >= {t_pert:g} s)")
    ax.legend(loc="upper left", fontsize=8)
    _note(fig, note)
    return fig


def figure_6(rounds, note=None):
    """Max |U_1|, |U_2| per round (control magnitude)."""
    fig, ax = plt.subplots(figsize=(7, 4.2))
    k = np.array([r["round"] for r in rounds])
    u = np.array([r["max_abs_u"] for r in rounds], dtype=float)
    w = 0.38
    ax.bar(k - w / 2, u[:, 0], w, label="max |U_1|")
    ax.bar(k + w / 2, u[:, 1], w, label="max |U_2|")
    ax.set(xlabel="round k", ylabel="N m", title="Control magnitude per round", xticks=k)
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3, axis="y")
    _note(fig, note)
    return fig


def figure_7(t, tip, p_d, centre=(0.4, 0.0), radius=0.3, note=None):
    """Tangential approach: path in the plane; y(t) zoomed near the floor."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.8))
    _xy(a, "Single constraint, tangential approach (nu = 0)", None)
    _circle(a, centre, radius, label="q_nc")
    a.plot(p_d[:, 0], p_d[:, 1], color="tab:red", lw=1, label="q_d")
    a.plot(tip[:, 0], tip[:, 1], color="tab:blue", lw=1, label="end-effector")
    a.legend(fontsize=8, loc="upper right")
    # Log scale: y decreasing to the floor shows as a straight-ish descent; a contact
    # shows as the curve dropping to the bottom of the axis (clamped at 1e-9 m).
    floor_ = 1e-9
    b.semilogy(t, np.maximum(tip[:, 1], floor_), lw=1, label="y")
    b.semilogy(t, np.maximum(p_d[:, 1], floor_), lw=1, ls="--", label="y_d")
    b.set(xlabel="t (s)", ylabel="y (m), log scale", ylim=(floor_ / 2, 1.0),
          title="y decreasing to the floor (log scale, floor at 1e-9 m)")
    b.legend(fontsize=8, loc="upper right")
    b.grid(alpha=0.3)
    _note(fig, note)
    return fig


def figure_8(t, v, windows=None, note=None):
    """V on log scale over the whole run and zooms."""
    windows = windows or [(t[0], t[-1]), (t[-1] / 3, t[-1]), (2 * t[-1] / 3, t[-1])]
    fig, axes = plt.subplots(1, len(windows), figsize=(4.2 * len(windows), 4))
    for ax, (lo, hi) in zip(np.atleast_1d(axes), windows, strict=True):
        sel = (t >= lo) & (t <= hi)
        ax.semilogy(t[sel], np.maximum(v[sel], 1e-30), lw=1)
        ax.set(xlabel="t (s)", ylabel="V (21)", title=f"V, {lo:.0f}-{hi:.0f} s")
        ax.grid(True, which="both", alpha=0.3)
    _note(fig, note)
    return fig


def figure_coordinates(t, tip, p_d, title, note=None):
    """x(t), y(t) of the end-effector beside x_d, y_d (Figures 9, 10, 12)."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.2))
    for ax, i, name in ((a, 0, "x"), (b, 1, "y")):
        ax.plot(t, p_d[:, i], color="tab:red", lw=0.8, label=f"{name}_d")
        ax.plot(t, tip[:, i], color="tab:blue", lw=0.8, label=name)
        ax.set(xlabel="t (s)", ylabel=f"{name} (m)", title=f"{title}: {name}")
        ax.legend(fontsize=8, loc="upper right")
        ax.grid(alpha=0.3)
    _note(fig, note)
    return fig


def figure_torque(t, u, period, title, motor=0, note=None, ax=None):
    """U on theta_1 over the first round (Figures 11, 13, 16 right, 18)."""
    fig = None
    if ax is None:
        fig, ax = plt.subplots(figsize=(9, 4.2))
    sel = _round(t, period)
    ax.plot(t[sel], u[sel, motor], lw=0.7)
    ax.set(xlabel="t (s)", ylabel=f"U_{motor + 1} (N m)", title=title)
    ax.grid(alpha=0.3)
    if fig is not None:
        _note(fig, note)
    return fig


def figure_14(t, y, y_star, y_d, period=10.0, title="", note=None):
    """y and y_d* over round 1 (and y_d)."""
    fig, ax = plt.subplots(figsize=(9, 4.2))
    sel = _round(t, period)
    ax.plot(t[sel], y[sel], color="tab:red", lw=1, label="y")
    ax.plot(t[sel], y_star[sel], color="tab:green", lw=1, label="y_d*")
    ax.plot(t[sel], y_d[sel], color="0.4", lw=0.8, ls=":", label="y_d")
    ax.axhline(0, color="k", lw=1)
    ax.set(xlabel="t (s)", ylabel="y (m)", title=title or "y and y_d* over round 1")
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3)
    _note(fig, note)
    return fig


def figure_path_and(t, tip, right, period, title, right_kind="y", note=None):
    """Left: the path over all rounds; right: y(t) or the torque on theta_1 over round 1."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.8))
    _xy(a, title)
    _circle(a)
    a.plot(tip[:, 0], tip[:, 1], lw=0.8, color="tab:blue")
    if right_kind == "y":
        b.plot(t, tip[:, 1], lw=0.8)
        b.axhline(0, color="k", lw=1)
        b.set(xlabel="t (s)", ylabel="y (m)", title="y")
        b.grid(alpha=0.3)
    else:
        figure_torque(t, right, period, "U_1, first round", ax=b)
    _note(fig, note)
    return fig


def figure_17(cases, window=(-0.05, 1.5), note=None):
    """Zoom on the floor transitions for several gamma2: ``cases`` = [(label, t, y, y_star,
    taus)]; y (solid) and y_d* (dashed) against t - tau_0 for each round."""
    fig, axes = plt.subplots(1, len(cases), figsize=(4.5 * len(cases), 4), sharey=True)
    cmap = plt.get_cmap("viridis")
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
    _note(fig, note)
    return fig


def figure_18(cases, period, note=None):
    """Torque on theta_1 over round 1 for several gamma2: ``cases`` = [(label, t, u)]."""
    fig, axes = plt.subplots(1, len(cases), figsize=(4.5 * len(cases), 4), sharey=True)
    for ax, (label, t, u) in zip(np.atleast_1d(axes), cases, strict=True):
        figure_torque(t, u, period, label, ax=ax)
    _note(fig, note)
    return fig


def figure_19(t, v, period, transition, note=None):
    """V over one round (log) and a zoom on its first transition [tau_0, t_f]."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.2))
    sel = _round(t, period)
    a.semilogy(t[sel], np.maximum(v[sel], 1e-16), lw=0.8)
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
    _note(fig, note)
    return fig
