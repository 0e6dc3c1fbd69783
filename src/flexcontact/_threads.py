"""A per-thread switch: a flag of a ``threading.local`` set within a ``with`` block."""

from __future__ import annotations

import contextlib
import threading


@contextlib.contextmanager
def switched(local: threading.local, name: str, value):
    """Within: ``local.<name>`` is ``value`` in this thread; its value before (False where
    it had none) is back after, also on an exception."""
    old = getattr(local, name, False)
    setattr(local, name, value)
    try:
        yield
    finally:
        setattr(local, name, old)
