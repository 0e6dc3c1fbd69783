"""Moreau–Jean time-stepper against closed forms, SciPy and conservation laws."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import flexcontact as fc
from flexcontact.analysis import basic_summary, impact_events
from flexcontact.model import ContactSystem, HalfPlane, LagrangianModel, PointMass, floor, wall

H = 1e-3


def ball_closed_form(height, g, e, n_impacts):
    """Impact times and rebound apex heights of a ball dropped from rest."""
    v = np.sqrt(2 * g * height)
    times = [np.sqrt(2 * height / g)]
    apex = []
    for k in range(1, n_impacts):
        vk = e**k * v
        times.append(times[-1] + 2 * vk / g)
        apex.append(vk**2 / (2 * g))
    return np.array(times), np.array(apex)


@pytest.mark.parametrize("e", [0.0, 0.5, 0.9])
def test_bouncing_ball_against_closed_form(e):
    height, g = 1.0, 9.81
    sc = fc.scenarios.load("bouncing-ball", e=e, height=height, g=g, t_final=3.0)
    traj = fc.simulate(sc)
    assert traj.first_failure() is None
    y = traj.q[:, 1]
    events = impact_events(traj)
    n = 4 if e > 0 else 1
    times, apex = ball_closed_form(height, g, e, n)
    measured = np.array([ev["t"] for ev in events[:n]])
    assert len(events) >= n
    # An impact is caught at the end of the step whose predicted gap crosses 0: an error
    # O(h) per impact, which adds up over successive bounces.
    assert np.all(np.abs(measured - times) <= 2 * H * np.arange(1, n + 1))
    if e > 0:
        for k in range(1, n):
            seg = (traj.t > measured[k - 1]) & (traj.t < measured[k])
            assert abs(np.max(y[seg]) - apex[k - 1]) <= 2 * k * H * np.sqrt(2 * g * height)
    else:
        after = traj.t > measured[0] + 0.05
        # A plastic impact: the ball stays on the floor (penetration O(h * v), no rebound).
        assert np.max(np.abs(y[after])) < 2 * H * np.sqrt(2 * g * height)
        assert np.max(np.abs(traj.v[after])) < 1e-9
        # Resting contact: the mean contact force balances the weight.
        np.testing.assert_allclose(traj.lam[after, 0], 9.81, rtol=1e-6)


def test_bouncing_ball_convergence_order_one():
    """Impact-time error shrinks linearly with h (event-capturing: order 1)."""
    errs = []
    hs = [4e-3, 2e-3, 1e-3]
    for h in hs:
        sc = fc.scenarios.load("bouncing-ball", e=0.5, h=h, t_final=1.2, height=1.05)
        traj = fc.simulate(sc)
        times, _ = ball_closed_form(1.05, 9.81, 0.5, 2)
        ev = impact_events(traj)
        errs.append(abs(ev[1]["t"] - times[1]) + abs(ev[0]["t"] - times[0]))
    assert errs[-1] < errs[0]
    assert max(errs) <= 4 * max(hs)


def kinetic_loss_formula(m, e, v_minus, v_plus):
    dv = v_plus - v_minus
    return -(1 - e) / (2 * (1 + e)) * dv @ m @ dv


@pytest.mark.parametrize("e", [0.0, 0.3, 0.8])
@pytest.mark.parametrize("corner", [False, True])
def test_kinetic_energy_loss_equals_formula_3(e, corner):
    """With constant, non-diagonal M and no forces, the step's energy change is (3)."""
    mass = jnp.array([[2.0, 0.6], [0.6, 1.0]])
    model = LagrangianModel(lambda q, p: p, lambda q, p: 0.0 * q[0], n=2, params=mass)
    cons = [floor(name="floor")]
    if corner:
        cons.append(wall(x_max=1.0, name="wall"))
    system = ContactSystem(model, cons, restitution=e)
    q0 = jnp.array([0.5, 0.5])
    v0 = jnp.array([1.0, -1.0]) if corner else jnp.array([0.3, -1.0])
    traj = fc.simulate(system, q0, v0, stepper=fc.MoreauJean(h=H), n_steps=700)
    assert traj.first_failure() is None
    k = int(np.nonzero(np.any(traj.impulses > 0, axis=1))[0][0])
    if corner:
        assert np.all(traj.impulses[k] > 0), "both constraints must be struck in one step"
    t_before, t_after = traj.kinetic_energy[k - 1], traj.kinetic_energy[k]
    expected = kinetic_loss_formula(np.asarray(mass), e, traj.v[k - 1], traj.v[k])
    np.testing.assert_allclose(t_after - t_before, expected, rtol=1e-9)
    # Newton's law on every struck constraint: U+ = -e U-.
    jac = np.array([[0.0, 1.0], [-1.0, 0.0]])[: len(cons)]
    np.testing.assert_allclose(jac @ traj.v[k], -e * (jac @ traj.v[k - 1]), atol=1e-12)


