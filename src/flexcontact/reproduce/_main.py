"""``flexcontact reproduce``: run the studies of Section 8, write figures, tables, claims,
data and one HTML page."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from .. import __version__, io
from .._checks import ConfigError
from ..plots import save_figure
from ._claims import evaluate
from ._figures import FIGURES
from ._html import write_html
from ._runs import RUNS, load_runs, simulate_run
from ._tables import table1, table2, table3, table_certified, write_csv


@dataclasses.dataclass(frozen=True)
class Study:
    id: str
    title: str
    runs: tuple
    figures: tuple
    tables: tuple
    report_claim: str


STUDIES: dict[str, Study] = {s.id: s for s in [
    Study("8.1", "Simulation results", ("base", "corner-aim", "base-certified",
                                        "base-certified-h2"), (1, 2, 3, 4), (),
          "The flexible arm tracks the circle through floor, corner and wall over 6 rounds of "
          "10 s (K = 2000, gamma1 = 10, gamma2 = 1, nu = 10, nu1 = 0.1); V over a round and the "
          "control of theta_1 (Figures 1-4)."),
    Study("8.2", "The asymptotic dissipation of impacts", ("perturbed", "base"), (5, 6), (1,),
          "V(tau_0^k) approaches 0 as k grows (Table 1); a perturbation of the velocities during "
          "the free motion of round 5 makes V jump, then V decreases again and tracking is "
          "assured (Figure 5); the control magnitude decreases from one round to the next "
          "(Figure 6). Our perturbation: a motor-torque pulse of (1, 1) N m for 50 ms, 1 s into "
          "round 5 (free motion), i.e. a kick of about 0.5 rad/s on the motor velocities."),
    Study("8.3", "The importance of the impacting transition",
          ("tangential", "tangential-certified", "tangential-certified-h2"), (7, 8), (),
          "Single constraint y >= 0, circle centre (0.4, 0) radius 0.3, X(0) = (0.9, -1.5), "
          "nu = 0 (tangential approach): no impact within 30 s, V decreases towards 0, the task "
          "is blocked in the transition phase (Figures 7, 8)."),
    Study("8.4", "Compensation of flexibilities",
          ("rigid-K5000", "rigid-K200", "flex-K200", "flex-K1000", "base", "flex-K200-certified",
           "flex-K200-certified-h2", "flex-K1000-certified", "flex-K1000-certified-h2"),
          (9, 10, 11, 12, 13), (2,),
          "The rigid controller behaves well for K = 5000 (Figure 9) but deteriorates completely "
          "for K = 200 (Figures 10, 11), where this controller still tracks (Figures 12, 13); "
          "higher flexibility gives more violent impacts and longer transitions (Table 2)."),
    Study("8.5", "Restitution coefficient in (0, 1)",
          ("e0.5", "e0.7", "e0.9", "e0.9-P20", "e0.9-g2", "e0.9-g3", "e0.9-g4", "e0.5-certified",
           "e0.5-certified-h2"),
          (14, 15, 16, 17, 18, 19), (3,),
          "The controller works for e in (0, 1): e = 0.9 is well tracked from round 2 "
          "(Figure 15); a period of 20 s (Figure 16) or a larger gamma2 (Figures 17, 18) improve "
          "the first round, at the price of a larger control; impacts in I_1, I_2 and the first "
          "bounce grow with e (Table 3); V has several positive jumps in a transition but is "
          "almost decreasing (Figure 19)."),
]}
"""The studies of Section 8, id -> ``Study``: ``"8.1"`` to ``"8.5"`` (the report's
subsections), each with its title, the ids of its runs (``RUNS``), the numbers of its
figures and tables, and the report's claim in words."""

TABLES = {1: table1, 2: table2, 3: table3}


def check_ids(only) -> list[str]:
    """The study ids to run, in the order of ``STUDIES``.

    Args:
        only: study ids (``"8.1"`` ... ``"8.5"``), or None / empty for all of them.

    Returns:
        The ids of ``only`` that are studies, in ``STUDIES`` order.

    Raises:
        ConfigError: an id that is not a study (the message lists the available ones).
    """
    if not only:
        return list(STUDIES)
    bad = [i for i in only if i not in STUDIES]
    if bad:
        raise ConfigError(f"unknown study id(s) {', '.join(map(repr, bad))}; available: "
                          f"{', '.join(STUDIES)}")
    return [i for i in STUDIES if i in only]


def _run_order(ids):
    """Runs of the studies, grouped so that runs sharing a compiled program are adjacent."""
    need = []
    for sid in ids:
        for rid in STUDIES[sid].runs:
            if rid not in need:
                need.append(rid)
    return sorted(need, key=lambda rid: list(RUNS).index(rid))


