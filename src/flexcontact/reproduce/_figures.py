"""Which figure of the report comes from which run of the reproduction, as data; the
drawing is ``flexcontact.plots``."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from .. import plots
from ._claims import GAMMA_RUNS


@dataclasses.dataclass(frozen=True)
class StudyFigure:
    """A figure of the report drawn from runs of the reproduction."""

    runs: tuple[str, ...]
    """The ids of the runs it is drawn from (``RUNS``)."""
    draw: Callable
    """``draw(*runs)`` (the runs in the order of ``runs``) -> Matplotlib figure."""
    caption: str
    """What it shows."""


def _one(fn, *args):
    return lambda run: fn(run, *args)


#: The runs of Figures 17 and 18 (the claims' gamma2 runs) and their labels.
_GAMMA_IDS = tuple(GAMMA_RUNS.values())
_GAMMA_LABELS = tuple(f"gamma2 = {g}" for g in GAMMA_RUNS)


def _gamma(fn):
    return lambda *runs: fn(list(zip(_GAMMA_LABELS, runs, strict=True)))


FIGURES: dict[int, StudyFigure] = {
    1: StudyFigure(("base",), plots.figure_1_of, "One simulated round: q_nc, q_d, the real "
                   "path; A = tau_0, A' = t_0 (first impact), A'' = t_f, C = t_d (detachment "
                   "after the corner)."),
    2: StudyFigure(("base",), plots.figure_2_of,
                   "Left: the path over all rounds; right: V over the first round."),
    3: StudyFigure(("base",), plots.figure_3_of,
                   "Zoom on the floor transitions I_k^1: q_d* and q_d of each round."),
    4: StudyFigure(("base",), plots.figure_4_of,
                   "The control applied to theta_1 during the first round."),
    5: StudyFigure(("perturbed",), plots.figure_5_of,
                   "The end-effector path; dashed after the velocity perturbation."),
    6: StudyFigure(("perturbed",), plots.figure_6_of,
                   "Control magnitude per round (perturbed run)."),
    7: StudyFigure(("tangential",), plots.figure_7_of,
                   "Tangential approach: the path and y near the floor."),
    8: StudyFigure(("tangential",), plots.figure_8_of,
                   "Tangential approach: V, whole run and zooms."),
    9: StudyFigure(("rigid-K5000",),
                   _one(plots.figure_coordinates_of, "rigid controller, K = 5000"),
                   "End-effector coordinates with the rigid controller, K = 5000."),
    10: StudyFigure(("rigid-K200",),
                    _one(plots.figure_coordinates_of, "rigid controller, K = 200"),
                    "End-effector coordinates with the rigid controller, K = 200."),
    11: StudyFigure(("rigid-K200",),
                    _one(plots.figure_torque_of, "rigid controller, K = 200: U_1, round 1"),
                    "The rigid control applied to theta_1, K = 200."),
    12: StudyFigure(("flex-K200",),
                    _one(plots.figure_coordinates_of, "this controller, K = 200"),
                    "End-effector coordinates with the control (19)-(20), K = 200."),
    13: StudyFigure(("flex-K200",),
                    _one(plots.figure_torque_of, "this controller, K = 200: U_1, round 1"),
                    "The control (19)-(20) applied to theta_1, K = 200."),
    14: StudyFigure(("e0.7",), _one(plots.figure_14_of, "y and y_d* over round 1 (e = 0.7)"),
                    "y and y_d* during the first round (e = 0.7)."),
    15: StudyFigure(("e0.9",), _one(plots.figure_path_and_of, "e = 0.9", "y"),
                    "e = 0.9: the path and y."),
    16: StudyFigure(("e0.9-P20",), _one(plots.figure_path_and_of, "e = 0.9, period 20 s", "u"),
                    "e = 0.9, period 20 s: the path and U_1 over the first round."),
    17: StudyFigure(_GAMMA_IDS, _gamma(plots.figure_17_of),
                    "Zoom on the floor transitions for gamma2 = 2, 3, 4 (e = 0.9)."),
    18: StudyFigure(_GAMMA_IDS, _gamma(plots.figure_18_of),
                    "U_1 over the first round for gamma2 = 2, 3, 4 (e = 0.9)."),
    19: StudyFigure(("e0.7",), plots.figure_19_of,
                    "e = 0.7: V over a round; zoom on the first transition."),
}
"""The figures of the report, number -> ``StudyFigure``."""
