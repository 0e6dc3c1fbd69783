"""The simulations behind the studies of Section 8: specs, running, saving, loading."""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from pathlib import Path

import numpy as np

from .. import __version__, analysis, io, scenarios
from ..workflow import run_scenario
from ._claims import REPORT_PERTURBED_ROUND
from ._perturbation import TorquePulse

#: Saved points per compiled chunk: every run uses the same chunk so that runs with the
#: same controller structure share one compiled program (parameters are traced).
CHUNK = 1000


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One simulation: a scenario with overrides, its length (full / quick), a perturbation."""

    id: str
    """The run's id: its key in ``RUNS`` and its file ``data/<id>.h5``."""
    label: str
    """What it simulates, for figures and tables."""
    scenario: str
    """The scenario it loads (``flexcontact.scenarios.names()``)."""
    params: dict
    """Overrides of the scenario's parameters."""
    t_full: float
    """Length of the run, s (the full reproduction)."""
    t_quick: float
    """Length of the run with ``quick`` (``--quick``), s."""
    perturb_round: int | None = None
    """The round (1-based) whose free motion gets the velocity perturbation in the full run
    (``TorquePulse``); None: no perturbation."""
    perturb_round_quick: int | None = None
    """The same for the quick run."""
    perturb_offset: float = 1.0
    """Start of the pulse after the start of its round, s (in free motion)."""
    perturb_duration: float = 0.05
    """Length of the pulse, s."""
    perturb_torque: tuple = (1.0, 1.0)
    """Torque added to each motor during the pulse, N m (one per motor)."""

    def t_final(self, quick: bool) -> float:
        """Length of the run, s: ``t_quick`` if ``quick`` else ``t_full``."""
        return self.t_quick if quick else self.t_full

    def perturbation(self, quick: bool) -> dict | None:
        """The pulse of this run as a JSON-ready dict, or None without one: ``round``,
        ``t_on`` = (round - 1) period + ``perturb_offset`` (s; period from ``params``,
        default 10 s), ``duration`` (s), ``torque`` (N m per motor) and ``kind``."""
        rnd = self.perturb_round_quick if quick else self.perturb_round
        if rnd is None:
            return None
        period = float(self.params.get("period", 10.0))
        return {"round": rnd, "t_on": (rnd - 1) * period + self.perturb_offset,
                "duration": self.perturb_duration, "torque": list(self.perturb_torque),
                "kind": "motor-torque pulse during free motion (velocity perturbation)"}


#: Overrides every run of the study shares: the damping of (20) on the link velocity
#: error, gamma1 Pi^T Pi s1 (``SwitchingController(damping="links")``). The report's gains
#: (gamma1 = 10) are those of coordinates in the units of the links, (12); in the
#: scenarios' Cartesian task coordinates the same gamma1 damps s1 at gamma1 / lambda_max(M(q))
#: with M(q) up to 125 kg near the folded arm of 8.3 (docs/reproduction.md, "The damping of
#: (20)": 21 claims reproduced with it, 16 with the scenarios' default damping = "task").
#: The claims are the report's design (``design = "report"``), and paper-8.1's runs its
#: target nu V^(1/3)(tau_0) with nu = 10 (the scenarios' defaults are the certified design
#: and, for paper-8.1, the shallow target that tracks within the authors' implementation).
STUDY_PARAMS = {"damping": "links", "design": "report"}
REPORT_TARGET = {"paper-8.1": {"depth_law": "cbrt_V", "nu": 10.0}}


def _r(id_, label, scenario="paper-8.1", t_full=60.0, t_quick=20.0, **params):
    return RunSpec(id_, label, scenario,
                   {**STUDY_PARAMS, **REPORT_TARGET.get(scenario, {}), **params}, t_full,
                   t_quick)


