"""The switching controller against the report's equations and Theorem 2."""

import jax.numpy as jnp
import numpy as np
import pytest

import flexcontact as fc
from flexcontact.analysis import closed_loop_summary, impact_events
from flexcontact.control import (
    MODE,
    Circle,
    Leave,
    Reach,
    Task,
    TaskCoordinates,
    closed_loop_force_26,
    constraint_terms,
    desired_force_27,
    desired_force_30,
    detachment_contact_force,
    lcp_29,
    lyapunov_rate_theorem_2b,
)

H = 1e-3


@pytest.fixture(scope="module")
def free_run():
    """The closed loop of paper-8.1 during its first free-motion phase (t < tau_0 = 2.18 s)."""
    sc = fc.scenarios.load("paper-8.1", rounds=1)
    traj = fc.simulate(sc, t_final=2.0)
    assert traj.first_failure() is None
    assert np.all(traj.records["mode"] == MODE.FREE)
    return sc, traj


@pytest.fixture(scope="module")
def two_rounds():
    # The report's design and target (the scenario's defaults are the certified design with
    # the shallow target): the numbers below are the report's.
    sc = fc.scenarios.load("paper-8.1", rounds=2, design="report", depth_law="cbrt_V", nu=10.0)
    traj = fc.simulate(sc, progress=False)
    return sc, traj


def theorem_2b_rate(rec, sc):
    """dV/dt of the proof of Theorem 2 (b), from the recorded error signals."""
    g = sc.controller.gains
    k = np.asarray(sc.system.model.stiffness)
    return np.asarray(lyapunov_rate_theorem_2b(rec["q_tilde"], rec["q_tilde_dot"],
                                               rec["theta_tilde"], rec["theta_tilde_dot"], k,
                                               float(g.gamma1), float(g.gamma2)))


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
    coords = sc.controller.coords
    lam_max = max(np.linalg.eigvalsh(np.asarray(coords.transformed(
        jnp.asarray(q[:2]), jnp.asarray(v[:2]))[2]))[-1] for q, v in zip(traj.q[::50],
                                                                       traj.v[::50], strict=True))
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
    th_d, th_d1 = rec["theta_d"], rec["theta_d_dot"]
    k = slice(100, -100, 7)
    fd1 = (th_d[2:] - th_d[:-2]) / (2 * H)
    np.testing.assert_allclose(fd1[k], th_d1[1:-1][k], rtol=2e-3, atol=1e-4)
    assert t[-1] > 1.9


def _theta_d2_error(h):
    sc = fc.scenarios.load("paper-8.1", rounds=1, h=h)
    rec = fc.simulate(sc, t_final=0.5, progress=False).records
    fd2 = (rec["theta_d_dot"][2:] - rec["theta_d_dot"][:-2]) / (2 * h)
    k = slice(int(0.1 / h), -int(0.1 / h))
    return np.max(np.abs(fd2[k] - rec["theta_d_ddot"][1:-1][k])), np.max(
        np.abs(rec["theta_d_ddot"][k]))


def test_theta_d_second_derivative_converges_to_finite_differences():
    """theta_d'' contains B theta'' (B = dU_r/dtheta, from P1 of (16)): the motor
    acceleration the law solves for. With the input held over a step the simulated
    theta'' differs from it by O(h), so the finite difference converges at first order."""
    err_coarse, scale = _theta_d2_error(1e-3)
    err_fine, _ = _theta_d2_error(2.5e-4)
    assert err_fine < 0.35 * err_coarse
    assert err_fine < 1.5e-2 * scale


def _corner_coords():
    system = fc.scenarios.load("paper-8.1").system
    return system, TaskCoordinates(system.model.rigid, system.constraints)


def _constrained_state():
    sc = fc.scenarios.load("paper-8.1")
    system, coords = _corner_coords()
    rigid = system.model.rigid
    x = coords.to_links(jnp.array([0.0, 0.3]), jnp.array([1.0, -1.5]))  # on the floor
    rng = np.random.default_rng(5)
    xdot = jnp.asarray(rng.normal(size=2) * 0.3)
    return sc, system, rigid, x, xdot, rng


