"""The figures ``run_scenario`` draws of a run (``flexcontact._drawing.FIGURE_FILES``)."""

from __future__ import annotations

import traceback

from ._common import save_figure
from ._section_8_1 import figure_2_of, figure_3_of, figure_4_of
from ._task import figure_task_of

RUN_FIGURES = {
    "task": lambda run: figure_task_of(run.traj),
    "figure_2": figure_2_of,
    "figure_3": figure_3_of,
    "figure_4": figure_4_of,
}
"""name -> ``draw(run)`` (a ``flexcontact._drawing.FinishedRun``) of the figures a run
can draw; their file names are ``flexcontact.workflow.FIGURES``."""

#: The run figures laid out by ``tight_layout`` with nothing outside their axes: saved
#: without the crop of ``save_figure`` (a second layout pass, about 0.1 s of the task
#: figure), unless a note was added.
_LAID_OUT = {"task"}


def draw_jobs(run, jobs) -> dict:
    """Draw and write each ``(name, path)`` of ``jobs`` from ``run`` (a
    ``flexcontact._drawing.FinishedRun``): ``{"done": [names], "errors": {name:
    traceback}}``, every figure tried."""
    done, errors = [], {}
    for name, path in jobs:
        try:
            save_figure(RUN_FIGURES[name](run), path, crop=name not in _LAID_OUT)
            done.append(name)
        except Exception:  # noqa: BLE001 - reported to the caller with its traceback
            errors[name] = traceback.format_exc()
    return {"done": done, "errors": errors}
