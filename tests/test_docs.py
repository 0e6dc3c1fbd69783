"""Every Python block of the tutorials runs, in order, in one namespace."""

import importlib.util
import re
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parent.parent / "docs"


def _blocks(name):
    text = (DOCS / name).read_text()
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


@pytest.mark.parametrize("name, n_blocks, expect", [
    ("your-own-system.md", 5, ["constrained on", "Proposition 2"]),
    ("stability.md", 1, []),
    ("../README.md", 3, []),
    pytest.param("mjcf.md", 3, ["shoulder", "status: ok", "refused:", "'float'"],
                 marks=pytest.mark.skipif(importlib.util.find_spec("mujoco") is None,
                                          reason="mujoco is not installed (the mujoco extra)")),
])
def test_tutorial_code_runs(name, n_blocks, expect, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # examples may write files
    blocks = _blocks(name)
    assert len(blocks) >= n_blocks
    namespace = {"__name__": "tutorial"}
    for i, code in enumerate(blocks):
        try:
            exec(compile(code, f"{name}[block {i + 1}]", "exec"), namespace)
        except Exception as exc:  # noqa: BLE001  (name the block that failed)
            raise AssertionError(f"{name}: block {i + 1} failed: {exc!r}\n{code}") from exc
    out = capsys.readouterr().out
    for word in expect:
        assert word in out
