"""Scenarios of the report's Section 8 beyond 8.1: the single-constraint task of 8.3."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .._checks import check_positive
from ..control import Circle, Gains, SwitchingController
from ..integrate import MoreauJean
from ..model import ContactSystem, floor, paper_flexible_arm
from ._base import Scenario, register, spec
from ._paper import check_reachable


def build_single_constraint(name: str, p: dict) -> Scenario:
    """Floor y >= 0 only; the controller's task has one constraint (``second=None``)."""
    check_positive("period", p["period"])
    check_positive("t_final", p["t_final"])
    model = paper_flexible_arm(stiffness=p["K"], motor_inertia=(p["J"], p["J"]), gravity=p["g"])
    arm = model.rigid
    system = ContactSystem(model, [floor(arm, name="floor y >= 0")], restitution=p["e"])
    gains = Gains(gamma1=p["gamma1"], gamma2=p["gamma2"], kf=p["kf"], nu=p["nu"], nu1=p["nu1"],
                  contact_force=p["contact_force"], cubic_time=p["cubic_time"],
                  smooth_start=p["smooth_start"])
    # x = cx + r cos(2 pi t / P), y = r sin(2 pi t / P) (scenarios.md): phase 0.
    path = Circle(centre=tuple(p["centre"]), radius=p["radius"], period=p["period"], phase=0.0)
    ctrl = SwitchingController(system, path, gains, first=0, second=None,
                               flexible=not p["rigid"],
                               rigid_feedback=p["rigid_feedback"])
    check_reachable(ctrl, p["period"])
    x0 = np.asarray(p["X0"], dtype=float)
    q0 = jnp.asarray(np.concatenate([x0, x0]))
    return Scenario(name, spec(name).description, p, system, q0, jnp.zeros(4),
                    MoreauJean(h=p["h"], theta=p["theta"]), p["t_final"], ctrl,
                    extras={"period": p["period"]})


@register("paper-8.3")
def paper_8_3(p: dict) -> Scenario:
    return build_single_constraint("paper-8.3", p)
