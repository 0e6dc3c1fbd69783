"""A new user's 3-link planar arm read from MJCF, on flexible joints, pressing its tip on a
wall (issue 30): it presses and Proposition 2 holds with the defaults (the certified
design) at gamma1 = 10; at gamma1 = 3 and 4 its transition stalls and the run ends with
the named outcome TRANSITION_STALLED, never ``ok``.

The arm: links of 0.5, 0.4, 0.3 m (1.0, 0.8, 0.4 kg, centres of mass at mid-link), hinges
about z, gravity along -y, the site "tip" at the end of link 3; K = 2000 N m/rad and
J = 0.1 kg m^2 on every joint. The wall: tip x <= 0.9 m, the half-plane -x + 0.9 >= 0 on
the site. Task coordinates q = (0.9 - x, y, X1 + X2 + X3): the wall's gap, then the
complementary coordinates (the tip's height and link 3's absolute angle). The user's path:
the tip on a circle of centre (0.8, 0.05) m and radius 0.15 m, from its leftmost point
anticlockwise, one turn in 4 s (so 5 cm beyond the wall at t = 2 s, beyond it from 1.465
to 2.535 s, sliding up along it), link 3 held horizontal; Reach, then Leave on re-entry
(0.5 s), periodic. Gains as the shipped scenarios set them (nu1 = 0.05, nu_p = 2 N,
cubic_time = 0.3 s, persist_steps = 50 lasting persist_time = 0.05 s), the design and the
stall time (half the period, 2 s) left at their defaults.
"""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("mujoco")

import flexcontact as fc  # noqa: E402
from flexcontact.analysis import (  # noqa: E402
    closed_loop_summary,
    constrained_phases,
    format_weak_stability,
    impact_events,
    weak_stability,
)
from flexcontact.control import (  # noqa: E402
    MODE,
    Circle,
    ConstantPath,
    Gains,
    Leave,
    Reach,
    SwitchingController,
    Task,
    TipPath,
    time_derivatives,
)
from flexcontact.integrate import STEP_STATUS  # noqa: E402
from flexcontact.model import ContactSystem, FlexibleJointModel, from_mjcf  # noqa: E402

