"""The switching controller against the report's equations and Theorem 2."""

import jax.numpy as jnp
import numpy as np
import pytest

import flexcontact as fc
from flexcontact.analysis import closed_loop_summary, impact_events
from flexcontact.control import (
    PHASE,
    TaskCoordinates,
    closed_loop_force_term,
    constraint_terms,
    desired_contact_force,
    detachment_contact_force,
    lcp_29,
)

H = 1e-3


@pytest.fixture(scope="module")
def free_run():
    """The closed loop of paper-8.1 during its first free-motion phase (t < tau_0 = 2.18 s)."""
    sc = fc.scenarios.load("paper-8.1", rounds=1)
    traj = fc.simulate(sc, t_final=2.0)
    assert traj.first_failure() is None
    assert np.all(traj.records["phase"] == PHASE.FREE)
    return sc, traj


@pytest.fixture(scope="module")
def two_rounds():
    sc = fc.scenarios.load("paper-8.1", rounds=2)
    traj = fc.simulate(sc, progress=False)
    return sc, traj


def theorem_2b_rate(rec, sc):
    """dV/dt of the proof of Theorem 2 (b), from the error signals."""
    g = sc.controller.gains
    g1, g2 = float(g.gamma1), float(g.gamma2)
    k = np.asarray(sc.system.model.stiffness)
    e, e1 = rec["x_tilde"], rec["x_tilde_dot"]
    th, th1 = rec["theta_tilde"], rec["theta_tilde_dot"]
    d = e - th
    return (-g1 * np.sum(e1**2, 1) - g1 * g2**2 * np.sum(e**2, 1) - g1 * np.sum(th1**2, 1)
            - g1 * g2**2 * np.sum(th**2, 1) - g2 * np.einsum("ki,ij,kj->k", d, k, d))


def test_free_motion_lyapunov_rate_matches_theorem_2b(free_run):
    sc, traj = free_run
    rec = traj.records
    v = rec["V"]
    dv_num = np.gradient(v, traj.t)
    dv_th = theorem_2b_rate(rec, sc)
    inner = slice(50, -2)  # after the first motor transient has been resolved in time
    rel = np.abs(dv_num[inner] - dv_th[inner]) / np.maximum(np.abs(dv_th[inner]), 1e-12)
    assert np.median(rel) < 1e-2
    assert np.quantile(rel, 0.95) < 5e-2
    assert np.all(dv_th <= 0)


def test_free_motion_lyapunov_decays_at_least_at_theorem_rate(free_run):
    sc, traj = free_run
    g = sc.controller.gains
    g1, g2 = float(g.gamma1), float(g.gamma2)
    rigid = sc.system.model.rigid
    lam_max = max(np.linalg.eigvalsh(np.asarray(rigid.mass_matrix(jnp.asarray(q[:2]))))[-1]
                  for q in traj.q[::50])
    lam_max = max(lam_max, float(np.max(np.asarray(sc.system.model.motor_inertia))))
    gamma_inv = max(lam_max * (1 + 2 * g2) / (2 * g1),
                    (lam_max * (g2 + 2) + 2 * g1) / (2 * g1 * g2), 1 / (2 * g2))
    v = traj.records["V"]
    bound = v[0] * np.exp(-traj.t / gamma_inv)
    assert np.all(v <= bound * (1 + 1e-3) + 1e-12)


def test_theta_d_derivatives_match_finite_differences(free_run):
    _, traj = free_run
    rec = traj.records
    t = traj.t
    th_d, th_d1, th_d2 = rec["theta_d"], rec["theta_d_dot"], rec["theta_d_ddot"]
    k = slice(100, -100, 7)
    fd1 = (th_d[2:] - th_d[:-2]) / (2 * H)
    fd2 = (th_d1[2:] - th_d1[:-2]) / (2 * H)
    np.testing.assert_allclose(fd1[k], th_d1[1:-1][k], rtol=2e-3, atol=1e-4)
    np.testing.assert_allclose(fd2[k], th_d2[1:-1][k], rtol=2e-2, atol=5e-3)
    assert t[-1] > 1.9


