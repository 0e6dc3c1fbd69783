"""flexcontact: flexible-joint complementarity Lagrangian systems, simulated and controlled."""

from . import _x64  # noqa: F401  (must run before any array is created)

__version__ = "0.1.0"