RUNS: dict[str, RunSpec] = {r.id: r for r in [
    _r("base", "this controller, K = 2000, e = 0", t_full=60.0, t_quick=20.0),
    # The authors' corner (authors-implementation.md): the wall transition starts at the
    # floor's t_f and aims beyond the wall over P/5, instead of (25) on the wall coordinate.
    _r("corner-aim", "this controller, the wall aimed at from the floor's t_f over P/5",
       t_full=10.0, t_quick=10.0, corner="aim", corner_time=2.0),
    RunSpec("perturbed", f"this controller, K = 2000, perturbed in round "
            f"{REPORT_PERTURBED_ROUND}", "paper-8.1",
            {**STUDY_PARAMS, **REPORT_TARGET["paper-8.1"]}, 60.0, 35.0,
            perturb_round=REPORT_PERTURBED_ROUND, perturb_round_quick=3),
    _r("flex-K200", "this controller, K = 200", t_full=30.0, t_quick=15.0, K=200.0),
    _r("flex-K1000", "this controller, K = 1000", t_full=20.0, t_quick=15.0, K=1000.0),
    # Table 3 counts the impacts of I_k = [tau_0, t_f]; t_f by the authors' rule (3 steps of
    # persistent contact, persist_time = 0), which ends a bouncing transition (e > 0) at
    # its accumulation.
    _r("e0.5", "this controller, e = 0.5", t_full=30.0, t_quick=20.0, e=0.5,
       persist_steps=3, persist_time=0.0),
    _r("e0.7", "this controller, e = 0.7", t_full=30.0, t_quick=20.0, e=0.7,
       persist_steps=3, persist_time=0.0),
    _r("e0.9", "this controller, e = 0.9", t_full=30.0, t_quick=20.0, e=0.9,
       persist_steps=3, persist_time=0.0),
    _r("e0.9-P20", "this controller, e = 0.9, period 20 s", t_full=40.0, t_quick=12.0, e=0.9,
       period=20.0, persist_steps=3, persist_time=0.0),
    _r("e0.9-g2", "this controller, e = 0.9, gamma2 = 2", t_full=20.0, t_quick=7.0, e=0.9,
       gamma2=2.0, persist_steps=3, persist_time=0.0),
    _r("e0.9-g3", "this controller, e = 0.9, gamma2 = 3", t_full=20.0, t_quick=7.0, e=0.9,
       gamma2=3.0, persist_steps=3, persist_time=0.0),
    _r("e0.9-g4", "this controller, e = 0.9, gamma2 = 4", t_full=20.0, t_quick=7.0, e=0.9,
       gamma2=4.0, persist_steps=3, persist_time=0.0),
    # smooth_start: with (22) started at rest, q_d's velocity jumps at tau_0 and the tip
    # reaches the floor (docs/reproduction.md, "8.3"); the report's run did not.
    _r("tangential", "single constraint, nu = 0 (tangential approach), C^3 start of (22)",
       scenario="paper-8.3", t_full=30.0, t_quick=10.0, smooth_start=True),
    # The rigid controller reads the motor angles (rigid_feedback = "motors"): fed with the
    # link angles it diverges at every stiffness tried (docs/reproduction.md, "8.4").
    _r("rigid-K5000", "rigid controller (motor angles), K = 5000", t_full=30.0, t_quick=15.0,
       K=5000.0, rigid=True),
    _r("rigid-K200", "rigid controller (motor angles), K = 200", t_full=30.0, t_quick=15.0,
       K=200.0, rigid=True),
]}
"""The simulations of the reproduction, id -> ``RunSpec``: ``base`` (paper-8.1, K = 2000,
e = 0), ``corner-aim``, ``perturbed`` (Table 1), ``flex-K200`` and ``flex-K1000`` (Table 2),
``e0.5``, ``e0.7``, ``e0.9`` and its variants (Section 8.5, Table 3), ``tangential``
(Section 8.3) and the rigid-joint controller ``rigid-K5000``, ``rigid-K200`` (Section 8.4);
and the certified companions of ``CERTIFIED`` (``<id>-certified``, ``<id>-certified-h2``)."""

#: The certified design beside the report's (``Gains(design="certified")``, docs/theory.md):
#: run id -> the overrides of its companion ``<id>-certified``, simulated at the run's h and
#: at h/2 (``<id>-certified-h2``: the discretization floor of Proposition 2's (b),
#: docs/stability.md). The paper-8.1 runs take the shallow target that tracks within the
#: authors' implementation (error_sqrt_V1, nu = 0.2); 8.3's tangential approach keeps nu = 0.
#: All with the report's damping gamma1 s1 (``damping = "task"``): the certified design's
#: argument does not carry over to the study's ``links`` (docs/theory.md).
_SHALLOW = {"design": "certified", "damping": "task", "depth_law": "error_sqrt_V1", "nu": 0.2}
CERTIFIED = {
    "base": _SHALLOW,
    "flex-K200": _SHALLOW,
    "flex-K1000": _SHALLOW,
    "e0.5": _SHALLOW,
    "tangential": {"design": "certified", "damping": "task"},
}