def test_ball_thrown_into_corner():
    """Unit mass, zero gravity, thrown at the corner: both constraints hit at once."""
    system = ContactSystem(PointMass(1.0, 0.0), [floor(), wall(x_max=1.0)], restitution=0.5)
    traj = fc.simulate(system, jnp.array([0.5, 0.5]), jnp.array([1.0, -1.0]),
                       stepper=fc.MoreauJean(h=H), n_steps=1000)
    events = impact_events(traj)
    assert {ev["constraint"] for ev in events[:2]} == {0, 1}
    assert events[0]["step"] == events[1]["step"]
    assert abs(events[0]["t"] - 0.5) <= 2 * H
    np.testing.assert_allclose(traj.v[-1], [-0.5, 0.5], atol=1e-12)
    # After the bounce it flies off along the diagonal, away from the corner.
    np.testing.assert_allclose(traj.q[-1], [1.0 - 0.5 * (1.0 - events[0]["t"]),
                                            0.5 * (1.0 - events[0]["t"])], atol=2 * H)


def flexible_free_arm():
    model = fc.model.paper_flexible_arm()
    return ContactSystem(model, [])


def test_flexible_arm_free_motion_against_solve_ivp():
    """Free motion of the 2-link flexible arm: error vs a tight SciPy solution, order ~2."""
    system = flexible_free_arm()
    model = system.model
    q0 = np.array([1.5, -0.9, 1.52, -0.88])
    v0 = np.array([0.2, -0.1, 0.0, 0.3])
    t_end = 0.2

    @jax.jit
    def accel(q, v):
        return jnp.linalg.solve(model.mass_matrix(q), model.free_force(q, v))

    def rhs(_t, y):
        return np.concatenate([y[4:], np.asarray(accel(y[:4], y[4:]))])

    ref = solve_ivp(rhs, (0, t_end), np.concatenate([q0, v0]), method="DOP853", rtol=1e-12,
                    atol=1e-12).y[:, -1]
    hs = np.array([1e-3, 5e-4, 2.5e-4])
    errs = []
    for h in hs:
        traj = fc.simulate(system, q0, v0, stepper=fc.MoreauJean(h=h, theta=0.5,
                                                                 newton_tol=1e-12),
                           n_steps=int(round(t_end / h)))
        errs.append(np.max(np.abs(np.concatenate([traj.q[-1], traj.v[-1]]) - ref)))
    order = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    assert 1.8 < order < 2.2, (order, errs)
    # The motor springs ring at sqrt(K/J) = 141 rad/s: h = 2.5e-4 resolves them to ~1e-3.
    assert errs[-1] < 1e-2


def arm_drop(e, t_final=1.5):
    sc = fc.scenarios.load("flexible-arm-floor", e=e, t_final=t_final)
    return sc, fc.simulate(sc)


