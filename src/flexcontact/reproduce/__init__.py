"""Reproduction of the report's Section 8: studies, claims, tables and one HTML page.

``reproduce(out, only=None, quick=False)`` simulates the studies and writes
``out/figures/figNN.png``, ``out/tables/table{1,2,3}.csv``, ``out/claims.json``,
``out/data/<run>.h5`` and ``out/report.html``; ``redraw(out)`` rebuilds everything
but the data from ``out/data``.
"""

from ._claims import CLAIMS, Claim, ClaimResult, Measurement, NotRun, evaluate
from ._main import STUDIES, check_ids, redraw, reproduce
from ._perturbation import TorquePulse
from ._runs import CERTIFIED, RUNS, RunSpec, StudyRun, load_runs, simulate_run

__all__ = ["CERTIFIED", "CLAIMS", "RUNS", "STUDIES", "Claim", "ClaimResult", "Measurement",
           "NotRun", "RunSpec", "StudyRun", "TorquePulse", "check_ids", "evaluate", "load_runs",
           "redraw", "reproduce", "simulate_run"]
