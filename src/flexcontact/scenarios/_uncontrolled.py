"""The uncontrolled scenarios: the bouncing ball and the flexible arm dropped on the floor."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .._checks import check_positive
from ..integrate import MoreauJean
from ..model import ContactSystem, PointMass, floor, paper_flexible_arm, wall
from ._base import Scenario, register, spec


def _stepper(p):
    return MoreauJean(h=p["h"], theta=p["theta"])


@register("bouncing-ball")
def bouncing_ball(p: dict) -> Scenario:
    check_positive("height", p["height"], strict=False)
    check_positive("t_final", p["t_final"])
    system = ContactSystem(PointMass(p["mass"], p["g"]), [floor()], restitution=p["e"])
    q0 = jnp.array([0.0, p["height"]])
    return Scenario("bouncing-ball", spec("bouncing-ball").description, p, system, q0,
                    jnp.zeros(2), _stepper(p), p["t_final"])


def _arm_scenario(name: str, p: dict, with_wall: bool) -> Scenario:
    check_positive("t_final", p["t_final"])
    model = paper_flexible_arm(stiffness=p["K"], motor_inertia=(p["J"], p["J"]), gravity=p["g"])
    constraints = [floor(model.rigid, name="floor y >= 0")]
    if with_wall:
        constraints.append(wall(model.rigid, p["wall_x"], name=f"wall x <= {p['wall_x']:g}"))
    system = ContactSystem(model, constraints, restitution=p["e"])
    x0 = np.asarray(p["X0"], dtype=float)
    q0 = jnp.asarray(np.concatenate([x0, x0]))
    return Scenario(name, spec(name).description, p, system, q0, jnp.zeros(4), _stepper(p),
                    p["t_final"])


@register("flexible-arm-floor")
def flexible_arm_floor(p: dict) -> Scenario:
    return _arm_scenario("flexible-arm-floor", p, with_wall=False)


@register("flexible-arm-corner")
def flexible_arm_corner(p: dict) -> Scenario:
    return _arm_scenario("flexible-arm-corner", p, with_wall=True)
