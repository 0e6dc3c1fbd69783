"""The force of a constrained phase: its means and its error over one window, a short
phase measured over what there is (flagged), the unit following the constraint (N for a
distance, N m for an angular stop).

The synthetic runs are written by hand (binary-exact steps, so no time lands on the
settling boundary by rounding); the expected numbers are computed here from the
construction with NumPy, not by the analysis. The real run is one round of
``flexible-joint-stop``, cut after its constrained phase, checked against the link's
torque balance on the stop.
"""

import json

import numpy as np
import pytest

import flexcontact as fc
from flexcontact.analysis import (
    FORCE_SETTLE,
    closed_loop_summary,
    constrained_phases,
    summary_lines,
)
from flexcontact.integrate import Trajectory

CONSTRAINED, RELEASE = 3, 4
H = 1 / 256  # FORCE_SETTLE = 0.2 s is 51.2 steps


def _traj(mode, phase, b, lam_d, force, gaps, meta=None):
    """A NumPy trajectory whose record k is followed by the contact force ``force[k + 1]``
    (the force of step k -> k+1 is reported with state k+1)."""
    n1, m = force.shape
    z = np.zeros((n1, m))
    return Trajectory(
        t=np.arange(n1) * H, q=np.zeros((n1, 2)), v=np.zeros((n1, 2)), impulses=force * H,
        gaps=gaps, normal_velocity=z, active=np.zeros((n1, m), bool),
        kinetic_energy=np.zeros(n1), newton_iterations=np.ones(n1, np.int64),
        status=np.zeros(n1, np.int32), u=np.zeros((n1, 1)),
        records={"mode": mode, "phase": phase, "B": b, "B_target": b, "lambda_d": lam_d,
                 "V": np.exp(-np.arange(n1) * H), "v_tau0": np.ones(n1),
                 "transitions": np.zeros(n1, int), "q": np.zeros((n1, 2)),
                 "q_d": np.zeros((n1, 2))},
        h=H, save_every=1, meta=meta or {})


def _two_phase_run(meta=None):
    """Records 20-219: constrained on both constraints (0.78 s); records 220-239: a
    release keeping both (20 steps, 0.078 s < FORCE_SETTLE); free after.

    Constrained: lambda_d = (3, 0.5); the force rises linearly from 0 over the first 40
    records (settling), then sits at lambda_d + (0.3, -0.05) with a zero-mean wobble on
    the first constraint. Release: lambda_d = (1, 0.2), force (1.5, 0.1) + k-dependent
    terms."""
    n1 = 260
    mode = np.zeros(n1, int)
    phase = np.zeros(n1, int)
    mode[20:220], phase[20:220] = CONSTRAINED, 1
    mode[220:240], phase[220:240] = RELEASE, 2
    phase[240:] = 3
    b = np.zeros((n1, 2), bool)
    b[20:240] = True
    lam_d = np.zeros((n1, 2))
    lam_d[20:220] = (3.0, 0.5)
    lam_d[220:240] = (1.0, 0.2)
    force = np.zeros((n1, 2))
    k = np.arange(n1)
    # record r -> force[r + 1]
    settle = (k >= 21) & (k < 61)
    force[settle] = np.outer((k[settle] - 20) / 40, (3.0, 0.5))
    steady = (k >= 61) & (k <= 220)
    force[steady] = (3.3, 0.45)
    force[steady, 0] += 0.2 * (-1.0) ** k[steady]
    rel = (k >= 221) & (k <= 240)
    force[rel] = np.column_stack([1.5 + 0.01 * (k[rel] - 221), 0.1 + 0.0 * k[rel]])
    gaps = np.ones((n1, 2))
    gaps[21:241] = -1e-7  # pressed in: in contact throughout
    return _traj(mode, phase, b, lam_d, force, gaps, meta)


