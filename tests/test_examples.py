"""Every script of examples/ runs and checks itself (each asserts its own analytic or
physical reference and prints "status: ok")."""

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = sorted((Path(__file__).parent.parent / "examples").glob("*.py"))
#: Examples that need an optional extra: skipped where its package is missing.
NEEDS = {"arm_from_mjcf.py": "mujoco"}


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.name for p in EXAMPLES])
def test_example_runs(path):
    if path.name in NEEDS:
        pytest.importorskip(NEEDS[path.name])
    res = subprocess.run([sys.executable, str(path)], capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "status: ok" in res.stdout


def test_there_are_examples():
    assert len(EXAMPLES) >= 2
