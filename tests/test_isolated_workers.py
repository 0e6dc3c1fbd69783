"""The processes the package starts import only the package (issue 33, item 2).

A ``matplotlib.py`` planted in the working folder of ``flexcontact run`` would be imported
by a figure worker started as ``python -m ...`` there; the workers start with ``-P``.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

PLANTED = "import pathlib; pathlib.Path(__file__).with_name('PLANTED_RAN').write_text('x')\n"


@pytest.mark.parametrize("module", ["matplotlib", "numpy"])
def test_a_module_planted_in_the_working_folder_is_never_imported(tmp_path, module):
    exe = Path(sys.executable).parent / "flexcontact"
    if not exe.exists():
        pytest.skip("the flexcontact console script is not installed beside this python")
    (tmp_path / f"{module}.py").write_text(PLANTED)
    env = {k: v for k, v in os.environ.items() if k != "FLEXCONTACT_SERVER"}
    env["FLEXCONTACT_SERVER"] = "0"  # this process, not a warm server started elsewhere
    res = subprocess.run([str(exe), "run", "flexible-joint-stop", "--set", "rounds=1",
                          "--out", "out", "--no-progress", "--refine", "0"],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    assert (tmp_path / "out" / "task.png").stat().st_size > 10_000  # the worker drew
    assert not (tmp_path / "PLANTED_RAN").exists()
