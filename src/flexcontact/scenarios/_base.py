"""Scenarios: a name, default parameters (TOML shipped in the package) and a builder.

``load(name, **overrides)`` checks every override against the scenario's
parameters (unknown keys and wrong types are rejected before anything is
built), then builds a frozen ``Scenario``: the system, the initial state, the
stepper, the run length and the controller.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import tomllib
from collections.abc import Callable
from importlib import resources
from typing import Any

import equinox as eqx
import jax
import numpy as np

from .. import __version__
from .._checks import ConfigError, check_int, check_interval, check_positive
from ..integrate import MAX_STEPS


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A ready-to-run simulation. ``params`` are the values it was built from."""

    name: str
    """The scenario's name (``names()``)."""
    description: str
    """One line on what it simulates (from its TOML)."""
    params: dict
    """Every parameter it was built from, name -> value: the defaults with the overrides
    applied (``resolve_params``)."""
    system: Any
    """The ``ContactSystem``: the model, its unilateral constraints and the restitution."""
    q0: Any
    """The initial generalized positions, shape ``(ndof,)`` (for a flexible-joint model the
    link angles X, then the motor angles theta)."""
    v0: Any
    """The initial generalized velocities, shape ``(ndof,)``."""
    stepper: Any
    """The time-stepper (``MoreauJean``: the step h, theta)."""
    t_final: float
    """The length of the run, s."""
    controller: Any = None
    """The ``Controller`` (a ``SwitchingController`` for the report's studies), or None
    (no input)."""
    extras: dict = dataclasses.field(default_factory=dict)
    """Scenario-specific values for the analysis, e.g. ``rounds`` and ``period`` (s) of a
    periodic task, and ``figures``: the figures ``run_scenario`` draws (names of
    ``flexcontact.workflow.FIGURES``; default ``("task",)`` with a switching controller)."""

    @property
    def period(self) -> float | None:
        """The task's cycle, s: ``extras["period"]``, else the controller's task period,
        else None (not periodic)."""
        period = self.extras.get("period")
        if period is None:
            period = getattr(self.controller, "period", None)
        return None if period is None else float(period)

    def meta(self) -> dict:
        """The run context a run of it carries (``Trajectory.meta``, saved in its HDF5
        file): ``scenario`` (the name), ``params``, ``constraints`` (the names of the
        system's constraints), ``constraint_units`` (the unit of each one's gap,
        ``ContactSystem.constraint_units``: "m", or "rad" for an angle),
        ``flexcontact_version``, ``model`` (``type``, ``ndof``, ``flexible``), ``period``
        (s, or None), ``figures`` (the figures its run draws) and ``task`` (None without
        a switching controller; else ``controller``, ``constraints``: the 0-based rows of
        the system's constraints that are the task's, ``constraint_names``,
        ``coordinates``, ``phases``, ``flexible``, ``tip_path``: the tip's desired point
        path, ``tip_path_summary``, or None when the task is not given as a tip path)."""
        model = self.system.model
        names = self.system.constraint_names()
        ctrl = self.controller
        task = None
        if ctrl is not None and hasattr(ctrl, "coords") and hasattr(ctrl, "sys_index"):
            rows = [int(i) for i in ctrl.sys_index]
            task = {"controller": type(ctrl).__name__, "constraints": rows,
                    "constraint_names": [names[i] for i in rows],
                    "coordinates": list(ctrl.coords.names), "phases": ctrl.phase_labels(),
                    "flexible": bool(ctrl.flexible),
                    "tip_path": tip_path_summary(getattr(ctrl.task.q_nc, "point", None))}
        figures = self.extras.get("figures", ("task",) if task is not None else ())
        return {"scenario": self.name, "params": dict(self.params), "constraints": names,
                "constraint_units": self.system.constraint_units(),
                "flexcontact_version": __version__,
                "model": {"type": type(model).__name__, "ndof": int(model.ndof),
                          "flexible": hasattr(model, "rigid")},
                "period": self.period, "figures": list(figures), "task": task}


