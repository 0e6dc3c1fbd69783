"""Passivity-based switching control: coordinates, desired signals and forces, supervisor."""

from ._coordinates import TaskCoordinates, TransformedModel
from ._forces import (
    closed_loop_force_term,
    constraint_terms,
    desired_contact_force,
    detachment_contact_force,
    lcp_29,
)
from ._reference import Circle, impacting_cubic, quintic, smoothstep5, time_derivatives
from ._switching import PHASE, PHASE_LABELS, Gains, SupervisorState, SwitchingController

__all__ = [
    "PHASE",
    "PHASE_LABELS",
    "Circle",
    "Gains",
    "SupervisorState",
    "SwitchingController",
    "TaskCoordinates",
    "TransformedModel",
    "closed_loop_force_term",
    "constraint_terms",
    "desired_contact_force",
    "detachment_contact_force",
    "impacting_cubic",
    "lcp_29",
    "quintic",
    "smoothstep5",
    "time_derivatives",
]
