"""Scenarios of the report's Section 8 beyond 8.1: the single-constraint task of 8.3."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .._checks import check_positive
from ..control import Circle, Reach
from ..integrate import MoreauJean
from ..model import ContactSystem, floor, paper_flexible_arm
from ._base import Scenario, register, spec
from ._paper import _controller, paper_gains


def build_single_constraint(name: str, p: dict) -> Scenario:
    """Floor y >= 0 only: task coordinates (y, x); one Reach, the task ends on the floor."""
    check_positive("period", p["period"])
    check_positive("t_final", p["t_final"])
    model = paper_flexible_arm(stiffness=p["K"], motor_inertia=(p["J"], p["J"]), gravity=p["g"])
    arm = model.rigid
    system = ContactSystem(model, [floor(arm, name="floor y >= 0")], restitution=p["e"])
    # x = cx + r cos(2 pi t / P), y = r sin(2 pi t / P) (scenarios.md): phase 0.
    path = Circle(centre=tuple(p["centre"]), radius=p["radius"], period=p["period"], phase=0.0)
    ctrl = _controller(system, path, [Reach([0])], p, paper_gains(p), ["y", "x"])
    x0 = np.asarray(p["X0"], dtype=float)
    ctrl.check_path(x0, p["period"])
    q0 = jnp.asarray(np.concatenate([x0, x0]))
    return Scenario(name, spec(name).description, p, system, q0, jnp.zeros(4),
                    MoreauJean(h=p["h"], theta=p["theta"]), p["t_final"], ctrl,
                    extras={"period": p["period"]})


@register("paper-8.3")
def paper_8_3(p: dict) -> Scenario:
    return build_single_constraint("paper-8.3", p)