@pytest.mark.parametrize("e", [0.0, 0.5])
def test_flexible_arm_dropped_on_floor(e):
    sc, traj = arm_drop(e)
    assert traj.first_failure() is None
    events = impact_events(traj)
    assert events, "the arm must reach the floor"
    arm = sc.system.model.rigid
    k0 = events[0]["step"]
    x_prev = jnp.asarray(traj.q[k0 - 1, :2])
    impact_speed = abs(float(arm.end_effector_velocity(x_prev, jnp.asarray(traj.v[k0 - 1, :2]))[1]))
    assert impact_speed > 0.5
    penetration = max(0.0, -float(np.min(traj.gaps)))
    assert penetration <= 2 * H * impact_speed
    # Total mechanical energy (links, motors, springs, gravity) never grows across an impact.
    model = sc.system.model
    energy = np.array([float(model.total_energy(jnp.asarray(q), jnp.asarray(v)))
                       for q, v in zip(traj.q, traj.v, strict=True)])
    for ev in events:
        k = ev["step"]
        assert energy[k] <= energy[k - 1] + 1e-9 * abs(energy[k - 1])
    assert energy[-1] < energy[0]


def test_flexible_arm_corner_both_constraints():
    sc = fc.scenarios.load("flexible-arm-corner", t_final=2.0)
    traj = fc.simulate(sc)
    assert traj.first_failure() is None
    hit = {ev["constraint"] for ev in impact_events(traj)}
    assert hit == {0, 1}
    # At rest in the corner: tip near (0.7, 0), both contact forces positive.
    tip = np.asarray(sc.system.model.rigid.end_effector(jnp.asarray(traj.q[-1, :2])))
    np.testing.assert_allclose(tip, [0.7, 0.0], atol=5e-3)


def test_runs_are_bit_identical():
    sc = fc.scenarios.load("flexible-arm-corner", t_final=0.8)
    a, b = fc.simulate(sc), fc.simulate(sc)
    for name in ("q", "v", "impulses", "gaps", "status", "newton_iterations"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_chunked_run_equals_single_run():
    sc = fc.scenarios.load("bouncing-ball", e=0.7, t_final=1.0)
    a = fc.simulate(sc, chunk=1000)
    b = fc.simulate(sc, chunk=137)
    assert np.array_equal(a.q, b.q) and np.array_equal(a.impulses, b.impulses)


def test_hdf5_round_trip(tmp_path):
    sc = fc.scenarios.load("bouncing-ball", t_final=0.6)
    traj = fc.simulate(sc)
    path = tmp_path / "traj.h5"
    traj.save(path)
    back = fc.io.load_trajectory(path)
    for name in ("t", "q", "v", "impulses", "gaps", "active", "status", "u"):
        assert np.array_equal(np.asarray(getattr(traj, name)), getattr(back, name)), name
    assert back.meta["scenario"] == "bouncing-ball"
    assert back.h == traj.h
    assert not list(tmp_path.glob(".*tmp")), "no temporary file left behind"


def test_lcp_failure_is_recorded_with_its_step():
    """A constraint whose gradient vanishes gives a zero Delassus row: recorded, not hidden."""
    # F(X) = -(y^2) + c is tangent-degenerate at y = 0: grad F = 0 there. With c slightly
    # negative the index set activates the row while W^-1 H^T = 0 and b < 0: no solution.
    cons = fc.model.FunctionConstraint(lambda x, p: jnp.array([x[1] ** 3]), m=1, name="y^3 >= 0")
    system = ContactSystem(PointMass(1.0, 9.81), [cons], restitution=0.0)
    traj = fc.simulate(system, jnp.array([0.0, 0.2]), jnp.array([0.0, -1.0]),
                       stepper=fc.MoreauJean(h=H), n_steps=600)
    fail = traj.first_failure()
    assert fail is not None
    assert "step" in traj.failure_message()


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(h=0.0), "h"),
        (dict(h=-1e-3), "h"),
        (dict(theta=0.0), "theta"),
        (dict(theta=1.5), "theta"),
        (dict(newton_tol=-1.0), "newton_tol"),
        (dict(lcp_method="simplex"), "lcp_method"),
    ],
)
def test_bad_stepper_input(kwargs, field):
    with pytest.raises(fc.ConfigError, match=field):
        fc.MoreauJean(**kwargs)


def test_initial_state_violating_a_constraint_is_rejected():
    system = ContactSystem(PointMass(), [floor()], restitution=0.0)
    with pytest.raises(fc.ConfigError, match="violates constraint 1"):
        fc.simulate(system, jnp.array([0.0, -0.1]), jnp.zeros(2), n_steps=10)


