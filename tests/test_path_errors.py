"""The user's path q_nc in the records and the tracking per phase in the summary
(``phase_tracking``): the records ``q_nc`` and ``p_nc`` against the scenarios' paths
written out in NumPy, the per-phase errors against a direct NumPy computation from the
trajectory, free motion (q_d = q_nc), the complementary coordinates along a surface
under the certified design and the report's freeze (24), an MJCF site as the tip."""

import dataclasses

import numpy as np
import pytest

import flexcontact as fc
from flexcontact.analysis import closed_loop_summary, phase_tracking, summary_lines
from flexcontact.control import MODE
from flexcontact.workflow import summarize


def _run(name, n_steps=None, **params):
    sc = fc.scenarios.load(name, rounds=1, **params)
    traj = fc.simulate(sc, n_steps=n_steps, progress=False).to_numpy()
    assert traj.first_failure() is None, traj.failure_message()
    return sc, traj


@pytest.fixture(scope="module")
def floor_runs():
    """three-link-floor, one round (8 s), under each design."""
    return {d: _run("three-link-floor", design=d) for d in ("certified", "report")}


@pytest.fixture(scope="module")
def obstacle_runs():
    """arm-obstacle, one round (6 s), under each design."""
    return {d: _run("arm-obstacle", design=d) for d in ("certified", "report")}


def _circle(p, t):
    """The scenarios' circle: from its top, anticlockwise, one turn per period."""
    a = 2 * np.pi * t / p["period"] + np.pi / 2
    return np.asarray(p["centre"]) + p["radius"] * np.stack([np.cos(a), np.sin(a)], axis=1)


def _planar_tip(lengths, x):
    """The tip of a planar arm with relative joint angles x, shape (N, 2)."""
    a = np.cumsum(x, axis=1)
    lengths = np.asarray(lengths)
    return np.stack([np.sum(lengths * np.cos(a), axis=1), np.sum(lengths * np.sin(a), axis=1)],
                    axis=1)


def _errors(diff):
    err = np.abs(diff)
    return np.sqrt(np.mean(err ** 2, axis=0)), np.max(err, axis=0)


def _by_phase(summary, mode):
    return [ph for ph in summary["phase_tracking"] if ph["mode"] == mode]


# ----- the records ------------------------------------------------------------------------
def test_paper_records_hold_the_users_circle_unscaled():
    """paper-8.1 (q = (y, wall_x - x), a tip path): q_nc and p_nc are the circle at the
    saved times, also with the task coordinates in the units of the links."""
    for scale in ("unit", "links"):
        sc, traj = _run("paper-8.1", n_steps=10_000 if scale == "unit" else 1_000,
                        design="certified", task_scale=scale)
        p = sc.params
        circle = _circle(p, np.asarray(traj.t))
        rec = traj.records
        np.testing.assert_allclose(rec["p_nc"], circle, rtol=0, atol=1e-14)
        np.testing.assert_allclose(rec["q_nc"], np.stack([circle[:, 1], p["wall_x"] - circle[:, 0]],
                                                         axis=1), rtol=0, atol=1e-12)
        # p is the tip of the links, as end_effector_path gives it
        np.testing.assert_allclose(rec["p"], _planar_tip([0.5, 0.5], traj.q[:, :2]), atol=1e-14)


def test_three_link_records_hold_the_circle_and_the_link_angle(floor_runs):
    sc, traj = floor_runs["certified"]
    p = sc.params
    circle = _circle(p, np.asarray(traj.t))
    want = np.column_stack([circle[:, 1], circle[:, 0], np.full(len(circle), p["link3_angle"])])
    np.testing.assert_allclose(traj.records["q_nc"], want, rtol=0, atol=1e-12)
    np.testing.assert_allclose(traj.records["p_nc"], circle, rtol=0, atol=1e-14)


