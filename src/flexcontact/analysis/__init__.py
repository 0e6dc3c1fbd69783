"""Metrics computed from a Trajectory."""

from ._basic import IMPACT_SPEED, basic_summary, impact_events, run_period
from ._phases import FORCE_SETTLE, constrained_phases
from ._results import ConstrainedPhase, Impact, Round, Transition
from ._stability import (
    DiscretizationFloor,
    WeakStability,
    discretization_floor,
    format_weak_stability,
    weak_stability,
)
from ._tracking import PhaseTracking, phase_tracking
from ._transitions import (
    closed_loop_summary,
    end_effector_path,
    rounds,
    summary_lines,
    transitions,
)

__all__ = [
    "FORCE_SETTLE",
    "IMPACT_SPEED",
    "ConstrainedPhase",
    "Impact",
    "PhaseTracking",
    "Round",
    "Transition",
    "WeakStability",
    "basic_summary",
    "closed_loop_summary",
    "constrained_phases",
    "end_effector_path",
    "format_weak_stability",
    "discretization_floor",
    "DiscretizationFloor",
    "impact_events",
    "phase_tracking",
    "rounds",
    "run_period",
    "summary_lines",
    "transitions",
    "weak_stability",
]
