"""Metrics computed from a Trajectory."""

from ._basic import IMPACT_SPEED, basic_summary, impact_events
from ._stability import WeakStability, format_weak_stability, weak_stability
from ._transitions import closed_loop_summary, end_effector_path, rounds, transitions

__all__ = ["IMPACT_SPEED", "basic_summary", "closed_loop_summary", "end_effector_path",
           "impact_events", "rounds", "transitions", "WeakStability", "format_weak_stability",
           "weak_stability"]
