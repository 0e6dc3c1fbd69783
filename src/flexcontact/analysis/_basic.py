"""Summary metrics of an uncontrolled run: impacts, penetration, energy."""

from __future__ import annotations

import numpy as np

from ..integrate import STEP_STATUS
from ._results import Impact

IMPACT_SPEED = 1e-6
"""Approach speed above which a positive impulse counts as an impact, in gap units per
second (m/s for a half-plane): U_{k-1} < -IMPACT_SPEED at the step before (the default of
``impact_events`` and of the ``impact_speed`` of ``weak_stability`` in
``closed_loop_summary``)."""


def transition_end(mode: np.ndarray, k_post: int) -> int | None:
    """The index of t_f of a transition whose POST phase starts at ``k_post``: the first
    step after it that is not POST, passing over constrained phases that a POST phase
    follows again (a transition the certified design resumed when the contact opened
    after an early t_f); None if the run ends first."""
    from ..control import MODE

    def first(mask, start):
        idx = np.nonzero(mask[start:])[0]
        return start + int(idx[0]) if idx.size else None

    f = first(mode != MODE.POST, k_post)
    while f is not None and mode[f] == MODE.CONSTRAINED:
        after = first(mode != MODE.CONSTRAINED, f)
        if after is None or mode[after] != MODE.POST:
            break
        f = first(mode != MODE.POST, after)
    return f


def run_period(traj, period: float | None = None) -> float | None:
    """``period`` if given, else the task's cycle from the trajectory's run context
    (``Trajectory.meta["period"]``, s), else None (the whole run is one round)."""
    if period is not None:
        return float(period)
    meta = getattr(traj, "meta", None) or {}
    value = meta.get("period")
    return None if value is None else float(value)


def impact_events(traj, speed: float = IMPACT_SPEED) -> list[Impact]:
    """The impacts of a run: steps where a constraint receives a positive impulse while
    its gap velocity before the step was approaching (U_{k-1} < -speed).

    Persistent contact (U = 0 to round-off) and the contact force that builds up
    while a penetrated point moves out are not impacts. Returns ``Impact`` s (``step``,
    ``t``, ``constraint`` (0-based), ``impulse``, ``approach_velocity``) sorted by step.
    """
    imp = np.asarray(traj.impulses)
    if imp.size == 0:
        return []
    u = np.asarray(traj.normal_velocity)
    hit = np.zeros_like(imp, dtype=bool)
    hit[1:] = (imp[1:] > 0) & (u[:-1] < -speed)
    events = []
    for k, i in zip(*np.nonzero(hit), strict=True):
        events.append(Impact(step=int(k) * traj.save_every, t=float(traj.t[k]),
                             constraint=int(i), impulse=float(imp[k, i]),
                             approach_velocity=float(u[k - 1, i])))
    events.sort(key=lambda e: (e.step, e.constraint))
    return events


def basic_summary(traj, scenario=None) -> dict:
    """A JSON-ready summary: steps, status, impacts, penetration, energy."""
    traj = traj.to_numpy()
    fail = traj.first_failure()
    gaps = traj.gaps
    summary = {
        "scenario": traj.meta.get("scenario"),
        "params": traj.meta.get("params", {}),
        "constraints": traj.meta.get("constraints", []),
        "steps": traj.n_steps,
        "h": traj.h,
        "t_final": float(traj.t[-1]),
        "status": "ok" if fail is None else f"failed: {traj.failure_message()}",
        "first_failure": None if fail is None else {
            "step": fail[0] * traj.save_every, "t": float(traj.t[fail[0]]),
            "code": STEP_STATUS(fail[1]).name},
        "max_penetration": float(max(0.0, -np.min(gaps))) if gaps.size else 0.0,
        "impacts": [ev.to_dict() for ev in impact_events(traj)],
        "newton_iterations": {"mean": float(np.mean(traj.newton_iterations[1:])),
                              "max": int(np.max(traj.newton_iterations))},
        "kinetic_energy_final": float(traj.kinetic_energy[-1]),
        "backend": traj.meta.get("backend"),
    }
    if traj.meta.get("backend_note"):
        summary["backend_note"] = traj.meta["backend_note"]
    summary["n_impacts"] = len(summary["impacts"])
    return summary