def _lcp_29_task(mq, force, lam_d, kf, idx):
    """(29) in task coordinates: 0 <= D_p M^-1 [-F - (1 + Kf) D_p^T lambda_d]
    + (1 + Kf) D_p M^-1 D_p^T lambda  _|_  lambda >= 0 (NumPy)."""
    minv = np.linalg.inv(np.asarray(mq))
    n = minv.shape[0]
    d_t = np.eye(n)[:, idx]
    vec = d_t.T @ minv @ (-np.asarray(force) - (1 + kf) * d_t @ np.asarray(lam_d)[idx])
    return (1 + kf) * d_t.T @ minv @ d_t, vec


def test_desired_force_30_gives_nu_in_lcp_29_task_coordinates():
    """(30) in task coordinates: the LCP (29) has the solution lambda_p = nu_p (31)."""
    _, system, rigid, x, xdot, rng = _constrained_state()
    _, coords = _corner_coords()
    _, _, mq, cq, _, _ = coords.transformed(x, xdot)
    kmat = system.model.stiffness
    for mask, nu in [(jnp.array([True, False]), jnp.array([2.0, 0.0])),
                     (jnp.array([True, True]), jnp.array([1.5, 3.0]))]:
        f26 = closed_loop_force_26(mq, jnp.asarray(rng.normal(size=2)), cq,
                                   jnp.asarray(rng.normal(size=2) * 0.1),
                                   jnp.asarray(rng.normal(size=2) * 1e-3),
                                   jnp.asarray(rng.normal(size=2) * 1e-3), kmat, 10.0)
        lam_d = desired_force_30(mq, f26, nu, 0.5, mask)
        idx = np.nonzero(np.asarray(mask))[0]
        mat, vec = _lcp_29_task(mq, f26, lam_d, 0.5, idx)
        sol = fc.lcp.solve(mat, vec)
        assert int(sol.status) == 0
        np.testing.assert_allclose(sol.z, np.asarray(nu)[idx], rtol=1e-9)


def test_desired_force_27_is_30_under_its_premises():
    """(27) = (30) when (s1)_p = 0, (q_r'')_p = 0, q~_p = 0 and theta~ acts on the rows p."""
    _, system, rigid, x, xdot, rng = _constrained_state()
    _, coords = _corner_coords()
    _, _, mq, cq, _, _ = coords.transformed(x, xdot)
    kmat = system.model.stiffness
    mask = jnp.array([True, False])
    s1 = jnp.array([0.0, 0.05])
    qr2 = jnp.array([0.0, 0.7])
    th = jnp.array([2e-3, 0.0])
    f26 = closed_loop_force_26(mq, qr2, cq, s1, jnp.zeros(2), th, kmat, 10.0)
    nu = jnp.array([2.0, 0.0])
    want = desired_force_30(mq, f26 + mq @ qr2, nu, 0.5, mask)  # (q_r'')_p = 0 drops M q_r''
    got = desired_force_27(mq, cq, s1, th, kmat, nu, 0.5, mask, 10.0)
    np.testing.assert_allclose(got, want, rtol=1e-12)
    # the constrained row's tangential coupling is what (27) subtracts
    assert abs(float(got[0]) - 2.0 - 2000 * 2e-3 / 1.5) > 1e-6


def test_detachment_force_33_gives_zero_and_c2():
    """(33) at t = t_d: the LCP (35) is solved by lambda = (0, C2)."""
    sc, system, rigid, x, xdot, rng = _constrained_state()
    x = _corner_coords()[1].to_links(jnp.array([0.0, 0.0]), x)  # the corner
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
    """M(q) = Pi^T M(X) Pi, C(q, q') of (13) keeps Property 1 (dM/dt = C + C^T), and the
    task coordinates of paper-8.1 are the constraint values (y, 0.7 - x)."""
    system, coords = _corner_coords()
    arm = system.model.rigid
    x = jnp.array([1.2, -1.4])
    xdot = jnp.array([0.3, -0.2])
    q, qdot, mq, cq, gq, pi = coords.transformed(x, xdot)
    np.testing.assert_allclose(np.asarray(pi), np.linalg.inv(np.asarray(coords.jacobian(x))),
                               rtol=1e-12)
    np.testing.assert_allclose(mq, np.asarray(pi).T @ np.asarray(arm.mass_matrix(x)) @ pi,
                               rtol=1e-12)
    np.testing.assert_allclose(system.gap(jnp.concatenate([x, x])), q, atol=1e-12)
    np.testing.assert_allclose(gq, np.asarray(pi).T @ np.asarray(arm.gravity_force(x)),
                               rtol=1e-12)
    eps = 1e-6
    mq_at = lambda xx: np.asarray(coords.transformed(xx, xdot)[2])  # noqa: E731
    mdot = (mq_at(x + eps * xdot) - mq_at(x - eps * xdot)) / (2 * eps)
    c = np.asarray(cq)
    np.testing.assert_allclose(mdot, c + c.T, atol=1e-7)
    # Kinetic energy is invariant: q'^T M(q) q' = X'^T M(X) X'.
    assert float(qdot @ mq @ qdot) == pytest.approx(float(xdot @ arm.mass_matrix(x) @ xdot),
                                                    rel=1e-12)


