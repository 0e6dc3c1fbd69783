"""flexcontact.analysis on synthetic trajectories whose impacts, transitions, rounds,
constrained phases and Lyapunov decay are known by construction.

Nothing here simulates: each trajectory is written by hand (binary-exact time steps
where a comparison of times matters) and every expected value is computed from the
construction, not from a previous run. ``weak_stability`` itself is covered in
``test_stability.py``; here it is reached through ``closed_loop_summary``.
"""

import math

import equinox as eqx
import numpy as np
import pytest

import flexcontact as fc
from flexcontact.analysis import (
    IMPACT_SPEED,
    Impact,
    basic_summary,
    closed_loop_summary,
    constrained_phases,
    end_effector_path,
    impact_events,
    rounds,
    summary_lines,
    transitions,
    weak_stability,
)
from flexcontact.integrate import STEP_STATUS, Trajectory

FREE, PRE, POST, CONSTRAINED, RELEASE = 0, 1, 2, 3, 4


def make_traj(n1, m, h, *, ndof=2, n_inputs=2, save_every=1, records=None, meta=None, **arrays):
    """A NumPy ``Trajectory`` of n1 points and m constraints; unset arrays are zeros
    (gaps: 1, status: OK)."""
    t = np.arange(n1) * (h * save_every)
    fields = {
        "t": t, "q": np.zeros((n1, ndof)), "v": np.zeros((n1, ndof)),
        "impulses": np.zeros((n1, m)), "gaps": np.ones((n1, m)),
        "normal_velocity": np.zeros((n1, m)), "active": np.zeros((n1, m), bool),
        "kinetic_energy": np.zeros(n1), "newton_iterations": np.ones(n1, np.int64),
        "status": np.zeros(n1, np.int32), "u": np.zeros((n1, n_inputs)),
    }
    fields.update(arrays)
    return Trajectory(**fields, records=records or {}, h=h, save_every=save_every,
                      meta=meta or {})


# --------------------------------------------------------------------- impact_events


def _impact_run(save_every=1):
    h = 1 / 64
    n1, m = 20, 2
    imp = np.zeros((n1, m))
    u = np.zeros((n1, m))
    # constraint 0: an impact at 5 (approach -2 m/s at 4), then persistent contact 6-8
    # (u = 0: no impact); constraint 1: an impact at 9 (approach -0.5 at 8); at 14 an
    # impulse after a creeping approach of -1e-7 (below IMPACT_SPEED = 1e-6).
    u[4, 0], imp[5, 0] = -2.0, 0.3
    imp[6:9, 0] = 0.1
    u[8, 1], imp[9, 1] = -0.5, 0.05
    u[13, 0], imp[14, 0] = -1e-7, 0.02
    # approaching without an impulse (no contact yet): not an impact either
    u[15, 1] = -3.0
    return make_traj(n1, m, h, save_every=save_every, impulses=imp, normal_velocity=u)


def test_impact_events_are_the_approaching_impulses():
    traj = _impact_run()
    events = impact_events(traj)
    assert all(isinstance(ev, Impact) for ev in events)
    assert events[0].t == events[0]["t"] == 5 / 64
    assert [ev.to_dict() for ev in events] == [
        {"step": 5, "t": 5 / 64, "constraint": 0, "impulse": 0.3, "approach_velocity": -2.0},
        {"step": 9, "t": 9 / 64, "constraint": 1, "impulse": 0.05,
         "approach_velocity": -0.5},
    ]


def test_impact_events_speed_threshold_and_saving_interval():
    events = impact_events(_impact_run(), speed=1e-8)
    assert [(e["step"], e["constraint"]) for e in events] == [(5, 0), (9, 1), (14, 0)]
    assert IMPACT_SPEED == 1e-6  # the creeping approach of 1e-7 m/s is below the default
    # With 3 steps per saved point, the step number is the saved index times 3.
    thin = impact_events(_impact_run(save_every=3))
    assert [e["step"] for e in thin] == [15, 27]
    assert [e["t"] for e in thin] == [15 / 64, 27 / 64]


def test_impact_events_without_constraints():
    traj = make_traj(5, 0, 0.01)
    assert impact_events(traj) == []


# --------------------------------------------------------------------- basic_summary