def reproduce(out, only=None, quick=False, progress=True, console=None) -> dict:
    """Simulate the studies ``only`` (all if None) and write everything under ``out``."""
    ids = check_ids(only)
    out = Path(out)
    order = _run_order(ids)
    owner = {}
    for sid in ids:
        for rid in STUDIES[sid].runs:
            owner.setdefault(rid, sid)
    weights = {rid: RUNS[rid].t_final(quick) for rid in order}
    t_start = time.perf_counter()
    runs = {}
    bar = _Progress(progress, ids, owner, weights)
    try:
        for rid in order:
            bar.start(rid)
            run = simulate_run(RUNS[rid], quick, out / "data")
            runs[rid] = run
            bar.done(rid)
    finally:
        bar.close()
    sim_wall = time.perf_counter() - t_start
    manifest = write_outputs(out, runs, ids, quick=quick, simulation_wall_s=sim_wall)
    manifest["wall_time_s"] = time.perf_counter() - t_start
    io.write_json(out / "manifest.json", manifest)
    return manifest


def redraw(out, only=None) -> dict:
    """Redraw figures, tables, claims and the HTML page from ``out/data`` (no simulation)."""
    out = Path(out)
    data = out / "data"
    if not data.is_dir():
        raise ConfigError(f"{out} has no data/ folder: nothing to redraw (run flexcontact "
                          f"reproduce --out {out} first)")
    runs = load_runs(data)
    if not runs:
        raise ConfigError(f"{data} holds no trajectory of a reproduction (*.h5 with a run "
                          "configuration)")
    ids = check_ids(only) if only else [sid for sid, s in STUDIES.items()
                                        if any(r in runs for r in s.runs)]
    quick = any(r.quick for r in runs.values())
    t0 = time.perf_counter()
    manifest = write_outputs(out, runs, ids, quick=quick, simulation_wall_s=None)
    manifest["redraw_wall_s"] = time.perf_counter() - t0
    io.write_json(out / "manifest.json", manifest)
    return manifest


def write_outputs(out: Path, runs: dict, ids, quick: bool, simulation_wall_s) -> dict:
    figures, tables = {}, {}
    for sid in ids:
        st = STUDIES[sid]
        for num in st.figures:
            fig = FIGURES[num]
            if not all(r in runs for r in fig.runs):
                continue
            path = out / "figures" / f"fig{num:02d}.png"
            save_figure(fig.draw(*(runs[r] for r in fig.runs)), path)
            figures[num] = path
        for num in st.tables:
            tab = TABLES[num](runs)
            if tab is None:
                continue
            write_csv(tab, out / "tables" / f"table{num}.csv")
            tables[num] = tab
    certified = table_certified(runs)
    if certified is not None:
        write_csv(certified, out / "tables" / "certified.csv")
    claims = evaluate(runs, set(ids))
    io.write_json(out / "claims.json", claims)
    manifest = {"flexcontact_version": __version__, "quick": quick, "studies": ids,
                "runs": {rid: {"status": r.status, "t_final": r.config["t_final"],
                               "wall_time_s": r.config.get("wall_time_s"),
                               "quick": r.quick} for rid, r in runs.items()},
                "simulation_wall_s": simulation_wall_s,
                "figures": sorted(figures), "tables": sorted(tables),
                "certified_table": certified is not None,
                "verdicts": {v: sum(1 for c in claims if c["verdict"] == v)
                             for v in ("reproduced", "differs", "not-run")}}
    write_html(out / "report.html", ids, STUDIES, FIGURES, figures, tables, claims, runs,
               manifest, certified)
    return manifest


class _Progress:
    """One bar per study and one for all (in simulated seconds)."""

    def __init__(self, enabled, ids, owner, weights):
        self.enabled = enabled
        self.owner, self.weights = owner, weights
        if not enabled:
            return
        self.p = Progress(TextColumn("{task.description:<28}"), BarColumn(),
                          TextColumn("{task.completed:>6.0f}/{task.total:.0f} s simulated"),
                          TextColumn("{task.fields[now]}"), TimeElapsedColumn())
        self.p.start()
        total = sum(weights.values())
        self.all = self.p.add_task("all studies", total=total, now="")
        self.tasks = {}
        for sid in ids:
            w = sum(weights[r] for r, s in owner.items() if s == sid and r in weights)
            self.tasks[sid] = self.p.add_task(f"Section {sid}", total=max(w, 1e-9), now="")

    def start(self, rid):
        if self.enabled:
            self.p.update(self.tasks[self.owner[rid]], now=f"running {rid}")

    def done(self, rid):
        if self.enabled:
            w = self.weights[rid]
            self.p.advance(self.tasks[self.owner[rid]], w)
            self.p.update(self.tasks[self.owner[rid]], now="")
            self.p.advance(self.all, w)

    def close(self):
        if self.enabled:
            self.p.stop()
