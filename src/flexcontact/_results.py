"""The base of flexcontact's small frozen result types (the analysis' impacts,
transitions, rounds and phases; the reproduction's claim results).

A result is a frozen dataclass with ``to_dict()`` (its JSON form) that also reads as
that mapping: ``r["key"]``, ``"key" in r``, iteration over the keys, ``len``, ``keys``,
``get``, so code written against the JSON documents reads the objects as well.
Equality is the dataclass's (``r == r.to_dict()`` is False: compare ``to_dict()``).
"""

from __future__ import annotations

import dataclasses


class Result:
    """Mapping-style read access over ``to_dict()`` (by default every field, in order);
    a subclass that writes another JSON form overrides ``to_dict`` only."""

    def to_dict(self) -> dict:
        """The result as a JSON-ready dict (field name -> value)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def keys(self) -> tuple[str, ...]:
        """The keys of ``to_dict()``, in order."""
        return tuple(self.to_dict())

    def get(self, key: str, default=None):
        """The value of ``key``, or ``default`` if there is none."""
        return self.to_dict().get(key, default)

    def __getitem__(self, key: str):
        return self.to_dict()[key]

    def __contains__(self, key) -> bool:
        return key in self.keys()

    def __iter__(self):
        return iter(self.keys())

    def __len__(self) -> int:
        return len(self.keys())
