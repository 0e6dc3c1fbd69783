"""Warnings before a run whose step is too coarse for the motion (docs/theory.md)."""

import math
import warnings

import numpy as np
import pytest

import flexcontact as fc
from flexcontact.integrate._simulate import time_to_contact


def test_time_to_contact_is_the_free_fall_time():
    # g = 1, v = 0, a = -9.81: t = sqrt(2 / 9.81); thrown upwards at 2 m/s from 0.5 m
    t = time_to_contact([1.0, 0.5, 0.0, 2.0], [0.0, 2.0, -1.0, 1.0], [-9.81, -9.81, 0.0, 0.0])
    up = (2.0 + math.sqrt(4.0 + 2 * 9.81 * 0.5)) / 9.81
    np.testing.assert_allclose(t, [math.sqrt(2 / 9.81), up, 0.0, np.inf], rtol=1e-12)


def test_ball_with_a_step_coarser_than_its_fall_is_warned_about():
    with pytest.warns(RuntimeWarning, match=r"reaches constraint 1 \(floor y >= 0\) after "
                      r"about 0\.452 s") as caught:
        fc.simulate(fc.scenarios.load("bouncing-ball", h=0.5), n_steps=20)
    # the warning names the caller's line, not a line of flexcontact
    assert [w.filename for w in caught.list] == [__file__]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fc.simulate(fc.scenarios.load("bouncing-ball", h=1e-3), n_steps=20)


def test_a_step_coarse_for_the_motor_loop_is_warned_about_and_diverges():
    """(19) damps s2 on the motors at gamma1 / J; the input is held over a step, so with
    h gamma1 / J = 2.46 the sampled loop diverges (the run ends NONFINITE) and simulate
    warns before it; the scenario's defaults (h gamma1 / J = 1) run without a warning."""
    from flexcontact.integrate import STEP_STATUS

    sc = fc.scenarios.load("flexible-joint-stop", J=0.0087, gamma1=18.15, h=1.18e-3,
                           rounds=1)
    assert sc.controller.sampling_rate(sc.q0) == pytest.approx(18.15 / 0.0087)
    with pytest.warns(RuntimeWarning, match=r"h x rate = 2\.46 > 1"):
        traj = fc.simulate(sc, n_steps=400, progress=False)
    fail = traj.first_failure()
    assert fail is not None and fail[1] == STEP_STATUS.NONFINITE
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        traj = fc.simulate(fc.scenarios.load("flexible-joint-stop", rounds=1), n_steps=400,
                           progress=False)
    assert traj.first_failure() is None


def test_a_step_coarse_for_the_link_loop_is_warned_about_and_fails():
    """(20) damps s1 at the eigenvalues of M(q)^-1 gamma1; three-link-floor's lightest
    direction (lambda_min(M(q0)) = 0.0127) with gamma1 = 18.8 and h = 1.68e-3 gives
    h x rate = 2.5: simulate warns, and the run fails within 0.05 s (fuzz: every run up to
    1.54 stayed OK)."""
    import jax.numpy as jnp

    sc = fc.scenarios.load("three-link-floor", gamma1=18.8, h=1.68e-3)
    # the rate from the model itself: M(q) = Pi^T M(X) Pi, Pi = (dQ/dX)^-1 by central
    # differences of the task coordinates
    coords, x0 = sc.controller.coords, np.asarray(sc.q0)[:3]
    eps = 1e-6
    dq = np.column_stack([(np.asarray(coords(jnp.asarray(x0 + eps * e)))
                           - np.asarray(coords(jnp.asarray(x0 - eps * e)))) / (2 * eps)
                          for e in np.eye(3)])
    pi = np.linalg.inv(dq)
    mq = pi.T @ np.asarray(coords.rigid.mass_matrix(jnp.asarray(x0))) @ pi
    rate = 18.8 / np.min(np.linalg.eigvalsh(mq))
    assert rate * 1.68e-3 == pytest.approx(2.5, abs=0.05)
    assert sc.controller.sampling_rate(sc.q0) == pytest.approx(rate, rel=1e-6)
    with pytest.warns(RuntimeWarning, match=r"h x rate = 2\.5 > 1"):
        traj = fc.simulate(sc, n_steps=200, progress=False)
    assert traj.first_failure() is not None
