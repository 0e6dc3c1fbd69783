"""The figure of any closed-loop task: task coordinates, V and contact forces against
time, the phases shaded by mode."""

from __future__ import annotations

import numpy as np

from ._common import TASK_MODE_COLOURS, log_y, phase_spans, shade_spans, subplots


def _shade(ax, t, phase, mode):
    spans = [(lo, hi, TASK_MODE_COLOURS.get(int(mode[k]))) for lo, hi, k in phase_spans(t, phase)]
    shade_spans(ax, [s for s in spans if s[2] is not None], alpha=0.12)


def figure_task(traj, coordinate_names, constraint_names, task_constraints):
    """Three panels against time: task coordinates q and q_d; V (21); contact force
    lambda = P / h and lambda_d on the task's constraints. Shading: orange transition
    before its first impact, red after it, green constrained, purple release.

    Args:
        traj: the closed-loop ``Trajectory`` (records ``q``, ``q_d``, ``V``, ``lambda_d``,
            ``phase``, ``mode``).
        coordinate_names: the names of the task coordinates.
        constraint_names: the names of the system's constraints.
        task_constraints: the 0-based rows of the system's constraints that are the task's.
    """
    rec = traj.records
    t = np.asarray(traj.t)
    phase, mode = np.asarray(rec["phase"]), np.asarray(rec["mode"])
    q, qd = np.asarray(rec["q"]), np.asarray(rec["q_d"])
    fig, axes = subplots(3, 1, figsize=(10, 8.5), sharex=True)
    a, b, c = axes
    for i, name in enumerate(coordinate_names):
        line, = a.plot(t, q[:, i], lw=1.1, label=f"{name}")
        a.plot(t, qd[:, i], "--", lw=0.9, color=line.get_color(), label=f"{name} desired")
    a.axhline(0.0, color="k", lw=0.6)
    a.set(ylabel="task coordinates q", title="Task coordinates (dashed: q_d)")
    a.legend(fontsize=7, ncol=2, loc="upper right")
    b.plot(t, np.maximum(np.asarray(rec["V"]), 1e-30), lw=1)
    log_y(b)
    b.set(ylabel="V (21)")
    b.grid(True, which="both", alpha=0.3)
    h = float(traj.h) * int(getattr(traj, "save_every", 1))
    force = np.asarray(traj.impulses) / h
    lam_d = np.asarray(rec["lambda_d"])
    for i in task_constraints:
        f_next = np.r_[force[1:, i], 0.0]
        line, = c.plot(t, f_next, lw=0.9, label=f"lambda, {constraint_names[i]}")
        c.plot(t, lam_d[:, i], "--", lw=0.9, color=line.get_color(), label="lambda_d")
    c.set(xlabel="t (s)", ylabel="contact force (N)", title="Contact forces (dashed: desired)")
    finite = np.r_[lam_d[:, list(task_constraints)].ravel(), 1.0]
    c.set_ylim(-0.1 * finite.max(), 3.0 * max(finite.max(), 1e-9))
    c.legend(fontsize=7, loc="upper right")
    for ax in axes:
        _shade(ax, t, phase, mode)
    fig.tight_layout()
    return fig


def figure_task_of(traj):
    """The task figure of a closed-loop trajectory, from its run context
    (``traj.meta["task"]``: the coordinates and the task's constraints)."""
    task = traj.meta["task"]
    return figure_task(traj, task["coordinates"], traj.meta["constraints"],
                       tuple(task["constraints"]))
