"""flexcontact: flexible-joint complementarity Lagrangian systems, simulated and controlled.

    import flexcontact as fc
    sc = fc.scenarios.load("bouncing-ball", e=0.5)
    traj = fc.simulate(sc)
"""

from . import _x64  # noqa: F401  (must run before any array is created)

__version__ = "0.1.0"

from . import integrate, io, lcp, model, scenarios  # noqa: E402
from ._checks import ConfigError  # noqa: E402
from .integrate import MoreauJean, Trajectory, simulate  # noqa: E402
from .workflow import run_scenario  # noqa: E402

__all__ = ["ConfigError", "MoreauJean", "Trajectory", "__version__", "integrate", "io", "lcp",
           "model", "run_scenario", "scenarios", "simulate"]
