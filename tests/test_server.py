"""The resident server (``flexcontact server start``): real processes, a real Unix socket,
the console script's client (``python -m flexcontact``) against the same commands run in a
process of their own."""

import json
import os
import signal
import socket
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from flexcontact._server import environment_key, socket_path, status

pytestmark = pytest.mark.skipif(not hasattr(socket, "AF_UNIX"), reason="no Unix sockets")

RUN = ["run", "flexible-joint-stop", "--set", "rounds=1", "--no-progress"]


def _client(env, *args, cwd=None, **kw):
    return subprocess.run([sys.executable, "-m", "flexcontact", *args], capture_output=True,
                          text=True, timeout=600, env=env, cwd=cwd, **kw)


def _served(env) -> int:
    answer = status(env)  # the client's own question, asked from here
    assert answer is not None, "no server"
    return answer["served"]


def _not_busy(env, timeout=120.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not status(env)["busy"]:
            return
        time.sleep(0.2)
    raise AssertionError("the server stayed busy")


@pytest.fixture
def env(tmp_path):
    # A server of this test's own: the socket's folder (XDG_RUNTIME_DIR) is part of the
    # environment that names the server. No warm start (the first command traces for a
    # few seconds: time for a Ctrl-C to land); the C objects come from the user's cache.
    env = dict(os.environ, XDG_RUNTIME_DIR=str(tmp_path / "rt"), FLEXCONTACT_WARM="0")
    env.pop("FLEXCONTACT_SERVER", None)
    (tmp_path / "rt").mkdir(mode=0o700)
    yield env
    _client(env, "server", "stop")


def _h5(path):
    out = {}
    with h5py.File(path) as f:
        f.visititems(lambda name, obj: out.__setitem__(name, obj[()])
                     if isinstance(obj, h5py.Dataset) else None)
        out["meta"] = f.attrs["meta"]
    return out


def test_server_runs_the_commands_of_its_environment(env, tmp_path):
    res = _client(env, "server", "status")
    assert res.returncode == 1 and "no flexcontact server" in res.stdout
    res = _client(env, "server", "start", "--idle", "300")
    assert res.returncode == 0 and "started: pid" in res.stdout, res.stdout + res.stderr
    assert "already running" in _client(env, "server", "start").stdout
    res = _client(env, "server", "status")
    assert res.returncode == 0 and ": idle, 0 command(s) served" in res.stdout

    # Ctrl-C in the client interrupts the command in the server, which goes on serving
    work = tmp_path / "work"
    work.mkdir()
    proc = subprocess.Popen([sys.executable, "-m", "flexcontact", *RUN, "--out", "rel/x"],
                            cwd=work, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=60) == 130
    _not_busy(env)
    assert _served(env) == 1

    # a relative --out is the client's folder; output, files and figures as in a process
    # of its own (FLEXCONTACT_SERVER=0), bit for bit
    served = _client(env, *RUN, "--out", "rel/a", cwd=work)
    assert served.returncode == 0, served.stderr
    assert _served(env) == 2
    alone = _client({**env, "FLEXCONTACT_SERVER": "0"}, *RUN, "--out", "rel/b", cwd=work)
    assert alone.returncode == 0, alone.stderr
    assert _served(env) == 2
    a, b = work / "rel" / "a", work / "rel" / "b"
    def lines(text):  # the simulation's wall time apart
        return [x for x in text.splitlines() if not x.startswith("simulated through")]

    assert lines(served.stdout.replace("rel/a", "rel/b")) == lines(alone.stdout)
    assert sorted(p.name for p in a.iterdir()) == sorted(p.name for p in b.iterdir())
    assert (a / "task.png").stat().st_size > 10_000
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in (a, b))
    sa.pop("wall_time_s"), sb.pop("wall_time_s")
    assert sa == sb
    ha, hb = _h5(a / "trajectory.h5"), _h5(b / "trajectory.h5")
    assert sorted(ha) == sorted(hb) and len(ha) > 10
    for name in ha:
        assert np.array_equal(ha[name], hb[name]), name

    # errors come back with their status and message
    bad = _client(env, "run", "no-such-scenario", "--out", "rel/c", cwd=work)
    assert bad.returncode == 2 and "error:" in bad.stderr and "no-such-scenario" in bad.stderr
    assert _served(env) == 3

    # another environment finds no server (the command runs in its own process)
    other = _client({**env, "FLEXCONTACT_TEST_OTHER": "1"}, "run", "--list")
    assert other.returncode == 0 and "bouncing-ball" in other.stdout
    assert _served(env) == 3

    res = _client(env, "server", "stop")
    assert res.returncode == 0 and "stopping" in res.stdout
    deadline = time.monotonic() + 30
    while list((tmp_path / "rt" / "flexcontact").glob("*.sock")) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not list((tmp_path / "rt" / "flexcontact").glob("*.sock"))
    assert "no flexcontact server" in _client(env, "server", "status").stdout


def test_server_options_are_checked(env):
    res = _client(env, "server", "restart")
    assert res.returncode == 2 and "unknown action 'restart'" in res.stderr
    res = _client(env, "server", "start", "--idle", "-5")
    assert res.returncode == 2 and "--idle must be a positive number" in res.stderr
    assert "no flexcontact server" in _client(env, "server", "status").stdout


def test_environment_key_ignores_the_terminal_session_only():
    base = {"HOME": "/home/u", "PATH": "/usr/bin", "XDG_CACHE_HOME": "/c"}
    key = environment_key(base)
    assert environment_key({**base, "PWD": "/elsewhere", "COLUMNS": "200"}) == key
    assert environment_key({**base, "FLEXCONTACT_CFLAGS": "-O3"}) != key
    assert environment_key({**base, "XDG_CACHE_HOME": "/d"}) != key
    assert socket_path(base).name == f"fc-{key}.sock"
    assert str(socket_path(base).parent) == "/c/flexcontact/server"
