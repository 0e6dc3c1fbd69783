"""Reading and writing results: trajectories in HDF5, summaries in JSON.

Every writer is atomic: it writes a temporary file in the destination folder
and renames it into place, so an interrupted run never leaves a half-written
file under the final name. The trajectory file itself is ``Trajectory.save`` and
``Trajectory.load``; ``save_trajectory`` and ``load_trajectory`` are the same.
"""

from __future__ import annotations

import json

import h5py

from ._files import atomic_path, jsonable
from .integrate import Trajectory

__all__ = ["FORMAT", "FORMAT_VERSION", "atomic_path", "load_trajectory", "read_attrs",
           "save_trajectory", "write_json"]

FORMAT = Trajectory.FILE_FORMAT
"""Value of the ``format`` attribute of every trajectory file (checked on reading)."""
FORMAT_VERSION = Trajectory.FILE_FORMAT_VERSION
"""Version of the trajectory file layout, the ``format_version`` attribute."""


def write_json(path, data: dict, *, exclusive: bool = False) -> None:
    """Write ``data`` as indented JSON, atomically (NaN/inf become null).

    Args:
        path: the JSON file.
        data: a dict of JSON-able values, NumPy/JAX scalars and arrays (written as lists).
        exclusive: refuse (``FileExistsError``) if ``path`` exists (see ``atomic_path``).
    """
    with atomic_path(path, exclusive=exclusive) as tmp:
        tmp.write_text(json.dumps(jsonable(data), indent=2) + "\n")


def save_trajectory(traj, path, attrs: dict | None = None) -> None:
    """Write a ``Trajectory`` (single or batched) to HDF5, atomically: ``traj.save``.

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
    traj.save(path, attrs=attrs)


def load_trajectory(path) -> Trajectory:
    """Read a trajectory written by ``save_trajectory`` (or ``Trajectory.save``):
    ``Trajectory.load``.

    Args:
        path: the ``.h5`` file.

    Returns:
        the ``Trajectory``, with NumPy arrays (batched if the saved one was).

    Raises:
        ValueError: where the file is not a flexcontact trajectory file.
    """
    return Trajectory.load(path)


def read_attrs(path) -> dict:
    """The attributes of a trajectory file as a dict, JSON values decoded (``meta`` and
    those ``save_trajectory`` was given as ``attrs``)."""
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