def _certified_runs():
    out = []
    for rid, extra in CERTIFIED.items():
        base = RUNS[rid]
        h = float(scenarios.spec(base.scenario).defaults["h"])
        for suffix, hh in (("-certified", h), ("-certified-h2", h / 2)):
            out.append(dataclasses.replace(
                base, id=rid + suffix, label=f"{base.label}, certified design"
                + ("" if hh == h else f", h = {hh:g} s"),
                params={**base.params, **extra, "h": hh}))
    return out


RUNS.update({r.id: r for r in _certified_runs()})


@dataclasses.dataclass
class StudyRun:
    """A finished (or loaded) simulation with what the studies need from it."""

    spec: RunSpec
    """The ``RunSpec`` it was simulated from."""
    traj: object
    """Its ``Trajectory`` (NumPy arrays)."""
    config: dict
    """How it was run, as saved in its HDF5 file: ``run``, ``label``, ``scenario``,
    ``params`` (all the scenario's parameters), ``overrides``, ``t_final`` (s), ``quick``,
    ``perturbation``, ``chunk``, ``wall_time_s``, ``status`` and
    ``flexcontact_version``."""
    quick: bool
    """Whether it was run with the quick lengths (``--quick``)."""

    @property
    def note(self) -> str | None:
        """A line for its figures when the run failed or was shortened (``--quick``), else
        None."""
        notes = [f"{self.spec.id}: {self.status}"] if not self.ok else []
        if self.quick:
            notes.append(f"{self.spec.id}: --quick, {self.config['t_final']:g} s")
        return "; ".join(notes) or None

    @property
    def period(self) -> float:
        """The task's period, s, from the trajectory's run context (``Scenario.meta``;
        files written before the context carried it: the ``period`` parameter, 10 s)."""
        period = (self.traj.meta or {}).get("period")
        return float(period if period is not None else self.config["params"].get("period", 10.0))

    @property
    def status(self) -> str:
        """``"ok"``, or ``"failed: "`` and ``Trajectory.failure_message()``."""
        return self.config.get("status", "ok")

    @property
    def ok(self) -> bool:
        """Whether every step ended well (``status == "ok"``)."""
        return self.status == "ok"

    @property
    def t_fail(self) -> float | None:
        """Time of the first saved point whose step failed, s, or None."""
        fail = self.traj.first_failure()
        return None if fail is None else float(np.asarray(self.traj.t)[fail[0]])

    @property
    def t(self) -> np.ndarray:
        """The saved times, s, shape ``(N+1,)``."""
        return np.asarray(self.traj.t)

    @property
    def valid(self) -> np.ndarray:
        """Saved points before the first failed step (all points for a run that is ok)."""
        fail = self.traj.first_failure()
        mask = np.ones(len(self.t), bool)
        if fail is not None:
            mask[fail[0]:] = False
        return mask

    @property
    def arm(self):
        """The run's rigid links (the model of its scenario, rebuilt from the run context
        for a loaded run; computed once)."""
        if getattr(self, "_arm", None) is None:
            meta = self.traj.meta or {}
            name = meta.get("scenario", self.config["scenario"])
            params = meta.get("params", self.config["params"])
            self._arm = _scenario_arm(name, json.dumps(params, sort_keys=True))
        return self._arm

    @property
    def tip(self) -> np.ndarray:
        """The end effector (x, y) of the run's arm at the saved points, m, shape
        ``(N+1, 2)`` (computed once)."""
        if not hasattr(self, "_tip"):
            self._tip = analysis.end_effector_path(np.asarray(self.traj.q), self.arm)
        return self._tip

    @property
    def transitions(self) -> list[dict]:
        """The transitions I_k = [tau_0, t_f] of the run, in order
        (``flexcontact.analysis.transitions`` with ``period``, computed once)."""
        if not hasattr(self, "_transitions"):
            self._transitions = analysis.transitions(self.traj, self.period)
        return self._transitions

    def floor_transitions(self) -> list[dict]:
        """The transitions that add the floor alone (system constraint 1), one per round
        of ``paper-8.1``."""
        return [tr for tr in self.transitions if tr["constraints"] == [1]]

    @property
    def rounds(self) -> list[dict]:
        """Per round of ``period``: max |u| per motor (N m) and the rms and max tracking
        error of the tip against p_d (m) (``flexcontact.analysis.rounds``, computed
        once)."""
        if not hasattr(self, "_rounds"):
            self._rounds = analysis.rounds(self.traj, self.tip, self.period)
        return self._rounds

    @property
    def impacts(self) -> list[dict]:
        """The impacts of the run (``flexcontact.analysis.impact_events``, computed
        once)."""
        if not hasattr(self, "_impacts"):
            self._impacts = analysis.impact_events(self.traj)
        return self._impacts


