"""The unit of the task coordinates (``TaskCoordinates(scale=...)``): the map, its inverse
and the physical quantities (desired paths, distances, forces) are unchanged by it."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flexcontact as fc
from flexcontact.control import Circle, TaskCoordinates

ARM = fc.model.paper_arm()
X0 = np.array([1.5, -0.9])


def _coords(scale=None, reference=None):
    cons = [fc.model.floor(ARM), fc.model.wall(ARM, 0.7)]
    return TaskCoordinates(ARM, cons, scale=scale, reference=reference)


def test_links_scale_gives_pi_unit_columns_at_the_reference():
    coords = _coords("links", X0)
    pi = np.asarray(coords.pi(jnp.asarray(X0)))
    np.testing.assert_allclose(np.linalg.norm(pi, axis=0), 1.0, rtol=1e-12)
    # q = (y, 0.7 - x) / scale, the tip from forward kinematics
    x = jnp.asarray([1.2, -1.4])
    tip = np.asarray(ARM.end_effector(x))
    np.testing.assert_allclose(np.asarray(coords(x)) * np.asarray(coords.scale),
                               [tip[1], 0.7 - tip[0]], rtol=1e-13)


def test_scaled_inverse_and_tip_path_agree_with_the_unscaled_ones():
    plain, scaled = _coords(), _coords("links", X0)
    circle = Circle(centre=(0.7, 0.0), radius=0.5, period=10.0, phase=np.pi / 2)
    for t in (0.3, 1.7, 4.2):
        qp, qs = plain.tip_path(circle)(t), scaled.tip_path(circle)(t)
        np.testing.assert_allclose(np.asarray(qs) * np.asarray(scaled.scale), np.asarray(qp),
                                   rtol=1e-13)
        xp = plain.to_links(jnp.maximum(qp, 0.0), jnp.asarray(X0))
        xs = scaled.to_links(jnp.maximum(qs, 0.0), jnp.asarray(X0))
        np.testing.assert_allclose(np.asarray(xs), np.asarray(xp), atol=1e-11)
    # time derivatives of psi along the scaled path against finite differences
    path = scaled.tip_path(circle)
    t0, dt = 1.0, 1e-5
    x_at = lambda t: scaled.to_links(path(t), jnp.asarray(X0))  # noqa: E731
    xdot = scaled.inverse_series(x_at(t0), (jax.jacfwd(path)(t0),))[0]
    fd = (np.asarray(x_at(t0 + dt)) - np.asarray(x_at(t0 - dt))) / (2 * dt)
    np.testing.assert_allclose(np.asarray(xdot), fd, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("kw, match", [
    (dict(scale=-1.0), "scale: every entry must be finite and > 0"),
    (dict(scale=[1.0, 0.0]), "scale: every entry must be finite and > 0"),
    (dict(scale=[1.0, 2.0, 3.0]), "scale: expected a positive number or 2"),
    (dict(scale="metres"), "scale = 'metres'"),
    (dict(scale="links"), "needs reference=X"),
    (dict(scale="links", reference=[1.0]), "reference: expected 2"),
])
def test_bad_scales_refused(kw, match):
    with pytest.raises(fc.ConfigError, match=match):
        _coords(**kw)


def test_paper_scenario_task_scale_refuses_unknown_values():
    with pytest.raises(fc.ConfigError, match="task_scale = 'metres'"):
        fc.scenarios.load("paper-8.1", task_scale="metres")


def test_links_scale_keeps_the_physical_force():
    """paper-8.1, one round, in both units: the desired force is nu_p = 2 N on the floor
    and the wall's ramp from 2 N at its start to 0 at the cycle's end, 10 s (its mean
    over the force window [a, b] of the phase: 2 (10 - (a + b) / 2) / (10 - start)) in
    newtons whatever the unit of q, and the measured force (the contact impulses / h)
    follows it. The contact fraction of the constrained phases is >= 99 % in metres
    (docs/theory.md measures it in link units)."""
    from flexcontact.analysis import closed_loop_summary

    for mode in ("unit", "links"):
        sc = fc.scenarios.load("paper-8.1", rounds=1, task_scale=mode)
        traj = fc.simulate(sc)
        assert traj.first_failure() is None, traj.failure_message()
        phases = closed_loop_summary(traj, sc.system.model.rigid, 10.0)["constrained_phases"]
        assert [ph["constraints"] for ph in phases] == [[1], [2]], mode
        a, b = phases[1]["force_window"]
        ramp = 2.0 * (10.0 - (a + b) / 2) / (10.0 - phases[1]["start"])
        for ph, level in zip(phases, (2.0, ramp), strict=True):
            assert ph["force_unit"] == ["N"], (mode, ph)
            assert ph["force_desired_mean"][0] == pytest.approx(level, rel=0.03), (mode, ph)
            assert ph["force_mean"][0] == pytest.approx(level, rel=0.10), (mode, ph)
            assert ph["force_rms_relative_error"] <= 0.05, (mode, ph)
            if mode == "unit":
                assert ph["contact_fraction"] >= 0.99, ph
