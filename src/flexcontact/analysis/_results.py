"""The analysis' results as small frozen types.

Each is a frozen dataclass with ``to_dict()`` (JSON-ready, the form ``summary.json``
holds) and read access as a mapping of its fields (``tr["tau0"]`` is ``tr.tau0``;
``"tau0" in tr``, iteration over the field names, ``len``, ``keys``, ``get``): the
shared base ``flexcontact._results.Result``.
"""

from __future__ import annotations

import dataclasses

from .._results import Result as _Result


@dataclasses.dataclass(frozen=True)
class Impact(_Result):
    """One impact: a constraint receiving a positive impulse while approaching."""

    step: int
    """The step (index of the saved point times ``save_every``)."""
    t: float
    """Its time, s."""
    constraint: int
    """The constraint, 0-based."""
    impulse: float
    """The impulse the constraint received over the saved window."""
    approach_velocity: float
    """The gap velocity before the impact (negative: approaching)."""


@dataclasses.dataclass(frozen=True)
class Transition(_Result):
    """One transition phase I_k = [tau_0, t_f] of a closed loop."""

    round: int
    """The round (1-based cycle of the task's period) it starts in."""
    index: int
    """The controller's transition counter."""
    constraints: list
    """The constraints it adds, 1-based indices of the system's constraints."""
    from_free: bool
    """Whether it starts from free motion (no constraint active)."""
    tau0: float
    """Its start tau_0, s."""
    V_tau0: float
    """V(tau_0)."""
    first_impact: float | None
    """The first impact (the end of its part before impacts), s, or None."""
    end: float | None
    """t_f: the end of the transition (persistent contact), s, or None."""
    duration: float | None
    """t_f - tau_0, s, or None."""
    stabilization: float | None
    """t_f - first impact, s, or None."""
    impacts: int
    """Impacts in [tau_0, t_f] (to the end of its part before impacts when left before
    one)."""
    H: float
    """The largest jump of V over the transition (Table 2's H)."""
    first_jump: float | None
    """The jump of V at its first impact, or None."""
    completed: bool
    """Whether it reached t_f."""


@dataclasses.dataclass(frozen=True)
class Round(_Result):
    """One round (cycle of the task's period) of a closed loop."""

    round: int
    """1-based."""
    max_abs_u: list
    """max |u_i| per input over the round."""
    rms_tracking_error: float
    """rms of the tracking error over the round (the end effector against p_d, m, or the
    task coordinates against q_d)."""
    max_tracking_error: float
    """Its maximum."""


@dataclasses.dataclass(frozen=True)
class ConstrainedPhase(_Result):
    """One constrained phase (mode constrained or release) and how it pressed."""

    round: int
    """The round it starts in, 1-based."""
    constraints: list
    """The active set B, 1-based indices of the system's constraints."""
    start: float
    """Its start, s."""
    end: float
    """Its end, s."""
    steps: int
    """Saved points in it."""
    contact_fraction: float
    """Points with every constraint of B active (gap within its tolerance, force > 0),
    over the whole phase."""
    force_window: list
    """[from, to], s: the window of the force's means and error below, from the first
    saved point ``FORCE_SETTLE`` s or more after the start to the end (the whole phase
    when it is shorter, ``short_phase``)."""
    short_phase: bool
    """Whether no saved point of it is ``FORCE_SETTLE`` s after its start: its force is
    then measured over the whole phase, settling included."""
    force_rms_relative_error: float | None
    """rms(lambda - lambda_d) / rms(lambda_d) over ``force_window``, or None (lambda_d = 0
    there)."""
    force_mean: list
    """Mean contact force per constraint of B over ``force_window``, in ``force_unit``."""
    force_desired_mean: list
    """Mean lambda_d per constraint of B over ``force_window``, in ``force_unit``."""
    force_unit: list
    """The force's unit per constraint of B: "N" for a gap in m, "N m" for an angular one
    in rad (``Constraint.gap_units``)."""
