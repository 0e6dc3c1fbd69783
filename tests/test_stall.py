"""A transition that does not reach its constrained phase in Task.stall_time is named.

flexible-joint-stop with ``persist_time = 5 s`` can never end its transition by
persistence (the period is 4 s): its stall time (half the period, 2 s) passes in the
post-impact phase, the run is flagged TRANSITION_STALLED at tau_0 + 2 s, and the
controller takes the next step with contact as t_f.
"""

import numpy as np
import pytest

import flexcontact as fc
from flexcontact.analysis import closed_loop_summary
from flexcontact.control import MODE, Reach, Task
from flexcontact.integrate import STEP_STATUS


@pytest.fixture(scope="module")
def stalled():
    sc = fc.scenarios.load("flexible-joint-stop", persist_time=5.0, rounds=1)
    return sc, fc.simulate(sc)


def test_a_stalled_transition_is_a_named_failure(stalled):
    sc, traj = stalled
    tau0 = float(np.asarray(traj.records["tau0"])[np.argmax(np.asarray(traj.records["mode"])
                                                             == MODE.PRE)])
    assert sc.controller.task.stall_time == pytest.approx(2.0)  # half the 4 s period
    k, code = traj.first_failure()
    assert code == STEP_STATUS.TRANSITION_STALLED
    # Flagged at the first step at or after tau_0 + stall_time (the record of step k is
    # the controller's at t_(k-1)).
    assert float(traj.t[k - 1]) == pytest.approx(tau0 + 2.0, abs=1.5e-3)
    assert "TRANSITION_STALLED" in traj.failure_message()
    summary = closed_loop_summary(traj, sc.system.model.rigid)
    assert summary["status"].startswith("failed") and "TRANSITION_STALLED" in summary["status"]
    # The controller then takes a step with contact as t_f: the constrained phase follows.
    mode = np.asarray(traj.records["mode"])
    after = mode[k - 1:k + 3]
    assert MODE.CONSTRAINED in after or MODE.RELEASE in after


def test_a_transition_within_its_time_is_ok():
    traj = fc.simulate(fc.scenarios.load("flexible-joint-stop", rounds=1))
    assert traj.failure_message() is None


def test_stall_time_is_checked():
    with pytest.raises(fc.ConfigError, match="stall_time"):
        Task(lambda t: t, [Reach([0])], period=4.0, stall_time=-1.0)
