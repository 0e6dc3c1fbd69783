"""Atomic file writes and the conversion of results to JSON values, shared by the units
that write files (``integrate``'s trajectory files, ``io``, the sweep's store).

Every writer is atomic: it writes a temporary file in the destination folder and renames
it into place, so an interrupted run never leaves a half-written file under the final
name.
"""

from __future__ import annotations

import contextlib
import os
import secrets
from pathlib import Path
from typing import Any

import numpy as np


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


def jsonable(x: Any) -> Any:
    """``x`` as JSON values: dicts (keys as strings), lists, numbers, strings, booleans;
    NumPy/JAX scalars and arrays as numbers and lists, NaN and inf as None; an object
    with a ``to_dict()`` method (the analysis' result types, claims) as its dict."""
    if callable(getattr(x, "to_dict", None)):
        return jsonable(x.to_dict())
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating,)):
        v = float(x)
        return v if np.isfinite(v) else None
    if isinstance(x, float):
        return x if np.isfinite(x) else None
    if isinstance(x, np.ndarray) or hasattr(x, "__array__"):
        return jsonable(np.asarray(x).tolist())
    if isinstance(x, (np.bool_,)):
        return bool(x)
    return x
