"""The controller on systems other than the report's arm: phases in order, Theorem 2 (b)'s
rate in free motion, constrained phases that press, detachment from a single surface."""

import numpy as np
import pytest

import flexcontact as fc
from flexcontact.analysis import closed_loop_summary, constrained_phases
from flexcontact.control import MODE, lyapunov_rate_theorem_2b

NAMES = ["flexible-joint-stop", "three-link-floor", "arm-obstacle"]


@pytest.fixture(scope="module", params=NAMES)
def run(request):
    sc = fc.scenarios.load(request.param)
    traj = fc.simulate(sc, progress=False)
    assert traj.first_failure() is None, traj.failure_message()
    return sc, traj


def _runs_of(phase):
    """(phase index, first step, last step) of each run of equal phase indices."""
    out, k = [], 0
    while k < len(phase):
        j = k
        while j + 1 < len(phase) and phase[j + 1] == phase[k]:
            j += 1
        out.append((int(phase[k]), k, j))
        k = j + 1
    return out


def test_phases_in_order_every_cycle(run):
    """free -> transition (before, after its first impact) -> constrained -> release ->
    free, in every cycle: the release from a single surface ends in free motion."""
    sc, traj = run
    labels = sc.controller.phase_labels()
    assert len(labels) == 5 and labels[3].startswith("constrained") and labels[4].startswith(
        "leaving")
    seq = [p for p, _, _ in _runs_of(traj.records["phase"])]
    rounds = sc.extras["rounds"]
    assert seq == [0, 1, 2, 3, 4] * rounds + [0], seq
    # After the release the constraint is open again: positive gap in free motion.
    mode, t = traj.records["mode"], traj.t
    after = (mode == MODE.FREE) & (t > traj.records["t_d"]) & (traj.records["t_d"] > 0)
    assert after.any() and np.all(traj.gaps[after, 0] > 0)


def test_free_motion_lyapunov_rate_is_theorem_2b(run):
    """In free motion dV/dt is the expression of Theorem 2 (b)'s proof: the law in task
    coordinates (with the motor acceleration it solves for) makes the error dynamics exact.

    Started 0.02 rad off the desired motion so that V stays well above the O(h) floor
    the zero-order hold leaves (V ~ 1e-8 on these runs; the relative error of the rate
    there scales with h: 1.17 at h = 1e-3, 0.29 at h = 2.5e-4 on three-link-floor)."""
    sc, _ = run
    q0 = np.asarray(sc.q0) + 0.02
    traj = fc.simulate(sc, q0=q0, progress=False)
    rec = traj.records
    g = sc.controller.gains
    rate = np.asarray(lyapunov_rate_theorem_2b(
        rec["q_tilde"], rec["q_tilde_dot"], rec["theta_tilde"], rec["theta_tilde_dot"],
        np.asarray(sc.system.model.stiffness), float(g.gamma1), float(g.gamma2)))
    dv = np.gradient(rec["V"], traj.t)
    p0, a, b = _runs_of(rec["phase"])[0]
    assert p0 == 0
    inner = np.zeros(len(traj.t), bool)
    inner[a + 20:b - 2] = True
    inner &= rec["V"] > 1e-5
    rel = np.abs(dv[inner] - rate[inner]) / np.abs(rate[inner])
    assert inner.sum() > 300
    assert np.median(rel) < 1e-3
    assert np.quantile(rel, 0.9) < 5e-3
    assert np.all(rate[inner] < 0)


def test_constrained_phases_press_and_track_the_force(run):
    """Item 4 of the contract: contact on >= 99 % of the steps of every constrained phase,
    lambda within 5 % rms of lambda_d from 0.2 s after its start."""
    sc, traj = run
    phases = constrained_phases(traj, sc.extras["period"])
    assert len(phases) == sc.extras["rounds"]
    for ph in phases:
        assert ph["contact_fraction"] >= 0.99, ph
        assert ph["force_rms_relative_error"] <= 0.05, ph
        np.testing.assert_allclose(ph["force_desired_mean"], float(sc.params["contact_force"]),
                                   rtol=0.2)


def test_summary_has_the_proposition_2_verdicts(run):
    sc, traj = run
    summary = closed_loop_summary(traj, sc.system.model.rigid, sc.extras["period"])
    ws = summary["weak_stability"]
    assert set("abcd") <= set(ws)
    assert ws["a"]["holds"] and ws["c"]["holds"]
    assert ws["a"]["n_started"] == sc.extras["rounds"]
    assert [tr["constraints"] for tr in summary["transitions"]] == [[1]] * sc.extras["rounds"]