def test_basic_summary_of_a_run_with_a_failure():
    h, n1 = 0.25, 8
    gaps = np.array([[1.0, 0.5], [0.2, 0.4], [-0.003, 0.1], [-0.0125, 0.0],
                     [0.0, -0.001], [0.1, 0.2], [0.3, 0.3], [0.5, 0.5]])
    status = np.zeros(n1, np.int32)
    status[5] = STEP_STATUS.NEWTON_NOT_CONVERGED
    status[6] = STEP_STATUS.NONFINITE  # later failures do not hide the first
    newton = np.array([0, 2, 3, 1, 6, 4, 2, 2])
    imp = np.zeros((n1, 2))
    u = np.zeros((n1, 2))
    u[1, 0], imp[2, 0] = -1.5, 0.7
    meta = {"scenario": "synthetic", "params": {"e": 0.5}, "constraints": ["a", "b"],
            "backend": "xla", "backend_note": "a note"}
    traj = make_traj(n1, 2, h, save_every=2, gaps=gaps, status=status,
                     newton_iterations=newton, impulses=imp, normal_velocity=u,
                     kinetic_energy=np.linspace(1.0, 0.125, n1), meta=meta)
    s = basic_summary(traj)
    assert s["scenario"] == "synthetic" and s["params"] == {"e": 0.5}
    assert s["constraints"] == ["a", "b"]
    assert s["steps"] == 14 and s["h"] == 0.25
    assert s["t_final"] == 7 * 0.5
    assert s["first_failure"] == {"step": 10, "t": 2.5, "code": "NEWTON_NOT_CONVERGED"}
    assert s["status"].startswith("failed: step 10 (t = 2.5 s): NEWTON_NOT_CONVERGED")
    assert s["max_penetration"] == 0.0125
    assert s["newton_iterations"] == {"mean": 20 / 7, "max": 6}
    assert s["kinetic_energy_final"] == 0.125
    assert s["n_impacts"] == 1 and s["impacts"][0]["step"] == 4
    assert s["backend"] == "xla" and s["backend_note"] == "a note"


def test_basic_summary_of_a_clean_run():
    traj = make_traj(4, 1, 0.5, gaps=np.array([[1.0], [0.5], [0.25], [2.0]]))
    s = basic_summary(traj)
    assert s["status"] == "ok" and s["first_failure"] is None
    assert s["max_penetration"] == 0.0  # no negative gap: no penetration
    assert s["n_impacts"] == 0 and s["impacts"] == []
    assert "backend_note" not in s


# --------------------------------------------------------------------- transitions

# 60 points of h = 1/32, one row per index:
#   0-9 free, 10-14 PRE, 15-24 POST (impacts at 15 and 18 on constraint 0),
#   25-34 constrained on {0}, 35-39 release, 40-44 free,
#   45-49 PRE towards {1}, left to free at 50 without an impact, 50-52 free,
#   53-56 PRE from B = {0} towards {0, 1}, 57-59 POST (impact on 1 at 57), run ends.
TH = 1 / 32
TN1 = 60


def _transition_run():
    mode = np.zeros(TN1, int)
    mode[10:15], mode[15:25], mode[25:35], mode[35:40] = PRE, POST, CONSTRAINED, RELEASE
    mode[45:50], mode[53:57], mode[57:] = PRE, PRE, POST
    b = np.zeros((TN1, 2), bool)
    b[25:40, 0] = True
    b[53:, 0] = True
    target = np.zeros((TN1, 2), bool)
    target[10:40, 0] = True
    target[45:50, 1] = True
    target[53:, :] = True
    count = np.zeros(TN1, int)
    count[45:], count[53:] = 1, 2
    # V decreases by 1e-3 a step except for jumps of +0.3 at 15, +0.2 at 18 and +0.4 at 57.
    dv = np.full(TN1, -1e-3)
    dv[0], dv[15], dv[18], dv[57] = 0.0, 0.3, 0.2, 0.4
    v = 1.0 + np.cumsum(dv)
    v_tau0 = np.zeros(TN1)
    v_tau0[10:], v_tau0[45:], v_tau0[53:] = 0.11, 0.45, 0.53
    imp = np.zeros((TN1, 2))
    u = np.zeros((TN1, 2))
    u[14, 0], imp[15, 0] = -0.4, 0.2
    u[17, 0], imp[18, 0] = -0.1, 0.05
    u[56, 1], imp[57, 1] = -0.3, 0.1
    records = {"mode": mode, "B": b, "B_target": target, "V": v, "v_tau0": v_tau0,
               "transitions": count}
    return make_traj(TN1, 2, TH, impulses=imp, normal_velocity=u, records=records)


