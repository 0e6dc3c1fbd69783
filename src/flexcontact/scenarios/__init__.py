"""The report's studies and the simple reference systems, as named scenarios."""

from . import _uncontrolled  # noqa: F401  (registers the scenarios)
from ._base import Scenario, ScenarioSpec, load, names, parse_set_options, resolve_params, spec

__all__ = ["Scenario", "ScenarioSpec", "load", "names", "parse_set_options", "resolve_params",
           "spec"]
