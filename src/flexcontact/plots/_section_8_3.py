"""Section 8.3, Figures 7 and 8: the tangential approach (nu = 0) of one constraint."""

from __future__ import annotations

import numpy as np

from ._common import add_note, draw_circle, log_y, plane_axes, record, subplots, tip_path_of


def figure_7(t, tip, p_d, path=None, note=None):
    """Tangential approach: the path in the plane with the desired circle (tip path
    summary ``path``, or None); y(t) and y_d(t) near the floor on a log scale."""
    fig, (a, b) = subplots(1, 2, figsize=(12, 4.8))
    plane_axes(a, "Single constraint, tangential approach (nu = 0)")
    draw_circle(a, path, label="q_nc")
    a.plot(p_d[:, 0], p_d[:, 1], color="tab:red", lw=1, label="q_d")
    a.plot(tip[:, 0], tip[:, 1], color="tab:blue", lw=1, label="end-effector")
    a.legend(fontsize=8, loc="upper right")
    # Log scale: y decreasing to the floor shows as a straight-ish descent; a contact
    # shows as the curve dropping to the bottom of the axis (clamped at 1e-9 m).
    floor_ = 1e-9
    b.plot(t, np.maximum(tip[:, 1], floor_), lw=1, label="y")
    b.plot(t, np.maximum(p_d[:, 1], floor_), lw=1, ls="--", label="y_d")
    log_y(b)
    b.set(xlabel="t (s)", ylabel="y (m), log scale", ylim=(floor_ / 2, 1.0),
          title="y decreasing to the floor (log scale, floor at 1e-9 m)")
    b.legend(fontsize=8, loc="upper right")
    b.grid(alpha=0.3)
    add_note(fig, note)
    return fig


def figure_8(t, v, windows=None, note=None):
    """V on a log scale over the whole run and two zooms (``windows``: (start, end) pairs,
    s; default the whole run, its last two thirds and its last third)."""
    windows = windows or [(t[0], t[-1]), (t[-1] / 3, t[-1]), (2 * t[-1] / 3, t[-1])]
    fig, axes = subplots(1, len(windows), figsize=(4.2 * len(windows), 4))
    for ax, (lo, hi) in zip(np.atleast_1d(axes), windows, strict=True):
        sel = (t >= lo) & (t <= hi)
        ax.plot(t[sel], np.maximum(v[sel], 1e-30), lw=1)
        log_y(ax)
        ax.set(xlabel="t (s)", ylabel="V (21)", title=f"V, {lo:.0f}-{hi:.0f} s")
        ax.grid(True, which="both", alpha=0.3)
    add_note(fig, note)
    return fig


def figure_7_of(run):
    """Figure 7 of a run (``t``, ``tip``, ``traj``, ``note``)."""
    return figure_7(run.t, run.tip, record(run, "p_d"), tip_path_of(run), run.note)


def figure_8_of(run):
    """Figure 8 of a run (``t``, ``traj``, ``note``)."""
    return figure_8(run.t, record(run, "V"), note=run.note)