def _expected(traj, first, last):
    """Means and rms relative error of the records first..last (inclusive), straight from
    the arrays."""
    f = np.asarray(traj.impulses)[first + 1:last + 2] / H
    fd = np.asarray(traj.records["lambda_d"])[first:last + 1]
    err = np.sqrt(np.mean((f - fd) ** 2)) / np.sqrt(np.mean(fd ** 2))
    return f.mean(axis=0), fd.mean(axis=0), err


def test_mean_and_error_cover_the_same_window():
    traj = _two_phase_run()
    ph = constrained_phases(traj, period=10.0)[0]
    assert ph["start"] == 20 * H and ph["end"] == 220 * H and ph["steps"] == 200
    # the first record at or after start + 0.2 s: 20 + ceil(51.2) = 72
    first = 20 + int(np.ceil(FORCE_SETTLE / H))
    assert first == 72 and first * H >= ph["start"] + FORCE_SETTLE > (first - 1) * H
    assert ph["force_window"] == [first * H, 220 * H] and ph["short_phase"] is False
    mean, desired, err = _expected(traj, first, 219)
    # after settling: (3.3 +- 0.2, 0.45) against (3, 0.5); 148 records, the wobble cancels
    np.testing.assert_allclose(mean, [3.3, 0.45], rtol=1e-13)
    assert ph["force_mean"] == pytest.approx(mean.tolist(), rel=1e-13)
    assert ph["force_desired_mean"] == [3.0, 0.5] == desired.tolist()
    assert ph["force_rms_relative_error"] == pytest.approx(err, rel=1e-13)
    # the error by hand: offsets (0.3 +- 0.2, -0.05) -> mean square (0.13 + 0.0025) / 2
    by_hand = np.sqrt(((0.5**2 + 0.1**2) / 2 + 0.05**2) / 2) / np.sqrt((9 + 0.25) / 2)
    assert ph["force_rms_relative_error"] == pytest.approx(by_hand, rel=1e-12)
    # over the whole phase the mean would include the settling ramp: not what is given
    whole, _, _ = _expected(traj, 20, 219)
    assert abs(whole[0] - ph["force_mean"][0]) > 0.1
    # contact is over the whole phase (every record pressed in with a positive force
    # except the first, whose force is 1/40 of the ramp: still positive)
    assert ph["contact_fraction"] == 1.0


def test_a_short_phase_is_measured_over_what_there_is_and_flagged():
    traj = _two_phase_run()
    short = constrained_phases(traj, period=10.0)[1]
    assert short["steps"] == 20 and short["end"] - short["start"] < FORCE_SETTLE
    assert short["short_phase"] is True
    assert short["force_window"] == [220 * H, 240 * H]
    mean, desired, err = _expected(traj, 220, 239)
    np.testing.assert_allclose(mean, [1.5 + 0.01 * 9.5, 0.1], rtol=1e-13)
    assert short["force_mean"] == pytest.approx(mean.tolist(), rel=1e-13)
    assert short["force_desired_mean"] == pytest.approx([1.0, 0.2], rel=1e-15)
    assert short["force_rms_relative_error"] == pytest.approx(err, rel=1e-13)
    d0 = 0.5 + 0.01 * np.arange(20)  # offsets of the first constraint, by hand
    by_hand = np.sqrt((np.mean(d0**2) + 0.1**2) / 2) / np.sqrt((1 + 0.04) / 2)
    assert short["force_rms_relative_error"] == pytest.approx(by_hand, rel=1e-12)
    line = [s for s in summary_lines(closed_loop_summary(traj, period=10.0))
            if s.startswith("constrained on [1, 2] (round 1) 0.859")]
    assert len(line) == 1 and "short phase" in line[0]
    assert f"rms error {by_hand:.2%}" in line[0]


