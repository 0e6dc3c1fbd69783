"""Eager argument checks, run before anything is traced or compiled.

Every check names the field, the value it got and what is allowed, so that a
bad scenario fails in a line a user can act on instead of deep inside XLA.
Checks are skipped for traced values (inside ``jit``/``vmap`` the value is not
known; it was checked when the concrete object was first built).
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import jax
import numpy as np

from ._errors import ConfigError


def is_concrete(x: Any) -> bool:
    """True when ``x`` holds a known value (not a tracer)."""
    leaves = jax.tree_util.tree_leaves(x)
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in leaves)


def _fmt(value: Any) -> str:
    arr = np.asarray(value)
    if arr.ndim == 0:
        return repr(arr.item())
    return np.array2string(arr, precision=6, separator=", ", threshold=20)


def as_array(name: str, value: Any, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """Convert to a float64 NumPy array and check its shape."""
    arr = _floats(name, value)
    if shape is not None and arr.shape != tuple(shape):
        raise ConfigError(f"{name} must have shape {tuple(shape)}; got shape {arr.shape}")
    return arr


def _floats(name: str, value: Any) -> np.ndarray:
    """``value`` as a float64 array, or ``ConfigError`` naming ``name`` (strings, None...)."""
    if isinstance(value, (str, bytes)):
        raise ConfigError(f"{name} must be a number; got {value!r:.200}")
    if isinstance(value, (bool, np.bool_)):  # True would pass as 1.0
        raise ConfigError(f"{name} must be a number, not a boolean; got {value!r}")
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ConfigError(f"{name} must be numeric; got {value!r:.200}") from exc


def check_finite(name: str, value: Any) -> None:
    if not is_concrete(value):
        return
    arr = _floats(name, value)
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name} must be finite; got {_fmt(arr)}")


def check_positive(name: str, value: Any, *, strict: bool = True) -> None:
    """All entries > 0 (``strict``) or >= 0."""
    if not is_concrete(value):
        return
    arr = _floats(name, value)
    check_finite(name, arr)
    bad = arr <= 0 if strict else arr < 0
    if np.any(bad):
        allowed = "> 0" if strict else ">= 0"
        raise ConfigError(f"{name} must be {allowed}; got {_fmt(arr)}")


def check_interval(name: str, value: Any, lo: float, hi: float, *, lo_open: bool = False,
                   hi_open: bool = False) -> None:
    if not is_concrete(value):
        return
    arr = _floats(name, value)
    check_finite(name, arr)
    below = arr <= lo if lo_open else arr < lo
    above = arr >= hi if hi_open else arr > hi
    if np.any(below) or np.any(above):
        left = "(" if lo_open else "["
        right = ")" if hi_open else "]"
        raise ConfigError(f"{name} must lie in {left}{lo}, {hi}{right}; got {_fmt(arr)}")


def check_spd(name: str, value: Any, *, rtol: float = 1e-9) -> None:
    """Symmetric positive definite matrix."""
    if not is_concrete(value):
        return
    arr = _floats(name, value)
    if arr.ndim != 2 or arr.shape[0] != arr.shape[1]:
        raise ConfigError(f"{name} must be a square matrix; got shape {arr.shape}")
    check_finite(name, arr)
    scale = max(1.0, float(np.max(np.abs(arr))))
    if np.max(np.abs(arr - arr.T)) > rtol * scale:
        raise ConfigError(f"{name} must be symmetric; got {_fmt(arr)}")
    eig = np.linalg.eigvalsh(0.5 * (arr + arr.T))
    if eig[0] <= 0:
        raise ConfigError(
            f"{name} must be positive definite; got smallest eigenvalue {eig[0]:.6g} of {_fmt(arr)}"
        )


def check_int(name: str, value: Any, *, minimum: int = 1, maximum: int | None = None) -> int:
    allowed = (f"an integer >= {minimum}" if maximum is None
               else f"an integer in [{minimum}, {maximum:,}]")
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ConfigError(f"{name} must be {allowed}; got {value!r:.200}")
    if value < minimum or (maximum is not None and value > maximum):
        raise ConfigError(f"{name} must be {allowed}; got {value!r}")
    return int(value)


def check_scalar(name: str, value: Any) -> None:
    """A single number (not an array): a vector ``h`` would silently batch the run."""
    if is_concrete(value) and np.ndim(_floats(name, value)) != 0:
        raise ConfigError(f"{name} must be a single number; got {_fmt(value)}")


def check_output_dir(name: str, path: Any) -> Path:
    """An output folder that can be written: created if needed, probed with a temporary file.

    Refuses "" (it would mean the current folder), an existing file, and places where a
    file cannot be created (read-only, no permission, ``/proc``), so a command fails before
    it simulates anything and not when it writes its results.
    """
    if path is None or str(path).strip() == "":
        raise ConfigError(f"{name} must name a folder; got {path!r}")
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{name} {str(out)!r} is a file; give a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out, prefix=".write-test."):
            pass
    except OSError as exc:
        raise ConfigError(f"{name} {str(out)!r} is not a writable folder "
                          f"({exc.strerror or exc})") from None
    return out


def check_output_file(name: str, path: Any) -> Path:
    """An output file whose folder can be written (see ``check_output_dir``)."""
    if path is None or str(path).strip() == "":
        raise ConfigError(f"{name} must name a file; got {path!r}")
    target = Path(path)
    if target.is_dir():
        raise ConfigError(f"{name} {str(target)!r} is a folder; give a file name")
    check_output_dir(f"the folder of {name}", target.parent)
    return target