def test_wrong_initial_shape_is_rejected():
    system = ContactSystem(PointMass(), [floor()], restitution=0.0)
    with pytest.raises(fc.ConfigError, match="q0"):
        fc.simulate(system, jnp.zeros(3), jnp.zeros(2), n_steps=10)


def test_non_spd_user_inertia_is_rejected():
    model = LagrangianModel(lambda q, p: jnp.array([[1.0, 0.0], [0.0, -1.0]]),
                            lambda q, p: 0.0, n=2)
    with pytest.raises(fc.ConfigError, match="positive definite"):
        fc.simulate(ContactSystem(model, []), jnp.zeros(2), jnp.zeros(2), n_steps=10)


def test_unknown_scenario_key_is_rejected():
    with pytest.raises(fc.ConfigError, match="no parameter 'heigth'"):
        fc.scenarios.load("bouncing-ball", heigth=2.0)
    with pytest.raises(fc.ConfigError, match="e"):
        fc.scenarios.load("bouncing-ball", e=1.5)


def test_half_plane_rejects_zero_normal():
    with pytest.raises(fc.ConfigError, match="normal"):
        HalfPlane([0.0, 0.0], 0.0)


def test_overflowing_energy_is_nonfinite_not_ok():
    """q and v stay finite but 1/2 m v^2 overflows: the step is NONFINITE, never OK."""
    system = ContactSystem(PointMass(mass=1e290, gravity=1e12), [floor()])
    traj = fc.simulate(system, jnp.array([0.0, 1e12]), jnp.zeros(2), n_steps=40)
    assert np.all(np.isfinite(traj.q)) and np.all(np.isfinite(traj.v))
    k = int(np.argmax(~np.isfinite(traj.kinetic_energy)))
    assert k > 0 and np.all(np.isfinite(traj.kinetic_energy[:k]))
    assert traj.first_failure() == (k, fc.integrate.STEP_STATUS.NONFINITE)
    msg = traj.failure_message()
    assert msg.startswith(f"step {k} ") and "NONFINITE (not finite: kinetic energy)" in msg
    assert basic_summary(traj)["status"] == f"failed: {msg}"


def test_non_finite_constraint_data_refused():
    with pytest.raises(fc.ConfigError, match="wall x_max"):
        wall(None, np.inf)
    with pytest.raises(fc.ConfigError, match="offset"):
        HalfPlane(jnp.array([0.0, 1.0]), -np.inf)


def test_penetration_beyond_the_bound_is_its_own_status():
    """PENETRATION where a gap is deeper than 1e-6 + 10 h |v_n| of the impact that closed
    the contact (synthetic history: closed at 1 m/s with h = 1e-3, so the bound is 1e-2);
    runs within the bound stay OK."""
    from flexcontact.integrate import STEP_STATUS
    from flexcontact.integrate._trajectory import _penetration_status, penetration_bound

    h = 1e-3
    gaps = np.array([[2e-3], [1e-3], [-5e-3], [-5e-3], [-2e-2], [1e-3]])
    vn = np.array([[-1.0], [-1.0], [0.0], [0.0], [0.0], [0.5]])
    bound = penetration_bound(gaps, vn, h)
    np.testing.assert_allclose(bound[:, 0], 1e-6 + 10 * h * np.array([1, 1, 1, 1, 1, 0.5]))
    status = _penetration_status(np.zeros(6, np.int32), gaps, vn, h)
    assert status.tolist() == [0, 0, 0, 0, STEP_STATUS.PENETRATION, 0]
    # a worse status is kept
    worse = _penetration_status(np.full(6, STEP_STATUS.NONFINITE, np.int32), gaps, vn, h)
    assert np.all(worse == STEP_STATUS.NONFINITE)
    # a batch: each member against its own contact episodes (the second one sank at rest
    # without an impact, so its bound is 1e-6 and the -5e-3 points are deep)
    batch = _penetration_status(np.zeros((2, 6), np.int32), np.stack([gaps, gaps]),
                                np.stack([vn, np.zeros_like(vn)]), h)
    assert batch[0].tolist() == status.tolist()
    assert batch[1].tolist() == [0, 0] + [STEP_STATUS.PENETRATION] * 3 + [0]
    traj = fc.simulate(fc.scenarios.load("bouncing-ball"), n_steps=2000)
    assert traj.first_failure() is None and np.min(traj.gaps) < 0
    # a coarse step sinks deeper (and is warned about before the run), within its bound
    with pytest.warns(RuntimeWarning, match="h = 0.05 s is coarse"):
        traj = fc.simulate(fc.scenarios.load("bouncing-ball", h=0.05, e=0.5), n_steps=400)
    assert traj.first_failure() is None and np.min(traj.gaps) < 0
    # Saving one step in 500, the impact's approach speed is not among the saved points:
    # an e = 0 ball resting h |v_n^-| = 4.3 mm deep (v_n^- = -4.43 m/s) is not flagged.
    traj = fc.simulate(fc.scenarios.load("bouncing-ball", e=0.0), n_steps=2000,
                       save_every=500)
    assert traj.first_failure() is None
    assert np.min(traj.gaps) < -1e-3


