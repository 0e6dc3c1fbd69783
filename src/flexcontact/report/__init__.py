"""Figures of the report's study, drawn from trajectories."""

from ._figures import figure_2, figure_3, figure_4, save_figure

__all__ = ["figure_2", "figure_3", "figure_4", "save_figure"]