def test_transitions_times_impacts_and_jumps():
    tr = transitions(_transition_run(), period=1.0)
    assert len(tr) == 3
    first, left, last = tr
    assert first.to_dict() == {
        "round": 1, "index": 0, "constraints": [1], "from_free": True,
        "tau0": 10 * TH, "V_tau0": 0.11, "first_impact": 15 * TH, "end": 25 * TH,
        "duration": 15 * TH, "stabilization": 10 * TH, "impacts": 2,
        "H": pytest.approx(0.3, abs=1e-12), "first_jump": pytest.approx(0.3, abs=1e-12),
        "completed": True,
    }
    # left before any impact: no impact time, not completed
    assert left["index"] == 1 and left["constraints"] == [2] and left["from_free"]
    assert left["tau0"] == 45 * TH and left["round"] == 2
    assert left["first_impact"] is None and left["end"] is None and not left["completed"]
    assert left["first_jump"] is None
    # from B = {1} towards {1, 2}: adds constraint 2; the run ends in its post-impact phase
    assert last["constraints"] == [2] and not last["from_free"]
    assert last["first_impact"] == 57 * TH and last["end"] is None
    assert last["duration"] is None and last["stabilization"] is None
    assert last["impacts"] == 1 and not last["completed"]
    assert last["first_jump"] == pytest.approx(0.4, abs=1e-12)
    assert last["H"] == pytest.approx(0.4, abs=1e-12)


def test_transitions_without_a_period_are_all_round_one():
    assert [t["round"] for t in transitions(_transition_run())] == [1, 1, 1]


def test_transition_left_before_impact_counts_no_later_impact():
    left = transitions(_transition_run())[1]
    assert left["impacts"] == 0
    assert left["H"] == 0.0


def test_transition_whose_pre_phase_falls_between_saved_points():
    n1 = 20
    mode = np.zeros(n1, int)
    mode[10:15], mode[15:] = POST, CONSTRAINED
    b = np.zeros((n1, 1), bool)
    b[15:] = True
    records = {"mode": mode, "B": b, "B_target": np.ones((n1, 1), bool),
               "V": np.linspace(1.0, 0.5, n1), "v_tau0": np.zeros(n1),
               "transitions": np.zeros(n1, int)}
    imp = np.zeros((n1, 1))
    u = np.zeros((n1, 1))
    u[9, 0], imp[10, 0] = -0.3, 0.1
    traj = make_traj(n1, 1, 1 / 64, save_every=4, impulses=imp, normal_velocity=u,
                     records=records)
    assert len(weak_stability(traj).transitions) == 1  # the reference reading of the mode
    (tr,) = transitions(traj)
    assert tr["first_impact"] == 10 * 4 / 64 and tr["end"] == 15 * 4 / 64


# --------------------------------------------------------------------- rounds


def test_rounds_of_the_end_effector():
    h, n1, period = 1 / 32, 40, 0.5  # rounds: indices 0-15, 16-31, 32-39
    p_d = np.column_stack([np.linspace(0, 1, n1), np.linspace(1, 0, n1)])
    tip = p_d.copy()
    tip[:16] += [0.3, 0.4]  # round 1: error 0.5 throughout
    j = np.arange(16)
    tip[16:32, 0] += 0.1 * j  # round 2: error 0.1 j, j = 0..15
    u = np.zeros((n1, 2))
    u[5] = [-3.0, 1.0]
    u[20] = [0.5, -7.0]
    u[39] = [0.25, 0.125]
    traj = make_traj(n1, 1, h, u=u, records={"p_d": p_d})
    out = rounds(traj, tip, period)
    assert [r["round"] for r in out] == [1, 2, 3]
    assert [r["max_abs_u"] for r in out] == [[3.0, 1.0], [0.5, 7.0], [0.25, 0.125]]
    np.testing.assert_allclose([r["rms_tracking_error"] for r in out],
                               [0.5, 0.1 * math.sqrt(np.mean(j**2.0)), 0.0], atol=1e-14)
    np.testing.assert_allclose([r["max_tracking_error"] for r in out], [0.5, 1.5, 0.0],
                               atol=1e-14)


