"""One path from a scenario to its results: simulate, analyse, write, draw.

    import flexcontact as fc
    result = fc.run_scenario(fc.scenarios.load("paper-8.1", rounds=1), "runs/one-round")
    result.summary["transitions"][0]["V_tau0"]

``run_scenario`` is what ``flexcontact run NAME --out DIR`` does for every scenario. It
reads the run context the scenario gives its trajectory (``Scenario.meta``: the period,
the task's constraints and coordinates, the figures to draw) and, for the end-effector
figures, the scenario's arm and wall; no scenario needs code of its own.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import equinox as eqx

from . import _drawing, io
from ._checks import ConfigError
from ._drawing import FIGURE_FILES
from .analysis import basic_summary, closed_loop_summary, end_effector_path
from .integrate import simulate

__all__ = ["FIGURES", "ScenarioRun", "run_scenario", "summarize"]


FIGURES: dict[str, str] = FIGURE_FILES
"""The figures a run can draw, name -> file name: ``task`` (task coordinates, V and
contact forces against time, any closed loop) and the report's Figures 2-4 (the
two-constraint circle of Section 8.1). A scenario names its own in
``extras["figures"]``. They are drawn by ``flexcontact.plots.RUN_FIGURES``, in a worker
process (``flexcontact._drawing``)."""


@dataclasses.dataclass(frozen=True)
class ScenarioRun:
    """What ``run_scenario`` did: the trajectory, its summary and the files it wrote."""

    trajectory: Any
    """The ``Trajectory`` (with its run context, ``meta``)."""
    summary: dict
    """The summary, as written to the summary file (see ``summarize``)."""
    files: dict
    """What was written, ``"trajectory"``, ``"summary"`` and each figure's name -> its
    path."""


def summarize(traj, sc, refined=None) -> dict:
    """The summary of a run of the scenario ``sc``: for a closed loop (a run context with
    a task) ``analysis.closed_loop_summary`` (transitions, rounds, constrained phases,
    Proposition 2, V(tau_0)) with the task's phase labels and coordinates, else
    ``analysis.basic_summary`` (steps, impacts, penetration, energy). ``refined``: the same
    run at a smaller step (Proposition 2's (b) above the measured floor)."""
    task = traj.meta.get("task")
    if task is None:
        return basic_summary(traj, sc)
    summary = closed_loop_summary(traj, sc.system.model.rigid, traj.meta.get("period"),
                                  refined=refined)
    summary["phase_labels"] = task["phases"]
    summary["task_coordinates"] = task["coordinates"]
    return summary


def _check_figures(names, what: str) -> tuple:
    names = tuple(names)
    unknown = [name for name in names if name not in FIGURES]
    if unknown:
        raise ConfigError(f"{what}: unknown figure(s) {unknown}; allowed: {', '.join(FIGURES)}")
    return names


def run_scenario(sc, out, *, progress: bool = True, controller=None, chunk: int | None = None,
                 meta: dict | None = None, figures=None, name: str | None = None,
                 attrs: dict | None = None, refine: int = 0) -> ScenarioRun:
    """Simulate a scenario and write its results to the folder ``out``.

    Writes the trajectory with its run context (``trajectory.h5``), the summary
    (``summary.json``, see ``summarize``) and the scenario's figures (``FIGURES``), each
    file atomically; the figures are drawn by a worker process started before the
    simulation (``flexcontact._drawing``) while the trajectory and the summary are
    written, and a figure that fails raises RuntimeError with its traceback after the
    other files are written. ``flexcontact run``, the reproduction of Section 8 (with a
    perturbing controller wrapper, no figures per run and files named by run) and the
    user's own scripts take this one path.

    Args:
        sc: a ``Scenario`` (``flexcontact.scenarios.load``).
        out: the output folder (created if missing).
        progress: show a progress bar while simulating.
        controller: a controller to run instead of the scenario's (e.g. a wrapper of
            it); the run context stays the scenario's.
        chunk: saved points per compiled chunk (as for ``simulate``).
        meta: entries added to the run context (``Trajectory.meta``).
        figures: the names of the figures to draw (``FIGURES``); default: the run
            context's (``extras["figures"]`` of the scenario).
        name: the stem of the trajectory and summary files (``NAME.h5``, ``NAME.json``);
            default ``trajectory.h5`` and ``summary.json``.
        attrs: further attributes of the HDF5 file, each written as JSON.
        refine: for a closed loop, N >= 2 simulates the run again at h / N (kept in memory
            only) and checks Proposition 2's (b) above the discretization floor the two
            runs measure (``weak_stability(..., refined=...)``); 0 or 1: no second run.

    Returns:
        a ``ScenarioRun``: the trajectory, the summary and the paths written.
    """
    if isinstance(refine, bool) or not isinstance(refine, int) or refine < 0:
        raise ConfigError(f"refine = {refine!r}: expected an integer >= 0 (0 or 1: no second "
                          f"run at a smaller step)")
    _check_figures(sc.extras.get("figures", ()), "extras['figures']")
    if figures is None:
        figures = _check_figures({**sc.meta(), **(meta or {})}.get("figures", ()),
                                 "meta['figures']")
    else:
        figures = _check_figures(figures, "figures")
    out = Path(out)
    # The workers import Matplotlib while the run is simulated.
    drawing = _drawing.take(len(figures)) if figures else None
    try:
        t_start = time.perf_counter()
        traj = simulate(sc, controller=controller, chunk=chunk, meta=meta, progress=progress)
        wall = time.perf_counter() - t_start
        refined = None
        if refine >= 2 and traj.meta.get("task") is not None:
            finer = eqx.tree_at(lambda s: s.h, sc.stepper, sc.stepper.h / refine)
            refined = simulate(sc, controller=controller, chunk=chunk, meta=meta,
                               progress=progress, stepper=finer)
        summary = summarize(traj, sc, refined=refined)
        summary["wall_time_s"] = wall
        if refined is not None:
            summary["refined_wall_time_s"] = time.perf_counter() - t_start - wall
        out.mkdir(parents=True, exist_ok=True)
        files = {"trajectory": out / ("trajectory.h5" if name is None else f"{name}.h5"),
                 "summary": out / ("summary.json" if name is None else f"{name}.json")}
        jobs = _drawing.jobs_of(figures, out)
        if drawing is not None:
            # Figures 2-4 draw the end effector's path; the task figure does not.
            tip = (end_effector_path(traj, sc.system.model.rigid)
                   if set(figures) - {"task"} else None)
            drawing.draw(_drawing.FinishedRun.of(traj, summary, tip), jobs)
        traj.save(files["trajectory"], attrs=attrs)
        io.write_json(files["summary"], summary)
        if drawing is not None:
            drawing.wait()
            files.update(jobs)
    finally:
        if drawing is not None:
            drawing.close()
    return ScenarioRun(traj, summary, files)
