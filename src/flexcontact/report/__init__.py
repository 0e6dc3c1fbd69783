"""Figures of the report's study, drawn from trajectories."""

from ._figures import figure_2, figure_3, figure_4, save_figure
from ._studies import (
    figure_1,
    figure_5,
    figure_6,
    figure_7,
    figure_8,
    figure_14,
    figure_17,
    figure_18,
    figure_19,
    figure_coordinates,
    figure_path_and,
    figure_torque,
)
from ._task import figure_task

__all__ = ["figure_1", "figure_2", "figure_3", "figure_4", "figure_5", "figure_6", "figure_7",
           "figure_8", "figure_14", "figure_17", "figure_18", "figure_19", "figure_coordinates",
           "figure_path_and", "figure_task", "figure_torque", "save_figure"]