@functools.lru_cache(maxsize=32)
def _scenario_arm(name: str, params_json: str):
    """The rigid links of scenario ``name`` built with ``params`` (JSON): the runs of one
    model share it."""
    return scenarios.load(name, **json.loads(params_json)).system.model.rigid


def build(spec: RunSpec, quick: bool):
    """The scenario (with the perturbation wrapper) and the run's configuration."""
    t_final = spec.t_final(quick)
    params = dict(spec.params)
    defaults = scenarios.spec(spec.scenario).defaults
    if "rounds" in defaults:  # a periodic scenario: its length in rounds of its period
        period = float(params.get("period", defaults.get("period", 10.0)))
        params["rounds"] = max(1, math.ceil(t_final / period - 1e-9))
    else:
        params["t_final"] = t_final
    sc = scenarios.load(spec.scenario, **params)
    pert = spec.perturbation(quick)
    ctrl = TorquePulse(sc.controller) if pert is None else TorquePulse(
        sc.controller, pert["t_on"], pert["duration"], pert["torque"])
    config = {"run": spec.id, "label": spec.label, "scenario": spec.scenario,
              "params": dict(sc.params), "overrides": dict(spec.params), "t_final": t_final,
              "quick": quick, "perturbation": pert, "chunk": CHUNK}
    return sc, ctrl, config


def simulate_run(spec: RunSpec, quick: bool, folder) -> StudyRun:
    """Simulate one run of the reproduction and write its files to ``folder``.

    The scenario is loaded with the spec's overrides (a periodic scenario with enough
    ``rounds`` for the length, the others with ``t_final``) and run by
    ``flexcontact.run_scenario`` with its controller wrapped in a ``TorquePulse`` (the
    spec's pulse, or none), in chunks of 1000 saved points so that runs of one
    controller structure share a compiled program, and without figures: it writes
    ``folder/<id>.h5`` (the trajectory, its run context and the run's configuration)
    and ``folder/<id>.json`` (its summary).

    Args:
        spec: the ``RunSpec`` (an entry of ``RUNS``).
        quick: use ``t_quick`` and ``perturb_round_quick`` (``--quick``).
        folder: the ``data/`` folder of the reproduction.

    Returns:
        The ``StudyRun``; its ``config`` holds the wall time and the status (a failed step
        is reported there, not raised).
    """
    sc, ctrl, config = build(spec, quick)
    config["flexcontact_version"] = __version__
    done = run_scenario(sc, folder, controller=ctrl, chunk=CHUNK, progress=False,
                        meta={"run": spec.id, "quick": quick}, figures=(), name=spec.id,
                        attrs={"config": config, "package_version": __version__})
    config["wall_time_s"] = done.summary["wall_time_s"]
    config["status"] = done.summary["status"]
    run = StudyRun(spec, done.trajectory.to_numpy(), config, quick)
    run._arm = sc.system.model.rigid
    return run


def _summary_of(path: Path) -> dict:
    """The summary written beside a run's trajectory, or {} (files of earlier versions)."""
    try:
        return json.loads(path.with_suffix(".json").read_text())
    except (OSError, ValueError):
        return {}


def load_runs(folder: Path) -> dict[str, StudyRun]:
    """Every ``*.h5`` of a reproduction's ``data/`` folder, keyed by run id."""
    out = {}
    for path in sorted(Path(folder).glob("*.h5")):
        attrs = io.read_attrs(path)
        config = attrs.get("config")
        if not isinstance(config, dict) or config.get("run") not in RUNS:
            continue
        traj = io.load_trajectory(path)
        summary = _summary_of(path)
        config = {**config, **{k: summary[k] for k in ("wall_time_s", "status")
                               if k in summary and k not in config}}
        if "status" not in config:
            fail = traj.first_failure()
            config["status"] = "ok" if fail is None else f"failed: {traj.failure_message()}"
        out[config["run"]] = StudyRun(RUNS[config["run"]], traj, config,
                                      bool(config.get("quick")))
    return out