def _three_link():
    arm = fc.model.PlanarArm([0.4, 0.35, 0.25], [1.0, 0.8, 0.5], inertias=[0.02, 0.015, 0.01],
                             gravity=9.81)
    return arm, TaskCoordinates(arm, [fc.model.floor(arm)])


def _obstacle():
    arm = fc.model.paper_arm()

    def gap(x, p):
        d = arm.end_effector(x) - p["c"]
        return jnp.sqrt(d @ d) - p["r"]

    obstacle = fc.model.FunctionConstraint(gap, 1, {"c": jnp.array([0.6, 0.0]), "r": 0.15})

    def offset(x):
        return jnp.reshape(arm.end_effector(x)[0] - 0.6, (1,))

    return arm, TaskCoordinates(arm, [obstacle], complement=offset)


@pytest.mark.parametrize("make", [_three_link, _obstacle])
def test_psi_inverts_q_and_its_derivatives_match_finite_differences(make):
    """psi(Q(X)) = X by Newton from a nearby start, and the time derivatives of
    X(t) = psi(q(t)) by implicit differentiation against finite differences."""
    arm, coords = make()
    n = arm.ndof
    x_true = jnp.asarray([0.9, -1.1, 0.6][:n])
    q = coords(x_true)
    x = coords.to_links(q, x_true + 0.05)
    np.testing.assert_allclose(x, x_true, atol=1e-10)
    assert float(coords.inverse_residual(q, x)) < 1e-11
    rng = np.random.default_rng(0)
    qd = [jnp.asarray(rng.normal(size=n) * s) for s in (0.3, 0.5, 0.7)]

    def q_of(t):
        return q + qd[0] * t + qd[1] * t**2 / 2 + qd[2] * t**3 / 6

    def x_of(t):
        return np.asarray(coords.to_links(q_of(t), x_true))

    d1, d2, d3 = (np.asarray(a) for a in coords.inverse_series(x, qd))
    h = 1e-3
    xs = [x_of(k * h) for k in (-2, -1, 0, 1, 2)]
    fd1 = (xs[3] - xs[1]) / (2 * h)
    fd2 = (xs[3] - 2 * xs[2] + xs[1]) / h**2
    fd3 = (xs[4] - 2 * xs[3] + 2 * xs[1] - xs[0]) / (2 * h**3)
    np.testing.assert_allclose(d1, fd1, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(d2, fd2, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(d3, fd3, rtol=2e-3, atol=2e-3)


@pytest.mark.parametrize("make", [_three_link, _obstacle])
def test_value_and_jacobian_is_q_and_its_jacobian_and_newton_converges_quadratically(make):
    """One forward pass gives Q(X) and dQ/dX (against central differences of Q), and
    the Newton of ``to_links`` that carries them shows its quadratic convergence: each
    residual at most a constant times the square of the one before."""
    arm, coords = make()
    n = arm.ndof
    x = jnp.asarray([0.9, -1.1, 0.6][:n])
    value, jac = coords.value_and_jacobian(x)
    np.testing.assert_array_equal(value, coords(x))
    h = 1e-6
    fd = np.stack([(np.asarray(coords(x + h * e)) - np.asarray(coords(x - h * e))) / (2 * h)
                   for e in np.eye(n)], axis=1)
    np.testing.assert_allclose(jac, fd, rtol=1e-7, atol=1e-8)
    q = coords(x)
    start = x + 0.05
    residuals = [float(coords.inverse_residual(q, coords.to_links(q, start, max_iter=k)))
                 for k in range(4)]
    assert residuals[0] > 1e-3
    for before, after in zip(residuals, residuals[1:], strict=False):
        assert after <= 10.0 * before**2 + 1e-15


def test_bad_task_coordinates_refused():
    arm = fc.model.paper_arm()
    fl = fc.model.floor(arm)
    with pytest.raises(fc.ConfigError, match="constraints: the task has 3 constraints"):
        TaskCoordinates(arm, [fl, fc.model.wall(arm), fc.model.floor(arm, 0.1)])
    with pytest.raises(fc.ConfigError, match="complement: must return shape"):
        TaskCoordinates(arm, [fl], complement=lambda x: x)
    with pytest.raises(fc.ConfigError, match="complement: the task has m = 1"):
        TaskCoordinates(arm, [fc.model.FunctionConstraint(lambda x, p: x[0], 1)])
    # Two parallel floors: dependent gradients, singular everywhere.
    coords = TaskCoordinates(arm, [fl, fc.model.floor(arm, 0.2)])
    with pytest.raises(fc.ConfigError, match="singular at t = 0"):
        coords.check_invertible(np.array([[1.0, -1.0]]), np.array([0.0]), "the test")


def test_paper_phases_in_order_every_round(two_rounds):
    sc, traj = two_rounds
    assert traj.first_failure() is None, traj.failure_message()
    mode = traj.records["mode"]
    phase = traj.records["phase"]
    t = traj.t
    labels = sc.controller.phase_labels()
    assert labels[1].startswith("transition to {floor") and "wall" in labels[4]
    expected = list(range(len(labels)))
    for r in range(2):
        sel = (t >= 10 * r + (0.6 if r else 0.0)) & (t < 10 * r + 10.6)  # after the take-off
        seq = [int(p) for i, p in enumerate(phase[sel]) if i == 0 or p != phase[sel][i - 1]]
        # the run ends at 20 s, where the second round's take-off would begin
        want = expected if r == 0 else expected[:-1]
        assert seq[: len(want)] == want, seq
    b = traj.records["B"]
    assert np.all(b[phase == 3] == [True, False])  # constrained on the floor
    assert np.all(b[phase == 5] == [True, True])   # corner, after its first impact
    assert np.all(b[phase == 6] == [False, True])  # floor released, on the wall
    assert not np.any(b[phase == 7])               # take-off from the wall
    assert not np.any(b[mode == MODE.FREE])
    # Switching instants are recorded: t_f follows the first impact of each transition.
    sel = mode == MODE.CONSTRAINED
    assert np.all(traj.records["t_f"][sel] >= traj.records["t_impact"][sel])


def test_paper_penetration_and_numbers(two_rounds):
    sc, traj = two_rounds
    events = impact_events(traj)
    arm = sc.system.model.rigid
    speeds = [abs(ev["approach_velocity"]) for ev in events]
    assert speeds
    assert float(-np.min(traj.gaps)) <= 3 * H * max(speeds)
    summary = closed_loop_summary(traj, arm, 10.0)
    v_tau0 = summary["V_tau0"]
    assert len(v_tau0) == 2 and v_tau0[1] < 1e-3 * v_tau0[0]
    r1, r2 = summary["rounds"]
    # (22) from rest: the frozen tangential part after the impact dominates round 2
    assert r2["rms_tracking_error"] < 0.2 * r1["rms_tracking_error"]
    assert max(r2["max_abs_u"]) < max(r1["max_abs_u"])
    for tr in summary["transitions"]:
        assert tr["completed"] and tr["impacts"] >= 1
    # The constrained phases press: floor (rounds 1, 2), wall (rounds 1, 2).
    phases = summary["constrained_phases"]
    assert [ph["constraints"] for ph in phases] == [[1], [2], [1], [2]]
    for ph in phases:
        assert ph["contact_fraction"] >= 0.99, ph
        assert ph["force_rms_relative_error"] <= 0.05, ph


@pytest.mark.parametrize(
    "kw, field",
    [
        (dict(gamma1=0.0), "gamma1"),
        (dict(gamma2=-1.0), "gamma2"),
        (dict(kf=0.0), "kf"),
        (dict(nu=-1.0), "nu"),
        (dict(wall_x=1.3), "unreachable"),
        (dict(K=-10.0), "stiffness"),
        (dict(e=1.2), "restitution"),
    ],
)
def test_bad_controller_input(kw, field):
    with pytest.raises(fc.ConfigError, match=field):
        fc.scenarios.load("paper-8.1", **kw)


def test_task_constraint_the_model_lacks():
    from flexcontact.control import Gains, Reach, SwitchingController, Task

    task = Task(lambda t: jnp.zeros(2), [Reach([0])])
    sc = fc.scenarios.load("bouncing-ball")
    with pytest.raises(fc.ConfigError, match="FlexibleJointModel"):
        SwitchingController(sc.system, task, Gains(), [0])
    arm_sc = fc.scenarios.load("flexible-arm-floor")
    with pytest.raises(fc.ConfigError, match="constraints: 1 is not a constraint"):
        SwitchingController(arm_sc.system, task, Gains(), [0, 1])
    with pytest.raises(fc.ConfigError, match=r"events\[0\].constraints: index 3"):
        SwitchingController(arm_sc.system, Task(task.q_nc, [Reach([3])]), Gains(), [0])


def _switch_instant(sc):
    """The first instant of (25) on paper-8.3's circle: y_nc = nu1 on the way down."""
    p = sc.params
    return p["period"] * (np.pi - np.arcsin(p["nu1"] / p["radius"])) / (2 * np.pi) + 1e-6


@pytest.mark.parametrize("smooth", [False, True])
def test_transition_start_of_22(smooth):
    """(22) starts at rest from q_d(tau_0) (frozen tangential part); smooth_start keeps
    q_d, q_d', q_d'', q_d''' continuous and still ends on the target at rest at tau_1, with
    zero acceleration and jerk there (C^3: theta_d' holds the third derivative of q_d)."""
    from flexcontact.control._reference import time_derivatives
    from flexcontact.integrate import ContactInfo

    sc = fc.scenarios.load("paper-8.3", smooth_start=smooth, design="report")
    ctrl = sc.controller
    cs0 = ctrl.init(0.0, sc.q0, sc.v0, sc.system)
    t = _switch_instant(sc)
    ci = ContactInfo(jnp.zeros(1), jnp.zeros(1), jnp.zeros(1, bool), jnp.ones(1))
    cs1 = ctrl._switch(t, cs0, ci)
    assert int(cs1.phase) == 1 and dict(ctrl.tables)["mode"][1] == MODE.PRE
    before = [np.asarray(d) for d in time_derivatives(lambda s: ctrl.desired(s, cs0)[0], t, 3)]
    after = [np.asarray(d) for d in time_derivatives(lambda s: ctrl.desired(s, cs1)[0], t, 3)]
    np.testing.assert_allclose(after[0], before[0], atol=1e-9)  # position is continuous
    # The circle's own velocity there: 2 pi r / P in magnitude.
    speed = 2 * np.pi * sc.params["radius"] / sc.params["period"]
    assert np.linalg.norm(before[1]) == pytest.approx(speed, rel=1e-6)
    if smooth:
        np.testing.assert_allclose(after[1], before[1], atol=1e-9)
        np.testing.assert_allclose(after[2], before[2], atol=1e-8)
        np.testing.assert_allclose(after[3], before[3], atol=1e-7)
        assert np.linalg.norm(before[3]) > 1e-3  # the circle's jerk is not zero there
    else:
        np.testing.assert_allclose(after[1], 0.0, atol=1e-12)  # at rest
    t1 = t + sc.params["cubic_time"]
    end = [np.asarray(d) for d in time_derivatives(lambda s: ctrl.desired(s, cs1)[0], t1, 3)]
    assert end[0][0] == pytest.approx(0.0, abs=1e-12)  # nu = 0: the target is the floor
    np.testing.assert_allclose(end[1], 0.0, atol=1e-12)
    if smooth:  # approached from inside the segment, the end is at rest to third order
        inside = [np.asarray(d) for d in
                  time_derivatives(lambda s: ctrl.desired(s, cs1)[0], t1 - 1e-9, 3)]
        np.testing.assert_allclose(inside[2], 0.0, atol=1e-6)
        np.testing.assert_allclose(inside[3], 0.0, atol=1e-4)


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
    from flexcontact._linalg import small_solve

    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 5, 8, 9):
        a = rng.normal(size=(n, n)) + n * np.eye(n)
        b = rng.normal(size=(n, 2))
        np.testing.assert_allclose(np.asarray(small_solve(jnp.asarray(a), jnp.asarray(b))),
                                   np.linalg.solve(a, b), rtol=1e-12, atol=1e-12)


def test_hermite_coefficients_match_their_end_derivatives():
    """The degree-7 segment polynomial has the requested (p, v, a, j) at both ends
    (against derivatives by numpy's polynomial class, not by the code's own evaluation)."""
    from flexcontact.control._reference import hermite_coeffs

    rng = np.random.default_rng(3)
    dt = 0.37
    start, end = rng.normal(size=4), rng.normal(size=4)
    c = np.asarray(hermite_coeffs(dt, tuple(start), tuple(end)))
    poly = np.polynomial.Polynomial(c)
    for k in range(4):
        d = poly.deriv(k) if k else poly
        assert d(0.0) / dt**k == pytest.approx(start[k], rel=1e-12, abs=1e-12)
        assert d(1.0) / dt**k == pytest.approx(end[k], rel=1e-10, abs=1e-10)


def test_singular_task_coordinates_are_a_recorded_status():
    """A run that reaches a configuration where dQ/dX is singular (the stretched arm:
    link 2 aligned with link 1, where the tip cannot move along the arm) records
    CONTROLLER_FAILED at that step, with the condition bound in the message."""
    from flexcontact.integrate import STEP_STATUS

    sc = fc.scenarios.load("paper-8.1", rounds=1)
    x0 = np.array([1.2, 0.0])
    assert abs(np.linalg.det(np.asarray(sc.controller.coords.jacobian(x0)))) < 1e-12
    tr = fc.simulate(sc, q0=np.concatenate([x0, x0]), v0=np.zeros(4), n_steps=3)
    k, code = tr.first_failure()
    assert k == 1 and code == STEP_STATUS.CONTROLLER_FAILED  # the step from t = 0
    msg = tr.failure_message()
    assert "CONTROLLER_FAILED" in msg and "dQ/dX has condition bound" in msg
    # On the scenario's own start the bound is moderate and every step is OK.
    ok = fc.simulate(sc, n_steps=3)
    assert ok.first_failure() is None
    assert np.all(np.asarray(ok.records["task_condition"]) < 1e3)


def test_reach_now_skips_the_constrained_phase_and_takes_its_own_duration():
    """Reach(when="now", duration=T): the corner transition starts at the floor's t_f
    (no constrained floor phase in between) and its signal lasts T, not cubic_time."""
    q_nc = Circle(centre=(0.7, 0.0), radius=0.5, period=10.0)
    task = Task(q_nc, [Reach([0]), Reach([1], when="now", duration=2.0),
                       Leave([0], when="now", duration="cycle_end"),
                       Leave([1], when="cycle_end", duration=0.5)], period=10.0)
    prog = task.program(2, 2, ["floor", "wall"])
    modes = [ph.mode for ph in prog]
    assert modes == [MODE.FREE, MODE.PRE, MODE.POST, MODE.PRE, MODE.POST, MODE.RELEASE,
                     MODE.RELEASE]
    assert prog[2].next == 3 and prog[2].exit == 7  # POST floor -> PRE corner at t_f
    assert prog[3].transition_time == 2.0 and prog[1].transition_time == -1.0
    with pytest.raises(fc.ConfigError, match=r"events\[1\].duration = -1"):
        Task(q_nc, [Reach([0]), Reach([1], duration=-1)]).program(2, 2)
    with pytest.raises(fc.ConfigError, match=r"events\[0\].when = 'later'"):
        Task(q_nc, [Reach([0], when="later")]).program(2, 2)
