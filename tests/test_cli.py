"""The command line, run as a user would (a real subprocess, real files)."""

import json
import subprocess
import sys

import h5py
import pytest


def flexcontact(*args):
    return subprocess.run([sys.executable, "-m", "flexcontact.cli", *args], capture_output=True,
                          text=True, timeout=600)


def test_list_scenarios():
    res = flexcontact("run", "--list")
    assert res.returncode == 0
    for name in ("bouncing-ball", "flexible-arm-floor", "flexible-arm-corner", "paper-8.1"):
        assert name in res.stdout


def test_run_bouncing_ball_writes_files(tmp_path):
    out = tmp_path / "ball"
    res = flexcontact("run", "bouncing-ball", "--out", str(out), "--set", "e=0.9",
                      "--set", "t_final=1.0", "--no-progress")
    assert res.returncode == 0, res.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "ok"
    assert summary["params"]["e"] == 0.9
    assert summary["steps"] == 1000
    assert abs(summary["impacts"][0]["t"] - (2 / 9.81) ** 0.5) < 3e-3
    with h5py.File(out / "trajectory.h5") as f:
        assert f["q"].shape == (1001, 2)
        assert json.loads(f.attrs["meta"])["scenario"] == "bouncing-ball"


def test_unknown_set_key_fails_before_running(tmp_path):
    res = flexcontact("run", "bouncing-ball", "--out", str(tmp_path / "x"), "--set", "mass2=3")
    assert res.returncode == 2
    assert "mass2" in res.stderr and "allowed" in res.stderr
    assert not (tmp_path / "x").exists()


def test_bad_values_fail_with_the_field_named(tmp_path):
    for item, field in [("e=1.5", "restitution e"), ("h=-1e-3", "h"), ("theta=0", "theta")]:
        res = flexcontact("run", "bouncing-ball", "--out", str(tmp_path / "y"), "--set", item)
        assert res.returncode == 2, item
        assert field in res.stderr, (item, res.stderr)


def test_unknown_scenario():
    res = flexcontact("run", "no-such-thing", "--out", "/tmp/unused")
    assert res.returncode == 2
    assert "unknown scenario" in res.stderr


def _long_path(base, length=400):
    """A folder path of about ``length`` characters below ``base`` (components < 255)."""
    path = base
    while len(str(path)) < length:
        path = path / ("very-long-folder-name-" * 4)
    return path


def test_long_out_path_printed_unwrapped(tmp_path):
    out = _long_path(tmp_path)
    res = flexcontact("run", "bouncing-ball", "--out", str(out), "--set", "t_final=0.05",
                      "--no-progress")
    assert res.returncode == 0, res.stderr
    (line,) = [ln for ln in res.stdout.splitlines() if ln.startswith("wrote")]
    assert str(out / "trajectory.h5") in line and str(out / "summary.json") in line
    # an error naming the long path is one line too, pasted as it is
    (out / "summary.json").rename(out / "file")
    res = flexcontact("run", "bouncing-ball", "--out", str(out / "file"))
    assert res.returncode == 2
    (line,) = res.stderr.strip().splitlines()
    assert line == f"error: --out {str(out / 'file')!r} is a file; give a folder"


@pytest.mark.parametrize("kind", ["file", "empty", "unwritable", "under-a-file"])
def test_bad_out_refused_before_running(tmp_path, kind):
    (tmp_path / "f").write_text("x")
    out = {"file": str(tmp_path / "f"), "empty": "", "unwritable": "/proc/flexcontact-x",
           "under-a-file": str(tmp_path / "f" / "sub")}[kind]
    res = flexcontact("run", "bouncing-ball", "--out", out, "--no-progress")
    assert res.returncode == 2, res.stderr
    assert res.stderr.startswith("error: --out ") and repr(out) in res.stderr, res.stderr
    assert "Traceback" not in res.stderr


@pytest.mark.parametrize("command", [("sweep", "--example", "table2", "--out"),
                                     ("reproduce", "--only", "8.1", "--out"),
                                     ("plot-sweep", "unused", "--x", "e", "--y", "H",
                                      "--png")])
def test_unwritable_out_of_other_commands(command):
    target = "/proc/flexcontact-x" + (".png" if command[0] == "plot-sweep" else "")
    res = flexcontact(*command, target, "--no-progress"
                      if command[0] != "plot-sweep" else "--logx")
    assert res.returncode == 2, res.stderr
    assert "/proc" in res.stderr and "Traceback" not in res.stderr, res.stderr
