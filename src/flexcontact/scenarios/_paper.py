"""The report's closed-loop studies (Section 8) as scenarios."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .._checks import ConfigError, check_int, check_positive
from ..control import Circle, Gains, SwitchingController
from ..integrate import MoreauJean
from ..model import ContactSystem, floor, paper_flexible_arm, wall
from ._base import Scenario, register, spec


def build_paper_two_constraint(name: str, p: dict) -> Scenario:
    check_positive("period", p["period"])
    rounds = check_int("rounds", p["rounds"])
    model = paper_flexible_arm(stiffness=p["K"], motor_inertia=(p["J"], p["J"]), gravity=p["g"])
    arm = model.rigid
    system = ContactSystem(
        model, [floor(arm, name="floor y >= 0"), wall(arm, p["wall_x"], name="wall x <= "
                                                                               f"{p['wall_x']:g}")],
        restitution=p["e"])
    gains = Gains(gamma1=p["gamma1"], gamma2=p["gamma2"], kf=p["kf"], nu=p["nu"], nu1=p["nu1"],
                  contact_force=p["contact_force"], cubic_time=p["cubic_time"],
                  smooth_start=p["smooth_start"])
    path = Circle(centre=(p["wall_x"], 0.0), radius=0.5, period=p["period"], phase=np.pi / 2)
    ctrl = SwitchingController(system, path, gains, first=0, second=1, flexible=not p["rigid"],
                               rigid_feedback=p["rigid_feedback"])
    check_reachable(ctrl, p["period"])
    x0 = np.asarray(p["X0"], dtype=float)
    q0 = jnp.asarray(np.concatenate([x0, x0]))
    return Scenario(name, spec(name).description, p, system, q0, jnp.zeros(4),
                    MoreauJean(h=p["h"], theta=p["theta"]), rounds * p["period"], ctrl,
                    extras={"rounds": rounds, "period": p["period"]})


def check_reachable(ctrl: SwitchingController, period: float, samples: int = 400) -> None:
    """The desired path, projected on the admissible domain, must stay reachable."""
    t = np.linspace(0.0, period, samples)
    pts = jax.vmap(ctrl.path)(jnp.asarray(t))
    q = np.array(jax.vmap(ctrl.coords.from_point)(pts))
    q[:, : ctrl.coords.m] = np.maximum(q[:, : ctrl.coords.m], 0.0)
    proj = np.asarray(jax.vmap(ctrl.coords.to_point)(jnp.asarray(q)))
    ctrl.coords.check_path(proj, t, "the desired path (projected on the constraints)")
    if not np.all(np.isfinite(proj)):
        raise ConfigError("the desired path is not finite")


@register("paper-8.1")
def paper_8_1(p: dict) -> Scenario:
    return build_paper_two_constraint("paper-8.1", p)


def run_closed_loop(sc: Scenario, out, progress: bool = True) -> dict:
    """Simulate a closed-loop scenario, write trajectory.h5, summary.json and the figures."""
    import time
    from pathlib import Path

    from .. import io
    from ..analysis import closed_loop_summary, end_effector_path
    from ..integrate import simulate
    from ..report import figure_2, figure_3, figure_4, save_figure

    out = Path(out)
    t_start = time.perf_counter()
    traj = simulate(sc, progress=progress)
    wall = time.perf_counter() - t_start
    ctrl = sc.controller
    period = sc.extras["period"]
    arm = sc.system.model.rigid
    summary = closed_loop_summary(traj, arm, ctrl.first, ctrl.second, period)
    summary["wall_time_s"] = wall
    out.mkdir(parents=True, exist_ok=True)
    traj.save(out / "trajectory.h5")
    io.write_json(out / "summary.json", summary)
    tip = end_effector_path(traj, arm)
    save_figure(figure_2(traj, tip, period, sc.params.get("wall_x", 0.7)), out / "figure2.png")
    save_figure(figure_3(traj, summary["transitions"]), out / "figure3.png")
    save_figure(figure_4(traj, period), out / "figure4.png")
    return summary


paper_8_1.runner = run_closed_loop
