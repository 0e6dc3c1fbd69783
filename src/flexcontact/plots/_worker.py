"""The figure worker: ``python -m flexcontact.plots._worker`` (see ``flexcontact._drawing``).

Reads one pickled request from stdin (``{"run": FinishedRun, "jobs": [(name, path)]}``),
draws each figure with ``RUN_FIGURES`` and writes it atomically, and writes a pickled
answer to stdout: ``{"done": [names], "errors": {name: traceback}}``. Exits quietly on
an empty input (the run ended without figures). Imports Matplotlib, not JAX.
"""

from __future__ import annotations

import pickle
import sys

from ._run import draw_jobs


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