def test_fastest_mode_and_the_coarse_step_warning():
    """omega_max of a link (inertia m) on a flexible joint (K) driven by a motor (J):
    omega^2 = K (1/m + 1/J) (the two-mass oscillator); a step with h omega > 1 warns
    before the run, naming h, omega and the step that would do; h omega < 1 does not."""
    import warnings

    import jax.numpy as jnp

    from flexcontact.integrate._simulate import _initial_quantities_jit, fastest_mode
    from flexcontact.model import ContactSystem, FlexibleJointModel, LagrangianModel

    m, k, j = 0.3, 800.0, 0.05
    rigid = LagrangianModel(lambda q, p: jnp.array([[p["m"]]]), lambda q, p: 0.0 * q[0],
                            n=1, params={"m": m})
    system = ContactSystem(FlexibleJointModel(rigid, stiffness=[k], motor_inertia=[j]), [])
    q0, v0 = jnp.zeros(2), jnp.zeros(2)
    init = _initial_quantities_jit(system, q0, v0)
    omega = np.sqrt(k * (1 / m + 1 / j))
    assert fastest_mode(init["mass"], init["stiffness"]) == pytest.approx(omega, rel=1e-10)
    coarse = fc.integrate.MoreauJean(h=2.0 / omega)
    with pytest.warns(RuntimeWarning, match=r"h omega = 2 > 1"):
        fc.simulate(system, q0, v0, stepper=coarse, n_steps=3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fc.simulate(system, q0, v0, stepper=fc.integrate.MoreauJean(h=0.5 / omega), n_steps=3)


def test_newton_retries_with_damping_before_failing():
    """A step where 20 full Newton iterations do not converge (the active set cycles:
    a fuzzed flexible-arm-corner case, found with the textbook impact law) converges with
    the damped retries and the run ends OK; the retries are bounded (at most
    2 x newton_max_iter iterations)."""
    sc = fc.scenarios.load("flexible-arm-corner", e=0.9609080882398785, K=242.16778637811257,
                           J=0.026189031517416115, h=0.0035110676638251018)
    stepper = fc.integrate.MoreauJean(h=sc.stepper.h, theta=sc.stepper.theta,
                                      impact_law="newton")
    traj = fc.simulate(sc, n_steps=1300, stepper=stepper)
    assert traj.first_failure() is None, traj.failure_message()
    it = np.asarray(traj.newton_iterations)
    assert it[1201] > sc.stepper.newton_max_iter      # the retried step (it failed before)
    assert it.max() <= 2 * sc.stepper.newton_max_iter


def test_trajectory_energy_of_a_falling_ball():
    """Trajectory.energy: in free flight the total energy is m g h0 (released at rest from
    h0), and the kinetic part is (m g t)^2 / (2 m) at time t."""
    sc = fc.scenarios.load("bouncing-ball")
    traj = fc.simulate(sc, n_steps=200)
    energy = traj.energy(sc.system)
    m = float(np.asarray(sc.system.model.mass_matrix(sc.q0))[1, 1])
    g = sc.params["g"]
    h0 = float(sc.q0[1])
    assert float(np.min(traj.gaps[:, 0])) > 0  # no impact within these steps
    np.testing.assert_allclose(energy["total"], m * g * h0, rtol=1e-6)
    np.testing.assert_allclose(energy["kinetic"], 0.5 * m * (g * traj.t) ** 2, rtol=1e-6,
                               atol=1e-9)


# ------------------------------------------------------------------ simulate_batch

ARRAY_FIELDS = ("t", "q", "v", "impulses", "gaps", "normal_velocity", "active",
                "kinetic_energy", "newton_iterations", "status")


def _batch(scs, **kw):
    """The arguments of simulate_batch for the scenarios ``scs`` (one structure)."""
    systems = fc.integrate.stack_trees([s.system for s in scs])
    q0 = np.stack([np.asarray(s.q0) for s in scs])
    v0 = np.stack([np.asarray(s.v0) for s in scs])
    if scs[0].controller is not None:
        kw.update(controllers=fc.integrate.stack_trees([s.controller for s in scs]),
                  batched_controller=True)
    return systems, q0, v0, dict(stepper=scs[0].stepper, meta=[s.meta() for s in scs], **kw)


def _assert_member_is_the_run(member, single):
    """A batch member against ``simulate`` of the same scenario: every array to round-off
    (integers and flags exactly), the input and the records at the final point
    included."""
    for name in ARRAY_FIELDS:
        a, b = np.asarray(getattr(member, name)), np.asarray(getattr(single, name))
        assert a.shape == b.shape and a.dtype == b.dtype, (name, a.shape, b.shape)
        if a.dtype.kind == "f":
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12, err_msg=name)
        else:
            np.testing.assert_array_equal(a, b, err_msg=name)
    np.testing.assert_allclose(member.u, single.u, rtol=1e-12, atol=1e-12)
    assert sorted(member.records) == sorted(single.records)
    for name, rec in single.records.items():
        np.testing.assert_allclose(np.asarray(member.records[name], float),
                                   np.asarray(rec, float), rtol=1e-12, atol=1e-12,
                                   err_msg=name)
    assert member.h == single.h and member.save_every == single.save_every
    assert member.meta == single.meta


