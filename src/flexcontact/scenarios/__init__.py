"""The report's studies and the simple reference systems, as named scenarios."""

from . import _paper, _studies, _tasks, _uncontrolled  # noqa: F401  (register the scenarios)
from ._base import Scenario, ScenarioSpec, load, names, parse_set_options, resolve_params, spec

__all__ = ["Scenario", "ScenarioSpec", "load", "names", "parse_set_options", "resolve_params",
           "spec"]
