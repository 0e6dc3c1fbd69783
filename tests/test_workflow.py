"""``run_scenario``: one path from a scenario to its files, reading the run context that
``Scenario.meta`` gives the trajectory (saved with it in HDF5)."""

import json

import numpy as np
import pytest

import flexcontact as fc
from flexcontact import analysis, io

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def stop_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("stop")
    sc = fc.scenarios.load("flexible-joint-stop", rounds=2)
    summary = fc.run_scenario(sc, out, progress=False).summary
    return sc, out, summary


def test_closed_loop_run_writes_its_files_and_context(stop_run):
    sc, out, summary = stop_run
    assert sorted(p.name for p in out.iterdir()) == ["summary.json", "task.png",
                                                      "trajectory.h5"]
    assert (out / "task.png").read_bytes()[:8] == PNG
    assert json.loads((out / "summary.json").read_text()) == json.loads(
        json.dumps(summary))
    traj = io.load_trajectory(out / "trajectory.h5")
    ctx = traj.meta
    assert ctx["scenario"] == "flexible-joint-stop"
    assert ctx["flexcontact_version"] == fc.__version__
    assert ctx["period"] == sc.params["period"] == 4.0
    assert ctx["model"] == {"type": "FlexibleJointModel", "ndof": 2, "flexible": True}
    task = ctx["task"]
    names = sc.system.constraint_names()
    assert task["constraint_names"] == [names[i] for i in task["constraints"]]
    assert task["coordinates"] == list(sc.controller.coords.names)
    assert task["phases"] == sc.controller.phase_labels() == summary["phase_labels"]
    assert ctx["figures"] == ["task"]
    # two rounds of 4 s: one transition in each, numbered from the context's period
    assert [r["round"] for r in summary["rounds"]] == [1, 2]
    assert [tr["round"] for tr in analysis.transitions(traj)] == [1, 2]
    assert [tr["round"] for tr in analysis.transitions(traj, period=100.0)] == [1, 1]


def test_uncontrolled_run_has_no_task(tmp_path):
    sc = fc.scenarios.load("bouncing-ball")
    summary = fc.run_scenario(sc, tmp_path, progress=False).summary
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json", "trajectory.h5"]
    traj = io.load_trajectory(tmp_path / "trajectory.h5")
    assert traj.meta["task"] is None and traj.meta["period"] is None
    assert traj.meta["figures"] == []
    assert summary["scenario"] == "bouncing-ball" and summary["status"] == "ok"
    assert summary["steps"] == traj.n_steps
    # the ball starts at rest at height y0 and falls: the first impact at sqrt(2 y0 / g)
    y0, g = sc.params["height"], sc.params["g"]
    first = analysis.impact_events(traj)[0]["t"]
    assert abs(first - np.sqrt(2 * y0 / g)) <= 2 * sc.stepper.h


def test_run_scenario_with_a_wrapped_controller_and_named_files(tmp_path):
    """The reproduction's path: a controller wrapper (a torque pulse on the motors), the
    files named by the run, no figures, extra HDF5 attributes; the run context stays the
    scenario's and the wrapper acts (the input differs from the plain run's only while
    the pulse is on)."""
    from flexcontact.reproduce import TorquePulse

    sc = fc.scenarios.load("flexible-joint-stop", rounds=1)
    plain = fc.run_scenario(sc, tmp_path / "plain", progress=False, figures=())
    pulse = TorquePulse(sc.controller, 0.5, 0.1, [0.3])
    done = fc.run_scenario(sc, tmp_path / "pulse", progress=False, controller=pulse,
                           figures=(), name="run-1", attrs={"config": {"run": "run-1"}},
                           meta={"run": "run-1"})
    assert sorted(p.name for p in (tmp_path / "pulse").iterdir()) == ["run-1.h5", "run-1.json"]
    assert done.files == {"trajectory": tmp_path / "pulse" / "run-1.h5",
                          "summary": tmp_path / "pulse" / "run-1.json"}
    assert io.read_attrs(done.files["trajectory"])["config"] == {"run": "run-1"}
    assert done.trajectory.meta["task"] == sc.meta()["task"]
    assert done.trajectory.meta["run"] == "run-1"
    assert json.loads(done.files["summary"].read_text())["status"] == done.summary["status"]
    t = np.asarray(done.trajectory.t)
    du = np.abs(np.asarray(done.trajectory.u) - np.asarray(plain.trajectory.u))[:, 0]
    assert np.all(du[t < 0.5 - 1e-9] == 0.0)  # identical before the pulse
    assert du[(t > 0.5) & (t < 0.6)].max() > 0.1  # the pulse is applied


def test_run_scenario_refuses_unknown_figures_before_simulating(tmp_path):
    sc = fc.scenarios.load("bouncing-ball")
    with pytest.raises(fc.ConfigError, match="figures: unknown figure"):
        fc.run_scenario(sc, tmp_path, progress=False, figures=("figure_99",))
    assert not list(tmp_path.iterdir())


def test_refine_measures_the_floor_of_b(tmp_path):
    """run_scenario(refine=2) simulates the run again at h/2 and the summary's Proposition 2
    carries the floor those two runs measure, the same as weak_stability on two runs made
    here."""
    sc = fc.scenarios.load("flexible-joint-stop", rounds=1)
    done = fc.run_scenario(sc, tmp_path / "r", progress=False, figures=(), refine=2)
    floor = done.summary["weak_stability"]["b"]["floor"]
    h = float(sc.stepper.h)
    assert floor["h"] == pytest.approx(h) and floor["h_refined"] == pytest.approx(h / 2)
    half = fc.simulate(fc.scenarios.load("flexible-joint-stop", rounds=1, h=h / 2),
                       progress=False)
    ref = analysis.weak_stability(done.trajectory, impact_speed=analysis.IMPACT_SPEED,
                                  refined=half)
    assert floor["level_refined"] == pytest.approx(ref.b.floor.level_refined, rel=1e-9)
    assert floor["accepted"] == ref.b.floor.accepted
    with pytest.raises(fc.ConfigError, match="refine"):
        fc.run_scenario(sc, tmp_path / "s", progress=False, figures=(), refine=-1)
