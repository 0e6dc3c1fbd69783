"""JAX's persistent compilation cache for flexcontact's commands.

Compiled programs are written to ``~/.cache/flexcontact/jax`` (or
``$XDG_CACHE_HOME/flexcontact/jax``) so that a second ``flexcontact run``,
``reproduce`` or ``sweep`` of the same structures starts without compiling.
``FLEXCONTACT_JAX_CACHE=DIR`` picks another folder, ``FLEXCONTACT_JAX_CACHE=none``
turns it off. From Python nothing is cached unless ``enable()`` is called.
"""

from __future__ import annotations

import os

import jax

from ._checks import ConfigError

ENV_CACHE = "FLEXCONTACT_JAX_CACHE"
"""Environment variable naming the cache folder ("none" disables the cache)."""


def default_cache_dir() -> str:
    """The folder used when neither an argument nor ``FLEXCONTACT_JAX_CACHE`` names one."""
    env = os.environ.get(ENV_CACHE)
    if env:
        return env
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "flexcontact", "jax")


def enable(cache_dir: str | None = None) -> str | None:
    """Turn JAX's persistent cache on, for every compiled program (also the small ones:
    a warm `flexcontact run` reads its dozen small checks from the cache instead of
    compiling them again, about 0.6 s of its start).

    Returns the folder in use, or None when disabled (``cache_dir`` or the environment
    variable is "none"). A cache already configured in this process is kept.
    Raises ``ConfigError`` when the folder cannot be created or written.
    """
    cache_dir = default_cache_dir() if cache_dir is None else cache_dir
    if not cache_dir or cache_dir == "none":
        return None
    if jax.config.jax_compilation_cache_dir:
        return jax.config.jax_compilation_cache_dir
    prepare(cache_dir)
    jax.config.update("jax_compilation_cache_dir", cache_dir)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return cache_dir


def prepare(cache_dir: str) -> None:
    """Create the cache folder; ``ConfigError`` when it cannot be created or written."""
    try:
        os.makedirs(cache_dir, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"compilation cache folder {cache_dir!r} cannot be created "
                          f"({exc.strerror or exc}); set {ENV_CACHE} (or --jax-cache) to a "
                          f"writable folder or to 'none'") from None
    if not os.access(cache_dir, os.W_OK | os.X_OK):
        raise ConfigError(f"compilation cache folder {cache_dir!r} is not writable; set "
                          f"{ENV_CACHE} (or --jax-cache) to a writable folder or to 'none'")