def test_the_force_unit_follows_each_constraint():
    # no unit known: the gaps are taken in metres (HalfPlane's and the docs' default)
    ph = constrained_phases(_two_phase_run(), period=10.0)[0]
    assert ph["force_unit"] == ["N", "N"]
    # from the run context, as a scenario's run carries it, or given
    by_meta = constrained_phases(_two_phase_run({"constraint_units": ["m", "rad"]}), 10.0)
    given = constrained_phases(_two_phase_run(), 10.0, units=["m", "rad"])
    assert [p["force_unit"] for p in by_meta] == [["N", "N m"]] * 2
    assert [p.to_dict() for p in given] == [p.to_dict() for p in by_meta]
    s = closed_loop_summary(_two_phase_run(), period=10.0, units=["m", "rad"])
    line = next(x for x in summary_lines(s)
                if x.startswith("constrained on [1, 2] (round 1) 0.078"))
    assert "mean 3.3 N, 0.45 N m (desired 3 N, 0.5 N m)" in line
    assert f"over {72 * H:.3f}-{220 * H:.3f} s:" in line and "short phase" not in line
    with pytest.raises(fc.ConfigError, match="one per constraint"):
        constrained_phases(_two_phase_run(), 10.0, units=["rad"])
    # JSON-clean: the summary's entries survive a round trip unchanged
    assert json.loads(json.dumps(s["constrained_phases"])) == s["constrained_phases"]


def test_constraint_units_on_the_model_side():
    stop = fc.model.HalfPlane([-1.0], -0.5, unit="rad")
    assert stop.gap_units() == ("rad",) and fc.model.HalfPlane([0.0, 1.0], 0.0).unit == "m"
    two = fc.model.FunctionConstraint(lambda x, p: x, 2, unit="rad", name="joint limits")
    assert two.gap_units() == ("rad", "rad")
    with pytest.raises(fc.ConfigError, match="unit must be"):
        fc.model.HalfPlane([-1.0], -0.5, unit="")
    with pytest.raises(fc.ConfigError, match="unit must be"):
        fc.model.FunctionConstraint(lambda x, p: x, 1, unit=None)


@pytest.fixture(scope="module")
def joint_stop():
    """One round of flexible-joint-stop up to 3.2 s: its one constrained phase
    (1.28-2.78 s with the defaults) and the start of the release."""
    sc = fc.scenarios.load("flexible-joint-stop", rounds=1)
    traj = fc.simulate(sc, t_final=3.2, progress=False)
    assert traj.first_failure() is None, traj.failure_message()
    return sc, traj


def test_an_angular_stop_presses_in_newton_metres(joint_stop):
    sc, traj = joint_stop
    assert sc.system.constraint_units() == ["rad"] and traj.meta["constraint_units"] == ["rad"]
    summary = closed_loop_summary(traj, sc.system.model.rigid, sc.extras["period"])
    (ph,) = summary["constrained_phases"]
    assert ph["force_unit"] == ["N m"] and not ph["short_phase"]
    a, b = ph["force_window"]
    assert a == pytest.approx(ph["start"] + FORCE_SETTLE, abs=sc.params["h"]) and b == ph["end"]
    # The reference: the link at rest on the stop, so the contact torque balances the
    # joint spring and gravity, lambda = K (theta - X) - m g lc cos X (N m), over the
    # states k+1 of the window's records k.
    p = sc.params
    t = np.asarray(traj.t)
    sel = (t > a + 0.5 * p["h"]) & (t < b + 0.5 * p["h"])
    assert sel.sum() == round((b - a) / p["h"])
    x, theta = np.asarray(traj.q)[sel, 0], np.asarray(traj.q)[sel, 1]
    torque = p["K"] * (theta - x) - p["m"] * p["g"] * p["lc"] * np.cos(x)
    assert ph["force_mean"][0] == pytest.approx(float(torque.mean()), rel=1e-4)
    assert ph["force_desired_mean"] == pytest.approx([p["contact_force"]], rel=1e-12)
    assert ph["force_rms_relative_error"] <= 0.05
    line = next(x for x in summary_lines(summary) if x.startswith("constrained on [1]"))
    assert line.endswith(f"(desired {p['contact_force']:.3g} N m)") and " N m (desired" in line
