"""The package's error for a parameter that is not allowed (no dependency: the figure
worker and the command line import it without JAX)."""


class ConfigError(ValueError):
    """A parameter of a model, scenario, solver or controller is not allowed."""