def test_obstacle_p_nc_is_the_tip_of_psi_of_the_path(obstacle_runs):
    """arm-obstacle's path is not a tip path: p_nc is the tip at psi(q_nc) (Newton), here
    the point at distance r + d from the centre at the angle a."""
    sc, traj = obstacle_runs["certified"]
    p = sc.params
    t = np.asarray(traj.t)
    w = 2 * np.pi * t / p["period"]
    d = p["distance_mean"] + p["distance_amplitude"] * np.cos(w)
    a = np.pi / 2 + p["angle_amplitude"] * np.sin(w)
    r = p["radius"] + d
    np.testing.assert_allclose(traj.records["q_nc"], np.column_stack([d, r * np.cos(a)]),
                               rtol=0, atol=1e-14)
    want = np.asarray(p["centre"]) + np.column_stack([r * np.cos(a), r * np.sin(a)])
    np.testing.assert_allclose(traj.records["p_nc"], want, rtol=0, atol=1e-10)


def test_a_model_without_a_tip_records_q_nc_only():
    sc, traj = _run("flexible-joint-stop", n_steps=500, design="certified")
    assert "q_nc" in traj.records and not {"p", "p_d", "p_nc"} & set(traj.records)
    ph = closed_loop_summary(traj, sc.system.model.rigid)["phase_tracking"][0]
    assert ph["tip_rms_error_q_d"] is None and ph["tip_reached"] is None
    assert len(ph["rms_error_q_nc"]) == 1


# ----- the summary ---------------------------------------------------------------------------
def test_per_phase_errors_equal_a_direct_computation(floor_runs):
    """Every phase's errors from traj.q (task coordinates and tip in NumPy), the record q_d,
    the tip points p_d and the circle; its windows are the runs of the phase record."""
    sc, traj = floor_runs["report"]
    p = sc.params
    summary = summarize(traj, sc)
    x = traj.q[:, :3]
    tip = _planar_tip(p["lengths"], x)
    q = np.column_stack([tip[:, 1], tip[:, 0], np.sum(x, axis=1)])
    circle = _circle(p, np.asarray(traj.t))
    q_nc = np.column_stack([circle[:, 1], circle[:, 0], np.full(len(x), p["link3_angle"])])
    rec = traj.records
    phase = np.asarray(rec["phase"])
    assert [ph["phase"] for ph in summary["phase_tracking"]] == sorted(set(phase.tolist()))
    for ph in summary["phase_tracking"]:
        sel = phase == ph["phase"]
        assert ph["steps"] == sel.sum() and ph["label"] == sc.controller.phase_labels()[ph["phase"]]
        starts = [float(traj.t[k]) for k in np.nonzero(sel & ~np.r_[False, sel[:-1]])[0]]
        assert [w[0] for w in ph["windows"]] == starts
        for key, ref in (("q_d", rec["q_d"]), ("q_nc", q_nc)):
            rms, mx = _errors(q[sel] - ref[sel])
            np.testing.assert_allclose(ph[f"rms_error_{key}"], rms, rtol=1e-9, atol=1e-13)
            np.testing.assert_allclose(ph[f"max_error_{key}"], mx, rtol=1e-9, atol=1e-13)
        for key, ref in (("q_d", rec["p_d"]), ("q_nc", circle)):
            err = np.linalg.norm(tip[sel] - ref[sel], axis=1)
            assert ph[f"tip_rms_error_{key}"] == pytest.approx(np.sqrt(np.mean(err ** 2)),
                                                               rel=1e-9, abs=1e-13)
            assert ph[f"tip_max_error_{key}"] == pytest.approx(err.max(), rel=1e-9, abs=1e-13)
        assert ph["tip_reached"] == 1.0


