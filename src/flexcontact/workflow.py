"""One path from a scenario to its results: simulate, analyse, write, draw.

    import flexcontact as fc
    summary = fc.run_scenario(fc.scenarios.load("paper-8.1", rounds=1), "runs/one-round")

``run_scenario`` is what ``flexcontact run NAME --out DIR`` does for every scenario. It
reads the run context the scenario gives its trajectory (``Scenario.meta``: the period,
the task's constraints and coordinates, the figures to draw) and, for the end-effector
figures, the scenario's arm and wall; no scenario needs code of its own.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from . import io, plots
from ._checks import ConfigError
from .analysis import basic_summary, closed_loop_summary, end_effector_path
from .integrate import simulate

__all__ = ["FIGURES", "run_scenario"]


class _Finished:
    """A finished run as the ``plots.figure_*_of`` functions read it."""

    def __init__(self, traj, summary, sc):
        self.traj, self.summary = traj, summary
        self.t = traj.t
        self.period = traj.meta["period"]
        self.transitions = summary["transitions"]
        self.tip = end_effector_path(traj, sc.system.model.rigid)
        self.note = None


def _draw(fn):
    return lambda traj, summary, sc: fn(_Finished(traj, summary, sc))


FIGURES: dict[str, tuple[str, Callable]] = {
    "task": ("task.png", lambda traj, summary, sc: plots.figure_task_of(traj)),
    "figure_2": ("figure2.png", _draw(plots.figure_2_of)),
    "figure_3": ("figure3.png", _draw(plots.figure_3_of)),
    "figure_4": ("figure4.png", _draw(plots.figure_4_of)),
}
"""The figures a run can draw, name -> (file name, ``fn(traj, summary, scenario)``):
``task`` (task coordinates, V and contact forces against time, any closed loop) and the
report's Figures 2-4 (the two-constraint circle of Section 8.1). A scenario names its
own in ``extras["figures"]``."""


def run_scenario(sc, out, *, progress: bool = True) -> dict:
    """Simulate a scenario and write its results to the folder ``out``.

    Writes ``trajectory.h5`` (the trajectory and its run context), ``summary.json`` (for a
    closed loop: transitions, rounds, constrained phases, Proposition 2, V(tau_0); else
    steps, impacts, penetration, energy) and the scenario's figures (``FIGURES``), each
    file atomically.

    Args:
        sc: a ``Scenario`` (``flexcontact.scenarios.load``).
        out: the output folder (created if missing).
        progress: show a progress bar while simulating.

    Returns:
        The summary (the content of ``summary.json``).
    """
    unknown = [name for name in sc.extras.get("figures", ()) if name not in FIGURES]
    if unknown:
        raise ConfigError(f"extras['figures']: unknown figure(s) {unknown}; allowed: "
                          f"{', '.join(FIGURES)}")
    out = Path(out)
    t_start = time.perf_counter()
    traj = simulate(sc, progress=progress)
    wall = time.perf_counter() - t_start
    task = traj.meta.get("task")
    if task is None:
        summary = basic_summary(traj, sc)
    else:
        summary = closed_loop_summary(traj, sc.system.model.rigid, traj.meta.get("period"))
        summary["phase_labels"] = task["phases"]
        summary["task_coordinates"] = task["coordinates"]
    summary["wall_time_s"] = wall
    out.mkdir(parents=True, exist_ok=True)
    traj.save(out / "trajectory.h5")
    io.write_json(out / "summary.json", summary)
    for name in traj.meta.get("figures", []):
        filename, draw = FIGURES[name]
        plots.save_figure(draw(traj, summary, sc), out / filename)
    return summary
