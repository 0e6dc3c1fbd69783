"""Files written by flexcontact get the permissions the umask gives (not mkstemp's 0600)."""

import os
import stat

import pytest

import flexcontact as fc
from flexcontact import io
from flexcontact.sweep import _store


@pytest.fixture(params=[0o022, 0o027, 0o077, 0o002])
def umask(request):
    old = os.umask(request.param)
    try:
        yield request.param
    finally:
        os.umask(old)


@pytest.fixture(scope="module")
def ball_traj():
    return fc.simulate(fc.scenarios.load("bouncing-ball", t_final=0.02))


def _mode(path):
    return stat.S_IMODE(os.stat(path).st_mode)


def test_outputs_respect_the_umask(tmp_path, umask, ball_traj):
    expected = 0o666 & ~umask
    ball_traj.save(tmp_path / "trajectory.h5")
    io.write_json(tmp_path / "summary.json", {"status": "ok"})
    _store.write_parquet(_store.chunk_path(tmp_path, "abc"), [{"run_id": "x", "y": 1.0}])
    _store.write_manifest(tmp_path / "sweep", {"name": "m"}, create=True)
    with _store.locked(tmp_path / "sweep"):
        pass
    for path in [tmp_path / "trajectory.h5", tmp_path / "summary.json",
                 _store.chunk_path(tmp_path, "abc"), tmp_path / "sweep" / "manifest.json",
                 tmp_path / "sweep" / ".lock"]:
        assert _mode(path) == expected, (path.name, oct(_mode(path)), oct(expected))
    assert not list(tmp_path.rglob("*.tmp"))


def test_a_failed_write_leaves_no_temporary(tmp_path):
    with pytest.raises(RuntimeError):
        with io.atomic_path(tmp_path / "x.json") as tmp:
            tmp.write_text("half")
            raise RuntimeError("interrupted")
    assert list(tmp_path.iterdir()) == []
