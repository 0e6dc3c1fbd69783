"""Every figure of flexcontact, one module per section of the report.

Each ``figure_*`` function draws from arrays or a ``Trajectory`` and returns a Matplotlib
figure; ``save_figure`` writes it as PNG atomically. The ``figure_*_of`` functions draw
the same figure from a finished run of the reproduction (an object with ``t``, ``tip``,
``traj``, ``transitions``, ``period``, ``note``: ``flexcontact.reproduce.StudyRun``).

- Section 4.2: ``figure_1`` (one round and the switching instants);
- Section 8.1: ``figure_2`` (path, V), ``figure_3`` (floor transitions), ``figure_4``
  (torque, modes shaded);
- Section 8.2: ``figure_5`` (a perturbation), ``figure_6`` (control per round);
- Section 8.3: ``figure_7``, ``figure_8`` (the tangential approach);
- Section 8.4: ``figure_coordinates``, ``figure_torque`` (Figures 9-13);
- Section 8.5: ``figure_14``, ``figure_path_and`` (15, 16), ``figure_17``, ``figure_18``,
  ``figure_19``;
- any closed loop: ``figure_task`` (task coordinates, V, contact forces);
- the figures of ``run_scenario``: ``RUN_FIGURES``, drawn by ``draw_jobs`` (in a worker
  process, see ``flexcontact._drawing``);
- parameter studies: ``figure_sweep`` (a metric against a parameter).
"""

from ._common import MODE_NAMES, circle_points, save_figure
from ._run import RUN_FIGURES, draw_jobs
from ._section_4 import figure_1, figure_1_of
from ._section_8_1 import figure_2, figure_2_of, figure_3, figure_3_of, figure_4, figure_4_of
from ._section_8_2 import figure_5, figure_5_of, figure_6, figure_6_of
from ._section_8_3 import figure_7, figure_7_of, figure_8, figure_8_of
from ._section_8_4 import (
    figure_coordinates,
    figure_coordinates_of,
    figure_torque,
    figure_torque_of,
)
from ._section_8_5 import (
    figure_14,
    figure_14_of,
    figure_17,
    figure_17_of,
    figure_18,
    figure_18_of,
    figure_19,
    figure_19_of,
    figure_path_and,
    figure_path_and_of,
)
from ._sweep import column_values, figure_sweep
from ._task import figure_task, figure_task_of

__all__ = [
    "MODE_NAMES", "RUN_FIGURES", "circle_points", "column_values", "draw_jobs", "figure_1",
    "figure_14", "figure_14_of", "figure_17", "figure_17_of", "figure_18", "figure_18_of",
    "figure_19", "figure_19_of",
    "figure_1_of", "figure_2", "figure_2_of", "figure_3", "figure_3_of", "figure_4",
    "figure_4_of", "figure_5", "figure_5_of", "figure_6", "figure_6_of", "figure_7",
    "figure_7_of", "figure_8", "figure_8_of", "figure_coordinates", "figure_coordinates_of",
    "figure_path_and", "figure_path_and_of", "figure_sweep", "figure_task", "figure_task_of",
    "figure_torque", "figure_torque_of", "save_figure",
]
