"""A run's figures, drawn in a worker process while the run's files are written.

Matplotlib costs about a second per run: its import and the drawing of four figures of
60,000 points. ``run_scenario`` hands the finished run to worker processes
(``python -m flexcontact.plots._worker``, which imports Matplotlib but not JAX; two on
four cores or more, the figures split between them) and writes the trajectory and the
summary meanwhile; the workers are started before the simulation, so that their import
overlaps it (``flexcontact run`` starts them before it loads the scenario: ``prestart``).
A worker gets the run as plain NumPy arrays and dicts (``RunData``, ``FinishedRun``),
draws each of its figures (``flexcontact.plots.RUN_FIGURES``), writes it atomically,
and answers with what it wrote and the traceback of any figure that failed. With
several figures and a second core a worker forks once the run has come, and the two
processes draw half of the figures each (``flexcontact.plots._worker.draw_forked``).

This module imports neither JAX nor Matplotlib: both processes use it.
"""

from __future__ import annotations

import atexit
import dataclasses
import os
import pickle
import signal
import subprocess
import sys
import threading
import warnings
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["FIGURE_FILES", "WORKERS", "FigurePool", "FigureWorker", "FinishedRun",
           "InProcessDrawer", "RunData", "discard_prestarted", "jobs_of", "new_drawer",
           "prestart", "prestart_between_commands", "split", "take"]

FIGURE_FILES: dict[str, str] = {"task": "task.png", "figure_2": "figure2.png",
                                "figure_3": "figure3.png", "figure_4": "figure4.png"}
"""The figures a run can draw, name -> file name: ``task`` (task coordinates, V and
contact forces against time, any closed loop) and the report's Figures 2-4 (the
two-constraint circle of Section 8.1). Their drawing functions are
``flexcontact.plots.RUN_FIGURES``."""

_TRAJ_FIELDS = ("t", "u", "impulses")


@dataclasses.dataclass
class RunData:
    """What the run figures read of a ``Trajectory``: its times, motor inputs, impulses,
    controller records (NumPy arrays), step, saving stride and run context."""

    t: np.ndarray
    u: np.ndarray
    impulses: np.ndarray
    records: dict
    h: float
    save_every: int
    meta: dict

    @classmethod
    def of(cls, traj) -> RunData:
        """The figure data of a (single, not batched) ``Trajectory``."""
        fields = {name: np.asarray(getattr(traj, name)) for name in _TRAJ_FIELDS}
        records = {k: np.asarray(v) for k, v in traj.records.items()}
        return cls(**fields, records=records, h=float(traj.h),
                   save_every=int(traj.save_every), meta=dict(traj.meta))


@dataclasses.dataclass
class FinishedRun:
    """A finished run as the ``plots.figure_*_of`` functions read it: the trajectory's
    data, the summary, the times, the task's period, the transitions of the summary and
    the end effector's path (``analysis.end_effector_path``, an (N, 2) array)."""

    traj: RunData
    summary: dict
    t: np.ndarray
    period: float | None
    transitions: list
    tip: np.ndarray | None
    note: str | None = None

    @classmethod
    def of(cls, traj, summary: dict, tip) -> FinishedRun:
        """From a ``Trajectory``, its summary and its tip path (or None)."""
        data = RunData.of(traj)
        return cls(data, summary, data.t, data.meta.get("period"),
                   summary.get("transitions", []), None if tip is None else np.asarray(tip))


def _result(result: dict) -> list[str]:
    """The names drawn, from a worker's answer; RuntimeError naming those that failed."""
    if result["errors"]:
        failed = "\n".join(f"figure {name!r}:\n{tb}" for name, tb in result["errors"].items())
        raise RuntimeError(f"drawing failed for {sorted(result['errors'])}:\n{failed}")
    return result["done"]


class InProcessDrawer:
    """A ``FigureWorker`` that draws in this process, in ``wait`` (where no process can be
    started, or with ``FLEXCONTACT_FIGURE_WORKER=0``: figures under a debugger)."""

    def __init__(self):
        self._request = None

    def draw(self, run: FinishedRun, jobs: list[tuple[str, Path]]) -> None:
        """Keep the run and the figures for ``wait``."""
        self._request = (run, list(jobs))

    def wait(self) -> list[str]:
        """Draw them now; as ``FigureWorker.wait``."""
        from .plots import draw_jobs  # Matplotlib, only where it is used here

        if self._request is None:
            raise RuntimeError("nothing was sent to draw")
        return _result(draw_jobs(*self._request))

    def close(self) -> None:
        """Nothing to end."""


def new_drawer():
    """A ``FigureWorker``; an ``InProcessDrawer`` where ``FLEXCONTACT_FIGURE_WORKER=0`` or
    where no process can be started (a ``RuntimeWarning`` says so)."""
    if os.environ.get("FLEXCONTACT_FIGURE_WORKER", "1") == "0":
        return InProcessDrawer()
    try:
        return FigureWorker()
    except OSError as exc:
        warnings.warn(f"the figure worker process could not be started ({exc}); the "
                      f"figures are drawn in this process", RuntimeWarning, stacklevel=2)
        return InProcessDrawer()


