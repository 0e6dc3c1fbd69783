"""Summary metrics of an uncontrolled run: impacts, penetration, energy."""

from __future__ import annotations

import numpy as np

from ..integrate import STEP_STATUS


def impact_events(traj, threshold: float = 0.0) -> list[dict]:
    """Steps where a constraint receives an impulse after a step without one.

    Returns a list of ``{"step", "t", "constraint" (0-based), "impulse",
    "normal_velocity_before"}``; an impact is the first step of a run of
    positive impulses on a constraint (persistent contact counts once).
    """
    imp = np.asarray(traj.impulses)
    events = []
    if imp.size == 0:
        return events
    pos = imp > threshold
    start = pos & ~np.vstack([np.zeros((1, imp.shape[1]), bool), pos[:-1]])
    for k, i in zip(*np.nonzero(start), strict=True):
        events.append({"step": int(k) * traj.save_every, "t": float(traj.t[k]),
                       "constraint": int(i), "impulse": float(imp[k, i])})
    events.sort(key=lambda e: (e["step"], e["constraint"]))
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
        "impacts": impact_events(traj),
        "newton_iterations": {"mean": float(np.mean(traj.newton_iterations[1:])),
                              "max": int(np.max(traj.newton_iterations))},
        "kinetic_energy_final": float(traj.kinetic_energy[-1]),
    }
    summary["n_impacts"] = len(summary["impacts"])
    return summary
