"""The report's closed-loop studies (Section 8) as scenarios."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .._checks import ConfigError, check_int, check_positive
from ..control import Circle, Gains, Leave, Reach, SwitchingController, Task, TaskCoordinates
from ..integrate import MoreauJean
from ..model import ContactSystem, floor, paper_flexible_arm, wall
from ._base import Scenario, register, spec

#: Scenario parameters that are ``Gains`` fields of the same name (those a scenario's
#: TOML leaves out keep the ``Gains`` default).
GAIN_PARAMS = ("gamma1", "gamma2", "kf", "nu", "nu1", "contact_force", "cubic_time",
               "blend_time", "smooth_start", "persist_steps", "depth_law", "design",
               "switch_time", "persist_time")


def paper_gains(p: dict) -> Gains:
    """The controller's ``Gains`` from a scenario's parameters."""
    return Gains(**{k: p[k] for k in GAIN_PARAMS if k in p})


def build_paper_two_constraint(name: str, p: dict) -> Scenario:
    """Section 8.1: floor y >= 0 (task coordinate q_1 = y) and wall x <= wall_x
    (q_2 = wall_x - x); B = {}, {1}, {1, 2}, {2} in every round of one period."""
    check_positive("period", p["period"])
    rounds = check_int("rounds", p["rounds"])
    model = paper_flexible_arm(stiffness=p["K"], motor_inertia=(p["J"], p["J"]), gravity=p["g"])
    arm = model.rigid
    system = ContactSystem(
        model, [floor(arm, name="floor y >= 0"),
                wall(arm, p["wall_x"], name=f"wall x <= {p['wall_x']:g}")],
        restitution=p["e"])
    gains = paper_gains(p)
    # The circle starts at its top, (cx, cy + r), and turns anticlockwise (scenarios.md).
    circle = Circle(centre=tuple(p["centre"]), radius=p["radius"], period=p["period"],
                    phase=np.pi / 2)
    if p["corner"] not in ("approach", "aim"):
        raise ConfigError(f"corner = {p['corner']!r}: expected 'approach' (the report's (25) "
                          "on the wall) or 'aim' (the authors': from the floor's t_f on)")
    corner = (Reach([1], earliest=0.5) if p["corner"] == "approach"
              else Reach([1], when="now", duration=p["corner_time"]))
    events = [Reach([0]), corner,
              Leave([0], when="now", duration="cycle_end"),
              Leave([1], when="cycle_end", duration=p["takeoff_time"])]
    ctrl = _controller(system, circle, events, p, gains, ["y", f"{p['wall_x']:g} - x"])
    x0 = np.asarray(p["X0"], dtype=float)
    ctrl.check_path(x0, p["period"])
    q0 = jnp.asarray(np.concatenate([x0, x0]))
    return Scenario(name, spec(name).description, p, system, q0, jnp.zeros(4),
                    MoreauJean(h=p["h"], theta=p["theta"]), rounds * p["period"], ctrl,
                    extras={"rounds": rounds, "period": p["period"],
                            "figures": ("task", "figure_2", "figure_3", "figure_4")})


def _controller(system, circle, events, p, gains, names) -> SwitchingController:
    """The report's controller for a task on the arm's tip with the given events."""
    indices = list(range(len(system.constraints)))
    scale = task_scale(p)
    coords = TaskCoordinates(system.model.rigid, system.constraints, scale=scale,
                             reference=p["X0"])
    task = Task(coords.tip_path(circle), events, period=p["period"])
    return SwitchingController(system, task, gains, indices, flexible=not p["rigid"],
                               rigid_feedback=p["rigid_feedback"], coordinate_names=names,
                               coordinate_scale=coords.scale, damping=p.get("damping", "task"))


def task_scale(p: dict):
    """The unit of the task coordinates from the ``task_scale`` parameter: "unit" (the
    constraint functions in metres) or "links" (in the units of the links at X0: a unit
    of each coordinate moves the links by one radian, as in the report's (12))."""
    mode = p.get("task_scale", "unit")
    if mode not in ("unit", "links"):
        raise ConfigError(f"task_scale = {mode!r}: expected 'unit' or 'links'")
    return None if mode == "unit" else "links"


@register("paper-8.1")
def paper_8_1(p: dict) -> Scenario:
    return build_paper_two_constraint("paper-8.1", p)
