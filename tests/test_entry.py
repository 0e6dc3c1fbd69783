"""The console script's end of process (``flexcontact._entry.exit_now``): what Python's
own end would do outside the process still happens (threads finished, atexit functions
run, output flushed, the exit status), checked in real subprocesses against Python's own
end (``FLEXCONTACT_FAST_EXIT=0``)."""

import json
import os
import subprocess
import sys
import textwrap

import h5py
import pytest

_SCRIPT = textwrap.dedent("""
    import atexit, sys, threading, time
    from concurrent.futures import ThreadPoolExecutor
    from pathlib import Path
    from flexcontact._entry import exit_now

    out = Path(sys.argv[1])
    def late(name, delay):
        time.sleep(delay)
        (out / name).write_text("done")
    threading.Thread(target=late, args=("thread", 0.3)).start()
    pool = ThreadPoolExecutor(max_workers=1)
    pool.submit(late, "pool", 0.4)  # in flight when the command ends
    atexit.register(lambda: (out / "atexit").write_text("ran"))
    sys.stdout.write("no newline yet")  # a pipe: block-buffered
    sys.stderr.write("err")
    exit_now(eval(sys.argv[2]))
""")


def _script(tmp_path, code, fast):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}  # stdout buffered
    env["FLEXCONTACT_FAST_EXIT"] = "1" if fast else "0"
    return subprocess.run([sys.executable, "-c", _SCRIPT, str(tmp_path), code],
                          capture_output=True, text=True, timeout=60, env=env)


@pytest.mark.parametrize("code, status", [("None", 0), ("0", 0), ("3", 3), ("-1", 255),
                                          ("True", 1), ("'went wrong'", 1)])
def test_exit_now_does_what_pythons_end_does(tmp_path, code, status):
    for fast in (True, False):
        folder = tmp_path / str(fast)
        folder.mkdir()
        res = _script(folder, code, fast)
        assert res.returncode == status, (fast, res.stderr)
        assert res.stdout == "no newline yet"
        assert res.stderr.startswith("err")
        if code.startswith("'"):
            assert "went wrong" in res.stderr
        for name, text in (("thread", "done"), ("pool", "done"), ("atexit", "ran")):
            assert (folder / name).read_text() == text, (fast, name)


def _console(args, cwd, fast):
    env = {**os.environ, "FLEXCONTACT_SERVER": "0", "FLEXCONTACT_FAST_EXIT": "1" if fast
           else "0"}
    return subprocess.run([sys.executable, "-m", "flexcontact", *args], capture_output=True,
                          text=True, timeout=600, cwd=cwd, env=env)


def test_console_script_same_files_output_and_status_as_pythons_end(tmp_path):
    runs = {}
    for fast in (True, False):
        out = tmp_path / f"ball-{fast}"
        res = _console(["run", "bouncing-ball", "--out", str(out), "--set", "t_final=0.5",
                        "--no-progress"], tmp_path, fast)
        assert res.returncode == 0, res.stderr
        summary = json.loads((out / "summary.json").read_text())
        with h5py.File(out / "trajectory.h5") as f:
            q = f["q"][()]
        lines = [line for line in res.stdout.replace(f"ball-{fast}", "ball").splitlines()
                 if not line.startswith("simulated through")]  # (its wall time)
        runs[fast] = (lines, summary["impacts"], q)
    assert runs[True][0] == runs[False][0]
    assert runs[True][1] == runs[False][1]
    assert (runs[True][2] == runs[False][2]).all()
    for fast in (True, False):  # a usage error: Typer's status and message
        res = _console(["run", "no-such-thing", "--out", str(tmp_path / "x")], tmp_path, fast)
        assert res.returncode == 2 and "unknown scenario" in res.stderr, (fast, res.stderr)


def test_a_profiled_command_ends_as_python_does(tmp_path):
    """cProfile writes its statistics at Python's own end: a watched process keeps it."""
    env = {**os.environ, "FLEXCONTACT_SERVER": "0"}
    prof = tmp_path / "run.prof"
    res = subprocess.run([sys.executable, "-m", "cProfile", "-o", str(prof), "-m",
                          "flexcontact", "run", "--list"], capture_output=True, text=True,
                         timeout=300, env=env, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert "paper-8.1" in res.stdout
    assert prof.exists() and prof.stat().st_size > 0


_CLOSED_PIPE = textwrap.dedent("""
    import sys, time
    from flexcontact._entry import exit_now
    sys.stdout.write("x" * 100)  # kept in the buffer: written by the flush at the end
    time.sleep(0.5)  # the reader has closed its end by then
    exit_now(0)
""")


def test_a_failed_flush_gives_status_120_as_pythons_end(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    statuses = {}
    for fast in ("1", "0"):
        proc = subprocess.Popen([sys.executable, "-c", _CLOSED_PIPE], stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL,
                                env={**env, "FLEXCONTACT_FAST_EXIT": fast})
        proc.stdout.close()  # nobody reads: the flush at the end fails
        statuses[fast] = proc.wait(timeout=120)
    assert statuses == {"1": 120, "0": 120}