@pytest.mark.parametrize("backend", ["auto", "xla"])
def test_batched_trajectory_members_equal_single_runs(backend):
    """simulate_batch of three balls (e, height) against simulate of each: the same
    arrays, shapes (B, N+1, ...), statuses and run context (its backend included)."""
    scs = [fc.scenarios.load("bouncing-ball", e=e, height=hh)
           for e, hh in ((0.0, 1.0), (0.5, 0.3), (0.9, 0.6))]
    systems, q0, v0, kw = _batch(scs)
    traj = fc.integrate.simulate_batch(systems, q0, v0, n_steps=700, save_every=1,
                                       backend=backend, **kw)
    assert traj.batch_size == 3 and traj.n_steps == 700
    assert traj.t.shape == (3, 701) and traj.q.shape == traj.v.shape == (3, 701, 2)
    assert traj.gaps.shape == traj.impulses.shape == traj.active.shape == (3, 701, 1)
    assert traj.status.shape == traj.kinetic_energy.shape == (3, 701)
    assert traj.u.shape[:2] == (3, 701)
    assert traj.failure_message() == [None, None, None]
    assert [len(impact_events(traj[i])) for i in range(3)] != [0, 0, 0]
    for i, sc in enumerate(scs):
        member = traj[i]
        assert member.batch_size is None and member.meta["params"] == sc.params
        _assert_member_is_the_run(member, fc.simulate(sc, n_steps=700, backend=backend,
                                                      progress=False))


def test_batched_closed_loop_members_equal_single_runs():
    """A batched controller with records (flexible-joint-stop, two stiffnesses and
    restitutions, one point in 5 saved): each member is simulate's run."""
    scs = [fc.scenarios.load("flexible-joint-stop", rounds=1, K=k, e=e)
           for k, e in ((100.0, 0.0), (150.0, 0.5))]
    systems, q0, v0, kw = _batch(scs)
    traj = fc.integrate.simulate_batch(systems, q0, v0, n_steps=2000, save_every=5, **kw)
    assert traj.t.shape == (2, 401) and traj.records["V"].shape == (2, 401)
    assert traj.meta["backend"] in ("c", "xla") and len(traj.meta["members"]) == 2
    for i, sc in enumerate(scs):
        _assert_member_is_the_run(traj[i], fc.simulate(sc, n_steps=2000, save_every=5,
                                                        progress=False))


