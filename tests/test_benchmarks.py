"""The benchmark scripts' own checks (their numbers are measured by running them, not
here): the accelerator study of ``sweep_throughput.py --device`` refuses a machine
without an accelerator and a bad study before anything is built or compiled."""

import subprocess
import sys
import time
from pathlib import Path

import jax
import pytest

SCRIPT = Path(__file__).resolve().parent.parent / "benchmarks" / "sweep_throughput.py"


def _run(*args):
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True,
                         text=True, timeout=300)
    return out, time.perf_counter() - t0


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="an accelerator is present")
def test_the_device_study_refuses_a_machine_without_an_accelerator():
    out, wall = _run("--device")
    assert out.returncode != 0
    assert "no accelerator found" in out.stderr and "--allow-cpu" in out.stderr
    assert wall < 60  # nothing was built or compiled


def test_the_device_study_refuses_runs_that_are_not_whole_chunks():
    out, _ = _run("--device", "--allow-cpu", "--device-runs", "8", "6", "--device-chunk", "4")
    assert out.returncode != 0
    assert "--device-runs must be multiples of --device-chunk" in out.stderr
    assert "[8, 6]" in out.stderr
