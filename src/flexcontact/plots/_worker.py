"""The figure worker: ``python -m flexcontact.plots._worker`` (see ``flexcontact._drawing``).

Reads one pickled request from stdin (``{"run": FinishedRun, "jobs": [(name, path)]}``),
draws each figure with ``RUN_FIGURES`` and writes it atomically, and writes a pickled
answer to stdout: ``{"done": [names], "errors": {name: traceback}}``. Exits quietly on
an empty input (the run ended without figures). Imports Matplotlib, not JAX.
"""

from __future__ import annotations

import pickle
import sys
import traceback

from ._common import save_figure
from ._run import RUN_FIGURES


def draw_jobs(run, jobs) -> dict:
    """Draw and write each ``(name, path)`` of ``jobs`` from ``run`` (a
    ``flexcontact._drawing.FinishedRun``): ``{"done": [names], "errors": {name:
    traceback}}``, every figure tried."""
    done, errors = [], {}
    for name, path in jobs:
        try:
            save_figure(RUN_FIGURES[name](run), path)
            done.append(name)
        except Exception:  # noqa: BLE001 - reported to the caller with its traceback
            errors[name] = traceback.format_exc()
    return {"done": done, "errors": errors}


def main() -> None:
    """Serve one request from stdin. Anything printed while drawing goes to stderr, so
    that stdout holds the answer only."""
    answer = sys.stdout.buffer
    sys.stdout = sys.stderr
    data = sys.stdin.buffer.read()
    if not data:
        return
    request = pickle.loads(data)
    answer.write(pickle.dumps(draw_jobs(request["run"], request["jobs"])))
    answer.flush()


if __name__ == "__main__":
    main()
