"""flexcontact: flexible-joint complementarity Lagrangian systems, simulated and controlled.

    import flexcontact as fc
    sc = fc.scenarios.load("bouncing-ball", e=0.5)
    traj = fc.simulate(sc)

The subpackages and the names below load on first use (``fc.simulate`` imports
``flexcontact.integrate`` and JAX then), so that a process that needs only a part of the
package (the figure worker, ``flexcontact --help``) does not pay for the rest. Float64
is on for JAX either way (``flexcontact._x64``).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from . import _x64  # noqa: F401  (must run before any array is created)
from ._errors import ConfigError

__version__ = "0.1.0"

if TYPE_CHECKING:  # what the lazy names are, for type checkers and the API docs
    from . import integrate, io, lcp, model, scenarios
    from .integrate import MoreauJean, Trajectory, simulate
    from .workflow import run_scenario

__all__ = ["ConfigError", "MoreauJean", "Trajectory", "__version__", "integrate", "io", "lcp",
           "model", "run_scenario", "scenarios", "simulate"]

_NAMES = {"MoreauJean": "integrate", "Trajectory": "integrate", "simulate": "integrate",
          "run_scenario": "workflow"}
_UNITS = {"analysis", "cli", "compilation_cache", "control", "integrate", "io", "lcp",
          "model", "plots", "reproduce", "scenarios", "sweep", "workflow"}


def __getattr__(name: str):
    if name in _UNITS:
        return importlib.import_module(f".{name}", __name__)
    if name in _NAMES:
        value = getattr(importlib.import_module(f".{_NAMES[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'flexcontact' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | _UNITS | set(_NAMES))
