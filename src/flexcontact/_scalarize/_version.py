"""The JAX versions the re-emitter is tested with.

The re-emitter reads jaxprs (primitive names and their parameters), which JAX changes
between versions. Outside the tested range it does not guess: ``scalarized_call``
evaluates the function as it is (correct, slower), the C backend refuses, and a
warning says so once.
"""

from __future__ import annotations

import warnings

import jax

#: [lowest, highest) JAX versions (major, minor) the re-emitter is tested with.
TESTED_JAX = ((0, 10), (0, 13))

_WARNED = []


def jax_version() -> tuple[int, int]:
    parts = jax.__version__.split(".")
    return int(parts[0]), int(parts[1])


def supported_jax() -> bool:
    """Whether this JAX is in the tested range (warns once if not)."""
    ok = TESTED_JAX[0] <= jax_version() < TESTED_JAX[1]
    if not ok and not _WARNED:
        _WARNED.append(True)
        warnings.warn(
            f"flexcontact's scalar re-emitter is tested with JAX {TESTED_JAX[0][0]}."
            f"{TESTED_JAX[0][1]} to below {TESTED_JAX[1][0]}.{TESTED_JAX[1][1]}; this is JAX "
            f"{jax.__version__}: steps run unscalarized through XLA (slower) and the C "
            "backend is off", RuntimeWarning, stacklevel=3)
    return ok


def unsupported_message() -> str:
    return (f"JAX {jax.__version__} is outside the range the re-emitter is tested with "
            f"({TESTED_JAX[0][0]}.{TESTED_JAX[0][1]} <= version < "
            f"{TESTED_JAX[1][0]}.{TESTED_JAX[1][1]})")
