"""The figure worker (``flexcontact._drawing``): a run's figures drawn in a process
without JAX, the same pixels as drawn in the run's own process, and its failures
reported with the figure's name and traceback."""

import os
import subprocess
import sys
import threading

import numpy as np
import pytest

import flexcontact as fc
from flexcontact import _drawing, plots
from flexcontact.plots._run import draw_jobs

PNG = b"\x89PNG\r\n\x1a\n"


def _modules_after(code: str) -> set:
    out = subprocess.run([sys.executable, "-c", code + "\nimport sys\n"
                          "print(' '.join(sorted(sys.modules)))"],
                         capture_output=True, text=True, check=True)
    return set(out.stdout.split())


def test_the_package_and_its_figures_import_without_jax():
    """``import flexcontact`` and ``flexcontact.plots`` (what the worker imports) load
    neither JAX nor Equinox; the command line's own import brings no Matplotlib."""
    for code in ("import flexcontact", "import flexcontact.plots",
                 "import flexcontact.plots._worker"):
        loaded = _modules_after(code)
        assert "jax" not in loaded and "equinox" not in loaded, code
    assert "matplotlib" not in _modules_after("import flexcontact.cli")


def test_float64_is_on_whichever_is_imported_first():
    """JAX imported after ``flexcontact`` (the variable) or before it (the flag)."""
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    for code in ("import flexcontact, jax.numpy as jnp",
                 "import jax.numpy as jnp, flexcontact"):
        out = subprocess.run([sys.executable, "-c", code + "; print(jnp.ones(1).dtype, "
                              "jnp.arange(3).dtype)"], capture_output=True, text=True,
                             check=True, env=env)
        assert out.stdout.split() == ["float64", "int64"], code


def test_every_run_figure_has_a_file_name_and_a_drawing():
    assert set(plots.RUN_FIGURES) == set(_drawing.FIGURE_FILES) == set(fc.workflow.FIGURES)


@pytest.fixture(scope="module")
def one_round():
    sc = fc.scenarios.load("paper-8.1", rounds=1)
    traj = fc.simulate(sc, progress=False)
    summary = fc.workflow.summarize(traj, sc)
    tip = fc.analysis.end_effector_path(traj, sc.system.model.rigid)
    return _drawing.FinishedRun.of(traj, summary, tip)


def test_the_worker_draws_the_pixels_of_an_in_process_drawing(one_round, tmp_path):
    """Each figure of the worker is the PNG that the same drawing writes in this process
    from the same run (``plots._run.draw_jobs``, as ``InProcessDrawer``; byte for byte:
    the same Matplotlib, the same data)."""
    worker = _drawing.FigureWorker()
    jobs = _drawing.jobs_of(list(_drawing.FIGURE_FILES), tmp_path / "worker")
    (tmp_path / "worker").mkdir()
    worker.draw(one_round, jobs)
    assert worker.wait() == list(_drawing.FIGURE_FILES)
    worker.close()
    for name, path in jobs:
        here = tmp_path / f"here-{name}.png"
        assert draw_jobs(one_round, [(name, here)]) == {"done": [name], "errors": {}}
        assert path.read_bytes()[:8] == PNG
        assert path.read_bytes() == here.read_bytes(), name
    assert sorted(p.name for p in (tmp_path / "worker").iterdir()) == sorted(
        _drawing.FIGURE_FILES.values())  # no temporary file left


