"""Reading and writing results: trajectories in HDF5, summaries in JSON.

Every writer is atomic: it writes a temporary file in the destination folder
and renames it into place, so an interrupted run never leaves a half-written
file under the final name.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "flexcontact-trajectory"
FORMAT_VERSION = 1

_ARRAYS = ("t", "q", "v", "impulses", "gaps", "normal_velocity", "active", "kinetic_energy",
           "newton_iterations", "status", "u")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = ""):
    """Yield a temporary path next to ``path``; rename it to ``path`` on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix + ".tmp", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating,)):
        v = float(x)
        return v if np.isfinite(v) else None
    if isinstance(x, float):
        return x if np.isfinite(x) else None
    if isinstance(x, np.ndarray) or hasattr(x, "__array__"):
        return _jsonable(np.asarray(x).tolist())
    if isinstance(x, (np.bool_,)):
        return bool(x)
    return x


def write_json(path, data: dict) -> None:
    """Write ``data`` as indented JSON, atomically (NaN/inf become null)."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(_jsonable(data), indent=2) + "\n")


def save_trajectory(traj, path, attrs: dict | None = None) -> None:
    """Write a ``Trajectory`` to HDF5 (datasets per field, ``records/`` group, JSON attrs)."""
    import h5py

    from . import __version__

    traj = traj.to_numpy()
    with atomic_path(path, ".h5") as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["flexcontact_version"] = __version__
            f.attrs["h"] = traj.h
            f.attrs["save_every"] = traj.save_every
            f.attrs["meta"] = json.dumps(_jsonable(traj.meta))
            for key, value in (attrs or {}).items():
                f.attrs[key] = json.dumps(_jsonable(value))
            for name in _ARRAYS:
                f.create_dataset(name, data=np.asarray(getattr(traj, name)), compression="gzip",
                                 compression_opts=4)
            grp = f.create_group("records")
            for name, value in traj.records.items():
                grp.create_dataset(name, data=np.asarray(value), compression="gzip",
                                   compression_opts=4)


def load_trajectory(path):
    """Read a trajectory written by ``save_trajectory`` (or ``Trajectory.save``)."""
    import h5py

    from .integrate import Trajectory

    with h5py.File(path, "r") as f:
        if f.attrs.get("format") != FORMAT:
            raise ValueError(f"{path} is not a flexcontact trajectory file")
        fields = {name: f[name][()] for name in _ARRAYS}
        records = {name: f["records"][name][()] for name in f["records"]}
        meta = json.loads(f.attrs["meta"])
        h = float(f.attrs["h"])
        save_every = int(f.attrs["save_every"])
    return Trajectory(**fields, records=records, h=h, save_every=save_every, meta=meta)


def read_attrs(path) -> dict:
    """The JSON attributes of a trajectory file, decoded."""
    import h5py

    out = {}
    with h5py.File(path, "r") as f:
        for key, value in f.attrs.items():
            if isinstance(value, str):
                try:
                    out[key] = json.loads(value)
                except json.JSONDecodeError:
                    out[key] = value
            else:
                out[key] = value.item() if hasattr(value, "item") else value
    return out
