"""The certified design (``Gains(design="certified")``): V continuous at every switching
instant outside the impacts, measured on simulated runs against the step-to-step change
of V just before the switch (the rate of a continuous V), with the report's design as
the case that must fail the same test."""

import numpy as np
import pytest

import flexcontact as fc
from flexcontact.control import MODE, Gains


def _run(name, **params):
    sc = fc.scenarios.load(name, **params)
    traj = fc.simulate(sc, progress=False).to_numpy()
    assert traj.first_failure() is None, traj.failure_message()
    return sc, traj


def _switches(traj):
    """(index, from mode, to mode) of every mode change that is not a first impact."""
    mode = np.asarray(traj.records["mode"])
    out = []
    for j in np.nonzero(np.diff(mode))[0] + 1:
        a, b = int(mode[j - 1]), int(mode[j])
        if b != MODE.POST:
            out.append((int(j), a, b))
    return out


def _jump_ratio(V, j):
    """|V_j - V_j-1| over the change of the step before (plus a round-off floor): about 1
    where V is continuous, large where it jumps."""
    return abs(V[j] - V[j - 1]) / (abs(V[j - 1] - V[j - 2]) + 1e-14 * abs(V[j - 1]) + 1e-300)


@pytest.fixture(scope="module")
def stop_runs():
    return {d: _run("flexible-joint-stop", design=d, rounds=1) for d in ("report", "certified")}


def test_certified_v_is_continuous_at_every_switch(stop_runs):
    """tau_0, t_f, t_d and the end of the take-off: V changes there by what one step
    changes it by just before (within a factor 3)."""
    _, traj = stop_runs["certified"]
    V = np.asarray(traj.records["V"])
    seen = {(a, b) for _, a, b in _switches(traj)}
    assert {(MODE.FREE, MODE.PRE), (MODE.POST, MODE.CONSTRAINED),
            (MODE.CONSTRAINED, MODE.RELEASE), (MODE.RELEASE, MODE.FREE)} <= seen
    for j, a, b in _switches(traj):
        assert _jump_ratio(V, j) < 3.0, (traj.t[j], a, b, V[j - 2:j + 1])


def test_report_design_jumps_at_tau0_and_t_d(stop_runs):
    """The same measure on the report's design: (22) starts at rest while the path moves
    (a jump of s1 at tau_0), and (34) starts with a jump of acceleration at t_d."""
    _, traj = stop_runs["report"]
    V = np.asarray(traj.records["V"])
    ratios = {(a, b): _jump_ratio(V, j) for j, a, b in _switches(traj)}
    assert ratios[(MODE.FREE, MODE.PRE)] > 1e3
    assert ratios[(MODE.CONSTRAINED, MODE.RELEASE)] > 1e3


def test_certified_handover_keeps_theta_d_smooth(stop_runs):
    """theta_d = q_d + K^-1 U_r: at t_f and t_d the certified U_r hands over with value and
    rate matched, so theta_d's second difference there is of the order h^2 theta_d''."""
    for design, bound in (("certified", 1e-5), ("report", None)):
        _, traj = stop_runs[design]
        th = np.asarray(traj.records["theta_d"])[:, 0]
        worst = max(abs(th[j] - 2 * th[j - 1] + th[j - 2])
                    for j, a, b in _switches(traj) if a != MODE.PRE)
        if bound is None:
            assert worst > 1e-3  # the report's U_t -> U_c and (34): theta_d jumps
        else:
            assert worst < bound


def test_certified_complementary_coordinates_follow_the_path():
    """paper-8.1: while the floor is reached (PRE), the wall coordinate of q_d is the
    path's (the report freezes it, (24)); the whole round still presses on the floor and
    the wall."""
    sc, traj = _run("paper-8.1", design="certified", rounds=1)
    mode = np.asarray(traj.records["mode"])
    phase = np.asarray(traj.records["phase"])
    pre_floor = (mode == MODE.PRE) & (phase == 1)
    assert pre_floor.sum() > 100
    qnc = np.stack([np.asarray(sc.controller.q_nc(t)) for t in traj.t[pre_floor]])
    np.testing.assert_allclose(np.asarray(traj.records["q_d"])[pre_floor, 1], qnc[:, 1],
                               atol=1e-12)
    summary = fc.analysis.closed_loop_summary(traj, sc.system.model.rigid)
    for ph in summary["constrained_phases"]:
        assert ph["contact_fraction"] >= 0.99
        assert ph["force_rms_relative_error"] <= 0.05


def test_design_is_checked():
    with pytest.raises(fc.ConfigError, match="design = 'proved'"):
        Gains(design="proved")
    with pytest.raises(fc.ConfigError, match="switch_time"):
        Gains(switch_time=0.0)
    assert Gains().certified and not Gains(design="report").certified  # certified by default