def test_a_worker_started_elsewhere_draws_with_the_run_folders_settings(one_round, tmp_path,
                                                                       monkeypatch, capfd):
    # The resident server starts the next command's worker in its own folder: it draws in
    # the folder of the run that sends it work, with that folder's matplotlibrc (read
    # again: another file than at the worker's import), to relative paths there, and its
    # messages reach the stderr of the process that sent the run.
    elsewhere, run_dir = tmp_path / "server", tmp_path / "run"
    elsewhere.mkdir()
    run_dir.mkdir()
    (run_dir / "matplotlibrc").write_text("figure.facecolor: 00ff00\n")
    monkeypatch.chdir(elsewhere)
    _drawing.prestart_between_commands()
    worker = _drawing.take(1).workers[0]
    _drawing.discard_prestarted()  # a second one, where there are four cores
    assert isinstance(worker, _drawing.FigureWorker) and worker._proc.stderr is not None
    monkeypatch.chdir(run_dir)
    worker.draw(one_round, [("figure_4", "f4.png")])
    assert worker.wait() == ["figure_4"]
    worker.close()
    from PIL import Image

    with Image.open(run_dir / "f4.png") as im:
        assert im.convert("RGB").getpixel((0, 0)) == (0, 255, 0)
    r, w = os.pipe()
    os.write(w, b"a message of the worker\n")
    os.close(w)
    with os.fdopen(r, "rb") as pipe:
        _drawing._copy_to_stderr(pipe)
    assert "a message of the worker" in capfd.readouterr().err
    # where this process's stderr is gone (a closed pipe), the messages are read and
    # dropped: the worker never waits on a full pipe
    r, w = os.pipe()
    dead_r, dead_w = os.pipe()
    os.close(dead_r)
    saved_err = os.dup(2)
    try:
        os.dup2(dead_w, 2)
        writer = threading.Thread(target=lambda: (os.write(w, b"x" * 300_000), os.close(w)))
        writer.start()
        with os.fdopen(r, "rb") as pipe:
            _drawing._copy_to_stderr(pipe)
        writer.join(timeout=10)
        assert not writer.is_alive()
    finally:
        os.dup2(saved_err, 2)
        os.close(saved_err)
        os.close(dead_w)


def test_a_failing_figure_is_reported_by_name_and_the_others_are_drawn(one_round, tmp_path):
    broken = _drawing.FinishedRun(**{**one_round.__dict__, "tip": np.zeros((0,))})
    worker = _drawing.FigureWorker()
    worker.draw(broken, _drawing.jobs_of(["task", "figure_2"], tmp_path))
    with pytest.raises(RuntimeError, match=r"drawing failed for \['figure_2'\]") as info:
        worker.wait()
    assert "Traceback" in str(info.value)
    worker.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["task.png"]


def test_a_worker_that_dies_is_reported_and_an_unused_one_is_ended(one_round, tmp_path):
    worker = _drawing.FigureWorker()
    worker._proc.kill()
    worker.draw(one_round, _drawing.jobs_of(["task"], tmp_path))
    with pytest.raises(RuntimeError, match="figure worker exited with status -9"):
        worker.wait()
    worker.close()
    assert list(tmp_path.iterdir()) == []
    idle = _drawing.FigureWorker()
    # its own process group: a Ctrl-C in the terminal does not reach it
    assert os.getpgid(idle._proc.pid) != os.getpgid(0)
    idle.close()
    assert idle._proc.returncode is not None


def test_figures_are_split_by_their_drawing_time():
    jobs = [(name, name) for name in ("task", "figure_2", "figure_3", "figure_4")]
    assert _drawing.split(jobs, 2) == [[jobs[0], jobs[3]], [jobs[1], jobs[2]]]
    assert _drawing.split(jobs, 1) == [jobs]
    assert _drawing.split(jobs[:1], 2) == [jobs[:1]]


def test_a_pool_of_two_workers_draws_every_figure(one_round, tmp_path):
    pool = _drawing.FigurePool([_drawing.FigureWorker(), _drawing.FigureWorker()])
    jobs = _drawing.jobs_of(list(_drawing.FIGURE_FILES), tmp_path)
    pool.draw(one_round, jobs)
    assert sorted(pool.wait()) == sorted(_drawing.FIGURE_FILES)
    pool.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(_drawing.FIGURE_FILES.values())


