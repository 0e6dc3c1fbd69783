"""Passivity-based switching control: task coordinates, tasks, the law, the supervisor."""

from .._modes import MODE, MODE_LABELS, MODE_SHORT_LABELS
from ._coordinates import PlanarArmComplement, TaskCoordinates
from ._forces import (
    closed_loop_force_term,
    constraint_terms,
    desired_contact_force,
    detachment_contact_force,
    lcp_29,
)
from ._law import (
    closed_loop_force_26,
    desired_force_27,
    desired_force_30,
    force_terms_20,
    lyapunov_21,
    lyapunov_rate_theorem_2b,
    motor_law_19,
    rigid_law_20,
    stiffness_terms_16,
    tracking_errors,
)
from ._reference import (
    Circle,
    ConstantPath,
    Harmonic,
    TipPath,
    hermite,
    impacting_cubic,
    smoothstep5,
    time_derivatives,
)
from ._switching import Gains, Segment, SupervisorState, SwitchingController
from ._task import EXIT, Leave, Phase, Reach, Task

__all__ = [
    "EXIT",
    "MODE",
    "MODE_LABELS",
    "MODE_SHORT_LABELS",
    "Circle",
    "ConstantPath",
    "Harmonic",
    "Gains",
    "Leave",
    "Phase",
    "PlanarArmComplement",
    "Reach",
    "Segment",
    "SupervisorState",
    "SwitchingController",
    "Task",
    "TaskCoordinates",
    "TipPath",
    "closed_loop_force_26",
    "closed_loop_force_term",
    "constraint_terms",
    "desired_contact_force",
    "desired_force_27",
    "desired_force_30",
    "detachment_contact_force",
    "force_terms_20",
    "impacting_cubic",
    "lcp_29",
    "lyapunov_21",
    "lyapunov_rate_theorem_2b",
    "motor_law_19",
    "hermite",
    "rigid_law_20",
    "smoothstep5",
    "stiffness_terms_16",
    "time_derivatives",
    "tracking_errors",
]