ARM = """
<mujoco model="three-link-wall">
  <option gravity="0 -9.81 0"/>
  <worldbody>
    <body name="link1">
      <joint name="shoulder" type="hinge" axis="0 0 1"/>
      <inertial pos="0.25 0 0" mass="1.0" diaginertia="0.001 0.03 0.03"/>
      <body name="link2" pos="0.5 0 0">
        <joint name="elbow" type="hinge" axis="0 0 1"/>
        <inertial pos="0.2 0 0" mass="0.8" diaginertia="0.001 0.02 0.02"/>
        <body name="link3" pos="0.4 0 0">
          <joint name="wrist" type="hinge" axis="0 0 1"/>
          <inertial pos="0.15 0 0" mass="0.4" diaginertia="0.001 0.01 0.01"/>
          <site name="tip" pos="0.3 0 0"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""
WALL_X = 0.9
PERIOD = 4.0
K, J = 2000.0, 0.1
H = 1e-3


class TipHeightAndAngle(eqx.Module):
    """The complementary coordinates c(X) = (tip y, X1 + X2 + X3) (m, rad)."""

    arm: object

    def __call__(self, x):
        return jnp.stack([self.arm.site_position("tip", x)[1], jnp.sum(x)])


def _setup(gamma1):
    """(system, controller, q0, v0): the arm on the wall, the task, the start on the path."""
    arm = from_mjcf(ARM)
    model = FlexibleJointModel(arm, [K] * 3, [J] * 3)
    wall = arm.site_half_plane("tip", [-1.0, 0.0, 0.0], -WALL_X, name=f"wall x <= {WALL_X:g}")
    system = ContactSystem(model, [wall], restitution=0.0)
    circle = Circle(centre=(0.8, 0.05), radius=0.15, period=PERIOD, phase=np.pi)
    # q_nc = (-x + 0.9, y, link 3's angle 0): the normal's and the height's rows on the tip.
    q_nc = TipPath(circle, jnp.array([[-1.0, 0.0], [0.0, 1.0]]), jnp.array([-WALL_X, 0.0]),
                   ConstantPath(jnp.array([0.0])))
    task = Task(q_nc, [Reach([0]), Leave([0], when="reentry", duration=0.5)], period=PERIOD,
                names=["wall"])
    gains = Gains(gamma1=gamma1, gamma2=1.0, kf=0.5, nu=10.0, nu1=0.05, contact_force=2.0,
                  cubic_time=0.3, persist_steps=50, persist_time=0.05)
    ctrl = SwitchingController(system, task, gains, [0], complement=TipHeightAndAngle(arm),
                               coordinate_names=["0.9 - x", "y", "link 3 angle"])
    # Start on the path, moving with it; the motors at the static deflection.
    qn, qn1 = time_derivatives(ctrl.q_nc, jnp.asarray(0.0), 1)
    x0 = ctrl.coords.to_links(qn, jnp.array([0.9, -1.8, 0.9]))
    xd0 = ctrl.coords.pi(x0) @ qn1
    th0 = x0 + arm.gravity_force(x0) / K
    ctrl.check_path(x0, PERIOD)
    return system, ctrl, jnp.concatenate([x0, th0]), jnp.concatenate([xd0, xd0])


def _run(gamma1, h=H, t_final=PERIOD):
    system, ctrl, q0, v0 = _setup(gamma1)
    traj = fc.simulate(system, q0, v0, controller=ctrl, t_final=t_final,
                       stepper=fc.integrate.MoreauJean(h=h), progress=False).to_numpy()
    return system, ctrl, traj


# ----- 1. gamma1 = 10: it presses, and Proposition 2 holds ---------------------------------
@pytest.fixture(scope="module")
def pressing():
    """Two periods (8 s) at h = 1e-3 s and at h/2."""
    return _run(10.0, t_final=2 * PERIOD), _run(10.0, h=H / 2, t_final=2 * PERIOD)[2]


def test_it_presses_on_the_wall(pressing):
    """Measured: t_f at 1.620 and 5.577 s, on the wall until 2.536 and 6.536 s (the path
    re-enters at 2.535 s), contact on 100 % of the steps, force 1.998 N for 2.000 N, rms
    error 0.12 % in both rounds; the tip's height on the user's path within 3.0e-4 m."""
    (system, ctrl, traj), fine = pressing
    assert traj.failure_message() is None and fine.failure_message() is None
    phases = constrained_phases(traj, PERIOD, units=system.constraint_units())
    assert len(phases) == 2  # one per period
    for ph in phases:
        assert ph.constraints == [1] and not ph.short_phase
        assert ph.end - ph.start > 0.8                # 0.916 s, 0.959 s
        assert ph.contact_fraction >= 0.99            # 1.0, 1.0
        assert ph.force_rms_relative_error <= 0.05    # 0.0012, 0.0012
        assert ph.force_mean[0] == pytest.approx(2.0, rel=0.02)  # 1.998 N
    summary = closed_loop_summary(traj, system.model.rigid, period=PERIOD)
    assert summary["status"] == "ok"
    (on_wall,) = [ph for ph in summary["phase_tracking"] if ph["mode"] == MODE.CONSTRAINED]
    # Along the wall the height keeps to the user's circle (certified design: no freeze).
    assert on_wall["max_error_q_nc"][1] < 1e-3        # 3.0e-4 m (rms 1.7e-4 m)
    assert on_wall["max_error_q_d"][0] < 1e-4         # on the surface: 6.2e-6 m


def test_proposition_2_holds_with_the_defaults(pressing):
    """Proposition 2 with the floor of V measured at h/2. Measured: (a) 2/2 transitions
    ended, the longest 0.403 s; (b) gamma_hat = 1.315 1/s over 3018 checked steps (worst at
    2.692 s, in the release), floor 5.92e-5 at h and 2.14e-6 at h/2 (order 4.8, accepted);
    (c) V(tau_0^0) = 1.79e-7; (d) rho* = 1, xi = 3.35e-3; delta = 0.941 and V(tau_0^1) =
    5.9e-7 within it.

    The floor at h is set by one step: at 5.334 s, 1 ms before round 2's first percussion,
    the tip is already 0.35 mm inside the wall (the velocity-level scheme activates the
    contact a step late) and the law's contact term changes theta_d', so V grows 6.6e-6 ->
    5.9e-5 on a step that the impact window [t_0, t_inf] does not cover yet. At h/2 the
    largest rise is 2.1e-6 (5.276 s, before any contact). Over one period the floor is
    6.5e-6 / 1.2e-6 (order 2.4) and Proposition 2 holds the same (gamma_hat = 1.315)."""
    (system, ctrl, traj), fine = pressing
    res = weak_stability(traj, impact_speed=1e-6, refined=fine)
    text = format_weak_stability(res)
    assert res.holds, text
    assert res.verdict.startswith("Proposition 2 met"), text
    assert res.a.n_started == res.a.n_ended == 2 and res.a.max_length < 0.6   # 0.403 s
    fl = res.b.floor
    assert fl.accepted and fl.order >= 2.0, text      # 4.8
    assert fl.level < 1e-4                            # 5.92e-5
    assert res.b.gamma_hat > 0.5, text                # 1.315 1/s
    assert res.c.V_tau0 < 1e-5                        # 1.79e-7
    assert res.d.xi_theorem < 0.02                    # 3.35e-3
    assert res.delta is not None and res.delta < 1.2  # 0.941
    assert res.delta_holds and res.V_tau0_max_later < 1e-5  # 5.9e-7


# ----- 2. gamma1 = 3 and 4: the transition stalls, and the run says so ---------------------
#: Measured per gamma1: (impacts from t_0 to the stall, the fastest of them after the
#: first (m/s), the longest run of contact steps in the transition, its contact steps).
STALLS = {3.0: (2, 0.045, 23, 46), 4.0: (7, 0.040, 24, 144)}


@pytest.mark.parametrize("gamma1", sorted(STALLS))
def test_a_stalled_transition_is_named(gamma1):
    """With gamma1 = 3 or 4 the first impact (0.83 / 0.78 m/s at 1.331 / 1.334 s) throws the
    tip back off the wall (off it until 2.846 / 2.455 s); it then comes back in a few
    small impacts (gamma1 = 3: one at 45 mm/s before the stall; gamma1 = 4: 6 from 40 down
    to 5.5 mm/s, 90-260 ms apart) whose contact never lasts 50 steps in a row (at most
    23 / 24 steps; 46 / 144 steps with contact of about 1,900): the transition never
    reaches t_f by persistence. At tau_0 + stall_time = 1.217 + 2 = 3.217 s the run is flagged
    TRANSITION_STALLED, and the controller takes the next step with contact as t_f
    (3.231 s, the next impact / 3.217 s, a contact in progress). The path has re-entered
    its domain at 2.535 s, before the stall time passed, so the constrained phase is left
    at its first chance, after the certified design's hand-over (switch_time = 0.1 s:
    100 steps, contact on 44 % / 80 % of them); the release (0.5 s) and free motion
    follow. The arm never presses on the user's path, and the run does not say ok
    (Proposition 2 is not met either: V grows at 3.310 / 3.261 s, impacts in that short
    constrained phase).

    These gains are not the issue's micro-impacts every 50 ms at 5 mm/s: this arm's
    transition at gamma1 = 3 or 4 is one long rebound, then a few bounces. The issue's
    regime shows at gamma1 = 5 late in its transition (2.54-2.77 s: 5 impacts at 2-7 mm/s,
    50-90 ms apart), which reaches 50 steps of contact at 2.817 s, within the stall time,
    and says ok, although the path re-entered at 2.535 s and the arm never pressed on it.
    """
    system, ctrl, traj = _run(gamma1)
    n_impacts, fastest, longest, contact_steps = STALLS[gamma1]
    t = np.asarray(traj.t)
    rec = traj.records
    mode = np.asarray(rec["mode"])
    tau0 = float(rec["tau0"][np.argmax(mode == MODE.PRE)])
    assert tau0 == pytest.approx(1.217, abs=2e-3)
    stall = tau0 + float(ctrl.task.stall_time)
    assert float(ctrl.task.stall_time) == pytest.approx(PERIOD / 2)

    # The named outcome, once, where tau_0 + stall_time passed (the record of step k is
    # the controller's at t_(k-1); the message gives the end of that step, 3.218 s).
    k, code = traj.first_failure()
    assert code == STEP_STATUS.TRANSITION_STALLED
    assert t[k - 1] == pytest.approx(stall, abs=1.5e-3)
    assert "TRANSITION_STALLED" in traj.failure_message()
    assert np.count_nonzero(np.asarray(traj.status) != STEP_STATUS.OK) == 1
    summary = closed_loop_summary(traj, system.model.rigid, period=PERIOD)
    assert summary["status"].startswith("failed") and "TRANSITION_STALLED" in summary["status"]

    # What stalled: the transition after its first impact, up to the stall.
    post = np.nonzero(mode == MODE.POST)[0]
    t0 = t[post[0]]
    events = [ev for ev in impact_events(traj) if t0 - 1e-9 <= ev.t <= stall + 1e-9]
    assert events[0].t == pytest.approx(t0) and -events[0].approach_velocity > 0.5  # 0.8 m/s
    assert abs(len(events) - n_impacts) <= 2          # 2 / 7
    assert max(-ev.approach_velocity for ev in events[1:]) < fastest + 0.015  # 45 / 40 mm/s
    in_post = np.zeros_like(mode, dtype=bool)
    in_post[post] = True
    touching = (np.asarray(traj.impulses)[:, 0] > 0) & in_post
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, touching.astype(int), 0])))[::2]
    assert runs.max() < ctrl.gains.persist_steps      # 23 / 24 < 50
    assert abs(runs.max() - longest) <= 5
    assert touching.sum() < 0.1 * post.size           # 46 / 144 of about 1,900 steps
    assert abs(touching.sum() - contact_steps) <= 0.3 * contact_steps

    # After: t_f at the first step with contact from the stall on; the path has already
    # re-entered its domain, so the constrained phase is left at its first chance, once the
    # certified design's hand-over into it (switch_time) is over; the release (0.5 s), then
    # free motion to the end; no other failure.
    kf = post[-1] + 1
    assert mode[kf] == MODE.CONSTRAINED
    assert 0.0 <= t[kf] - stall <= 0.03               # 14 ms / 0 ms
    imp = np.asarray(traj.impulses)[:, 0]
    assert imp[kf] > 0 and not np.any(imp[post][t[post] >= stall - 1e-9] > 0)
    n_on = int(np.argmax(mode[kf:] != MODE.CONSTRAINED))
    assert 1 <= n_on <= round(float(ctrl.gains.switch_time) / H) + 1  # 100 steps
    (on_wall,) = constrained_phases(traj, PERIOD)
    assert on_wall.steps == n_on and on_wall.start == pytest.approx(t[kf])
    k_rel = kf + n_on
    n_rel = int(np.argmax(mode[k_rel:] != MODE.RELEASE))
    assert mode[k_rel] == MODE.RELEASE and abs(n_rel - 500) <= 2
    assert np.all(mode[k_rel + n_rel:] == MODE.FREE)
