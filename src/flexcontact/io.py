"""Reading and writing results: trajectories in HDF5, summaries in JSON.

Every writer is atomic: it writes a temporary file in the destination folder
and renames it into place, so an interrupted run never leaves a half-written
file under the final name.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "flexcontact-trajectory"
"""Value of the ``format`` attribute of every trajectory file (checked on reading)."""
FORMAT_VERSION = 1
"""Version of the trajectory file layout, the ``format_version`` attribute."""

_ARRAYS = ("t", "q", "v", "impulses", "gaps", "normal_velocity", "active", "kinetic_energy",
           "newton_iterations", "status", "u")


def _new_temp(folder: Path, prefix: str, suffix: str) -> Path:
    """Create an empty, unique file in ``folder`` and return its path.

    Unlike ``tempfile.mkstemp`` (always mode 0600) the file is created with mode 0666 less
    the umask (and the folder's default ACL), so the final file gets the permissions any
    other program's output would get.
    """
    for _ in range(100):
        tmp = folder / f"{prefix}{secrets.token_hex(6)}{suffix}"
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            continue
        os.close(fd)
        return tmp
    raise FileExistsError(f"no free temporary name {prefix}*{suffix} in {folder}")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "", *, exclusive: bool = False):
    """Yield a temporary path next to ``path``; rename it to ``path`` on success.

    A context manager: write to the yielded path inside the ``with`` block; on an
    exception the temporary is removed and ``path`` is left as it was.

    Args:
        path: the final file (its folder is created if missing).
        suffix: ending of the temporary's name (before ``.tmp``), e.g. ``".h5"``.
        exclusive: ``path`` must not exist yet; it is created with its full content in
            one step (a hard link of the temporary), and ``FileExistsError`` is raised if
            another writer created it first.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _new_temp(path.parent, f".{path.name}.", suffix + ".tmp")
    try:
        yield tmp
        if exclusive:
            _link_exclusive(tmp, path)
        else:
            os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)


def _link_exclusive(tmp: Path, path: Path) -> None:
    try:
        os.link(tmp, path)
    except FileExistsError:
        raise
    except OSError:  # a file system without hard links: claim the name, then fill it
        os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        os.replace(tmp, path)


def _jsonable(x: Any) -> Any:
    if callable(getattr(x, "to_dict", None)):  # the analysis' result types, claims
        return _jsonable(x.to_dict())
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


def write_json(path, data: dict, *, exclusive: bool = False) -> None:
    """Write ``data`` as indented JSON, atomically (NaN/inf become null).

    Args:
        path: the JSON file.
        data: a dict of JSON-able values, NumPy/JAX scalars and arrays (written as lists).
        exclusive: refuse (``FileExistsError``) if ``path`` exists (see ``atomic_path``).
    """
    with atomic_path(path, exclusive=exclusive) as tmp:
        tmp.write_text(json.dumps(_jsonable(data), indent=2) + "\n")


#: HDF5 filters of every dataset: byte shuffle then gzip level 1 (standard filters; on
#: paper-8.1's 6 rounds 14.0 MB in 0.29 s CPU, against 16.9 MB in 0.48 s with gzip 4).
_FILTERS = {"compression": "gzip", "compression_opts": 1, "shuffle": True}


def save_trajectory(traj, path, attrs: dict | None = None) -> None:
    """Write a ``Trajectory`` to HDF5, atomically.

    One dataset (shuffle + gzip) per array field (``t``, ``q``, ``v``, ``impulses``, ``gaps``,
    ``normal_velocity``, ``active``, ``kinetic_energy``, ``newton_iterations``,
    ``status``, ``u``; shapes as in ``Trajectory``), the controller records in the group
    ``records/``, and the attributes ``format``, ``format_version``,
    ``flexcontact_version``, ``h``, ``save_every`` and ``meta`` (JSON).

    Args:
        traj: the ``Trajectory``.
        path: the ``.h5`` file.
        attrs: further file attributes, each written as JSON (read back by
            ``read_attrs``).
    """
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
                f.create_dataset(name, data=np.asarray(getattr(traj, name)), **_FILTERS)
            grp = f.create_group("records")
            for name, value in traj.records.items():
                grp.create_dataset(name, data=np.asarray(value), **_FILTERS)


def load_trajectory(path):
    """Read a trajectory written by ``save_trajectory`` (or ``Trajectory.save``).

    Returns:
        the ``Trajectory``, with NumPy arrays.

    Raises:
        ValueError: where the file is not a flexcontact trajectory file.
    """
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
    """The attributes of a trajectory file as a dict, JSON values decoded (``meta`` and
    those ``save_trajectory`` was given as ``attrs``)."""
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
