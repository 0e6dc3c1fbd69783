"""The coarse-control warning along the desired path (issue 30, item 6): the loop rate at
the samples of ``check_path``, not only at the initial state."""

import math
import re
import warnings

import numpy as np
import pytest
import scipy.linalg

import flexcontact as fc
from flexcontact.control._loop_rate import path_rates_of, rates_of_terms

# paper-8.1's arm (PAPER_ARM): link lengths, masses, centres of mass, inertias
L1 = L2 = 0.5
M1 = M2 = 1.0
C1 = C2 = 0.25
I1 = I2 = 0.5
SAMPLES, PERIOD = 400, 10.0  # check_path's samples over paper-8.1's period
GAMMA1, H = 1700.0, 1e-3

WARNING = re.compile(
    r"h = (?P<h>\S+) s is coarse for the controller: its fastest loop decays at "
    r"(?P<rate>[\d.e+]+) 1/s \(SwitchingController\.loop_rate\) (?P<where>.*?), so "
    r"h x rate = (?P<hx>[\d.e+]+) > 1;.*h <= (?P<h_max>[\d.e+-]+) s or gamma1 <= "
    r"(?P<gamma1>[\d.e+]+) \(now")


def _arm_rates(x2, gamma1):
    """gamma1 / lambda_min of the task-space inertia M_q = Jq^-T M(X) Jq^-1 of the 2-link
    arm, Jq = d(y, 0.7 - x)/dX, by NumPy/SciPy from the textbook M(X); the rotation of the
    whole arm (X1) leaves the eigenvalues alone, so only X2 enters."""
    out = []
    for q2 in np.atleast_1d(x2):
        c2 = math.cos(q2)
        m = np.array([[I1 + I2 + M1 * C1**2 + M2 * (L1**2 + C2**2 + 2 * L1 * C2 * c2),
                       I2 + M2 * (C2**2 + L1 * C2 * c2)],
                      [I2 + M2 * (C2**2 + L1 * C2 * c2), I2 + M2 * C2**2]])
        a1, a12 = 0.0, q2  # X1 = 0: the eigenvalues do not depend on it
        jx = [-L1 * math.sin(a1) - L2 * math.sin(a12), -L2 * math.sin(a12)]
        jy = [L1 * math.cos(a1) + L2 * math.cos(a12), L2 * math.cos(a12)]
        pi = np.linalg.inv(np.array([jy, [-jx[0], -jx[1]]]))
        mq = pi.T @ m @ pi
        out.append(np.max(scipy.linalg.eigh(gamma1 * np.eye(2), mq, eigvals_only=True)))
    return np.array(out)


def _arm_path_x2(times):
    """X2 along paper-8.1's circle (centre (0.7, 0), radius 0.5, from its top,
    anticlockwise) projected on y >= 0 and x <= 0.7, by the analytic inverse kinematics
    of the elbow-down branch (X0 = (1.5, -0.9))."""
    a = 2 * np.pi * times / PERIOD + np.pi / 2
    px = np.minimum(0.7 + 0.5 * np.cos(a), 0.7)
    py = np.maximum(0.5 * np.sin(a), 0.0)
    c2 = (px**2 + py**2 - L1**2 - L2**2) / (2 * L1 * L2)
    return -np.arccos(c2)


def _coarse_control_warnings(caught):
    return [str(w.message) for w in caught if "coarse for the controller" in str(w.message)]


def _simulate_collecting(sc, **kw):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fc.simulate(sc, progress=False, **kw)
    return _coarse_control_warnings(caught)


def test_the_warning_names_the_worst_time_of_the_path_and_a_gamma1_that_fixes_it():
    """paper-8.1's 2-link arm under the rigid-joint law (no motor loop): the link loop's
    rate gamma1 / lambda_min(M_q) is 0.945 / h at the initial state and rises along the
    circle to 1.055 / h, as M_q gets lighter; the warning names the time of the worst
    sample, its rate, and a gamma1 with which the rate stays within 1 / h all along."""
    sc = fc.scenarios.load("paper-8.1", rigid=True, gamma1=GAMMA1, h=H)
    times = np.linspace(0.0, PERIOD, SAMPLES)
    # the independent rates, along the circle and at the initial state
    want = _arm_rates(_arm_path_x2(times), GAMMA1)
    k = int(np.argmax(want))
    rate0 = _arm_rates(np.asarray(sc.q0)[1], GAMMA1)[0]
    assert H * rate0 < 1.0 < H * want[k]  # fine at t = 0, coarse later
    assert H * want[0] < 1.0

    # the path check's own configurations are those of the circle
    rec = path_rates_of(sc.controller)
    np.testing.assert_allclose(rec.times, times)
    np.testing.assert_allclose(rec.configurations[:, 1], _arm_path_x2(times), atol=1e-9)
    np.testing.assert_allclose(rec.rates, want, rtol=1e-9)

    found = _simulate_collecting(sc, n_steps=int(PERIOD / H))
    assert len(found) == 1, found
    m = WARNING.search(found[0])
    assert m, found[0]
    t_warn = float(re.search(r"at t = ([\d.]+) s of the desired path", m["where"])[1])
    assert abs(t_warn - times[k]) <= PERIOD / (SAMPLES - 1)
    assert float(m["rate"]) == pytest.approx(want[k], rel=1e-3)
    assert float(m["hx"]) == pytest.approx(H * want[k], abs=6e-3)
    assert f"{rate0:.4g} 1/s at the initial state" in m["where"]
    assert float(m["h_max"]) * want[k] <= 1.0

    # the suggested gamma1: h x rate within 1 everywhere (by the controller's own rate and
    # by the independent one), and close to 1 (the largest, to its printed digits)
    gamma1 = float(m["gamma1"])
    assert gamma1 < GAMMA1
    assert 0.99 < H * np.max(_arm_rates(_arm_path_x2(times), gamma1)) <= 1.0
    fixed = fc.scenarios.load("paper-8.1", rigid=True, gamma1=gamma1, h=H)
    again = path_rates_of(fixed.controller)
    assert again.gamma1 == gamma1
    assert 0.99 < H * np.max(again.rates) <= 1.0
    assert H * fixed.controller.sampling_rate(fixed.q0) <= 1.0
    assert _simulate_collecting(fixed, n_steps=int(PERIOD / H)) == []