class FigureWorker:
    """A process that draws a run's figures: ``draw`` sends it the run and returns at
    once, ``wait`` returns when the figures are written (or raises with the traceback of
    those that failed). A worker draws one run; ``close`` ends one that was not used."""

    def __init__(self, relay: bool = False):
        package_root = str(Path(__file__).resolve().parent.parent)
        path = os.environ.get("PYTHONPATH")
        env = {**os.environ,
               "PYTHONPATH": package_root if not path else package_root + os.pathsep + path}
        # its own session: a Ctrl-C in the terminal reaches the run's process only, which
        # ends the worker (close) instead of both printing a traceback
        # -P: the caller's working folder (where the worker draws, for its matplotlibrc) is
        # not put on the worker's import path, so a matplotlib.py or numpy.py there is
        # never imported
        self._proc = subprocess.Popen([sys.executable, "-P", "-m", "flexcontact.plots._worker"],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env,
                                      stderr=subprocess.PIPE if relay else None,
                                      start_new_session=True)
        self.relay = relay  # its stderr copied to this process's by draw (see there)
        self._sender: threading.Thread | None = None
        self._relay: threading.Thread | None = None
        self._jobs: list[tuple[str, str]] = []
        atexit.register(self.close)

    def draw(self, run: FinishedRun, jobs: list[tuple[str, Path]]) -> None:
        """Send the run and the figures to draw, ``[(name, path)]``, and this process's
        working folder (the worker draws there: its ``matplotlibrc``); return at once (a
        thread feeds the pipe while the worker may still be importing Matplotlib)."""
        if self._sender is not None:
            raise RuntimeError("a FigureWorker draws one run; start another")
        self._jobs = [(name, os.path.abspath(path)) for name, path in jobs]
        # two groups where there is a core for each: the worker forks to draw them at once
        groups = split(self._jobs, 2) if _cores() > 1 else [self._jobs]
        try:
            cwd = os.getcwd()
        except OSError:  # a folder removed meanwhile: the paths are absolute
            cwd = None
        payload = pickle.dumps({"run": run, "groups": groups, "cwd": cwd}, protocol=5)
        if self.relay:  # its messages to this process's stderr, now
            self._relay = threading.Thread(target=_copy_to_stderr, args=(self._proc.stderr,),
                                           daemon=True)
            self._relay.start()
        self._sender = threading.Thread(target=self._send, args=(payload,), daemon=True)
        self._sender.start()

    def _send(self, payload: bytes) -> None:
        try:
            self._proc.stdin.write(payload)
            self._proc.stdin.close()
        except (BrokenPipeError, OSError):
            pass  # the worker died; wait() says how

    def wait(self) -> list[str]:
        """Wait for the figures; the names drawn. Raises RuntimeError naming every figure
        that failed, with its traceback, or the worker's exit status if it died."""
        if self._sender is None:
            raise RuntimeError("nothing was sent to draw")
        self._sender.join()
        answer = self._proc.stdout.read()
        code = self._proc.wait()
        self._end_relay()
        atexit.unregister(self.close)
        try:
            result = pickle.loads(answer)
        except Exception:  # noqa: BLE001 - no answer at all: the process died
            raise RuntimeError(f"the figure worker exited with status {code} before "
                               f"drawing {[name for name, _ in self._jobs]} (its error "
                               f"output is above)") from None
        order = {name: k for k, (name, _) in enumerate(self._jobs)}  # as they were given
        return sorted(_result(result), key=order.__getitem__)

    def close(self) -> None:
        """End the worker if it still runs (a figure it had not renamed into place is not
        written: the files are atomic)."""
        atexit.unregister(self.close)
        if self.alive():
            # its process group (its own session): the process it forked to draw half of
            # the figures too
            try:
                os.killpg(self._proc.pid, signal.SIGKILL)
            except OSError:
                self._proc.kill()
            self._proc.wait()
        if not self._end_relay():
            return  # (its stderr is left open while a thread still reads it)
        for pipe in (self._proc.stdin, self._proc.stdout, self._proc.stderr):
            if pipe is not None and not pipe.closed:
                try:
                    pipe.close()
                except OSError:
                    pass

    def alive(self) -> bool:
        """Whether the worker's process still runs."""
        return self._proc.poll() is None

    def _end_relay(self) -> bool:
        """Wait for the last of the worker's messages (its stderr ends with it and the
        process it forked); whether the copying thread has ended."""
        if self._relay is not None:
            self._relay.join(timeout=10)
            if self._relay.is_alive():
                return False
            self._relay = None
        return True


