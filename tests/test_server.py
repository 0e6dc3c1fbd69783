"""The resident server (``flexcontact server start``): real processes, a real Unix socket,
the console script's client (``python -m flexcontact``) against the same commands run in a
process of their own."""

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from flexcontact import _server
from flexcontact._server import environment_key, socket_path

pytestmark = pytest.mark.skipif(not hasattr(socket, "AF_UNIX"), reason="no Unix sockets")

# h = 1.2 ms: a warning on stderr (the controller's loop rate), which the served run must
# show as a process of its own does
RUN = ["run", "flexible-joint-stop", "--set", "rounds=1", "--set", "h=0.0012", "--no-progress"]


def _client(env, *args, cwd=None, **kw):
    return subprocess.run([sys.executable, "-m", "flexcontact", *args], capture_output=True,
                          text=True, timeout=600, env=env, cwd=cwd, **kw)


def status(env):
    """The server's status as a client in ``env`` sees it (a process of its own: the key
    holds the interpreter's path and flags, which pytest's differ from)."""
    res = subprocess.run([sys.executable, "-c", "import json; from flexcontact._server "
                          "import status; print(json.dumps(status()))"],
                         capture_output=True, text=True, timeout=60, env=env)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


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
def runtime():
    """A short folder for the sockets (a Unix socket's path is at most about 100 bytes)."""
    folder = Path(tempfile.mkdtemp(prefix="fcs-"))
    yield folder
    shutil.rmtree(folder, ignore_errors=True)


@pytest.fixture
def env(runtime):
    # A server of this test's own: the socket's folder (XDG_RUNTIME_DIR) is part of the
    # environment that names the server. No warm start (the first command traces for a
    # few seconds: time for a Ctrl-C to land); the C objects come from the user's cache.
    env = dict(os.environ, XDG_RUNTIME_DIR=str(runtime), FLEXCONTACT_WARM="0")
    env.pop("FLEXCONTACT_SERVER", None)
    yield env
    _client(env, "server", "stop")


def _socket_of(env) -> Path:
    res = subprocess.run([sys.executable, "-c", "from flexcontact._server import socket_path; "
                          "print(socket_path())"], capture_output=True, text=True, env=env)
    return Path(res.stdout.strip())


def _corner_pixel(path) -> tuple:
    """The RGB of the top-left pixel of a PNG file (Pillow, which Matplotlib uses)."""
    from PIL import Image

    with Image.open(path) as im:
        return tuple(im.convert("RGB").getpixel((0, 0)))


def _h5(path):
    out = {}
    with h5py.File(path) as f:
        f.visititems(lambda name, obj: out.__setitem__(name, obj[()])
                     if isinstance(obj, h5py.Dataset) else None)
        out["meta"] = f.attrs["meta"]
    return out