def test_rounds_of_the_task_coordinates():
    h, n1 = 1 / 32, 32
    q_d = np.zeros((n1, 3))
    q = q_d.copy()
    q[:, 2] = 2.0  # error 2 in the third coordinate, over the single round
    traj = make_traj(n1, 1, h, records={"q": q, "q_d": q_d})
    (only,) = rounds(traj, None, period=10.0)
    assert only["rms_tracking_error"] == 2.0 and only["max_tracking_error"] == 2.0


# --------------------------------------------------------------------- constrained_phases

PH = 1 / 128  # FORCE_SETTLE = 0.2 s is 25.6 steps: no time lands on the boundary


def _pressing_run(impact_speed=0.64):
    """Constrained on {0} for records 50-149 (so forces and gaps 51-150), a release on {0}
    for 150-159 with lambda_d = 0, free after. An impact at 45 with approach speed
    ``impact_speed`` before it: tolerance 10 h |v_n| = 0.05 m for 0.64 m/s."""
    n1 = 200
    mode = np.zeros(n1, int)
    phase = np.zeros(n1, int)
    mode[40:50], phase[40:50] = PRE, 1
    mode[50:150], phase[50:150] = CONSTRAINED, 2
    mode[150:160], phase[150:160] = RELEASE, 3
    phase[160:] = 4
    b = np.zeros((n1, 1), bool)
    b[50:160] = True
    lam_d = np.zeros((n1, 1))
    lam_d[50:150] = 2.0
    gaps = np.ones((n1, 1))
    force = np.zeros((n1, 1))
    k = np.arange(51, 151)
    gaps[51:151, 0] = -0.01  # pressed in
    force[51:151, 0] = np.where(k >= 77, 2.0 + 0.1 * (-1.0) ** k, 2.5)
    gaps[61:66, 0], force[61:66, 0] = 0.1, 0.0  # records 60-64: detached
    gaps[67:72, 0] = 0.03  # records 66-70: pushing, 3 cm out (within 10 h |v_n| only)
    u = np.zeros((n1, 1))
    u[44, 0], force[45, 0] = -impact_speed, 1.0
    records = {"mode": mode, "phase": phase, "B": b, "lambda_d": lam_d}
    return make_traj(n1, 1, PH, gaps=gaps, impulses=force * PH, normal_velocity=u,
                     records=records)


def test_constrained_phase_contact_and_force_error():
    phases = constrained_phases(_pressing_run(), period=1.0)
    assert len(phases) == 2
    ph = phases[0]
    assert ph["round"] == 1 and ph["constraints"] == [1]
    assert ph["start"] == 50 * PH and ph["end"] == 150 * PH and ph["steps"] == 100
    assert ph["contact_fraction"] == 0.95  # 5 detached steps of 100 (the whole phase)
    # the force from record 76 (t >= t_50 + 0.2 s) to the end: lambda = 2 +- 0.1 against
    # 2 (the 21 records at 2.5 and the 5 at 0 are settling, left out of mean and error)
    assert ph["force_window"] == [76 * PH, 150 * PH] and not ph["short_phase"]
    assert ph["force_rms_relative_error"] == pytest.approx(0.05, rel=1e-12)
    assert ph["force_mean"] == [pytest.approx(2.0, rel=1e-12)]  # 37 at 2.1, 37 at 1.9
    assert ph["force_desired_mean"] == [2.0] and ph["force_unit"] == ["N"]
    release = phases[1]
    assert release["start"] == 150 * PH and release["steps"] == 10
    # shorter than FORCE_SETTLE: measured over all of it, flagged; lambda_d = 0: no error
    assert release["short_phase"] and release["force_window"] == [150 * PH, 160 * PH]
    assert release["force_rms_relative_error"] is None
    assert release["force_desired_mean"] == [0.0]


def test_constrained_phase_gap_tolerance_follows_the_impact_speed():
    """Without a fast impact before the phase the tolerance is 1e-6 m: the 5 steps 3 cm
    out no longer count as contact."""
    slow = constrained_phases(_pressing_run(impact_speed=1e-9), period=1.0)[0]
    assert slow["contact_fraction"] == 0.90


