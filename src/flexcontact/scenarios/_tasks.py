"""Closed-loop scenarios beyond the report's arm: the same controller on other systems.

- ``flexible-joint-stop``: one link on a flexible joint brought onto a stop, pressing on
  it with a desired torque, then released (n = m = 1: the constraint is the coordinate).
- ``three-link-floor``: a planar 3-link flexible arm; its tip reaches the floor, slides
  along it and leaves it (q = (y, x, absolute angle of link 3)).
- ``arm-obstacle``: the report's 2-link arm; its tip reaches, follows and leaves a
  circular obstacle, a nonlinear ``FunctionConstraint`` (q = (distance to the surface,
  horizontal offset from the obstacle's centre)).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._checks import check_int, check_positive
from .._linalg import small_solve
from ..control import (
    Circle,
    ConstantPath,
    Harmonic,
    Leave,
    Reach,
    SwitchingController,
    Task,
    TaskCoordinates,
    time_derivatives,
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
from ._paper import paper_gains


def _on_path_start(ctrl: SwitchingController, guess):
    """A start on the desired motion at t = 0, moving with it: X0 = psi(q_nc(0)) (Newton from
    ``guess``), X0' = Pi q_nc'(0); the motors at the static deflection theta0 = X0 + K^-1
    G(X0) with theta0' = X0'. Returns (q0, v0) of the flexible model."""
    q_nc, q_nc1 = time_derivatives(ctrl.q_nc, jnp.asarray(0.0), 1)
    coords = ctrl.coords
    x0 = coords.to_links(q_nc, jnp.asarray(guess, jnp.float64))
    xd0 = coords.pi(x0) @ q_nc1
    model = ctrl.system.model
    th0 = x0 + small_solve(model.stiffness, model.rigid.gravity_force(x0))
    return (np.asarray(jnp.concatenate([x0, th0])), np.asarray(jnp.concatenate([xd0, xd0])))


def _finish(name, p, system, ctrl, start) -> Scenario:
    rounds = check_int("rounds", p["rounds"])
    q0, v0 = start
    n = q0.shape[0] // 2
    ctrl.check_path(q0[:n], p["period"])
    return Scenario(name, spec(name).description, p, system, jnp.asarray(q0), jnp.asarray(v0),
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
    stop = HalfPlane([-1.0], -float(p["stop"]), name=f"stop X <= {p['stop']:g} rad",
                     unit="rad")  # a gap in the joint angle: its force is a torque, N m
    system = ContactSystem(model, [stop], restitution=p["e"])
    # q = stop - X: from q_nc(0) = offset + amplitude into the stop (q_nc < 0) and back.
    path = Harmonic([p["offset"]], [p["amplitude"]], [0.0], p["period"])
    task = Task(path, _reach_and_leave(p), period=p["period"], names=["stop"])
    ctrl = SwitchingController(system, task, paper_gains(p), [0], coordinate_names=["stop - X"])
    start = _on_path_start(ctrl, [float(p["stop"]) - 0.3])
    return _finish("flexible-joint-stop", p, system, ctrl, start)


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
    ctrl = SwitchingController(system, task, paper_gains(p), [0],
                               coordinate_names=["y", "x", "link 3 angle"])
    start = _on_path_start(ctrl, [1.0, -1.6, p["link3_angle"] + 0.6])
    return _finish("three-link-floor", p, system, ctrl, start)


# ----- the report's arm around a circular obstacle -------------------------------------------
def _obstacle_gap(x, p):
    d = p["arm"].end_effector(x) - p["centre"]
    return jnp.sqrt(d @ d) - p["radius"]  # (jnp.linalg.norm has a custom rule jet skips)


class ObstacleOffset(eqx.Module):
    """The complementary coordinate: the tip's horizontal offset from the obstacle's
    centre (independent of the distance's radial gradient away from the obstacle's
    sides)."""

    arm: PlanarArm
    centre: jax.Array

    def __call__(self, x):
        return jnp.reshape(self.arm.end_effector(x)[0] - self.centre[0], (1,))


class ObstaclePath(eqx.Module):
    """q_nc(t) = (d(t), (r + d(t)) cos a(t)): the distance d = mean + amplitude cos(w t) to
    the surface and the angle a = pi/2 + sweep sin(w t) around the centre, in the task
    coordinates (distance, horizontal offset)."""

    distance: Harmonic
    angle: Harmonic
    radius: jax.Array

    def __call__(self, t):
        d = self.distance(t)[0]
        a = self.angle(t)[0]
        return jnp.stack([d, (self.radius + d) * jnp.cos(a)])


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
    # q = (distance to the surface, horizontal offset): above the obstacle, down onto it
    # (q_1 < 0 in the middle of the period) while sweeping around it, then away.
    path = ObstaclePath(Harmonic([p["distance_mean"]], [p["distance_amplitude"]], [0.0],
                                 p["period"]),
                        Harmonic([np.pi / 2], [0.0], [p["angle_amplitude"]], p["period"]),
                        jnp.asarray(float(p["radius"])))
    task = Task(path, _reach_and_leave(p), period=p["period"], names=["obstacle"])
    ctrl = SwitchingController(system, task, paper_gains(p), [0],
                               complement=ObstacleOffset(arm, centre),
                               coordinate_names=["distance", "x - x_c"])
    start = _on_path_start(ctrl, [1.2, -1.8])
    return _finish("arm-obstacle", p, system, ctrl, start)