def test_server_runs_the_commands_of_its_environment(env, runtime, tmp_path):
    res = _client(env, "server", "status")
    assert res.returncode == 1 and "no flexcontact server" in res.stdout
    res = _client(env, "server", "start", "--idle", "300")
    assert res.returncode == 0 and "started: pid" in res.stdout, res.stdout + res.stderr
    assert "already running" in _client(env, "server", "start").stdout
    res = _client(env, "server", "status")
    assert res.returncode == 0 and ": idle, 0 command(s) served" in res.stdout

    # Ctrl-C in the client interrupts the command in the server (as in a process of its
    # own: Typer's status 130, nothing written), which goes on serving; the client
    # returns once the command has ended
    work = tmp_path / "work"
    work.mkdir()
    # A run long enough to be still simulating when Ctrl-C comes, warm caches or not
    # (RUN ends within 0.2 s once its programs are cached).
    long_run = ["run", "flexible-joint-stop", "--set", "rounds=25", "--set", "h=0.0002",
                "--no-progress"]
    proc = subprocess.Popen([sys.executable, "-m", "flexcontact", *long_run, "--out", "rel/x"],
                            cwd=work, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    deadline = time.monotonic() + 60
    while not status(env)["busy"] and time.monotonic() < deadline:  # the command started
        time.sleep(0.05)
    time.sleep(0.2)  # in the path check or the step's trace (seconds without warm starts)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert not status(env)["busy"]
    assert not (work / "rel" / "x" / "trajectory.h5").exists()
    assert _served(env) == 1

    # a relative --out is the client's folder; output, files and figures as in a process
    # of its own (FLEXCONTACT_SERVER=0), bit for bit, the folder's matplotlibrc applied
    # (the served command draws with a figure worker that the server started after the
    # command above, in its own folder)
    (work / "matplotlibrc").write_text("figure.facecolor: ff0000\n")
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
    assert "is coarse for the controller" in served.stderr
    assert served.stderr == alone.stderr
    assert sorted(p.name for p in a.iterdir()) == sorted(p.name for p in b.iterdir())
    assert (a / "task.png").stat().st_size > 10_000
    assert (a / "task.png").read_bytes() == (b / "task.png").read_bytes()
    assert _corner_pixel(a / "task.png") == (255, 0, 0)
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in (a, b))
    for key in ("wall_time_s", "refined_wall_time_s"):
        sa.pop(key), sb.pop(key)
    assert sa == sb
    ha, hb = _h5(a / "trajectory.h5"), _h5(b / "trajectory.h5")
    assert sorted(ha) == sorted(hb) and len(ha) > 10
    for name in ha:
        assert np.array_equal(ha[name], hb[name]), name

    # errors come back with their status and message
    bad = _client(env, "run", "no-such-scenario", "--out", "rel/c", cwd=work)
    assert bad.returncode == 2 and "error:" in bad.stderr and "no-such-scenario" in bad.stderr
    assert _served(env) == 3

    # a client killed during its command (its terminal closed): the command is stopped,
    # the server goes on; a request whose folder does not exist fails alone
    proc = subprocess.Popen([sys.executable, "-m", "flexcontact", *RUN[:-1], "--out", "rel/y"],
                            cwd=work, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while not status(env)["busy"] and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.kill()
    proc.wait(timeout=30)
    _not_busy(env)
    assert _served(env) == 4
    request = {"op": "run", "argv": ["run", "--list"], "cwd": str(work / "gone")}
    with open(os.devnull) as null:
        kind, _ = _ask_raw(_socket_of(env), _server._frame(b"q", json.dumps(request).encode()),
                           [null.fileno()] * 3)
    assert kind == b"a"
    _not_busy(env)
    assert _served(env) == 5

    # another environment finds no server (the command runs in its own process)
    other = _client({**env, "FLEXCONTACT_TEST_OTHER": "1"}, "run", "--list")
    assert other.returncode == 0 and "bouncing-ball" in other.stdout
    assert _served(env) == 5

    res = _client(env, "server", "stop")
    assert res.returncode == 0 and "stopping" in res.stdout
    sock = _socket_of(env)
    assert sock.parent == runtime / "flexcontact"
    deadline = time.monotonic() + 30
    while sock.exists() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not sock.exists()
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


class _NoCli:
    """The server's command line, for requests that never reach it."""


def _ask_raw(path, payload: bytes, fds=()):
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        sock.settimeout(10)
        sock.connect(str(path))
        if fds:
            socket.send_fds(sock, [payload], list(fds))
        else:
            sock.sendall(payload)
        return _server._recv(sock)


def test_the_listener_refuses_bad_requests_and_goes_on(tmp_path):
    from flexcontact import _drawing
    from flexcontact._server_process import _Server

    path = tmp_path / "s.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.bind(str(path))
    sock.listen(4)
    server = _Server(path, 60.0, _NoCli(), _drawing)
    threading.Thread(target=server.listen, args=(sock,), daemon=True).start()
    frame = _server._frame
    request = {"op": "run", "argv": ["run", "bouncing-ball"], "cwd": str(tmp_path)}
    try:
        with open(os.devnull) as null:
            fds = [null.fileno()] * 3
            for bad in (b"{not json", b"[1]", b'{"op": "format"}'):
                kind, text = _ask_raw(path, frame(b"q", bad))
                assert kind == b"e", (bad, kind, text)
            kind, text = _ask_raw(path, frame(b"q", json.dumps({**request, "cwd": "rel"})
                                               .encode()), fds)
            assert kind == b"e" and b"cwd must be an absolute path" in text
            kind, text = _ask_raw(path, frame(b"q", json.dumps(request).encode()))
            assert kind == b"e" and b"stdin, stdout and stderr" in text
            kind, text = _ask_raw(path, frame(b"q", json.dumps(
                {**request, "argv": ["sweep", "x"]}).encode()), fds)
            assert kind == b"e" and b"starting with 'run'" in text
            with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:  # gone at once
                s.connect(str(path))
            server.busy = True  # a command runs: the next one is told to run on its own
            assert _ask_raw(path, frame(b"q", json.dumps(request).encode()), fds)[0] == b"b"
            assert server.requests.empty()
            kind, text = _ask_raw(path, frame(b"q", b'{"op": "status"}'))
        assert kind == b"s" and json.loads(text)["busy"] is True
        assert os.stat(str(path)) and server.served == 0
    finally:
        sock.close()


def test_a_stale_socket_is_no_server(env, tmp_path):
    path = _socket_of(env)
    path.parent.mkdir(mode=0o700)
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.bind(str(path))  # a socket file that nobody listens on (a server killed -9)
    assert status(env) is None
    res = _client(env, "run", "bouncing-ball", "--out", str(tmp_path / "o"), "--set",
                  "t_final=0.1", "--no-progress")
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "o" / "summary.json").exists()


