"""The figure worker: ``python -m flexcontact.plots._worker`` (see ``flexcontact._drawing``).

Reads one pickled request from stdin (``{"run": FinishedRun, "groups": [[(name,
path)], ...]}``),
draws each figure with ``RUN_FIGURES`` and writes it atomically, and writes a pickled
answer to stdout: ``{"done": [names], "errors": {name: traceback}}``. Exits quietly on
an empty input (the run ended without figures). Imports Matplotlib, not JAX.

Given two groups of figures (``flexcontact._drawing`` splits them where the machine has
a second core), the worker forks once its request has come (its Matplotlib already
imported, so the child starts at once) and each process draws one group.
"""

from __future__ import annotations

import os
import pickle
import sys
import threading

import matplotlib

from ._run import draw_jobs


def draw_forked(run, groups) -> dict:
    """``draw_jobs`` of the jobs of ``groups`` (a list of lists of jobs): the first group
    in this process and the second in a forked child, where there are two, ``os.fork``
    and no other thread in this process (the worker's case; a process with threads,
    JAX's, is not forked); else all here. The answers merged (the names drawn in the
    order of the groups' jobs)."""
    jobs = [job for group in groups for job in group]
    if len(groups) != 2 or not hasattr(os, "fork") or threading.active_count() > 1:
        return draw_jobs(run, jobs)
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: its half, its answer into the pipe, no cleanup of the parent's
        code = 1
        try:
            os.close(r)
            with os.fdopen(w, "wb") as out:
                out.write(pickle.dumps(draw_jobs(run, groups[1])))
            code = 0
        finally:
            os._exit(code)
    os.close(w)
    mine = draw_jobs(run, groups[0])
    with os.fdopen(r, "rb") as inp:
        data = inp.read()
    _, status = os.waitpid(pid, 0)
    try:
        theirs = pickle.loads(data)
    except Exception:  # noqa: BLE001 - the child died before answering
        theirs = {"done": [], "errors": {name: f"the drawing process exited with status "
                                               f"{status} before drawing it"
                                         for name, _ in groups[1]}}
    order = {name: k for k, (name, _) in enumerate(jobs)}
    return {"done": sorted(mine["done"] + theirs["done"], key=order.__getitem__),
            "errors": {**mine["errors"], **theirs["errors"]}}


def _rc_file() -> tuple:
    """The ``matplotlibrc`` that Matplotlib would read if imported here and now, with its
    modification time and size."""
    name = os.path.abspath(matplotlib.matplotlib_fname())  # (a folder's own is relative)
    try:
        st = os.stat(name)
    except OSError:
        return name, None
    return name, st.st_mtime_ns, st.st_size


#: The ``matplotlibrc`` read at the import (in the folder where the worker started).
_RC_AT_IMPORT = _rc_file()


def enter_folder(folder: str) -> None:
    """Draw in ``folder`` (the run's working folder), with the settings a worker started
    there would have: where the ``matplotlibrc`` that applies there (the folder's own,
    or the one Matplotlib finds otherwise) is not the file read at the import, or has
    changed since, the settings are read again from it (``matplotlib.rc_file``: the
    defaults, then the file)."""
    try:
        os.chdir(folder)
    except OSError:  # removed meanwhile: the figures' paths are absolute
        return
    rc = _rc_file()
    if rc != _RC_AT_IMPORT:
        matplotlib.rc_file(rc[0])


def main() -> None:
    """Serve one request from stdin. Anything printed while drawing goes to stderr, so
    that stdout holds the answer only."""
    answer = sys.stdout.buffer
    sys.stdout = sys.stderr
    data = sys.stdin.buffer.read()
    if not data:
        return
    request = pickle.loads(data)
    if request.get("cwd") is not None:
        enter_folder(request["cwd"])
    answer.write(pickle.dumps(draw_forked(request["run"], request["groups"])))
    answer.flush()


def serve() -> None:
    """``main``, then the end of the process without Python's teardown of Matplotlib's
    modules (0.1-0.2 s on a 2-core machine): the run's process reads the answer up to the
    end of this process's stdout, so that teardown was part of every run's wait. The
    figures are written and renamed by then; stderr is flushed first."""
    code = 0
    try:
        main()
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else int(exc.code is not None)
        if exc.code is not None and not isinstance(exc.code, int):
            print(exc.code, file=sys.stderr)  # as Python prints it
    except BaseException:  # noqa: BLE001 - printed as Python would, then the exit status
        import traceback

        traceback.print_exc()
        code = 1
    for stream in (sys.stderr, sys.__stderr__):
        try:
            stream.flush()
        except Exception:  # noqa: BLE001 - a closed pipe: nothing more can be written
            pass
    os._exit(code)


if __name__ == "__main__":
    serve()