def _constrained_state():
    sc = fc.scenarios.load("paper-8.1")
    system = sc.system
    rigid = system.model.rigid
    coords = TaskCoordinates(rigid, system.constraints)
    x = coords.to_links(jnp.array([0.0, 0.3]))  # on the floor, 0.3 m from the wall
    rng = np.random.default_rng(5)
    xdot = jnp.asarray(rng.normal(size=2) * 0.3)
    return sc, system, rigid, x, xdot, rng


def test_desired_contact_force_gives_nu_in_lcp_29():
    """(27)/(30): the LCP (29) has the solution lambda_p = nu_p (31)."""
    sc, system, rigid, x, xdot, rng = _constrained_state()
    w, fdot = constraint_terms(system, x, xdot)
    mass = rigid.mass_matrix(x)
    kmat = system.model.stiffness
    for mask, nu in [(jnp.array([True, False]), jnp.array([2.0, 0.0])),
                     (jnp.array([True, True]), jnp.array([1.5, 3.0]))]:
        f_term = closed_loop_force_term(mass, jnp.asarray(rng.normal(size=2)),
                                        rigid.coriolis_matrix(x, xdot),
                                        jnp.asarray(rng.normal(size=2) * 0.1),
                                        jnp.asarray(rng.normal(size=2) * 1e-3),
                                        jnp.asarray(rng.normal(size=2) * 1e-3), kmat, 10.0)
        lam_d = desired_contact_force(mass, w, fdot, f_term, nu, 0.5, mask)
        mat, vec = lcp_29(mass, w, fdot, f_term, lam_d, 0.5)
        idx = np.nonzero(np.asarray(mask))[0]
        sol = fc.lcp.solve(np.asarray(mat)[np.ix_(idx, idx)], np.asarray(vec)[idx])
        assert int(sol.status) == 0
        np.testing.assert_allclose(sol.z, np.asarray(nu)[idx], rtol=1e-9)


def test_detachment_force_33_gives_zero_and_c2():
    """(33) at t = t_d: the LCP (35) is solved by lambda = (0, C2)."""
    sc, system, rigid, x, xdot, rng = _constrained_state()
    x = TaskCoordinates(rigid, system.constraints).to_links(jnp.array([0.0, 0.0]))  # corner
    w, fdot = constraint_terms(system, x, xdot * 0.1)
    mass = rigid.mass_matrix(x)
    f_term = jnp.asarray(rng.normal(size=2))
    detach, keep = jnp.array([True, False]), jnp.array([False, True])
    lam_d = detachment_contact_force(mass, w, fdot, f_term, 0.5, detach, keep, 1.0, 2.5, 3.0, 3.0)
    mat, vec = lcp_29(mass, w, fdot, f_term, lam_d, 0.5)
    sol = fc.lcp.solve(np.asarray(mat), np.asarray(vec))
    np.testing.assert_allclose(sol.z, [0.0, 2.5], atol=1e-9)
    np.testing.assert_allclose(sol.w, [0.0, 0.0], atol=1e-9)
    # Before t_d (C1 > 0) the detaching constraint still carries a positive force.
    lam_early = detachment_contact_force(mass, w, fdot, f_term, 0.5, detach, keep, 1.0, 2.5, 2.9,
                                         3.0)
    mat, vec = lcp_29(mass, w, fdot, f_term, lam_early, 0.5)
    assert float(fc.lcp.solve(np.asarray(mat), np.asarray(vec)).z[0]) > 0


def test_transformed_dynamics_13():
    """M(q) = Pi^T M(X) Pi, and the transformed model keeps Property 1."""
    arm = fc.model.paper_arm()
    sys = fc.scenarios.load("paper-8.1").system
    coords = TaskCoordinates(arm, sys.constraints)
    tm = coords.transformed_model(arm)
    q = jnp.array([0.12, 0.25])
    pi = np.asarray(coords.jacobian_inverse(q))
    x = coords.to_links(q)
    np.testing.assert_allclose(tm.mass_matrix(q), pi.T @ np.asarray(arm.mass_matrix(x)) @ pi,
                               rtol=1e-12)
    np.testing.assert_allclose(coords.from_links(x), q, atol=1e-12)
    # q_1 = y and q_2 = 0.7 - x are the constraint values.
    np.testing.assert_allclose(sys.gap(jnp.concatenate([x, x])), q, atol=1e-12)
    v = jnp.array([0.3, -0.2])
    eps = 1e-6
    mdot = (np.asarray(tm.mass_matrix(q + eps * v)) - np.asarray(tm.mass_matrix(q - eps * v))) / (
        2 * eps)
    c = np.asarray(tm.coriolis_matrix(q, v))
    np.testing.assert_allclose(mdot, c + c.T, atol=1e-7)