def _copy_to_stderr(pipe) -> None:
    """Copy a worker's stderr to this process's file descriptor 2 until it ends; where
    fd 2 cannot be written (a closed pipe, a terminal gone), the rest is read and
    dropped, so that the worker never blocks on a full pipe."""
    fd, out = pipe.fileno(), True
    while True:
        try:
            chunk = os.read(fd, 65536)
        except OSError:
            return
        if not chunk:
            return
        while out and chunk:
            try:
                chunk = chunk[os.write(2, chunk):]
            except OSError:
                out = False


def _cores() -> int:
    """The cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not on Linux
        return os.cpu_count() or 1


WORKERS = 2 if (os.cpu_count() or 1) >= 4 else 1
"""Worker processes per run: two where there are four cores or more (a run's figures are
split between them, see ``split``), else one, so that the run's own process and each
worker have a core. On a 2-core machine, alternating runs of ``flexcontact run
paper-8.1``: 5.9 s with one worker against 6.1 s with two (medians of 6; the second
worker's import of Matplotlib takes the core that the run and the first worker use)."""

_COST = {"task": 2.0}  # the task figure's three panels of every saved point cost about 2x


def split(jobs: list, n: int) -> list[list]:
    """``jobs`` in ``n`` groups of about equal drawing time (largest first, each to the
    least loaded group); empty groups dropped."""
    groups: list[list] = [[] for _ in range(n)]
    load = [0.0] * n
    for job in sorted(jobs, key=lambda job: -_COST.get(job[0], 1.0)):
        k = load.index(min(load))
        groups[k].append(job)
        load[k] += _COST.get(job[0], 1.0)
    return [g for g in groups if g]


class FigurePool:
    """The workers that draw one run's figures (``take``), with a ``FigureWorker``'s
    ``draw`` / ``wait`` / ``close``: the figures are split between them."""

    def __init__(self, workers: list):
        self.workers = workers
        self._used: list[FigureWorker] = []

    def draw(self, run: FinishedRun, jobs: list[tuple[str, Path]]) -> None:
        """Send the run to the workers, each its share of ``jobs``; return at once."""
        groups = split(list(jobs), len(self.workers))
        self._used = self.workers[:len(groups)]
        for worker, group in zip(self._used, groups, strict=True):
            worker.draw(run, group)

    def wait(self) -> list[str]:
        """Wait for every worker; the names drawn (RuntimeError as ``FigureWorker.wait``,
        after all have finished)."""
        done, errors = [], []
        for worker in self._used:
            try:
                done += worker.wait()
            except RuntimeError as exc:
                errors.append(str(exc))
        if errors:
            raise RuntimeError("\n".join(errors))
        return done

    def close(self) -> None:
        """End every worker (``FigureWorker.close``)."""
        for worker in self.workers:
            worker.close()


_PRESTARTED: list[FigureWorker] = []


def prestart() -> None:
    """Start the workers of the next ``take`` now (``flexcontact run`` does this first)."""
    while len(_PRESTARTED) < WORKERS:
        _PRESTARTED.append(new_drawer())


def prestart_between_commands() -> None:
    """Start the next command's workers now, in this process's folder and environment
    (the resident server does this after each command, so that the next one finds
    Matplotlib imported): their messages go to the stderr of the command that draws
    with them (copied by a thread), and each draws in that command's folder, reading its
    ``matplotlibrc`` where the file that applies there is another one than at its start
    (``flexcontact.plots._worker``)."""
    if os.environ.get("FLEXCONTACT_FIGURE_WORKER", "1") == "0":
        return
    while len(_PRESTARTED) < WORKERS:
        try:
            _PRESTARTED.append(FigureWorker(relay=True))
        except OSError:
            return  # the command starts its own (and says why it cannot)


def discard_prestarted(keep_between_commands: bool = False) -> None:
    """End the workers ``prestart`` started that no ``take`` used (a command that failed
    before its figures, or drew none). The resident server does this after each command
    with ``keep_between_commands``: a worker of ``prestart_between_commands`` stays for
    the next command."""
    kept = [w for w in _PRESTARTED if keep_between_commands and getattr(w, "relay", False)]
    for worker in _PRESTARTED:
        if worker not in kept:
            worker.close()
    _PRESTARTED[:] = kept


def take(n_figures: int) -> FigurePool:
    """Workers for ``n_figures`` figures (at most ``WORKERS``): those ``prestart`` started,
    else new ones."""
    n = max(1, min(n_figures, WORKERS))
    for worker in list(_PRESTARTED):  # one that died meanwhile (killed while idle)
        if isinstance(worker, FigureWorker) and not worker.alive():
            _PRESTARTED.remove(worker)
            worker.close()
    workers = [_PRESTARTED.pop() for _ in range(min(n, len(_PRESTARTED)))]
    return FigurePool(workers + [new_drawer() for _ in range(n - len(workers))])


def jobs_of(names, out: Path) -> list[tuple[str, Any]]:
    """``[(name, OUT/file name)]`` of figure names (``FIGURE_FILES``)."""
    return [(name, out / FIGURE_FILES[name]) for name in names]
