"""A hash of flexcontact's own source, without importing JAX (the warm-start keys of
``flexcontact._warm`` and the resident server's address, ``flexcontact._server``)."""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

#: flexcontact's own folder (the package whose source ``package_hash`` reads).
PACKAGE_ROOT = Path(__file__).resolve().parent


@functools.cache
def package_hash() -> str:
    """SHA-256 of the paths and contents of the package's files, its code and its data
    (the scenarios' TOML files), compiled bytecode apart: any change is a new hash. About
    10 ms, once per process."""
    h = hashlib.sha256()
    for path in sorted(PACKAGE_ROOT.rglob("*")):
        if "__pycache__" in path.parts or path.suffix == ".pyc" or not path.is_file():
            continue
        h.update(str(path.relative_to(PACKAGE_ROOT)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()