def test_figures_drawn_in_process_where_asked_or_where_no_process_starts(one_round, tmp_path,
                                                                         monkeypatch):
    """``FLEXCONTACT_FIGURE_WORKER=0`` and a failed process start both give a drawer of this
    process (the latter with a warning); it writes the worker's files, byte for byte."""
    monkeypatch.setenv("FLEXCONTACT_FIGURE_WORKER", "0")
    here = _drawing.new_drawer()
    assert isinstance(here, _drawing.InProcessDrawer)
    jobs = _drawing.jobs_of(["task", "figure_4"], tmp_path / "here")
    (tmp_path / "here").mkdir()
    here.draw(one_round, jobs)
    assert here.wait() == ["task", "figure_4"]
    monkeypatch.delenv("FLEXCONTACT_FIGURE_WORKER")
    worker = _drawing.new_drawer()
    assert isinstance(worker, _drawing.FigureWorker)
    (tmp_path / "worker").mkdir()
    worker.draw(one_round, _drawing.jobs_of(["task", "figure_4"], tmp_path / "worker"))
    worker.wait()
    worker.close()
    for name in ("task.png", "figure4.png"):
        assert (tmp_path / "here" / name).read_bytes() == (tmp_path / "worker" / name).read_bytes()

    def no_process(*args, **kwargs):
        raise OSError("no such interpreter")

    monkeypatch.setattr(_drawing.subprocess, "Popen", no_process)
    with pytest.warns(RuntimeWarning, match="could not be started .no such interpreter."):
        assert isinstance(_drawing.new_drawer(), _drawing.InProcessDrawer)


def test_the_worker_module_runs_cleanly_and_exits_on_an_empty_input():
    """``python -m flexcontact.plots._worker`` with nothing to draw: exit 0, nothing on
    stdout or stderr (no warning of the module imported twice by its package)."""
    out = subprocess.run([sys.executable, "-m", "flexcontact.plots._worker"], input=b"",
                         capture_output=True, timeout=120)
    assert (out.returncode, out.stdout, out.stderr) == (0, b"", b"")


def test_a_worker_given_a_broken_request_exits_1_with_its_traceback():
    """The worker ends without Python's teardown (``_worker.serve``), but an error still
    gives status 1 and its traceback on stderr, and no answer on stdout (what
    ``FigureWorker.wait`` reports as a worker that died)."""
    out = subprocess.run([sys.executable, "-m", "flexcontact.plots._worker"],
                         input=b"not a pickle", capture_output=True, timeout=120)
    assert out.returncode == 1 and out.stdout == b""
    assert b"Traceback" in out.stderr and b"UnpicklingError" in out.stderr


_FORKED = r"""
import os, pickle, sys
from pathlib import Path
from flexcontact import _drawing
from flexcontact.plots import _run, _worker
run, out, dying = pickle.load(open(sys.argv[1], "rb"))
names = ["task", "figure_2", "figure_3", "figure_4"]
first = _worker.draw_forked(run, _drawing.split(_drawing.jobs_of(names, Path(out)), 2))
if dying:
    _run.RUN_FIGURES[dying] = lambda run: os._exit(3)
pair = _drawing.jobs_of(["figure_2", "figure_3"], Path(out) / "b")
second = _worker.draw_forked(run, _drawing.split(pair, 2))
print(repr((first, second, "jax" in sys.modules)))
"""


@pytest.mark.skipif(not hasattr(os, "fork"), reason="no os.fork")
def test_the_worker_splits_its_figures_with_a_forked_child(one_round, tmp_path):
    """``draw_forked`` (the worker's drawing of two groups, in a process without JAX, as
    the worker): every figure drawn; a child that dies has its figures reported as not
    drawn."""
    import ast
    import pickle
    import subprocess
    import sys

    groups = _drawing.split(_drawing.jobs_of(["figure_2", "figure_3"], tmp_path), 2)
    dying = groups[1][0][0]  # the child draws the second group
    (tmp_path / "b").mkdir()
    with open(tmp_path / "run.pkl", "wb") as f:
        pickle.dump((one_round, str(tmp_path), dying), f)
    res = subprocess.run([sys.executable, "-c", _FORKED, str(tmp_path / "run.pkl")],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    first, second, jax_loaded = ast.literal_eval(res.stdout.strip().splitlines()[-1])
    assert not jax_loaded
    names = ["task", "figure_2", "figure_3", "figure_4"]
    assert sorted(first["done"]) == sorted(names) and first["errors"] == {}
    assert sorted(p.name for p in tmp_path.glob("*.png")) == sorted(
        _drawing.FIGURE_FILES[n] for n in names)
    assert second["done"] == [groups[0][0][0]]
    assert "exited with status" in second["errors"][dying]