def test_batched_trajectory_indexing_failures_and_energy():
    scs = [fc.scenarios.load("bouncing-ball", e=e) for e in (0.2, 0.4, 0.6, 0.8)]
    systems, q0, v0, kw = _batch(scs)
    traj = fc.integrate.simulate_batch(systems, q0, v0, n_steps=300, save_every=3, **kw)
    assert traj[-1].meta == traj[3].meta and traj[-1].meta["params"]["e"] == 0.8
    part = traj[1:3]
    assert part.batch_size == 2 and [m["params"]["e"] for m in part.meta["members"]] == [
        0.4, 0.6]
    np.testing.assert_array_equal(part[1].q, traj[2].q)
    assert [m.meta["params"]["e"] for m in traj] == [0.2, 0.4, 0.6, 0.8]  # iteration
    with pytest.raises(IndexError):
        traj[4]
    with pytest.raises(TypeError, match="single-run"):
        traj[0][0]
    assert traj.first_failure() == [None] * 4
    # one shared run context instead of one per member
    shared = fc.integrate.simulate_batch(systems, q0, v0, n_steps=300, save_every=3,
                                         stepper=kw["stepper"], meta={"study": "x"})
    assert shared[2].meta == shared.meta == {"study": "x", "backend": shared.meta["backend"]}
    with pytest.raises(fc.ConfigError, match="list of 4 dicts"):
        fc.integrate.simulate_batch(systems, q0, v0, n_steps=300, stepper=kw["stepper"],
                                    meta=[{}, {}])
    energy = traj.energy(systems)
    assert energy["total"].shape == (4, 101)
    for i, sc in enumerate(scs):
        np.testing.assert_allclose(energy["total"][i], traj[i].energy(sc.system)["total"],
                                   rtol=1e-13)


def test_simulate_batch_inside_jit():
    """simulate_batch traced inside a caller's jit gives the concrete call's trajectory
    (XLA; the penetration check through a host callback)."""
    scs = [fc.scenarios.load("bouncing-ball", e=e) for e in (0.0, 0.7)]
    systems, q0, v0, kw = _batch(scs)
    kw.pop("meta")

    @jax.jit
    def run(q0):
        return fc.integrate.simulate_batch(systems, q0, v0, n_steps=600, save_every=1,
                                           backend="xla", **kw)

    traced = run(jnp.asarray(q0))
    concrete = fc.integrate.simulate_batch(systems, q0, v0, n_steps=600, save_every=1,
                                           backend="xla", **kw)
    assert isinstance(traced, fc.Trajectory) and traced.batch_size == 2
    assert traced.meta == {"backend": "xla"} == concrete.meta
    for name in ARRAY_FIELDS + ("u",):
        np.testing.assert_array_equal(np.asarray(getattr(traced, name)),
                                      getattr(concrete, name), err_msg=name)


def test_the_control_rate_from_pairs_is_nan_where_a_mass_is_not_positive_definite():
    """The loop rate's pairs (A, B): the largest eigenvalue of A^-1 B over them, NaN
    (no warning) where an A is not positive definite or a rate is NaN, in any order."""
    from flexcontact.integrate._simulate import control_rate

    spd, gain = np.array([[2.0, 0.5], [0.5, 1.0]]), np.diag([3.0, 1.0])
    want = float(np.max(np.linalg.eigvals(np.linalg.solve(spd, gain)).real))
    assert control_rate(((spd, gain),)) == pytest.approx(want, rel=1e-12)
    assert control_rate(((spd, gain), (np.eye(1), np.array([[7.0]])))) == pytest.approx(7.0)
    singular = np.array([[1.0, 2.0], [2.0, 1.0]])
    for pairs in (((singular, gain),), ((spd, gain), (singular, gain)),
                  ((singular, gain), (spd, gain))):
        assert np.isnan(control_rate(pairs))
    assert np.isnan(control_rate(np.float64("nan"))) and control_rate(4.0) == 4.0
