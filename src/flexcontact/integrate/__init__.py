"""Moreau–Jean event-capturing time-stepping, simulate() and the Trajectory."""

from ._batch import simulate_batch, stack_trees
from ._cbackend import resolve_backend
from ._controller import ContactInfo, Controller, FunctionInput, ZeroInput
from ._simulate import MAX_STEPS, check_initial_state, resolve_steps, simulate
from ._stepper import STEP_STATUS, MoreauJean, StepResult, moreau_jean_step
from ._trajectory import Trajectory, assemble_trajectory

__all__ = [
    "MAX_STEPS",
    "STEP_STATUS",
    "ContactInfo",
    "Controller",
    "FunctionInput",
    "MoreauJean",
    "StepResult",
    "Trajectory",
    "resolve_backend",
    "resolve_steps",
    "ZeroInput",
    "assemble_trajectory",
    "check_initial_state",
    "moreau_jean_step",
    "simulate",
    "simulate_batch",
    "stack_trees",
]