def test_only_the_samples_a_run_reaches_count():
    """A run that ends before the worst sample warns about what it reaches: here the
    rate stays within 1 / h up to t = 0.5 s."""
    sc = fc.scenarios.load("paper-8.1", rigid=True, gamma1=GAMMA1, h=H)
    rec = path_rates_of(sc.controller)
    assert H * np.max(rec.rates[rec.times <= 0.5]) < 1.0
    assert _simulate_collecting(sc, n_steps=500) == []


def test_three_link_floor_coarse_only_along_its_path():
    """three-link-floor (flexible law, 3 links): with h = 1.245e-3, h x rate is 0.984 at
    the initial state and 1.017 later along the floor. The rates recomputed at the path
    check's configurations (on the path: Q(X) = q_nc(t) projected) from the model's M(X),
    central differences of the task coordinates and SciPy's generalized eigensolver give
    the warned time (within one sample), rate and gamma1."""
    import jax
    import jax.numpy as jnp

    h = 1.245e-3
    sc = fc.scenarios.load("three-link-floor", h=h)
    ctrl = sc.controller
    found = _simulate_collecting(sc)
    assert len(found) == 1, found
    m = WARNING.search(found[0])
    t_warn = float(re.search(r"at t = ([\d.]+) s of the desired path", m["where"])[1])
    rec = path_rates_of(ctrl)
    xs, times = rec.configurations, rec.times
    q_nc = np.array(jax.vmap(ctrl.q_nc)(jnp.asarray(times)))
    q_nc[:, : ctrl.m] = np.maximum(q_nc[:, : ctrl.m], 0.0)
    np.testing.assert_allclose(np.asarray(jax.vmap(ctrl.coords)(jnp.asarray(xs))), q_nc,
                               atol=1e-8)
    eps = 1e-6
    coords = jax.vmap(ctrl.coords)
    dq = np.stack([(np.asarray(coords(jnp.asarray(xs + eps * e)))
                    - np.asarray(coords(jnp.asarray(xs - eps * e)))) / (2 * eps)
                   for e in np.eye(3)], axis=-1)  # (samples, 3, 3)
    masses = np.asarray(jax.vmap(ctrl.coords.rigid.mass_matrix)(jnp.asarray(xs)))
    g1 = float(ctrl.gains.gamma1)
    motors = g1 / np.min(np.linalg.eigvalsh(np.asarray(ctrl.system.model.motor_inertia)))
    rates = []
    for d, mass in zip(dq, masses, strict=True):
        pi = np.linalg.inv(d)
        mq = pi.T @ mass @ pi
        rates.append(max(motors, np.max(scipy.linalg.eigh(g1 * np.eye(3), mq,
                                                          eigvals_only=True))))
    rates = np.array(rates)
    k = int(np.argmax(rates))
    assert abs(t_warn - times[k]) <= times[1] - times[0]
    assert float(m["rate"]) == pytest.approx(rates[k], rel=1e-3)
    assert h * rates[k] > 1.0 > h * ctrl.sampling_rate(sc.q0)
    assert h * rates[0] < 1.0
    gamma1 = float(m["gamma1"])
    assert 0.99 < h * np.max(rates) * gamma1 / g1 <= 1.0


def test_no_warning_on_three_link_floor_whose_rate_stays_low():
    """three-link-floor's defaults: the rate varies along the path (785-817 1/s) but h x
    rate stays below 0.82: no coarse-control warning over the whole run."""
    sc = fc.scenarios.load("three-link-floor")
    rec = path_rates_of(sc.controller)
    h = float(sc.stepper.h)
    assert h * np.max(rec.rates) < 0.82
    assert np.max(rec.rates) > 1.02 * np.min(rec.rates)  # the path does change the rate
    assert _simulate_collecting(sc) == []


def test_a_controller_changed_after_its_check_has_no_path_rates():
    """The rates belong to the controller that was checked: another (other gains) has
    none, and simulate then warns from the initial state alone, as before."""
    import equinox as eqx

    sc = fc.scenarios.load("paper-8.1")
    assert path_rates_of(sc.controller) is not None
    other = eqx.tree_at(lambda c: c.gains.gamma1, sc.controller, sc.controller.gains.gamma1 * 2)
    assert path_rates_of(other) is None


def test_the_batched_rates_are_nan_where_a_mass_is_not_positive_definite():
    spd = np.array([[2.0, 0.3], [0.3, 1.0]])
    gain = np.array([[3.0, 0.0], [0.0, 1.0]])
    want = np.max(scipy.linalg.eigh(gain, spd, eigvals_only=True))
    a = np.stack([spd, -np.eye(2), spd])
    b = np.stack([gain, gain, gain])
    got = rates_of_terms(((a, b),))
    assert got[0] == pytest.approx(want, rel=1e-12) and np.isnan(got[1])
    assert got[2] == pytest.approx(want, rel=1e-12)
    # the largest over the pairs, NaN winning
    got = rates_of_terms(((a, b), (np.stack([np.eye(2)] * 3), 7.0 * np.stack([np.eye(2)] * 3))))
    assert got[0] == pytest.approx(7.0) and np.isnan(got[1])