# --------------------------------------------------------------------- closed_loop_summary

GAMMA = 1.5
CH = 1 / 64
CN1 = 128


def _closed_loop_run(fail_at=None):
    """free 0-19, PRE 20-29, POST 30-39 (one impact at 30 from -0.5 m/s, then persistent
    contact), constrained 40-79, release 80-89, free 90-127. V = 0.5 exp(-GAMMA t) up to
    29, 0.8 exp(-GAMMA (t - t_30)) from 30: the decay rate is GAMMA outside the impact
    window."""
    t = np.arange(CN1) * CH
    mode = np.zeros(CN1, int)
    mode[20:30], mode[30:40], mode[40:80], mode[80:90] = PRE, POST, CONSTRAINED, RELEASE
    phase = np.cumsum(np.r_[0, np.diff(mode) != 0])
    b = np.zeros((CN1, 1), bool)
    b[40:90] = True
    target = np.zeros((CN1, 1), bool)
    target[20:90] = True
    v = np.where(np.arange(CN1) < 30, 0.5 * np.exp(-GAMMA * t), 0.8 * np.exp(-GAMMA * (t - t[30])))
    v_tau0 = np.zeros(CN1)
    v_tau0[20:] = v[19]
    imp = np.zeros((CN1, 1))
    un = np.zeros((CN1, 1))
    un[29, 0], imp[30, 0] = -0.5, 0.4
    imp[31:81, 0] = 0.01  # persistent contact: no approach, no impact
    gaps = np.ones((CN1, 1))
    gaps[30:90, 0] = -1e-4
    lam_d = np.zeros((CN1, 1))
    lam_d[40:80] = 0.64
    q_d = np.zeros((CN1, 2))
    status = np.zeros(CN1, np.int32)
    if fail_at is not None:
        v[fail_at:] = np.nan
        status[fail_at:] = STEP_STATUS.NONFINITE
    records = {"mode": mode, "phase": phase, "B": b, "B_target": target, "V": v,
               "v_tau0": v_tau0, "transitions": np.zeros(CN1, int), "lambda_d": lam_d,
               "q": q_d.copy(), "q_d": q_d}
    return make_traj(CN1, 1, CH, impulses=imp, normal_velocity=un, gaps=gaps, status=status,
                     records=records, meta={"scenario": "synthetic"}), v


def test_closed_loop_summary_recovers_the_decay_rate_and_the_transition():
    traj, v = _closed_loop_run()
    s = closed_loop_summary(traj, arm=None, period=1.0)
    ws = s["weak_stability"]
    assert ws["b"]["gamma_hat"] == pytest.approx(GAMMA, rel=1e-9)
    assert ws["b"]["holds"] and ws["a"]["holds"] and ws["c"]["holds"] and ws["d"]["holds"]
    # (d) with the persistent contact left out of the impact window (IMPACT_SPEED):
    # t_inf = t_30, V(t_inf) read at the next point
    assert ws["d"]["t_inf"] == [30 * CH]
    assert ws["d"]["V_inf"] == [pytest.approx(v[31], rel=1e-15)]
    assert ws["d"]["xi_theorem"] == pytest.approx(v[31] - v[19], rel=1e-12)
    assert s["V_tau0"] == [v[19]]
    (tr,) = s["transitions"]
    assert (tr["tau0"], tr["first_impact"], tr["end"]) == (20 * CH, 30 * CH, 40 * CH)
    assert tr["impacts"] == 1
    assert tr["first_jump"] == pytest.approx(0.8 - v[29], rel=1e-12)
    assert [r["round"] for r in s["rounds"]] == [1, 2]
    assert [r["rms_tracking_error"] for r in s["rounds"]] == [0.0, 0.0]
    (ph,) = [p for p in s["constrained_phases"] if p["steps"] == 40]
    assert ph["contact_fraction"] == 1.0 and ph["start"] == 40 * CH
    assert "impacts" not in s and s["n_impacts"] == 1 and s["status"] == "ok"
    lines = summary_lines(s)
    assert any(line.startswith(f"transition 0 (round 1) to [1]: tau0 = {20 * CH:.3f} s")
               for line in lines)
    assert lines[-1].startswith(f"Proposition 2: (a) holds, (b) holds (gamma = {GAMMA:.3g} 1/s)")