def test_paper_phases_in_order_every_round(two_rounds):
    sc, traj = two_rounds
    assert traj.first_failure() is None, traj.failure_message()
    phase = traj.records["phase"]
    t = traj.t
    expected = [PHASE.FREE, PHASE.T1_PRE, PHASE.T1_POST, PHASE.FLOOR, PHASE.T2_PRE,
                PHASE.T2_POST, PHASE.WALL, PHASE.TAKEOFF]
    for r in range(2):
        sel = (t >= 10 * r + (0.5 if r else 0.0)) & (t < 10 * r + 10.5)  # after the take-off
        seq = [int(p) for i, p in enumerate(phase[sel]) if i == 0 or p != phase[sel][i - 1]]
        assert seq[: len(expected)] == [int(p) for p in expected], seq
    b = traj.records["B"]
    assert np.all(b[phase == PHASE.FLOOR] == [True, False])
    assert np.all(b[phase == PHASE.T2_POST] == [True, True])
    assert np.all(b[phase == PHASE.WALL] == [False, True])
    assert not np.any(b[phase == PHASE.FREE])
    # Switching instants are recorded: t_f follows the first impact of each transition.
    assert np.all(traj.records["t_f"][phase == PHASE.FLOOR] >= traj.records["t_impact"][
        phase == PHASE.FLOOR])


def test_paper_penetration_and_numbers(two_rounds):
    sc, traj = two_rounds
    events = impact_events(traj)
    arm = sc.system.model.rigid
    speeds = [abs(ev["approach_velocity"]) for ev in events]
    assert speeds
    assert float(-np.min(traj.gaps)) <= 3 * H * max(speeds)
    summary = closed_loop_summary(traj, arm, 0, 1, 10.0)
    v_tau0 = summary["V_tau0"]
    assert len(v_tau0) == 2 and v_tau0[1] < 1e-3 * v_tau0[0]
    r1, r2 = summary["rounds"]
    assert r2["rms_tracking_error"] < 0.1 * r1["rms_tracking_error"]
    assert max(r2["max_abs_u"]) < max(r1["max_abs_u"])
    for tr in summary["transitions"]:
        assert tr["completed"] and tr["impacts"] >= 1


@pytest.mark.parametrize(
    "kw, field",
    [
        (dict(gamma1=0.0), "gamma1"),
        (dict(gamma2=-1.0), "gamma2"),
        (dict(kf=0.0), "kf"),
        (dict(nu=-1.0), "nu"),
        (dict(wall_x=1.3), "workspace"),
        (dict(K=-10.0), "stiffness"),
        (dict(e=1.2), "restitution"),
    ],
)
def test_bad_controller_input(kw, field):
    with pytest.raises(fc.ConfigError, match=field):
        fc.scenarios.load("paper-8.1", **kw)


def test_task_constraint_the_model_lacks():
    sc = fc.scenarios.load("bouncing-ball")
    from flexcontact.control import Circle, Gains, SwitchingController

    with pytest.raises(fc.ConfigError, match="FlexibleJointModel"):
        SwitchingController(sc.system, Circle(), Gains())
    arm_sc = fc.scenarios.load("flexible-arm-floor")
    with pytest.raises(fc.ConfigError, match="does not exist"):
        SwitchingController(arm_sc.system, Circle(), Gains(), first=0, second=1)


def _switch_instant(sc):
    """The first instant of (25) on paper-8.3's circle: y_nc = nu1 on the way down."""
    p = sc.params
    return p["period"] * (np.pi - np.arcsin(p["nu1"] / p["radius"])) / (2 * np.pi) + 1e-6


