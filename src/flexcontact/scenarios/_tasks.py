"""Closed-loop scenarios beyond the report's arm: the same controller on other systems.

- ``flexible-joint-stop``: one link on a flexible joint brought onto a stop, pressing on
  it with a desired torque, then released (n = m = 1: the constraint is the coordinate).
- ``three-link-floor``: a planar 3-link flexible arm; its tip reaches the floor, slides
  along it and leaves it (q = (y, x, absolute angle of link 3)).
- ``arm-obstacle``: the report's 2-link arm; its tip reaches, follows and leaves a
  circular obstacle, a nonlinear ``FunctionConstraint`` (q = (distance to the surface,
  angle around the obstacle's centre)).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._checks import check_int, check_positive
from ..control import (
    Circle,
    ConstantPath,
    Gains,
    Harmonic,
    Leave,
    Reach,
    SwitchingController,
    Task,
    TaskCoordinates,
)
from ..integrate import MoreauJean
from ..model import (
    ContactSystem,
    FlexibleJointModel,
    FunctionConstraint,
    HalfPlane,
    LagrangianModel,
    PlanarArm,
    floor,
    paper_flexible_arm,
)
from ._base import Scenario, register, spec
from ._paper import run_closed_loop


def _gains(p: dict) -> Gains:
    return Gains(gamma1=p["gamma1"], gamma2=p["gamma2"], kf=p["kf"], nu=p["nu"], nu1=p["nu1"],
                 contact_force=p["contact_force"], cubic_time=p["cubic_time"],
                 smooth_start=p["smooth_start"], persist_steps=p["persist_steps"])


def _on_path_start(ctrl: SwitchingController, guess) -> np.ndarray:
    """Link angles on the desired motion at t = 0 (Newton from ``guess``), at rest."""
    q0 = ctrl.q_nc(0.0)
    x = ctrl.coords.to_links(q0, jnp.asarray(guess, jnp.float64))
    return np.asarray(x)


def _finish(name, p, system, ctrl, x0) -> Scenario:
    rounds = check_int("rounds", p["rounds"])
    ctrl.check_path(x0, p["period"])
    n = x0.shape[0]
    q0 = jnp.asarray(np.concatenate([x0, x0]))
    return Scenario(name, spec(name).description, p, system, q0, jnp.zeros(2 * n),
                    MoreauJean(h=p["h"], theta=p["theta"]), rounds * p["period"], ctrl,
                    extras={"rounds": rounds, "period": p["period"]})


def _reach_and_leave(p):
    return [Reach([0]), Leave([0], when="reentry", duration=p["release_time"])]


# ----- one link on a flexible joint against a stop ---------------------------------------
def _link_mass(q, p):
    return jnp.reshape(p["I"] + p["m"] * p["lc"] ** 2, (1, 1))


def _link_potential(q, p):
    return p["m"] * p["g"] * p["lc"] * jnp.sin(q[0])


@register("flexible-joint-stop")
def flexible_joint_stop(p: dict) -> Scenario:
    for key in ("I", "m", "lc", "K", "J", "period", "release_time"):
        check_positive(key, p[key])
    check_positive("g", p["g"], strict=False)
    rigid = LagrangianModel(_link_mass, _link_potential, n=1,
                            params={k: jnp.asarray(float(p[k])) for k in ("I", "m", "lc", "g")})
    model = FlexibleJointModel(rigid, [p["K"]], [p["J"]])
    stop = HalfPlane([-1.0], -float(p["stop"]), name=f"stop X <= {p['stop']:g} rad")
    system = ContactSystem(model, [stop], restitution=p["e"])
    # q = stop - X: from q_nc(0) = offset + amplitude into the stop (q_nc < 0) and back.
    path = Harmonic([p["offset"]], [p["amplitude"]], [0.0], p["period"])
    task = Task(path, _reach_and_leave(p), period=p["period"], names=["stop"])
    ctrl = SwitchingController(system, task, _gains(p), [0], coordinate_names=["stop - X"])
    x0 = _on_path_start(ctrl, [float(p["stop"]) - 0.3])
    return _finish("flexible-joint-stop", p, system, ctrl, x0)


# ----- a planar 3-link arm on the floor ------------------------------------------------------
@register("three-link-floor")
def three_link_floor(p: dict) -> Scenario:
    check_positive("period", p["period"])
    arm = PlanarArm(p["lengths"], p["masses"], inertias=p["inertias"], gravity=p["g"])
    model = FlexibleJointModel(arm, [p["K"]] * 3, [p["J"]] * 3)
    system = ContactSystem(model, [floor(arm, name="floor y >= 0")], restitution=p["e"])
    coords = TaskCoordinates(arm, system.constraints)
    circle = Circle(centre=tuple(p["centre"]), radius=p["radius"], period=p["period"],
                    phase=np.pi / 2)
    q_nc = coords.tip_path(circle, rest=ConstantPath(p["link3_angle"]))
    task = Task(q_nc, _reach_and_leave(p), period=p["period"])
    ctrl = SwitchingController(system, task, _gains(p), [0],
                               coordinate_names=["y", "x", "link 3 angle"])
    x0 = _on_path_start(ctrl, [1.0, -1.6, p["link3_angle"] + 0.6])
    return _finish("three-link-floor", p, system, ctrl, x0)


# ----- the report's arm around a circular obstacle -------------------------------------------
def _obstacle_gap(x, p):
    return jnp.linalg.norm(p["arm"].end_effector(x) - p["centre"]) - p["radius"]


class ObstacleAngle(eqx.Module):
    """The angle of the tip around the obstacle's centre (the complementary coordinate)."""

    arm: PlanarArm
    centre: jax.Array

    def __call__(self, x):
        d = self.arm.end_effector(x) - self.centre
        return jnp.reshape(jnp.arctan2(d[1], d[0]), (1,))


@register("arm-obstacle")
def arm_obstacle(p: dict) -> Scenario:
    check_positive("radius", p["radius"])
    check_positive("period", p["period"])
    model = paper_flexible_arm(stiffness=p["K"], motor_inertia=(p["J"], p["J"]), gravity=p["g"])
    arm = model.rigid
    centre = jnp.asarray(p["centre"], jnp.float64)
    obstacle = FunctionConstraint(_obstacle_gap, 1, {"arm": arm, "centre": centre,
                                                     "radius": jnp.asarray(float(p["radius"]))},
                                  name="obstacle")
    system = ContactSystem(model, [obstacle], restitution=p["e"])
    # q = (distance to the surface, angle): above the obstacle, down onto it (q_1 < 0 in
    # the middle of the period) while the angle sweeps, then away.
    path = Harmonic([p["distance_mean"], np.pi / 2], [p["distance_amplitude"], 0.0],
                    [0.0, p["angle_amplitude"]], p["period"])
    task = Task(path, _reach_and_leave(p), period=p["period"], names=["obstacle"])
    ctrl = SwitchingController(system, task, _gains(p), [0],
                               complement=ObstacleAngle(arm, centre),
                               coordinate_names=["distance", "angle"])
    x0 = _on_path_start(ctrl, [1.2, -1.8])
    return _finish("arm-obstacle", p, system, ctrl, x0)


for _builder in (flexible_joint_stop, three_link_floor, arm_obstacle):
    _builder.runner = run_closed_loop
