"""Scenarios: a name, default parameters (TOML shipped in the package) and a builder.

``load(name, **overrides)`` checks every override against the scenario's
parameters (unknown keys and wrong types are rejected before anything is
built), then builds a frozen ``Scenario``: the system, the initial state, the
stepper, the run length and the controller.
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Callable
from importlib import resources
from typing import Any

from .._checks import ConfigError


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A ready-to-run simulation. ``params`` are the values it was built from."""

    name: str
    description: str
    params: dict
    system: Any
    q0: Any
    v0: Any
    stepper: Any
    t_final: float
    controller: Any = None
    extras: dict = dataclasses.field(default_factory=dict)

    def meta(self) -> dict:
        return {"scenario": self.name, "params": dict(self.params),
                "constraints": self.system.constraint_names()}


@dataclasses.dataclass(frozen=True)
class ScenarioSpec:
    name: str
    description: str
    defaults: dict
    builder: Callable[[dict], Scenario]
    help: dict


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
    return sorted(_REGISTRY)


def spec(name: str) -> ScenarioSpec:
    if name not in _REGISTRY:
        raise ConfigError(f"unknown scenario {name!r}; available: {', '.join(names())}")
    return _REGISTRY[name]


def _coerce(name: str, key: str, default: Any, value: Any) -> Any:
    """Check/convert an override to the type of the default."""
    if isinstance(value, str) and not isinstance(default, str):
        value = _parse_literal(value)
    if isinstance(default, bool):
        if isinstance(value, bool):
            return value
    elif isinstance(default, int):
        if isinstance(value, (int, float)) and not isinstance(value, bool) and float(value) == int(
                value):
            return int(value)
    elif isinstance(default, float):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    elif isinstance(default, list):
        if isinstance(value, (list, tuple)) and len(value) == len(default):
            return [_coerce(name, f"{key}[{i}]", d, v) for i, (d, v) in
                    enumerate(zip(default, value, strict=True))]
    elif isinstance(default, str):
        if isinstance(value, str):
            return value
    raise ConfigError(
        f"scenario {name!r}: parameter {key!r} must be {_kind(default)}; got {value!r}")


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
    sp = spec(name)
    unknown = sorted(set(overrides) - set(sp.defaults))
    if unknown:
        raise ConfigError(
            f"scenario {name!r} has no parameter {', '.join(map(repr, unknown))}; "
            f"allowed: {', '.join(sorted(sp.defaults))}")
    params = dict(sp.defaults)
    for key, value in overrides.items():
        params[key] = _coerce(name, key, sp.defaults[key], value)
    return params


def load(name: str, **overrides) -> Scenario:
    """Build scenario ``name`` with keyword overrides of its parameters."""
    params = resolve_params(name, overrides)
    return spec(name).builder(params)


def parse_set_options(items: list[str]) -> dict:
    """``["key=value", ...]`` from the command line into a dict (values parsed as TOML)."""
    out = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set expects key=value; got {item!r}")
        key, value = item.split("=", 1)
        out[key.strip()] = value.strip()
    return out