@pytest.mark.parametrize("smooth", [False, True])
def test_transition_start_of_22(smooth):
    """(22) starts at rest from q_d(tau_0) (frozen tangential part); smooth_start keeps
    q_d, q_d', q_d'' continuous and still ends on the target at rest at tau_1."""
    from flexcontact.control._reference import time_derivatives
    from flexcontact.integrate import ContactInfo

    sc = fc.scenarios.load("paper-8.3", smooth_start=smooth)
    ctrl = sc.controller
    cs0 = ctrl.init(0.0, sc.q0, sc.v0, sc.system)
    t = _switch_instant(sc)
    ci = ContactInfo(jnp.zeros(1), jnp.zeros(1), jnp.zeros(1, bool), jnp.ones(1))
    cs1 = ctrl._switch(t, cs0, ci)
    assert int(cs1.phase) == PHASE.T1_PRE
    before = [np.asarray(d) for d in time_derivatives(lambda s: ctrl.desired(s, cs0)[0], t, 2)]
    after = [np.asarray(d) for d in time_derivatives(lambda s: ctrl.desired(s, cs1)[0], t, 2)]
    np.testing.assert_allclose(after[0], before[0], atol=1e-9)  # position is continuous
    # The circle's own velocity there: 2 pi r / P in magnitude.
    speed = 2 * np.pi * sc.params["radius"] / sc.params["period"]
    assert np.linalg.norm(before[1]) == pytest.approx(speed, rel=1e-6)
    if smooth:
        np.testing.assert_allclose(after[1], before[1], atol=1e-9)
        np.testing.assert_allclose(after[2], before[2], atol=1e-8)
    else:
        np.testing.assert_allclose(after[1], 0.0, atol=1e-12)  # at rest
    t1 = t + sc.params["cubic_time"]
    end = [np.asarray(d) for d in time_derivatives(lambda s: ctrl.desired(s, cs1)[0], t1, 1)]
    assert end[0][0] == pytest.approx(0.0, abs=1e-12)  # nu = 0: the target is the floor
    np.testing.assert_allclose(end[1], 0.0, atol=1e-12)


def test_rigid_feedback_motors_reads_the_motor_angles():
    """U_r with rigid_feedback = motors at (X, theta) is U_r with links at (theta, theta)."""
    from flexcontact.integrate import ContactInfo

    motors = fc.scenarios.load("paper-8.1", rigid=True).controller
    links = fc.scenarios.load("paper-8.1", rigid=True, rigid_feedback="links").controller
    sc = fc.scenarios.load("paper-8.1", rigid=True)
    x, th = np.array([1.5, -0.9]), np.array([1.52, -0.93])
    xd, thd = np.array([0.1, -0.2]), np.array([0.3, 0.1])
    cs = motors.init(0.0, sc.q0, sc.v0, sc.system)
    ci = ContactInfo(jnp.zeros(2), jnp.zeros(2), jnp.zeros(2, bool), jnp.ones(2))
    q, v = jnp.asarray(np.r_[x, th]), jnp.asarray(np.r_[xd, thd])
    qm, vm = jnp.asarray(np.r_[th, th]), jnp.asarray(np.r_[thd, thd])
    u_m = np.asarray(motors(0.3, q, v, cs, ci)[0])
    u_l = np.asarray(links(0.3, qm, vm, cs, ci)[0])
    np.testing.assert_allclose(u_m, u_l, rtol=1e-12, atol=1e-12)
    assert not np.allclose(u_m, np.asarray(links(0.3, q, v, cs, ci)[0]))
    with pytest.raises(fc.ConfigError, match="rigid_feedback"):
        fc.scenarios.load("paper-8.1", rigid=True, rigid_feedback="both")


def test_small_solve_matches_lapack():
    from flexcontact.lcp._principal import small_solve

    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 5, 8, 9):
        a = rng.normal(size=(n, n)) + n * np.eye(n)
        b = rng.normal(size=(n, 2))
        np.testing.assert_allclose(np.asarray(small_solve(jnp.asarray(a), jnp.asarray(b))),
                                   np.linalg.solve(a, b), rtol=1e-12, atol=1e-12)