def test_in_free_motion_the_path_is_the_desired_signal(floor_runs, obstacle_runs):
    """q_d = q_nc in free motion: the errors against both are the same (to round-off)."""
    for runs in (floor_runs, obstacle_runs):
        for sc, traj in runs.values():
            free = np.asarray(traj.records["mode"]) == MODE.FREE
            np.testing.assert_allclose(traj.records["q_d"][free], traj.records["q_nc"][free],
                                       rtol=0, atol=1e-12)
            (ph,) = _by_phase(closed_loop_summary(traj, sc.system.model.rigid), MODE.FREE)
            np.testing.assert_allclose(ph["rms_error_q_nc"], ph["rms_error_q_d"], rtol=1e-9)
            np.testing.assert_allclose(ph["max_error_q_nc"], ph["max_error_q_d"], rtol=1e-9)
            assert ph["tip_rms_error_q_nc"] == pytest.approx(ph["tip_rms_error_q_d"], rel=1e-6)


def _complementary(runs, mode, i):
    """(rms, max) of |q_i - q_nc,i| in the phase of ``mode`` under each design."""
    out = {}
    for design, (sc, traj) in runs.items():
        (ph,) = _by_phase(closed_loop_summary(traj, sc.system.model.rigid), mode)
        out[design] = (ph["rms_error_q_nc"][i], ph["max_error_q_nc"][i])
    return out


def test_certified_keeps_the_complementary_coordinates_on_the_users_path(floor_runs,
                                                                         obstacle_runs):
    """Along the surface, the coordinates off the constraint (three-link-floor: the tip's x
    and link 3's angle; arm-obstacle: the horizontal offset) against the user's path.
    Measured (one round, h = 1e-3), rms / max:

    - three-link-floor, tip x, while the floor is reached (PRE): certified 1.4e-5 /
      1.9e-5 m, report 2.1e-3 / 4.6e-3 m (frozen by (24)); constrained: certified 2.0e-3 /
      3.7e-3 m, report 3.7e-3 / 9.8e-3 m. Link 3's angle, PRE: 1.1e-5 rad (both designs
      keep it on its constant path); constrained: 1.3e-4 / 2.4e-4 rad against 5.0e-4 /
      9.5e-4 rad.
    - arm-obstacle, x - x_c, PRE: certified 7.7e-6 / 1.2e-5 m, report 1.9e-3 / 4.7e-3 m;
      constrained: certified 2.3e-3 / 6.1e-3 m, report 5.9e-3 / 2.1e-2 m.
    """
    x = _complementary(floor_runs, MODE.PRE, 1)
    assert x["certified"][0] < 3e-5 and x["certified"][1] < 4e-5
    assert x["report"][0] > 1e-3 and x["report"][1] > 3e-3
    x = _complementary(floor_runs, MODE.CONSTRAINED, 1)
    assert x["certified"][0] < 2.5e-3 and x["certified"][1] < 4.5e-3
    assert x["report"][0] > 1.5 * x["certified"][0] and x["report"][1] > 2 * x["certified"][1]
    link3 = _complementary(floor_runs, MODE.CONSTRAINED, 2)
    assert link3["certified"][0] < 2e-4 and link3["report"][0] > 3e-4
    off = _complementary(obstacle_runs, MODE.PRE, 1)
    assert off["certified"][0] < 2e-5 and off["certified"][1] < 3e-5
    assert off["report"][0] > 1e-3 and off["report"][1] > 3e-3
    off = _complementary(obstacle_runs, MODE.CONSTRAINED, 1)
    assert off["certified"][0] < 3e-3 and off["certified"][1] < 8e-3
    assert off["report"][0] > 2 * off["certified"][0] and off["report"][1] > 2 * off["certified"][1]


