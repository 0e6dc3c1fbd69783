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
    summary = fc.run_scenario(sc, out, progress=False)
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
    summary = fc.run_scenario(sc, tmp_path, progress=False)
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