def test_an_interrupt_waits_for_the_end_of_an_import(tmp_path, monkeypatch):
    # A Ctrl-C that comes while a command imports a module is delivered once the import
    # has ended: an interrupted import would leave the module half-initialised in the
    # server (its next import fails). Real signals: the client's Ctrl-C is the watching
    # thread's ``interrupt``, started from the module's body, and a SIGINT raised in the
    # body itself is left for later by the handler.
    import builtins

    from flexcontact import _drawing, _server_process
    from flexcontact._server_process import _Server

    if threading.current_thread() is not threading.main_thread():
        pytest.skip("signal handlers are set in the main thread only")
    server = _Server(tmp_path / "s.sock", 60.0, _NoCli(), _drawing)
    monkeypatch.setattr(builtins, "_fc_interrupt", lambda: threading.Thread(
        target=server.interrupt, args=(0,), daemon=True).start(), raising=False)
    monkeypatch.syspath_prepend(str(tmp_path))
    previous = signal.signal(signal.SIGINT, server.on_sigint)
    try:
        for name, wait, patience in (("fc_slow_a", 0.3, 5.0), ("fc_slow_b", 1.0, 0.2)):
            (tmp_path / f"{name}.py").write_text(
                "import builtins, signal, time\n"
                "builtins._fc_interrupt()  # the client's Ctrl-C, now\n"
                "signal.raise_signal(signal.SIGINT)  # and one inside the import\n"
                f"time.sleep({wait})\n"
                "COMPLETE = True\n")
            monkeypatch.setattr(_server_process, "IMPORT_PATIENCE", patience)
            server.interruptible, server.stopping = True, False
            with pytest.raises(KeyboardInterrupt):
                __import__(name)
                time.sleep(5)  # interrupted here, after the import
            assert server.raised is not None
            if patience > wait:
                assert sys.modules[name].COMPLETE and not server.stopping
            else:  # waited too long: interrupted inside, and the server stops after it
                assert name not in sys.modules and server.stopping
            server.interruptible = False  # the command has ended: no more interrupts
            time.sleep(0.1)
        # an interrupt that the command did not act on (Python drops one raised in a
        # finalizer; here the command catches it) is sent again RESEND_AFTER s later
        server.interruptible, server.stopping, server.raised = True, False, None
        start = time.monotonic()
        with pytest.raises(KeyboardInterrupt):
            try:
                threading.Thread(target=server.interrupt, args=(0,), daemon=True).start()
                time.sleep(5)
            except KeyboardInterrupt:
                first = time.monotonic() - start
            time.sleep(5)
        again = time.monotonic() - start - first
        assert first < 0.5 and 0.9 * _server_process.RESEND_AFTER < again < 2.5
        server.interruptible = False
        time.sleep(0.1)
    finally:
        signal.signal(signal.SIGINT, previous)
        for name in ("fc_slow_a", "fc_slow_b"):
            sys.modules.pop(name, None)
