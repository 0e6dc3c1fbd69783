"""The ``flexcontact`` console script (and ``python -m flexcontact``): a ``run`` goes to the
resident server of this environment where one runs (``flexcontact._server``), every
other command, and a ``run`` without a server, to ``flexcontact.cli`` in this process.
Imports neither JAX nor Typer before it knows which.

A command run here ends with ``exit_now``: Python's own end of a process that has
imported JAX takes 0.5-0.7 s (2-core machine) after the last file is written, tearing
down modules and JAX's CPU client one object at a time; the operating system frees
them at once. ``FLEXCONTACT_FAST_EXIT=0`` leaves the end to Python, as does a process
that a profiler, a debugger or a coverage tool watches."""

from __future__ import annotations

import atexit
import os
import sys
import threading

from ._server import run_in_server


def exit_status(code) -> int:
    """The exit status of ``sys.exit(code)``: 0 for None, an integer as it is (masked to
    8 bits by the system), 1 for anything else (which is printed on stderr first, as
    Python does)."""
    if code is None:
        return 0
    if isinstance(code, int):
        return int(code)
    try:
        print(code, file=sys.stderr)
    except Exception:  # noqa: BLE001  (a closed stderr: the status still counts)
        pass
    return 1


def exit_now(code) -> None:
    """End the process with ``exit_status(code)`` after what of Python's own end has an
    effect outside the process for flexcontact's commands: the threads that are not
    daemons are waited for (``threading._shutdown``: the pools of ``concurrent.futures``
    finish their work, e.g. a cache entry being written), the ``atexit`` functions run
    (figure workers closed, temporary folders removed), the standard streams are flushed
    (status 120 where that fails, as in Python); then ``os._exit``, without tearing down
    the interpreter's objects.

    Skipped with the teardown: the finalizers of objects still alive and the C library's
    exit handlers (HDF5's closes files still open; flexcontact writes every file in a
    ``with`` block, atomically). Code that relies on them runs with
    ``FLEXCONTACT_FAST_EXIT=0``."""
    status = exit_status(code)
    if os.environ.get("FLEXCONTACT_FAST_EXIT", "1") == "0" or _observed():
        sys.exit(status)
    shutdown = getattr(threading, "_shutdown", None)
    if shutdown is None:  # another Python: its own end
        sys.exit(status)
    shutdown()
    atexit._run_exitfuncs()
    for stream in {id(s): s for s in (sys.stdout, sys.stderr, sys.__stdout__,
                                      sys.__stderr__) if s is not None}.values():
        try:
            stream.flush()
        except Exception:  # noqa: BLE001  (a closed pipe: nothing more can be written)
            status = 120
    os._exit(status & 0xFF)


def _observed() -> bool:
    """Whether a profiler, a debugger or a coverage tool watches this process (they write
    what they gathered at Python's own end: ``python -m cProfile -m flexcontact ...``)."""
    if sys.getprofile() is not None or sys.gettrace() is not None:
        return True
    monitoring = getattr(sys, "monitoring", None)
    if monitoring is None:
        return False
    return any(monitoring.get_tool(tool) is not None for tool in range(6))


def main() -> None:
    """Run ``flexcontact`` with ``sys.argv``."""
    argv = sys.argv[1:]
    if argv[:1] == ["run"]:
        code = run_in_server(argv)
        if code is not None:
            sys.exit(code)
    from .cli import main as cli_main  # JAX and Typer: only where the command runs here

    try:
        cli_main()
        code = 0
    except SystemExit as exc:
        code = exc.code
    exit_now(code)