def tip_path_summary(point) -> dict | None:
    """A point path p(t) as JSON-ready data: ``type`` (its class name) and its array
    fields as numbers or lists (a ``Circle``: ``centre``, ``radius``, ``period``,
    ``phase``); None for None or a path that is not an ``equinox.Module``."""
    if not isinstance(point, eqx.Module):
        return None
    out = {"type": type(point).__name__}
    for f in dataclasses.fields(point):
        value = getattr(point, f.name)
        if isinstance(value, (jax.Array, np.ndarray, float, int)):
            out[f.name] = np.asarray(value).tolist()
    return out


@dataclasses.dataclass(frozen=True)
class ScenarioSpec:
    """A registered scenario before it is built: its defaults (``NAME.toml`` in the
    package) and its builder."""

    name: str
    """The scenario's name."""
    description: str
    """One line on what it simulates (``[scenario] description`` of its TOML)."""
    defaults: dict
    """The parameters and their default values (``[params]`` of its TOML); an override
    must have the type of its default."""
    builder: Callable[[dict], Scenario]
    """``builder(params) -> Scenario``, called with the resolved parameters."""
    help: dict
    """Parameter name -> a one-line description, with its unit where it has one (``[help]``
    of its TOML)."""


_REGISTRY: dict[str, ScenarioSpec] = {}


def _read_toml(name: str) -> dict:
    text = resources.files(__package__).joinpath(f"{name}.toml").read_text()
    return tomllib.loads(text)


def register(name: str):
    """Decorator: register ``builder(params) -> Scenario`` with defaults from ``NAME.toml``."""

    def deco(builder):
        data = _read_toml(name)
        meta = data.get("scenario", {})
        params = data.get("params", {})
        helps = data.get("help", {})
        _REGISTRY[name] = ScenarioSpec(name, meta.get("description", ""), params, builder, helps)
        return builder

    return deco


def names() -> list[str]:
    """The names of the registered scenarios, sorted."""
    return sorted(_REGISTRY)


def spec(name: str) -> ScenarioSpec:
    """The ``ScenarioSpec`` of scenario ``name``.

    Raises:
        ConfigError: no scenario of that name (the message lists the available ones).
    """
    if name not in _REGISTRY:
        raise ConfigError(f"unknown scenario {name!r}; available: {', '.join(names())}")
    return _REGISTRY[name]


#: Largest magnitude of a number parameter (a gravity of 1e300 gives an infinite energy).
MAX_MAGNITUDE = 1e12
#: Largest magnitude of an integer parameter (e.g. ``rounds``).
MAX_INTEGER = 1_000_000
#: Longest string parameter.
MAX_STRING = 200


def _coerce(name: str, key: str, default: Any, value: Any) -> Any:
    """Check/convert an override to the type of the default.

    Numbers must be finite and at most ``MAX_MAGNITUDE`` in magnitude, integers at most
    ``MAX_INTEGER``, strings at most ``MAX_STRING`` characters long.
    """
    if isinstance(value, str) and not isinstance(default, str):
        value = _parse_literal(value)
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if isinstance(default, bool):
        if isinstance(value, bool):
            return value
    elif isinstance(default, int):
        if number and math.isfinite(value) and float(value) == int(value):
            if abs(value) <= MAX_INTEGER:
                return int(value)
            raise ConfigError(f"scenario {name!r}: parameter {key!r} must be an integer of "
                              f"magnitude at most {MAX_INTEGER:,}; got {value!r}")
    elif isinstance(default, float):
        if number and math.isfinite(value) and abs(value) <= MAX_MAGNITUDE:
            return float(value)
        if number:
            raise ConfigError(f"scenario {name!r}: parameter {key!r} must be a finite number "
                              f"of magnitude at most {MAX_MAGNITUDE:g}; got {value!r}")
    elif isinstance(default, list):
        if isinstance(value, (list, tuple)) and len(value) == len(default):
            return [_coerce(name, f"{key}[{i}]", d, v) for i, (d, v) in
                    enumerate(zip(default, value, strict=True))]
    elif isinstance(default, str):
        if isinstance(value, str):
            if len(value) <= MAX_STRING:
                return value
            raise ConfigError(f"scenario {name!r}: parameter {key!r} must be a string of at "
                              f"most {MAX_STRING} characters; got {len(value):,} characters")
    raise ConfigError(
        f"scenario {name!r}: parameter {key!r} must be {_kind(default)}; got {value!r:.200}")