def test_summary_lines_give_one_line_per_phase(floor_runs):
    sc, traj = floor_runs["certified"]
    summary = summarize(traj, sc)
    lines = summary_lines(summary)
    k = next(i for i, line in enumerate(lines) if line.startswith("tracking per phase"))
    assert "(y, x, link 3 angle)" in lines[k] and "at the tip (m)" in lines[k]
    rows = lines[k + 1:k + 1 + len(summary["phase_tracking"])]
    labels = sc.controller.phase_labels()
    for ph, row in zip(summary["phase_tracking"], rows, strict=True):
        assert row.startswith(f"  phase {ph['phase']} {labels[ph['phase']]} (")
        assert "; q_nc " in row and "; tip q_d " in row and ", q_nc " in row
        assert f"{ph['rms_error_q_nc'][1]:.2e}/{ph['max_error_q_nc'][1]:.2e}" in row
    assert lines[-1].startswith("Proposition 2")


def test_a_run_without_q_nc_records_reports_q_d_only(floor_runs):
    """A trajectory of an earlier version (no q_nc, p_nc): the errors against q_d stay."""
    sc, traj = floor_runs["certified"]
    old = dataclasses.replace(traj, records={k: v for k, v in traj.records.items()
                                             if k not in ("q_nc", "p_nc", "p")})
    arm = sc.system.model.rigid
    (ph, *_) = phase_tracking(old, fc.analysis.end_effector_path(old, arm))
    assert ph.rms_error_q_nc is None and ph.tip_rms_error_q_nc is None and ph.tip_reached is None
    assert ph.rms_error_q_d == phase_tracking(traj)[0].rms_error_q_d
    assert ph.tip_rms_error_q_d is not None


# ----- an MJCF site as the tip ---------------------------------------------------------------
def test_an_mjcf_site_is_the_tip():
    """paper-8.1 with the arm read from MJCF (half-planes on its site "tip"): p, p_d, p_nc
    are the site's points, equal to the planar arm's; p_nc comes from psi(q_nc), so it is
    NaN where the circle is out of the arm's reach (|p| > 1 m), and the summary's tip
    errors against q_nc cover the rest (``tip_reached``)."""
    pytest.importorskip("mujoco")

    from _mjcf_paper import mjcf_paper_scenario

    sc = fc.scenarios.load("paper-8.1", rounds=1, design="certified", depth_law="cbrt_V",
                           nu=10.0)
    sc_mj = mjcf_paper_scenario(sc)
    arm = sc_mj.system.model.rigid
    n = 7000  # the wall from 5 s; the circle out of reach from 5.6 s
    ref = fc.simulate(sc, n_steps=n, progress=False).to_numpy()
    got = fc.simulate(sc_mj, n_steps=n, progress=False).to_numpy()
    assert got.first_failure() is None
    rec = got.records
    assert rec["p"].shape == rec["p_nc"].shape == (n + 1, 3)
    np.testing.assert_allclose(rec["p"][:, :2], ref.records["p"], atol=1e-8)
    np.testing.assert_allclose(rec["p_d"][:, :2], ref.records["p_d"], atol=1e-8)
    circle = _circle(sc.params, np.asarray(got.t))
    reach = np.linalg.norm(circle, axis=1)
    unreached = np.isnan(rec["p_nc"][:, 0])
    assert np.all(unreached[reach > 1.0 + 1e-6]) and not np.any(unreached[reach < 1.0 - 1e-3])
    np.testing.assert_allclose(rec["p_nc"][~unreached, :2], circle[~unreached], atol=1e-9)
    np.testing.assert_allclose(rec["p_nc"][~unreached, 2], 0.0, atol=1e-12)
    summary = closed_loop_summary(got, arm)
    wall = [ph for ph in summary["phase_tracking"] if ph["phase"] == 6]
    assert wall and 0.0 < wall[0]["tip_reached"] < 1.0
    assert wall[0]["tip_rms_error_q_nc"] is not None
    assert all(ph["tip_rms_error_q_d"] is not None for ph in summary["phase_tracking"])
    # the rounds measure the site against p_d as they measure the planar arm's tip
    want = closed_loop_summary(ref, sc.system.model.rigid)["rounds"][0]["rms_tracking_error"]
    assert summary["rounds"][0]["rms_tracking_error"] == pytest.approx(want, rel=1e-6)
