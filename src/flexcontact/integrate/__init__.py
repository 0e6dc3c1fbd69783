"""Moreau–Jean event-capturing time-stepping, simulate() and the Trajectory."""

from ._controller import ContactInfo, Controller, FunctionInput, ZeroInput
from ._simulate import (
    MAX_STEPS,
    assemble_trajectory,
    check_initial_state,
    simulate,
    simulate_batch,
    stack_trees,
)
from ._stepper import STEP_STATUS, MoreauJean, StepResult, moreau_jean_step
from ._trajectory import Trajectory

__all__ = [
    "MAX_STEPS",
    "STEP_STATUS",
    "ContactInfo",
    "Controller",
    "FunctionInput",
    "MoreauJean",
    "StepResult",
    "Trajectory",
    "ZeroInput",
    "assemble_trajectory",
    "check_initial_state",
    "moreau_jean_step",
    "simulate",
    "simulate_batch",
    "stack_trees",
]