def _kind(default: Any) -> str:
    if isinstance(default, bool):
        return "true or false"
    if isinstance(default, int):
        return "an integer"
    if isinstance(default, float):
        return "a number"
    if isinstance(default, list):
        return f"a list of {len(default)} numbers"
    return "a string"


def _parse_literal(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def resolve_params(name: str, overrides: dict) -> dict:
    """The parameters scenario ``name`` is built from: its defaults with ``overrides``.

    Each override is converted to the type of its default (a string is parsed as a TOML
    value first, as ``--set`` gives it): booleans stay booleans, integers must be whole
    and at most 1,000,000 in magnitude, numbers finite and at most 1e12, lists of the
    default's length, strings at most 200 characters.

    Args:
        name: a scenario name (``names()``).
        overrides: parameter name -> value.

    Returns:
        A new dict with every parameter of the scenario.

    Raises:
        ConfigError: an unknown scenario or parameter, or a value of the wrong type or
            out of range.
    """
    sp = spec(name)
    unknown = sorted(set(overrides) - set(sp.defaults))
    if unknown:
        raise ConfigError(
            f"scenario {name!r} has no parameter {', '.join(map(repr, unknown))}; "
            f"allowed: {', '.join(sorted(sp.defaults))}")
    params = copy.deepcopy(sp.defaults)  # list defaults (X0) are not shared with callers
    for key, value in overrides.items():
        params[key] = _coerce(name, key, sp.defaults[key], value)
    return params


def load(name: str, **overrides) -> Scenario:
    """Build scenario ``name`` with keyword overrides of its parameters.

    The run must have at most ``flexcontact.integrate.MAX_STEPS`` steps (checked before
    building when the scenario has ``t_final`` and ``h``, and on the built scenario).
    """
    params = resolve_params(name, overrides)
    check_common_params(params)
    if "t_final" in params and "h" in params:
        _check_length(name, params["t_final"], params["h"])
    sc = spec(name).builder(params)
    _check_length(name, sc.t_final, sc.stepper.h)
    return sc


#: Parameters that mean the same in every scenario that has them, checked by ``load``
#: before the builder runs (so before anything is compiled): lengths of time (s) > 0 and
#: counts >= 1. A parameter that only one option uses (``corner_time`` with
#: ``corner = "aim"``) is checked whatever the option.
POSITIVE_PARAMS = ("h", "period", "t_final", "corner_time", "takeoff_time", "release_time",
                   "cubic_time", "blend_time")
COUNT_PARAMS = ("rounds", "persist_steps")
#: Lengths of time that may be 0 (checked >= 0 like ``POSITIVE_PARAMS``).
NONNEGATIVE_PARAMS = ("persist_time",)


def check_common_params(params: dict) -> None:
    """``POSITIVE_PARAMS`` > 0, ``COUNT_PARAMS`` integers >= 1 and the theta-method's
    ``theta`` in (0, 1], where present; raises ``ConfigError`` naming the parameter, its
    value and what is allowed."""
    if "theta" in params:
        check_interval("theta", params["theta"], 0.0, 1.0, lo_open=True)
    for key in POSITIVE_PARAMS:
        if key in params:
            check_positive(key, params[key])
    for key in NONNEGATIVE_PARAMS:
        if key in params:
            check_positive(key, params[key], strict=False)
    for key in COUNT_PARAMS:
        if key in params:
            check_int(key, params[key])


def _check_length(name: str, t_final, h) -> None:
    try:
        ratio = float(t_final) / float(h)
    except (TypeError, ValueError, ZeroDivisionError):
        return  # not numbers or h = 0: the builder's own checks name the field
    if ratio > MAX_STEPS or not math.isfinite(ratio):
        raise ConfigError(f"scenario {name!r}: the run of t_final = {float(t_final):g} s is "
                          f"{ratio:.3g} steps of h = {float(h):g} s; at most {MAX_STEPS:,} "
                          f"steps are allowed: shorten the run or raise h")


def parse_set_options(items: list[str]) -> dict:
    """``["key=value", ...]`` from the command line into a dict (values parsed as TOML)."""
    out = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set expects key=value; got {item!r}")
        key, value = item.split("=", 1)
        key = key.strip()
        if key in out:
            raise ConfigError(f"--set {key} is given twice ({out[key]!r} and {value.strip()!r}); "
                              f"give each parameter once")
        out[key] = value.strip()
    return out
