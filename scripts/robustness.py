#!/usr/bin/env python
"""Robustness counts for issue 11, "Nothing wrong passes as OK".

Part 1, a battery of bad inputs generated from tables:

- api: ``scenarios.load`` of every scenario with wrong types, NaN, inf, negative, zero
  and huge values, unknown keys and wrong shapes; ``simulate`` and ``simulate_batch``
  with bad t0, q0, v0, t_final, n_steps, save_every, stepper, controller, ...; the model
  constructors of ``flexcontact.model``; ``MoreauJean``; ``lcp.solve``.
- cli: ``flexcontact run NAME --set key=value`` with bad values, bad ``--out`` places,
  ``flexcontact sweep`` with bad spec files and options, ``flexcontact plot-sweep`` and
  ``flexcontact reproduce`` with bad options and output places.

Each case is classified:

  clean    api: ``ConfigError`` naming the field, raised within API_BUDGET_S and
           API_BUDGET_PROGRAMS compiled programs (before a run starts; a check that
           compiles a small program is fine). cli: exit code
           != 0, no traceback, the message names the field, within CLI_BUDGET_S.
  flagged  accepted, but the result reports the failure (a run or LCP status that is
           not OK): not silent, but not refused either.
  other    any other exception, a traceback, a refusal that does not name the field, a
           refusal later than the budget, a crashed worker.
  garbage  accepted and returned a result with status OK (or an object) although the
           input is invalid, or non-finite values in a result whose status is OK.
  hang     past the per-case timeout (API_TIMEOUT_S in a worker process, CLI_TIMEOUT_S).

Part 2, a fuzz of valid runs: ``--fuzz N`` scenarios (round robin over all of them)
with parameters drawn (``--seed``) from in-range intervals (FUZZ below: the intervals
of tests/test_properties.py where it has them, else the ranges the scenarios' help
texts state, narrowed around the defaults); a few thousand steps each. Only parameter
values change between runs of a scenario (not its structure), so the compiled programs
are reused: the number of programs compiled by ``simulate`` after a scenario's first
run is counted and must be 0. Each run is classified by the first non-OK status of its
Trajectory (OK, NEWTON_NOT_CONVERGED, LCP_FAILED, NONFINITE, PENETRATION, other), or
refused (ConfigError), exception, hang. Also counted, both must be 0: OK points with
non-finite values, and impact steps (e < 1) whose energy rises by more than
ENERGY_TOL (relative to the run's largest energy; the bound of
tests/test_impact_energy.py). An impact is a step whose impulses all act on constraints
approaching at its start (U_k < 0); steps with an impulse on a constraint that was
already separating (U_k >= 0, inside a penetration) are counted on their own. The energy
is the total mechanical energy minus the work of the input over the step,
u_k . E^T (q_k+1 - q_k); for the controlled scenarios this balance holds only to the
scheme's accuracy, so they are reported on their own line, for information.

Usage:
    python scripts/robustness.py                    # 398 bad inputs, 200 fuzz runs
    python scripts/robustness.py --quick            # every 5th bad input, 24 fuzz runs
    python scripts/robustness.py --fuzz 0 --json robustness.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import select
import signal
import subprocess
import sys
import tempfile
import time
import traceback
from collections import Counter, defaultdict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

NAN, INF = math.nan, math.inf
CATEGORIES = ("clean", "flagged", "other", "garbage", "hang")

API_BUDGET_S = 5.0  # a refusal later than this counts as "other" (late)
# ... or one after more XLA programs than this were compiled (a check run only after the
# controller was built; the worker keeps what it compiled, so it is seen on the first
# case of a scenario that gets that far; every case's count is in the JSON)
API_BUDGET_PROGRAMS = 20
API_TIMEOUT_S = 60.0
CLI_BUDGET_S = 30.0
CLI_TIMEOUT_S = 60.0
FUZZ_TIMEOUT_S = 300.0
ENERGY_TOL = 1e-6
QUICK_EVERY = 5


# =========================================================================== parameters
# What a scenario parameter allows, by name (the scenarios' [help] texts): "pos" > 0,
# "nonneg" >= 0, "unit" in [0, 1] (e), "theta" in (0, 1]; names absent here are free.
RANGES = {
    "e": "unit", "theta": "theta", "h": "pos", "t_final": "pos", "mass": "pos",
    "height": "nonneg", "g": "nonneg", "K": "pos", "J": "pos", "period": "pos",
    "rounds": "pos", "radius": "pos", "gamma1": "pos", "gamma2": "pos", "kf": "pos",
    "nu": "nonneg", "nu1": "pos", "contact_force": "pos", "cubic_time": "pos",
    "blend_time": "pos", "release_time": "pos", "takeoff_time": "pos",
    "corner_time": "pos", "persist_steps": "pos", "I": "nonneg", "m": "nonneg",
    "lengths": "pos", "masses": "pos", "inertias": "nonneg",
}
# Other words a message may use for a parameter (e.g. ContactSystem says "restitution e").
ALIASES = {"e": ["restitution"], "K": ["stiffness"], "J": ["motor_inertia", "motor inertia"],
           "g": ["gravity"]}
# Choices of the string parameters (a value outside them is invalid).
CHOICES = {"depth_law": ("cbrt_V", "sqrt_V1"), "corner": ("approach", "aim"),
           "rigid_feedback": ("motors", "links"), "task_scale": ("unit", "links"),
           "damping": ("task", "links")}

FLOAT_BAD = [("nan", NAN), ("inf", INF), ("-inf", -INF), ("1e300", 1e300), ("str", "abc"),
             ("None", None), ("bool", True), ("list", [1.0, 2.0]), ("dict", {"a": 1.0}),
             ("complex", 1 + 2j)]
INT_BAD = [("2.5", 2.5), ("1e12", 10**12), ("nan", NAN), ("str", "x"), ("bool", True)]
BOOL_BAD = [("str", "maybe"), ("int 2", 2), ("None", None)]
STR_BAD = [("unknown choice", "bogus"), ("int", 5), ("100k chars", "x" * 100_000),
           ("empty", "")]


def _list_bad(default):
    n = len(default)
    return [("too long", [0.1] * (n + 1)), ("too short", [0.1] * (n - 1)), ("scalar", 0.5),
            ("nan element", [NAN] + [0.1] * (n - 1)), ("str element", ["a"] + [0.1] * (n - 1)),
            ("nested", [[0.1, 0.2]] * n), ("inf element", [0.1] * (n - 1) + [INF])]


def _fields(key):
    return [key, *ALIASES.get(key.split("[")[0], [])]


# =========================================================================== api cases
@dataclass
class Case:
    id: str
    group: str
    area: str
    call: object  # api: callable(fixtures) ; cli: argv list
    fields: tuple
    env: dict | None = None


def _load_call(name, key, value):
    def call(fx):
        return fx.fc.scenarios.load(name, **{key: value})
    return call


def scenario_cases(fc) -> list[Case]:
    """Every scenario, each of these rotating over its parameters and over the bad value
    classes, so that the scenarios together cover every class and every parameter name:
    4 float classes, 2 integer, 1 boolean and 2 string classes, 2 wrong shapes of its list
    parameters, a range case (negative, zero, above 1) for each parameter name with a
    declared range not covered by an earlier scenario plus 2 more, and an unknown key."""
    out = []
    covered: set[str] = set()
    for s, name in enumerate(fc.scenarios.names()):
        defaults = fc.scenarios.spec(name).defaults
        kinds = defaultdict(list)
        for key, d in defaults.items():
            kind = ("bool" if isinstance(d, bool) else "int" if isinstance(d, int) else
                    "float" if isinstance(d, float) else "list" if isinstance(d, list) else
                    "choice" if key in CHOICES else "str")
            kinds[kind].append(key)

        def add(key, label, value, fields=None, name=name):
            out.append(Case(f"load {name} {key}={label}", "api", "scenario override",
                            _load_call(name, key, value), tuple(fields or _fields(key))))

        def rotate(table, keys, count, s=s, add=add):
            for j in range(count if keys else 0):
                label, value = table[(s * count + j) % len(table)]
                add(keys[(s + j) % len(keys)], label, value)

        rotate(FLOAT_BAD, kinds["float"], 4)
        rotate(INT_BAD, kinds["int"], 2)
        rotate(BOOL_BAD, kinds["bool"], 1)
        rotate(STR_BAD, kinds["choice"], 2)
        for j in range(2 if kinds["list"] else 0):
            key = kinds["list"][(s + j) % len(kinds["list"])]
            bad = _list_bad(defaults[key])
            label, value = bad[(s * 2 + j) % len(bad)]
            add(key, label, value)
        ranged = [k for k, d in defaults.items() if k in RANGES and not isinstance(d, bool)]
        extra = [k for k in ranged if k in covered]
        picks = [k for k in ranged if k not in covered] + [
            extra[(s + j) % len(extra)] for j in range(min(2, len(extra)))]
        for j, key in enumerate(picks):
            covered.add(key)
            d, rng = defaults[key], RANGES[key]
            wrap = (lambda v, d=d: [v] + list(d[1:])) if isinstance(d, list) else (lambda v: v)
            neg = -1 if isinstance(d, int) else -1.0
            if rng == "pos" and (s + j) % 2:
                add(key, "0", wrap(0 if isinstance(d, int) else 0.0))
            elif rng in ("pos", "nonneg"):
                add(key, "negative", wrap(neg))
            elif rng == "unit":
                add(key, "1.5" if (s + j) % 2 else "-0.1", 1.5 if (s + j) % 2 else -0.1)
            elif rng == "theta":
                add(key, "0" if (s + j) % 2 else "1.5", 0.0 if (s + j) % 2 else 1.5)
        add("no_such_parameter", "1", 1.0, ["no_such_parameter"])
    return out


def _mass_3x3(q, p):
    import jax.numpy as jnp

    return jnp.eye(3)


def _mass_vector(q, p):
    return q


def _mass_complex(q, p):
    import jax.numpy as jnp

    return jnp.eye(2) * (1.0 + 1.0j)


def _mass_negative(q, p):
    import jax.numpy as jnp

    return -jnp.eye(2)


def _mass_missing(q, p):
    import jax.numpy as jnp

    return p["missing"] * jnp.eye(2)


def _mass_nan(q, p):
    import jax.numpy as jnp

    return p["m"] * jnp.eye(2)


def _identity(q, p):
    import jax.numpy as jnp

    return jnp.eye(2)


def _pot_scalar(q, p):
    return q[1]


def _pot_vector(q, p):
    return q


def _pot_shape1(q, p):
    return q[1:]


def _pot_str(q, p):
    return "energy"


def _pot_complex(q, p):
    return q[1] * (1.0 + 1.0j)


def _gap_nan(x, p):
    import jax.numpy as jnp

    return jnp.full((1,), jnp.nan) + x[1]


def model_cases(fc) -> list[Case]:
    M = fc.model
    L = M.LagrangianModel
    cases = []

    def add(label, call, *fields, area="model"):
        cases.append(Case(label, "api", area, call, fields))

    pm_bad = [("mass", -1.0), ("mass", 0.0), ("mass", NAN), ("mass", "a"), ("mass", [1.0, 2.0]),
              ("mass", True), ("gravity", -9.81), ("gravity", [0.0, 9.81]), ("dim", 1),
              ("dim", 2.5)]
    for key, value in pm_bad:
        add(f"PointMass {key}={value!r}", lambda fx, k=key, v=value: M.PointMass(**{k: v}), key)
    ok = dict(lengths=[0.5, 0.5], masses=[1.0, 1.0])
    arm_bad = [("lengths", []), ("lengths", [-0.5, 0.5]), ("lengths", [[0.5, 0.5]]),
               ("lengths", [NAN, 0.5]), ("masses", [1.0, 1.0, 1.0]), ("masses", [0.0, 1.0]),
               ("com", [-0.1, 0.1]), ("inertias", [INF, 0.0]), ("gravity", -9.8),
               ("gravity", [9.8, 9.8])]
    for key, value in arm_bad:
        add(f"PlanarArm {key}={value!r}",
            lambda fx, k=key, v=value: M.PlanarArm(**{**ok, k: v}), key)
    add("paper_arm gravity=-1", lambda fx: M.paper_arm(gravity=-1.0), "gravity")
    add("paper_flexible_arm stiffness=-1", lambda fx: M.paper_flexible_arm(stiffness=-1.0),
        "stiffness")
    add("paper_flexible_arm motor_inertia=0",
        lambda fx: M.paper_flexible_arm(motor_inertia=[0.0, 0.0]), "motor_inertia")
    flex_bad = [("rigid", "x"), ("rigid", "flexible"), ("stiffness", [-1.0, -1.0]),
                ("stiffness", [[1.0, 2.0], [3.0, 4.0]]), ("stiffness", [[1.0, 2.0], [2.0, 1.0]]),
                ("stiffness", [NAN, 1.0]), ("motor_inertia", [0.0, 0.0]),
                ("motor_inertia", [[1.0]])]
    for key, value in flex_bad:
        def call(fx, k=key, v=value):
            kw = dict(rigid=M.paper_arm(), stiffness=[100.0, 100.0], motor_inertia=[0.1, 0.1])
            kw[k] = M.paper_flexible_arm() if v == "flexible" else v
            return M.FlexibleJointModel(**kw)
        add(f"FlexibleJointModel {key}={value!r}", call, key)
    lag = [("mass 3x3", _mass_3x3, _pot_scalar, 2, None, "mass function"),
           ("mass vector", _mass_vector, _pot_scalar, 2, None, "mass function"),
           ("mass complex", _mass_complex, _pot_scalar, 2, None, "mass function"),
           ("mass fails", _mass_missing, _pot_scalar, 2, {}, "mass function"),
           ("mass not callable", "M", _pot_scalar, 2, None, "mass_fn"),
           ("potential vector", _identity, _pot_vector, 2, None, "potential function"),
           ("potential shape (1,)", _identity, _pot_shape1, 2, None, "potential function"),
           ("potential str", _identity, _pot_str, 2, None, "potential function"),
           ("potential complex", _identity, _pot_complex, 2, None, "potential function"),
           ("potential not callable", _identity, 3.0, 2, None, "potential_fn"),
           ("n=0", _identity, _pot_scalar, 0, None, "n"),
           ("n=2.5", _identity, _pot_scalar, 2.5, None, "n"),
           ("n=True", _identity, _pot_scalar, True, None, "n")]
    for label, mfn, pfn, n, params, field in lag:
        add(f"LagrangianModel {label}",
            lambda fx, a=mfn, b=pfn, n=n, p=params: L(a, b, n=n, params=p), field)
    hp_bad = [("normal", [0.0, 0.0], 0.0), ("normal", [[0.0, 1.0]], 0.0),
              ("offset", [0.0, 1.0], NAN), ("offset", [0.0, 1.0], [1.0, 2.0])]
    for key, normal, offset in hp_bad:
        add(f"HalfPlane {key} normal={normal!r} offset={offset!r}",
            lambda fx, a=normal, b=offset: M.HalfPlane(a, b), key)
    for fn_name, key, value in [("floor", "height", NAN), ("floor", "height", "a"),
                                ("wall", "x_max", -INF), ("wall", "x_max", [1.0, 2.0])]:
        field = "height" if fn_name == "floor" else "x_max"
        add(f"{fn_name} {key}={value!r}",
            lambda fx, f=fn_name, k=key, v=value: getattr(M, f)(**{k: v}), field)
    cs_bad = [("model", "m"), ("model", "class"), ("constraints", None),
              ("constraints", "single"), ("constraints", ["x"]), ("constraints", "wrong size"),
              ("constraints", "not callable"), ("constraints", "m=0"),
              ("restitution", 1.5), ("restitution", NAN), ("restitution", "a"),
              ("restitution", [0.5, 0.5]), ("restitution", True)]

    def cs_call(fx, k, v):
        kw = dict(model=M.PointMass(), constraints=[M.floor()], restitution=0.5)
        if k == "model":
            kw["model"] = M.PointMass if v == "class" else v
        elif k == "constraints":
            kw["constraints"] = {
                "single": M.floor(),
                "wrong size": [M.FunctionConstraint(_pot_vector, 1, name="mine")],
                "not callable": [M.FunctionConstraint("f", 1, name="mine")],
                "m=0": [M.FunctionConstraint(_pot_shape1, 0, name="mine")],
            }.get(v, v) if isinstance(v, str) or v is None else v
        else:
            kw["restitution"] = v
        return M.ContactSystem(kw["model"], kw["constraints"], restitution=kw["restitution"])

    for key, value in cs_bad:
        field = {"model": "model", "constraints": "constraints", "restitution": "restitution"}
        fields = [field[key]] + (["mine"] if value in ("wrong size", "not callable", "m=0")
                                 else [])
        add(f"ContactSystem {key}={value!r}", lambda fx, k=key, v=value: cs_call(fx, k, v),
            *fields)
    for fn_name in ("from_mjcf", "from_urdf"):
        for label, value in [("missing file", "no-such-file.xml"), ("garbage XML", "<mujoco><x"),
                             ("empty string", ""), ("None", None)]:
            add(f"{fn_name} {label}", lambda fx, f=fn_name, v=value: getattr(M, f)(v), fn_name)
    return cases


def stepper_cases(fc) -> list[Case]:
    bad = [("h", "a"), ("h", -1e-3), ("h", 0.0), ("h", NAN), ("h", INF), ("h", None),
           ("h", [1e-3, 2e-3]), ("h", True), ("theta", 0.0), ("theta", 1.5), ("theta", "a"),
           ("newton_tol", 0.0), ("newton_tol", NAN), ("newton_max_iter", 0),
           ("newton_max_iter", 2.5), ("newton_max_iter", 10**9), ("gamma", -0.1),
           ("gamma", 1.5), ("lcp_method", "bogus"), ("lcp_method", None),
           ("impact_law", "elastic"), ("impact_law", None), ("impact_law", ["newton"]),
           ("impact_law", "Newton")]
    return [Case(f"MoreauJean {k}={v!r}", "api", "stepper",
                 lambda fx, k=k, v=v: fx.fc.MoreauJean(**{k: v}), (k,)) for k, v in bad]


def lcp_cases(fc) -> list[Case]:
    I2, q2 = [[1.0, 0.0], [0.0, 1.0]], [-1.0, 1.0]
    bad = [
        ("M str", "a", "b", {}, "M"), ("q str", I2, "b", {}, "q"),
        ("q ragged", [[1.0]], [[1.0], [2.0, 3.0]], {}, "q"),
        ("shapes (1,2)/(1,)", [[1.0, 0.0]], [1.0], {}, "M.shape"),
        ("empty 0x0", [[]], [], {}, "M.shape"), ("M 3-D", [I2], q2, {}, "M.shape"),
        ("q (2,1)", I2, [[-1.0], [1.0]], {}, "q.shape"),
        ("M complex", [[1 + 1j]], [1.0], {}, "M"),
        ("M nan", [[NAN, 0.0], [0.0, 1.0]], q2, {}, "M"),
        ("q inf", I2, [-INF, 1.0], {}, "q"),
        ("method bogus", I2, q2, {"method": "x"}, "method"),
        ("tol 0", I2, q2, {"tol": 0.0}, "tol"), ("tol nan", I2, q2, {"tol": NAN}, "tol"),
        ("tol inf", I2, q2, {"tol": INF}, "tol"), ("tol str", I2, q2, {"tol": "a"}, "tol"),
        ("tol vector", I2, q2, {"tol": [1e-12]}, "tol"),
        ("max_iter 0", I2, q2, {"max_iter": 0}, "max_iter"),
        ("max_iter 2.5", I2, q2, {"max_iter": 2.5}, "max_iter"),
        ("max_iter True", I2, q2, {"max_iter": True}, "max_iter"),
        ("pgs max_iter 1e12", [[1.0, 2.0], [2.0, 1.0]], [-1.0, -1.0],
         {"method": "pgs", "max_iter": 10**12}, "max_iter"),
        ("enumeration m=13", "eye13", "ones13", {"method": "enumeration"}, "m <= 12"),
    ]

    def call(fx, M, q, kw):
        import numpy as np

        M = np.eye(13) if isinstance(M, str) and M == "eye13" else M
        q = np.ones(13) if isinstance(q, str) and q == "ones13" else q
        return fx.fc.lcp.solve(M, q, **kw)

    return [Case(f"lcp.solve {label}", "api", "lcp",
                 lambda fx, M=M, q=q, kw=kw: call(fx, M, q, kw), (field,))
            for label, M, q, kw, field in bad]


def simulate_cases(fc) -> list[Case]:
    """``simulate`` on the bouncing ball (ndof 2) with one bad argument each (n_steps = 5
    unless it is the argument under test), ``simulate_batch``, ``check_initial_state``."""
    def sim(**kw):
        def call(fx):
            kw2 = dict(kw)
            if "n_steps" not in kw2 and "t_final" not in kw2:
                kw2["n_steps"] = 5
            target = kw2.pop("target", fx.ball)
            if target == "arm":
                target = fx.arm
            return fx.fc.simulate(target, **kw2)
        return call

    cases = []

    def add(label, call, *fields, area="simulate"):
        cases.append(Case(label, "api", area, call, fields))

    for value in (NAN, INF, "a", None, [0.0, 1.0]):
        add(f"simulate t0={value!r}", sim(t0=value), "t0")
    add("simulate t0=True", sim(t0=True), "t0")
    add("simulate t0=1.79e308, h=1e307",
        lambda fx: fx.fc.simulate(fx.ball, t0=1.79e308, stepper=fx.fc.MoreauJean(h=1e307),
                                  n_steps=10), "t0")
    for value in (0, -1, 2.5, NAN, "10", 10**12, True):
        add(f"simulate n_steps={value!r}", sim(n_steps=value), "n_steps")
    for value in (0.0, -1.0, NAN, 1e300, "a", [1.0, 2.0], 1e-9):
        add(f"simulate t_final={value!r}", sim(t_final=value), "t_final")
    q_bad = [[0.0, NAN], [INF, 1.0], [0.0, 1.0, 2.0], [[0.0, 1.0]], ["a", "b"], [0.0, -1.0],
             {"x": 0.0}, [1j, 1.0]]
    for value in q_bad:
        add(f"simulate q0={value!r}", sim(q0=value), "q0", "constraint")
    for value in ([NAN, 0.0], [0.0, -INF], [0.0], [0.0, -1e300], [0.5j, 0.0]):
        add(f"simulate v0={value!r}", sim(v0=value), "v0", "kinetic energy")
    add("simulate arm q0 shape 2", sim(target="arm", q0=[0.6, -0.9]), "q0")
    add("simulate arm links below the floor", sim(target="arm", q0=[-0.6, -0.9, -0.6, -0.9]),
        "constraint")
    for value in (0, 3, 2.5, True):
        add(f"simulate save_every={value!r}", sim(n_steps=10, save_every=value), "save_every")
    for value in ("x", 5, "system"):
        add(f"simulate stepper={value!r}",
            lambda fx, v=value: fx.fc.simulate(fx.ball, n_steps=5,
                                               stepper=fx.ball.system if v == "system" else v),
            "stepper")
    for value in ("x", 5, "lambda"):
        add(f"simulate controller={value!r}",
            lambda fx, v=value: fx.fc.simulate(
                fx.ball, n_steps=5, controller=(lambda t, q, v_: q) if v == "lambda" else v),
            "controller")
    for value in ("gpu", ""):
        add(f"simulate backend={value!r}", sim(backend=value), "backend")
    for value in (0, 2.5):
        add(f"simulate chunk={value!r}", sim(chunk=value), "chunk")
    for value in ("x", ["a"]):
        add(f"simulate meta={value!r}", sim(meta=value), "meta")
    for label, target in (("str", "bouncing-ball"), ("None", None), ("a model", "model")):
        add(f"simulate target={label}",
            lambda fx, t=target: fx.fc.simulate(fx.fc.model.PointMass() if t == "model" else t,
                                                q0=[0.0, 1.0], v0=[0.0, 0.0], n_steps=5),
            "target", "ContactSystem")
    add("simulate system without q0",
        lambda fx: fx.fc.simulate(fx.ball.system, n_steps=5), "q0")
    add("simulate non-SPD mass function",
        lambda fx: fx.fc.simulate(
            fx.fc.model.ContactSystem(fx.fc.model.LagrangianModel(_mass_negative, _pot_scalar,
                                                                  n=2), [fx.fc.model.floor()]),
            q0=[0.0, 1.0], v0=[0.0, 0.0], n_steps=5), "mass matrix")
    add("simulate NaN model parameter",
        lambda fx: fx.fc.simulate(
            fx.fc.model.ContactSystem(fx.fc.model.LagrangianModel(
                _mass_nan, _pot_scalar, n=2, params={"m": NAN}), [fx.fc.model.floor()]),
            q0=[0.0, 1.0], v0=[0.0, 0.0], n_steps=5), "mass matrix")
    add("simulate NaN gap function",
        lambda fx: fx.fc.simulate(
            fx.fc.model.ContactSystem(fx.fc.model.PointMass(),
                                      [fx.fc.model.FunctionConstraint(_gap_nan, 1, name="mine")]),
            q0=[0.0, 1.0], v0=[0.0, 0.0], n_steps=5), "mine")

    def batch(**kw):
        def call(fx):
            import numpy as np

            args = dict(q0=np.tile([0.0, 1.0], (2, 1)), v0=np.zeros((2, 2)), n_steps=5)
            args.update(kw)
            return fx.fc.integrate.simulate_batch(fx.batch, args.pop("q0"), args.pop("v0"),
                                                  **args)
        return call

    for label, kw, field in [
            ("n_steps=2.5", dict(n_steps=2.5), "n_steps"),
            ("q0 shape (2,)", dict(q0=[0.0, 1.0]), "q0"),
            ("q0 nan", dict(q0=[[0.0, NAN], [0.0, 1.0]]), "q0"),
            ("v0 inf", dict(v0=[[0.0, -INF], [0.0, 0.0]]), "v0"),
            ("q0 below the floor", dict(q0=[[0.0, -1.0], [0.0, 1.0]]), "q0"),
            ("q0 str", dict(q0="a"), "q0"),
            ("stepper str", dict(stepper="x"), "stepper")]:
        add(f"simulate_batch {label}", batch(**kw), field, area="simulate_batch")
    for label, q0, v0, field in [("q0 below the floor", [0.0, -0.5], [0.0, 0.0], "constraint"),
                                 ("v0 shape 3", [0.0, 1.0], [0.0, 0.0, 0.0], "v0")]:
        add(f"check_initial_state {label}",
            lambda fx, a=q0, b=v0: fx.fc.integrate.check_initial_state(fx.ball.system, a, b),
            field, area="simulate")
    return cases


def api_cases(fc) -> list[Case]:
    return (scenario_cases(fc) + simulate_cases(fc) + model_cases(fc) + stepper_cases(fc)
            + lcp_cases(fc))


# =========================================================================== cli cases
TINY_SPEC = 'scenario = "bouncing-ball"\nt_final = 0.05\n[grid]\ne = [0.2, 0.5]\n'
BALL = 'scenario = "bouncing-ball"\n'


def _deep(n):
    return BALL + "[grid]\ne = " + "[" * n + "0.5" + "]" * n + "\n"


SPECS = [  # (id, text or bytes, fields)
    ("nan in a grid list", BALL + "[grid]\ne = [nan, 0.5]\n", ["e"]),
    ("inf in fixed", BALL + "[fixed]\ng = inf\n", ["g"]),
    ("-inf in zip", BALL + "[zip]\ne = [0.1, 0.2]\ng = [-inf, 1.0]\n", ["g"]),
    ("num 1e12 (float)", BALL + "[grid]\ne = {start = 0.0, stop = 1.0, num = 1e12}\n", ["num"]),
    ("num 0", BALL + "[grid]\ne = {start = 0.0, stop = 1.0, num = 0}\n", ["num"]),
    ("step 0", BALL + "[grid]\ne = {start = 0.0, stop = 1.0, step = 0.0}\n", ["step"]),
    ("step away from stop", BALL + "[grid]\ne = {start = 0.0, stop = 1.0, step = -0.1}\n",
     ["step"]),
    ("range to inf", BALL + "[grid]\ne = {start = 0.0, stop = inf, step = 0.1}\n", ["e"]),
    ("tiny step", BALL + "[grid]\ne = {start = 0.0, stop = 1.0, step = 1e-300}\n", ["e"]),
    ("grid product 1e12", BALL + "[grid]\ne = {start = 0.0, stop = 1.0, num = 100000}\n"
     "g = {start = 0.0, stop = 1.0, num = 100000}\nmass = {start = 1.0, stop = 2.0, num = 100}\n",
     ["runs"]),
    ("samples 1e12", BALL + "[random]\nsamples = 1000000000000\nseed = 0\n"
     "e = {uniform = [0.0, 1.0]}\n", ["runs"]),
    ("seed -1", BALL + "[random]\nsamples = 2\nseed = -1\ne = {uniform = [0.0, 1.0]}\n",
     ["seed"]),
    ("log_uniform from 0", BALL + "[random]\nsamples = 2\nseed = 0\n"
     "mass = {log_uniform = [0.0, 1.0]}\n", ["mass"]),
    ("uniform reversed", BALL + "[random]\nsamples = 2\nseed = 0\ne = {uniform = [1.0, 0.0]}\n",
     ["e"]),
    ("nested 20", _deep(20), ["nested"]),
    ("nested 5000", _deep(5000), ["nested"]),
    ("name 100k chars", f'name = "{"x" * 100_000}"\n' + BALL + "[grid]\ne = [0.1]\n", ["name"]),
    ("description 1M chars", f'description = "{"x" * 999_000}"\n' + BALL, ["description"]),
    ("file 2 MB", BALL + "# " + "x" * 2_000_000 + "\n", ["larger than"]),
    ("binary file", bytes(range(256)) * 4, ["not a text file"]),
    ("empty file", "", ["scenario"]),
    ("invalid TOML", "scenario = \n[grid\n", ["TOML"]),
    ("unknown top key", BALL + "grids = 1\n", ["grids"]),
    ("unknown scenario", 'scenario = "no-such-scenario"\n', ["scenario"]),
    ("unknown parameter", BALL + "[grid]\nno_such = [1.0]\n", ["no_such"]),
    ("parameter in fixed and grid", BALL + "[fixed]\ne = 0.1\n[grid]\ne = [0.2]\n", ["e"]),
    ("zip unequal lengths", BALL + "[zip]\ne = [0.1, 0.2]\ng = [1.0]\n", ["zip"]),
    ("chunk_size 0", BALL + "chunk_size = 0\n", ["chunk_size"]),
    ("t_final nan", BALL + "t_final = nan\n", ["t_final"]),
    ("grid string for a number", BALL + '[grid]\ne = ["a", 0.5]\n', ["e"]),
    ("grid list parameter not nested", 'scenario = "flexible-arm-floor"\n'
     "[grid]\nX0 = [1.0, 2.0]\n", ["X0"]),
    ("duplicate runs", BALL + "[grid]\ne = [0.5, 0.5]\n", ["same run"]),
    ("fixed e = 2 (out of range)", BALL + "[fixed]\ne = 2.0\n", ["e", "restitution"]),
    ("fixed h = 1e-300 (steps)", BALL + "[fixed]\nh = 1e-300\n", ["steps", "h"]),
]


def cli_cases(fc, tmp: Path, exe: list[str]) -> list[Case]:
    cases = []

    def add(label, area, argv, fields, env=None):
        cases.append(Case(label, "cli", area, [*exe, *argv], tuple(fields), env))

    existing = tmp / "existing-file"
    existing.write_text("x")
    folder = tmp / "a-folder"
    folder.mkdir(exist_ok=True)
    n = [0]

    def out():
        n[0] += 1
        return str(tmp / f"out-{n[0]}")

    # ----- run: arguments and output places
    add("run without a scenario", "run", ["run", "--out", out()], ["scenario"])
    add("run unknown scenario", "run", ["run", "no-such-scenario", "--out", out()],
        ["scenario"])
    add("run 100k-char scenario name", "run", ["run", "x" * 100_000, "--out", out()],
        ["scenario"])
    add("run without --out", "run", ["run", "bouncing-ball"], ["--out"])
    add("run --out an existing file", "run", ["run", "bouncing-ball", "--out", str(existing)],
        ["--out"])
    add("run --out /proc/x", "run", ["run", "bouncing-ball", "--out", "/proc/x"], ["--out"])
    add("run --out ''", "run", ["run", "bouncing-ball", "--out", ""], ["--out"])
    add("run --set without =", "run", ["run", "bouncing-ball", "--out", out(), "--set", "e"],
        ["--set"])
    add("run --set with empty key", "run",
        ["run", "bouncing-ball", "--out", out(), "--set", "=0.5"], ["parameter"])
    # ----- run --set: per scenario, bad values in turn over its parameters
    templates = [("float", "nan"), ("float", "inf"), ("float", "1e300"), ("float", "abc"),
                 ("float", "[1.0, 2.0]"), ("float", ""), ("pos", "-1"), ("pos", "0"),
                 ("int", "2.5"), ("bool", "maybe"), ("str", "bogus"), ("list", "[1.0]"),
                 ("list", "[1.0, nan]"), ("unknown", "1")]
    names = fc.scenarios.names()
    per_scenario = 3
    for s_index, name in enumerate(names):
        defaults = fc.scenarios.spec(name).defaults
        pools = {
            "float": [k for k, d in defaults.items() if isinstance(d, float)],
            "pos": [k for k, d in defaults.items() if RANGES.get(k) == "pos"
                    and not isinstance(d, (bool, list))],
            "int": [k for k, d in defaults.items() if isinstance(d, int)
                    and not isinstance(d, bool)],
            "bool": [k for k, d in defaults.items() if isinstance(d, bool)],
            "str": [k for k, d in defaults.items() if k in CHOICES],
            "list": [k for k, d in defaults.items() if isinstance(d, list)],
            "unknown": ["no_such_parameter"],
        }
        picked = 0
        j = s_index * per_scenario
        while picked < per_scenario:
            kind, value = templates[j % len(templates)]
            j += 1
            pool = pools[kind]
            if not pool:
                continue
            key = pool[(picked + s_index) % len(pool)]
            guard = []
            if "t_final" in defaults and key != "t_final":
                guard = ["--set", "t_final=0.02"]
            elif "rounds" in defaults and key != "rounds":
                guard = ["--set", "rounds=1"]
            add(f"run {name} --set {key}={value}", "run --set",
                ["run", name, "--out", out(), "--no-progress", *guard, "--set", f"{key}={value}"],
                _fields(key))
            picked += 1
    add("FLEXCONTACT_JAX_CACHE=/proc/x", "run",
        ["run", "bouncing-ball", "--out", out(), "--set", "t_final=0.01"],
        ["FLEXCONTACT_JAX_CACHE", "cache"], env={"FLEXCONTACT_JAX_CACHE": "/proc/x"})
    add("FLEXCONTACT_BACKEND=gpu", "run",
        ["run", "bouncing-ball", "--out", out(), "--set", "t_final=0.01"],
        ["FLEXCONTACT_BACKEND", "backend"], env={"FLEXCONTACT_BACKEND": "gpu"})
    # ----- sweep: spec files (validated with --dry-run) and options
    specs = tmp / "specs"
    specs.mkdir(exist_ok=True)
    for i, (label, text, fields) in enumerate(SPECS):
        path = specs / f"spec-{i}.toml"
        if isinstance(text, bytes):
            path.write_bytes(text)
        else:
            path.write_text(text)
        add(f"sweep spec: {label}", "sweep spec", ["sweep", str(path), "--dry-run"], fields)
    tiny = specs / "tiny.toml"
    tiny.write_text(TINY_SPEC)
    add("sweep spec missing", "sweep", ["sweep", str(tmp / "no-such.toml"), "--dry-run"],
        ["spec"])
    add("sweep spec is a folder", "sweep", ["sweep", str(folder), "--dry-run"], ["spec"])
    add("sweep --example bogus", "sweep", ["sweep", "--example", "bogus", "--dry-run"],
        ["example"])
    add("sweep neither spec nor --example", "sweep", ["sweep", "--dry-run"], ["spec"])
    add("sweep --workers -1", "sweep", ["sweep", str(tiny), "--out", out(), "--workers", "-1"],
        ["--workers"])
    add("sweep without --out", "sweep", ["sweep", str(tiny), "--workers", "0"], ["--out"])
    add("sweep --out /proc/x", "sweep",
        ["sweep", str(tiny), "--out", "/proc/x", "--workers", "0", "--no-progress"], ["--out"])
    add("sweep --out an existing file", "sweep",
        ["sweep", str(tiny), "--out", str(existing), "--workers", "0", "--no-progress"],
        ["--out"])
    add("sweep --out ''", "sweep",
        ["sweep", str(tiny), "--out", "", "--workers", "0", "--no-progress"], ["--out"])
    add("sweep --jax-cache /proc/x", "sweep",
        ["sweep", str(tiny), "--out", out(), "--workers", "1", "--jax-cache", "/proc/x",
         "--no-progress"], ["cache"])
    # ----- plot-sweep (the results folder is made by a valid tiny sweep first)
    results = str(tmp / "results")
    ok = ["--x", "e", "--y", "n_impacts"]
    add("plot-sweep --png /proc/x.png", "plot-sweep",
        ["plot-sweep", results, *ok, "--png", "/proc/x.png"], ["--png"])
    add("plot-sweep --png ''", "plot-sweep", ["plot-sweep", results, *ok, "--png", ""],
        ["--png"])
    add("plot-sweep --png a folder", "plot-sweep",
        ["plot-sweep", results, *ok, "--png", str(folder)], ["--png"])
    add("plot-sweep OUT missing", "plot-sweep", ["plot-sweep", str(tmp / "no-such"), *ok],
        ["no-such"])
    add("plot-sweep OUT not a sweep", "plot-sweep", ["plot-sweep", str(folder), *ok],
        ["a-folder"])
    add("plot-sweep --x unknown", "plot-sweep",
        ["plot-sweep", results, "--x", "nope", "--y", "n_impacts"], ["nope"])
    add("plot-sweep --y unknown", "plot-sweep", ["plot-sweep", results, "--x", "e", "--y",
                                                 "nope"], ["nope"])
    add("plot-sweep --y not numeric", "plot-sweep",
        ["plot-sweep", results, "--x", "e", "--y", "run_id"], ["run_id"])
    add("plot-sweep --y bad index", "plot-sweep",
        ["plot-sweep", results, "--x", "e", "--y", "n_impacts[abc]"], ["n_impacts[abc]"])
    # ----- reproduce
    add("reproduce --out /proc/x", "reproduce", ["reproduce", "--out", "/proc/x", "--quick"],
        ["--out"])
    add("reproduce --out an existing file", "reproduce",
        ["reproduce", "--out", str(existing), "--quick"], ["--out"])
    add("reproduce --only 9.9", "reproduce", ["reproduce", "--out", out(), "--only", "9.9"],
        ["9.9"])
    add("reproduce --redraw missing", "reproduce", ["reproduce", "--redraw",
                                                    str(tmp / "no-such")], ["no-such"])
    return cases


# =========================================================================== classification
def names_field(message: str, fields) -> bool:
    for f in fields:
        pattern = rf"(?<![A-Za-z0-9_]){re.escape(f)}(?![A-Za-z0-9_])"
        if re.search(pattern, message) or (not f[:1].isalnum() and f in message):
            return True
    return False


def _short(text: str, n: int = 300) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= n else text[: n - 3] + "..."


def judge_result(fc, out) -> tuple[str, str]:
    """An accepted bad input: flagged where its result reports a failure, else garbage."""
    import numpy as np

    def statuses(status, arrays, describe):
        status = np.asarray(status)
        ok = status == 0
        for name, arr in arrays.items():
            arr = np.asarray(arr)
            if arr.dtype.kind in "fc" and arr.shape[: ok.ndim] == ok.shape:
                rows = arr[ok]
                if rows.size and not np.all(np.isfinite(rows)):
                    return "garbage", f"accepted; non-finite {name} at points with status OK"
        if np.all(ok):
            return "garbage", "accepted; every status OK"
        return "flagged", f"accepted; the result reports a failure: {describe()}"

    if isinstance(out, fc.Trajectory):
        return statuses(out.status, {"q": out.q, "v": out.v, "gaps": out.gaps},
                        out.failure_message)
    if isinstance(out, fc.lcp.LCPSolution):
        code = int(np.asarray(out.status))
        if code == 0:
            return "garbage", f"accepted; LCP status SOLVED, z = {np.asarray(out.z)}"
        return "flagged", f"accepted; LCP status {fc.lcp.STATUS(code).name}"
    if isinstance(out, tuple) and len(out) == 2 and isinstance(out[1], dict) \
            and "status" in out[1]:
        saved = out[1]
        return statuses(saved["status"], {"q": saved["q"], "v": saved["v"]},
                        lambda: "status " + ", ".join(
                            sorted({fc.integrate.STEP_STATUS(int(c)).name
                                    for c in np.unique(np.asarray(saved["status"]))})))
    return "garbage", f"accepted; returned a {type(out).__name__}"


class _Compiles:
    """Counts the XLA programs compiled (jax.monitoring) and their compile time."""

    def __init__(self):
        import jax.monitoring

        self.n, self.s = 0, 0.0
        jax.monitoring.register_event_duration_secs_listener(self._on)

    def _on(self, name, duration, **_):
        if name.endswith("backend_compile_duration"):
            self.n += 1
            self.s += duration

    def snap(self):
        return self.n, self.s


class Fixtures:
    def __init__(self, fc):
        self.fc = fc
        self.ball = fc.scenarios.load("bouncing-ball", t_final=0.01)
        self.arm = fc.scenarios.load("flexible-arm-floor", t_final=0.01)
        self.batch = fc.integrate.stack_trees([self.ball.system] * 2)


def run_api_case(fc, fx, compiles, case: Case) -> dict:
    import warnings

    n0, s0 = compiles.snap()
    t0 = time.perf_counter()
    res = dict(id=case.id, group="api", area=case.area)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            out = case.call(fx)
        category, reason = judge_result(fc, out)
        res.update(category=category, reason=reason, message="")
    except fc.ConfigError as exc:
        elapsed = time.perf_counter() - t0
        msg = str(exc)
        if not names_field(msg, case.fields):
            res.update(category="other", reason="ConfigError that does not name the field "
                       f"({' / '.join(case.fields)})", message=_short(msg))
        elif elapsed > API_BUDGET_S or compiles.snap()[0] - n0 > API_BUDGET_PROGRAMS:
            res.update(category="other", reason=f"late ConfigError (after {elapsed:.1f} s and "
                       f"{compiles.snap()[0] - n0} compiled programs)", message=_short(msg))
        else:
            res.update(category="clean", reason="ConfigError", message=_short(msg))
    except Exception as exc:  # noqa: BLE001  (what the battery looks for)
        tb = traceback.extract_tb(exc.__traceback__)
        where = next((f"{Path(fr.filename).name}:{fr.lineno}" for fr in reversed(tb)
                      if "flexcontact" in fr.filename), "")
        res.update(category="other", reason=f"{type(exc).__name__}" + (f" at {where}"
                                                                        if where else ""),
                   message=_short(f"{type(exc).__name__}: {exc}"))
    n1, s1 = compiles.snap()
    res.update(elapsed_s=round(time.perf_counter() - t0, 3), compiled=n1 - n0,
               compile_s=round(s1 - s0, 3))
    return res


# =========================================================================== fuzz
def U(lo, hi):
    return ("uniform", lo, hi)


def LOG(lo, hi):
    return ("log", lo, hi)


_GAINS = dict(gamma1=U(5.0, 20.0), gamma2=U(0.5, 3.0), kf=U(0.2, 1.0),
              contact_force=U(1.0, 4.0))
# scenario -> (n_steps, parameter intervals). Uncontrolled: tests/test_properties.py's
# intervals (ball; arms: e, K, J, h) plus g; controlled: the physical and gain
# parameters around their defaults (K, J a factor 2, the step between 0.5 and 2 ms).
FUZZ = {
    "bouncing-ball": (1000, dict(e=U(0.0, 1.0), height=U(0.01, 5.0), g=U(0.0, 50.0),
                                 mass=LOG(0.01, 100.0), h=LOG(1e-4, 2e-2))),
    "flexible-arm-floor": (2000, dict(e=U(0.0, 0.99), K=U(50.0, 5000.0), J=U(0.01, 1.0),
                                      h=U(5e-4, 4e-3), g=U(0.0, 20.0))),
    # not wall_x: it is part of the wall's name, a static field, so it is structure
    "flexible-arm-corner": (2000, dict(e=U(0.0, 0.99), K=U(50.0, 5000.0), J=U(0.01, 1.0),
                                       h=U(5e-4, 4e-3), g=U(0.0, 20.0))),
    "paper-8.1": (4000, dict(e=U(0.0, 0.9), K=U(1000.0, 4000.0), J=U(0.05, 0.2),
                             h=U(5e-4, 2e-3), **_GAINS)),
    "paper-8.3": (4000, dict(e=U(0.0, 0.9), K=U(1000.0, 4000.0), J=U(0.05, 0.2),
                             h=U(5e-4, 2e-3), **_GAINS)),
    "flexible-joint-stop": (4000, dict(e=U(0.0, 0.9), K=U(50.0, 200.0), J=U(0.005, 0.02),
                                       m=U(0.25, 1.0), h=U(5e-4, 2e-3), **_GAINS)),
    "three-link-floor": (4000, dict(e=U(0.0, 0.9), K=U(500.0, 2000.0), J=U(0.025, 0.1),
                                    h=U(5e-4, 2e-3), **_GAINS)),
    "arm-obstacle": (4000, dict(e=U(0.0, 0.9), K=U(1000.0, 4000.0), J=U(0.05, 0.2),
                                h=U(5e-4, 2e-3), **_GAINS)),
}


def fuzz_plan(seed: int, n: int, names: list[str]) -> list[dict]:
    import numpy as np

    rng = np.random.default_rng(seed)
    plan = []
    for i in range(n):
        name = names[i % len(names)]
        n_steps, ranges = FUZZ[name]
        params = {}
        for key, (kind, lo, hi) in ranges.items():
            x = rng.uniform(lo, hi) if kind == "uniform" else math.exp(
                rng.uniform(math.log(lo), math.log(hi)))
            params[key] = float(x)
        plan.append(dict(index=i, scenario=name, n_steps=n_steps, params=params))
    return plan


class FuzzRunner:
    def __init__(self, fc, compiles):
        import equinox as eqx
        import jax

        self.fc, self.compiles = fc, compiles
        self.seen: set[str] = set()
        self._pe = eqx.filter_jit(lambda model, q: jax.vmap(model.potential_energy)(q))

    def run(self, item: dict) -> dict:
        import warnings

        import numpy as np

        fc = self.fc
        from flexcontact.integrate import _cbackend

        name = item["scenario"]
        res = dict(index=item["index"], scenario=name, params=item["params"],
                   n_steps=item["n_steps"])
        t0 = time.perf_counter()
        first = name not in self.seen
        self.seen.add(name)
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                n0, _ = self.compiles.snap()
                sc = fc.scenarios.load(name, **item["params"])
                n1, _ = self.compiles.snap()
                c0 = len(_cbackend._CHUNKS)
                traj = fc.simulate(sc, n_steps=item["n_steps"], progress=False)
                n2, _ = self.compiles.snap()
                c1 = len(_cbackend._CHUNKS)
        except fc.ConfigError as exc:
            res.update(outcome="refused", message=_short(str(exc)),
                       wall_s=round(time.perf_counter() - t0, 3))
            return res
        except Exception as exc:  # noqa: BLE001
            res.update(outcome="exception", message=_short(f"{type(exc).__name__}: {exc}"),
                       wall_s=round(time.perf_counter() - t0, 3))
            return res
        res.update(first=first, load_compiles=n1 - n0, sim_compiles=(n2 - n1) + (c1 - c0),
                   backend=traj.meta.get("backend"),
                   coarse_warning=any("coarse" in str(w.message) for w in caught))
        status = np.asarray(traj.status)
        first_fail = traj.first_failure()
        if first_fail is None:
            res["outcome"] = "OK"
        else:
            code = fc.integrate.STEP_STATUS(first_fail[1])
            res["outcome"] = code.name if code.name in (
                "NEWTON_NOT_CONVERGED", "LCP_FAILED", "NONFINITE", "PENETRATION") else "other"
            res["message"] = traj.failure_message()
            res["no_message"] = not res["message"]
        ok = status == 0
        # u[k] is the input of the step ending at t_(k+1) (the last one, at t_N, of none)
        ok_u = np.concatenate([ok[1:], ok[-1:]])
        bad = 0
        for field in ("q", "v", "gaps", "normal_velocity", "kinetic_energy", "impulses", "u"):
            arr = np.asarray(getattr(traj, field), dtype=float)
            rows = arr[(ok_u if field == "u" else ok)[: arr.shape[0]]]
            bad += int(np.sum(~np.all(np.isfinite(rows.reshape(rows.shape[0], -1)), axis=1)))
        res["nonfinite_ok_points"] = bad
        # energy at impact steps (the OK prefix of the run)
        stop = len(status) if first_fail is None else first_fail[0]
        model = sc.system.model
        q = np.asarray(traj.q)[:stop]
        if stop >= 2:
            pe = np.asarray(self._pe(model, q))
            ke = np.asarray(traj.kinetic_energy)[:stop]
            total = ke + pe
            E = np.asarray(model.input_matrix())
            u = np.asarray(traj.u)[: stop - 1]
            work = np.einsum("ki,ji,kj->k", u, E, np.diff(q, axis=0))
            gain = np.diff(total) - work
            scale = max(float(np.max(np.abs(total))), float(np.max(ke)), 1e-12)
            rel = gain / scale
            pushed = np.asarray(traj.impulses)[1:stop] > 0  # (steps, m)
            u_n = np.asarray(traj.normal_velocity)[: stop - 1]  # U_k at each step's start
            hit = np.any(pushed, axis=1)
            # an impact: every constraint that gets an impulse approaches (U_k < 0); the
            # other steps with an impulse hold a constraint that was already separating
            impact = hit & np.all(np.where(pushed, u_n < 0, True), axis=1)
            separating = hit & ~impact
            e = float(np.max(np.asarray(sc.system.restitution))) if sc.system.n_constraints \
                else 1.0
            for label, steps in (("impact", impact), ("separating", separating)):
                res[f"{label}_steps"] = int(steps.sum())
                res[f"{label}_max_gain"] = float(rel[steps].max()) if steps.any() else None
                res[f"{label}_rises"] = int(np.sum(rel[steps] > ENERGY_TOL)) if e < 1 else 0
            # the kinetic energy alone (springs and gravity also work within a step)
            ke_rel = np.diff(ke) / scale
            res["impact_ke_rises"] = int(np.sum(ke_rel[impact] > ENERGY_TOL)) if e < 1 else 0
            res["smooth_max_change"] = float(np.abs(rel[~hit]).max()) if (~hit).any() else None
        res["controlled"] = sc.controller is not None
        res["wall_s"] = round(time.perf_counter() - t0, 3)
        return res


# =========================================================================== workers
def worker_main(kind: str, seed: int, n_fuzz: int) -> None:
    """Runs cases by index (one per stdin line); one JSON line per case on the protocol
    channel (the original stdout; fd 1 goes to stderr so prints cannot corrupt it)."""
    proto = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)
    import flexcontact as fc

    compiles = _Compiles()
    if kind == "api":
        cases = api_cases(fc)
        fx = Fixtures(fc)
        run = lambda i: run_api_case(fc, fx, compiles, cases[i])  # noqa: E731
    else:
        plan = fuzz_plan(seed, n_fuzz, fc.scenarios.names())
        runner = FuzzRunner(fc, compiles)
        run = lambda i: runner.run(plan[i])  # noqa: E731
    proto.write(json.dumps({"ready": True}) + "\n")
    for line in sys.stdin:
        i = int(line)
        proto.write(json.dumps(run(i), default=str) + "\n")


class Worker:
    def __init__(self, kind: str, seed: int, n_fuzz: int):
        self.err = tempfile.TemporaryFile()
        self.proc = subprocess.Popen(
            [sys.executable, __file__, "--_worker", kind, "--seed", str(seed), "--fuzz",
             str(n_fuzz)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.err,
            text=True, start_new_session=True)
        if self._read(300.0) is None:
            raise RuntimeError(f"worker did not start: {self.stderr_tail()}")

    def _read(self, timeout):
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout)
        if not ready:
            return "timeout"
        line = self.proc.stdout.readline()
        return json.loads(line) if line else None

    def ask(self, i: int, timeout: float):
        try:
            self.proc.stdin.write(f"{i}\n")
            self.proc.stdin.flush()
        except BrokenPipeError:
            return None
        return self._read(timeout)

    def stderr_tail(self, n=400):
        self.err.seek(0)
        return _short(self.err.read().decode(errors="replace")[-n:], n)

    def kill(self):
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.proc.wait()

    def close(self):
        try:
            self.proc.stdin.close()
            self.proc.wait(timeout=30)
        except Exception:  # noqa: BLE001
            self.kill()


def run_in_workers(kind, indices, timeout, seed, n_fuzz, describe, progress) -> list[dict]:
    results, worker = [], None
    for count, i in enumerate(indices):
        if worker is None:
            worker = Worker(kind, seed, n_fuzz)
        t0 = time.perf_counter()
        res = worker.ask(i, timeout)
        if res == "timeout":
            worker.kill()
            worker = None
            res = dict(describe(i), category="hang", outcome="hang",
                       reason=f"no answer after {timeout:.0f} s", message="",
                       elapsed_s=round(time.perf_counter() - t0, 1))
        elif res is None:
            tail = worker.stderr_tail()
            worker.kill()
            worker = None
            res = dict(describe(i), category="other", outcome="exception",
                       reason="the worker process died", message=tail)
        results.append(res)
        if progress and (count + 1) % 25 == 0:
            print(f"  {kind}: {count + 1}/{len(indices)}", file=sys.stderr, flush=True)
    if worker is not None:
        worker.close()
    return results


def run_cli_case(case: Case, base_env: dict) -> dict:
    env = {**base_env, **(case.env or {})}
    t0 = time.perf_counter()
    res = dict(id=case.id, group="cli", area=case.area)
    proc = subprocess.Popen(case.call, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env, start_new_session=True)
    try:
        stdout, stderr = proc.communicate(timeout=CLI_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.communicate()
        res.update(category="hang", reason=f"no exit after {CLI_TIMEOUT_S:.0f} s", message="",
                   elapsed_s=round(time.perf_counter() - t0, 1))
        return res
    elapsed = time.perf_counter() - t0
    rc = proc.returncode
    text = stderr + stdout
    msg = _short(stderr.strip().splitlines()[-1] if stderr.strip() else stdout, 300)
    if "Traceback (most recent call last)" in text:
        lines = [ln for ln in stderr.strip().splitlines() if ln.strip()]
        category, reason, msg = "other", f"traceback (exit {rc})", _short(lines[-1] if lines
                                                                           else "", 300)
    elif rc == 0:
        category, reason = "garbage", "accepted (exit 0)"
    elif rc == 1 and "run status" in text:
        category, reason = "flagged", "accepted; the run reported a failed status (exit 1)"
    elif rc < 0:
        category, reason = "other", f"killed by signal {-rc}"
    elif not names_field(text, case.fields):
        category, reason = "other", (f"exit {rc}, message does not name the field "
                                     f"({' / '.join(case.fields)})")
    elif elapsed > CLI_BUDGET_S:
        category, reason = "other", f"late refusal (exit {rc} after {elapsed:.0f} s)"
    else:
        category, reason = "clean", f"exit {rc}"
    first_err = next((ln for ln in stderr.splitlines() if "rror" in ln), "")
    res.update(category=category, reason=reason,
               message=_short(first_err or msg, 300), exit=rc, elapsed_s=round(elapsed, 2))
    return res


# =========================================================================== report
def _g(x):
    return "n/a" if x is None else f"{x:.3g}"


def _table(rows, header):
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]
    line = lambda r: "  ".join(str(c).rjust(w) if j else str(c).ljust(w)  # noqa: E731
                               for j, (c, w) in enumerate(zip(r, widths, strict=True)))
    return "\n".join([line(header), line(["-" * w for w in widths]), *map(line, rows)])


def battery_report(results):
    by_group = defaultdict(Counter)
    by_area = defaultdict(Counter)
    for r in results:
        by_group[r["group"]][r["category"]] += 1
        by_area[(r["group"], r["area"])][r["category"]] += 1
    total = Counter(r["category"] for r in results)
    rows = [[g, sum(c.values()), *(c[k] for k in CATEGORIES)] for g, c in sorted(by_group.items())]
    rows.append(["total", sum(total.values()), *(total[k] for k in CATEGORIES)])
    area_rows = [[f"{g}: {a}", sum(c.values()), *(c[k] for k in CATEGORIES)]
                 for (g, a), c in sorted(by_area.items())]
    return (_table(rows, ["group", "cases", *CATEGORIES]),
            _table(area_rows, ["group: area", "cases", *CATEGORIES]),
            {g: dict(c) for g, c in by_group.items()} | {"total": dict(total)})


def fuzz_report(results):
    outcomes = Counter(r["outcome"] for r in results)
    per = defaultdict(Counter)
    for r in results:
        per[r["scenario"]][r["outcome"]] += 1
    classes = ["OK", "NEWTON_NOT_CONVERGED", "LCP_FAILED", "NONFINITE", "PENETRATION", "other",
               "refused", "exception", "hang"]
    rows = [[s, sum(c.values()), *(c[k] for k in classes)] for s, c in sorted(per.items())]
    rows.append(["total", len(results), *(outcomes[k] for k in classes)])
    ran = [r for r in results if "nonfinite_ok_points" in r]
    later = [r for r in ran if not r.get("first")]
    unc = [r for r in ran if not r.get("controlled") and r.get("impact_steps") is not None]
    ctl = [r for r in ran if r.get("controlled") and r.get("impact_steps") is not None]

    def energy(rs):
        out = dict(runs=len(rs))
        for label in ("impact", "separating"):
            gains = [r[f"{label}_max_gain"] for r in rs if r.get(f"{label}_max_gain") is not None]
            out[label] = dict(steps=sum(r[f"{label}_steps"] for r in rs),
                              rises=sum(r[f"{label}_rises"] for r in rs),
                              runs_with_rise=sum(1 for r in rs if r[f"{label}_rises"]),
                              max_rel_gain=max(gains) if gains else None)
        out["impact"]["kinetic_energy_rises"] = sum(r["impact_ke_rises"] for r in rs)
        smooth = [r["smooth_max_change"] for r in rs if r.get("smooth_max_change") is not None]
        out["smooth_max_change"] = max(smooth) if smooth else None
        return out

    summary = dict(
        runs=len(results), outcomes=dict(outcomes),
        nonfinite_ok_runs=sum(1 for r in ran if r["nonfinite_ok_points"]),
        nonfinite_ok_points=sum(r["nonfinite_ok_points"] for r in ran),
        failures_without_message=sum(1 for r in ran if r.get("no_message")),
        recompiles_in_simulate_after_first=sum(r["sim_compiles"] for r in later),
        compiles_in_load_after_first=sum(r["load_compiles"] for r in later),
        runs_after_first=len(later),
        energy_uncontrolled=energy(unc), energy_controlled=energy(ctl),
        backends=dict(Counter(r.get("backend") for r in ran)),
        coarse_step_warnings=sum(1 for r in ran if r.get("coarse_warning")),
    )
    return _table(rows, ["scenario", "runs", *classes]), summary


# =========================================================================== main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help=f"every {QUICK_EVERY}th bad input and 24 fuzz runs (unless --fuzz)")
    ap.add_argument("--fuzz", type=int, default=None, help="fuzz runs (default 200; 0: none)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the fuzz draws")
    ap.add_argument("--json", default=None, help="write the results as JSON to this path")
    ap.add_argument("--parts", default="api,cli,fuzz",
                    help="comma-separated parts to run: api, cli (the bad inputs), fuzz")
    ap.add_argument("--jobs", type=int, default=2, help="CLI cases run at once")
    ap.add_argument("--_worker", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    n_fuzz = args.fuzz if args.fuzz is not None else (24 if args.quick else 200)
    if args._worker:
        worker_main(args._worker, args.seed, n_fuzz)
        return 0

    t_start = time.perf_counter()
    import flexcontact as fc

    command = "python scripts/robustness.py" + "".join(
        f" {a}" for a in (argv if argv is not None else sys.argv[1:]))
    report = dict(command=command, seed=args.seed, quick=args.quick)
    names = fc.scenarios.names()
    parts = set(args.parts.split(","))
    battery = []
    if "api" in parts:
        api = api_cases(fc)
        picked = [i for i in range(len(api)) if not args.quick or i % QUICK_EVERY == 0]
        print(f"bad inputs, api: {len(picked)} cases (one worker process, "
              f"{API_TIMEOUT_S:.0f} s timeout each)", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        battery += run_in_workers(
            "api", picked, API_TIMEOUT_S, args.seed, n_fuzz,
            lambda i: dict(id=api[i].id, group="api", area=api[i].area), True)
        report["api_wall_s"] = round(time.perf_counter() - t0, 1)
    if "cli" in parts:
        exe_path = Path(sys.executable).parent / "flexcontact"
        exe = [str(exe_path)] if exe_path.exists() else [sys.executable, "-m", "flexcontact.cli"]
        with tempfile.TemporaryDirectory(prefix="robustness-") as tmp_name:
            tmp = Path(tmp_name)
            base_env = {**os.environ, "FLEXCONTACT_JAX_CACHE": "none", "COLUMNS": "200",
                        "NO_COLOR": "1"}
            base_env.pop("FLEXCONTACT_BACKEND", None)
            cli = cli_cases(fc, tmp, exe)
            picked_cli = [c for i, c in enumerate(cli) if not args.quick or i % QUICK_EVERY == 0]
            setup = subprocess.run(
                [*exe, "sweep", str(tmp / "specs" / "tiny.toml"), "--out", str(tmp / "results"),
                 "--workers", "0", "--no-progress"], capture_output=True, text=True,
                env=base_env, timeout=300)
            if setup.returncode != 0:
                print(f"warning: the sweep for plot-sweep failed: {setup.stderr[-500:]}",
                      file=sys.stderr)
            print(f"bad inputs, cli: {len(picked_cli)} cases ({args.jobs} at a time, "
                  f"{CLI_TIMEOUT_S:.0f} s timeout each): {' '.join(exe)}", file=sys.stderr,
                  flush=True)
            t0 = time.perf_counter()
            with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
                cli_results = list(pool.map(lambda c: run_cli_case(c, base_env), picked_cli))
            battery += cli_results
            report["cli_wall_s"] = round(time.perf_counter() - t0, 1)
    if battery:
        group_table, area_table, counts = battery_report(battery)
        report["battery"] = dict(counts=counts, cases=battery)
        print("\n== bad inputs: counts per group\n" + group_table)
        print("\n== bad inputs: counts per area\n" + area_table)
        slow = [r for r in battery if r["category"] == "clean" and r.get("compile_s", 0) > 1.0]
        print(f"\n== clean refusals that came only after compiling for more than 1 s: "
              f"{len(slow)}")
        for r in slow:
            print(f"  {r['id'][:100]}: {r['compiled']} programs, {r['compile_s']:.1f} s "
                  f"compiling, {r['elapsed_s']:.1f} s in all")
        bad = [r for r in battery if r["category"] != "clean"]
        print(f"\n== bad inputs not clean: {len(bad)}")
        for r in sorted(bad, key=lambda r: (CATEGORIES.index(r["category"]), r["group"])):
            print(f"[{r['category']}] {r['group']}: {r['id'][:120]}\n    {r['reason']}"
                  + (f"\n    {r['message']}" if r.get("message") else ""))

    if n_fuzz and "fuzz" in parts:
        print(f"fuzz: {n_fuzz} runs, seed {args.seed}", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        plan = fuzz_plan(args.seed, n_fuzz, names)
        fuzz = run_in_workers(
            "fuzz", list(range(n_fuzz)), FUZZ_TIMEOUT_S, args.seed, n_fuzz,
            lambda i: dict(index=i, scenario=plan[i]["scenario"], params=plan[i]["params"]),
            True)
        fuzz_wall = time.perf_counter() - t0
        table, summary = fuzz_report(fuzz)
        summary["wall_s"] = round(fuzz_wall, 1)
        report["fuzz"] = dict(summary=summary, runs=fuzz)
        print(f"\n== fuzz: {n_fuzz} runs (seed {args.seed}), outcome by scenario\n" + table)
        eu, ec = summary["energy_uncontrolled"], summary["energy_controlled"]
        print(f"non-finite values at OK points: {summary['nonfinite_ok_points']} points in "
              f"{summary['nonfinite_ok_runs']} runs (must be 0)")
        print(f"failed runs without a failure message: {summary['failures_without_message']}")
        for title, en in (("uncontrolled", eu), ("controlled (input work subtracted; for "
                                                  "information)", ec)):
            i, sep = en["impact"], en["separating"]
            print(f"energy, {title}, {en['runs']} runs: impact steps (e < 1) with a rise > "
                  f"{ENERGY_TOL:g} (relative): {i['rises']} of {i['steps']} (largest change "
                  f"{_g(i['max_rel_gain'])}; kinetic energy alone rises at "
                  f"{i['kinetic_energy_rises']}); contact steps with an impulse on a constraint "
                  f"already separating (U_k >= 0): {sep['rises']} of {sep['steps']} rise, in "
                  f"{sep['runs_with_rise']} runs (largest {_g(sep['max_rel_gain'])}); steps "
                  f"without impulse: largest |change| {_g(en['smooth_max_change'])}")
        print(f"programs compiled by simulate() after each scenario's first run: "
              f"{summary['recompiles_in_simulate_after_first']} over "
              f"{summary['runs_after_first']} runs (by scenarios.load: "
              f"{summary['compiles_in_load_after_first']}); backends {summary['backends']}")
        print(f"runs with a coarse-step warning from simulate(): "
              f"{summary['coarse_step_warnings']}")
        print(f"fuzz wall time {fuzz_wall:.1f} s")
        odd = [r for r in fuzz if r["outcome"] != "OK" or r.get("nonfinite_ok_points")
               or r.get("impact_rises") and not r.get("controlled")]
        for r in odd:
            extra = (f" [impact steps with an energy rise: {r['impact_rises']}, largest "
                     f"{_g(r['impact_max_gain'])}]" if r.get("impact_rises") else "")
            print(f"  run {r['index']} {r['scenario']}: {r['outcome']} "
                  f"{r.get('message', '')}{extra}  params {json.dumps(r['params'])}")

    wall = time.perf_counter() - t_start
    report["wall_s"] = round(wall, 1)
    print(f"\ncommand: {command}\nwall time {wall:.1f} s")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1, default=str))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