def test_closed_loop_summary_of_a_failed_run():
    traj, _ = _closed_loop_run(fail_at=100)
    s = closed_loop_summary(traj, arm=None, period=1.0)
    assert s["status"].startswith("failed: step 100")
    ws = s["weak_stability"]
    assert ws["checked_until"] == pytest.approx(float(traj.t[100]))
    assert f"not finite from t = {float(traj.t[100]):.6g} s" in ws["verdict"]
    assert "checked up to there" in summary_lines(s)[-1]


def test_summary_lines_name_the_backend():
    lines = summary_lines({"backend": "c", "wall_time_s": 1.5, "backend_note": "why"})
    assert lines == ["simulated through the C backend in 1.50 s (why)"]


# --------------------------------------------------------------------- end_effector_path


def test_end_effector_path_is_the_two_link_forward_kinematics():
    arm = fc.model.paper_arm()  # l1 = l2 = 0.5 m
    rng = np.random.default_rng(7)
    q = rng.uniform(-np.pi, np.pi, size=(9, 4))  # links then motors: only the links count
    x = 0.5 * np.cos(q[:, 0]) + 0.5 * np.cos(q[:, 0] + q[:, 1])
    y = 0.5 * np.sin(q[:, 0]) + 0.5 * np.sin(q[:, 0] + q[:, 1])
    np.testing.assert_allclose(end_effector_path(q, arm), np.column_stack([x, y]), atol=1e-15)
    traj = make_traj(9, 1, 0.01, ndof=4, q=q)
    np.testing.assert_allclose(end_effector_path(traj, arm), np.column_stack([x, y]),
                               atol=1e-15)


def _between_saved_points_run(mode_after_free):
    """20 saved points (save_every 4): free, then ``mode_after_free`` from point 10 on, the
    controller's transition counter rising at 10 and an impact recorded at 10."""
    n1 = 20
    mode = np.zeros(n1, int)
    mode[10:] = mode_after_free
    b = np.zeros((n1, 1), bool)
    b[10:] = True
    counter = np.zeros(n1, int)
    counter[10:] = 1
    records = {"mode": mode, "B": b, "B_target": np.ones((n1, 1), bool),
               "V": np.linspace(1.0, 0.5, n1), "v_tau0": np.zeros(n1), "transitions": counter}
    imp = np.zeros((n1, 1))
    u = np.zeros((n1, 1))
    u[9, 0], imp[10, 0] = -0.3, 0.1
    return make_traj(n1, 1, 1 / 64, save_every=4, impulses=imp, normal_velocity=u,
                     records=records)


def test_transition_whose_pre_and_post_phases_fall_between_saved_points():
    """FREE -> CONSTRAINED at the saved points (PRE and POST inside one saving window):
    the counter of transitions rises there, so the transition is found, completed at that
    point, with the impact of the window."""
    (tr,) = transitions(_between_saved_points_run(CONSTRAINED))
    assert tr.tau0 == tr.end == 10 * 4 / 64 and tr.completed
    assert tr.first_impact == 10 * 4 / 64 and tr.impacts == 1


def test_transition_whose_post_phase_falls_between_saved_points():
    """PRE, then CONSTRAINED at the next saved point: completed there, its impact found."""
    traj = _between_saved_points_run(CONSTRAINED)
    mode = np.asarray(traj.records["mode"]).copy()
    mode[8:10] = PRE
    counter = np.asarray(traj.records["transitions"]).copy()
    counter[8:] = 1
    traj = eqx.tree_at(lambda tr: tr.records, traj,
                       {**traj.records, "mode": mode, "transitions": counter})
    (tr,) = transitions(traj)
    assert tr.tau0 == 8 * 4 / 64 and tr.end == 10 * 4 / 64 and tr.completed
    assert tr.first_impact == 10 * 4 / 64 and tr.impacts == 1


def test_results_read_as_mappings_of_their_fields():
    (tr,) = transitions(_between_saved_points_run(CONSTRAINED))
    assert "tau0" in tr and "nope" not in tr and len(tr) == len(tr.to_dict())
    assert list(tr) == list(tr.to_dict()) and dict(tr.to_dict()) == {k: tr[k] for k in tr}
    assert tr.get("nope", 3) == 3
    with pytest.raises(KeyError):
        tr["nope"]
