"""The C compiler's flags: no FMA contraction by default (every operation rounds as in
eager JAX), a ``-ffp-contract=`` of ``FLEXCONTACT_CFLAGS`` chooses otherwise, and a run
built with FMA agrees with the default one to round-off."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest

import flexcontact as fc
from flexcontact._scalarize import compiler

pytestmark = pytest.mark.skipif(compiler() is None, reason="no C compiler")

_FLAGS = "import json; from flexcontact._scalarize._c import CFLAGS, QUICK_CFLAGS; " \
         "print(json.dumps([CFLAGS, QUICK_CFLAGS]))"


def _flags(**env):
    full = {k: v for k, v in os.environ.items() if k != "FLEXCONTACT_CFLAGS"}
    res = subprocess.run([sys.executable, "-c", _FLAGS], capture_output=True, text=True,
                         env={**full, **env}, check=True, timeout=300)
    return json.loads(res.stdout)


def test_no_contraction_unless_the_setting_chooses_one():
    cflags, quick = _flags()
    assert "-ffp-contract=off" in cflags and "-ffp-contract=off" in quick
    cflags, quick = _flags(FLEXCONTACT_CFLAGS="-O2 -ffp-contract=fast")
    assert cflags == quick
    assert "-ffp-contract=fast" in cflags and "-ffp-contract=off" not in cflags
    cflags, _ = _flags(FLEXCONTACT_CFLAGS="-O1")
    assert cflags[0] == "-O1" and "-ffp-contract=off" in cflags


@pytest.mark.parametrize("blank", [" ", "", "\t"])
def test_blank_cflags_count_as_unset(blank):
    """A blank FLEXCONTACT_CFLAGS gave no flags at all (an -O0 build): it is unset now."""
    assert _flags(FLEXCONTACT_CFLAGS=blank) == _flags()
    cflags, quick = _flags(FLEXCONTACT_CFLAGS=blank)
    assert cflags[:2] == ["-O2", "-march=native"] and quick[0] == "-O1"


_RUN = r"""
import json, numpy as np, flexcontact as fc
sc = fc.scenarios.load("paper-8.1", rounds=1)
tr = fc.simulate(sc, t_final=1.0, backend="c", progress=False)
print(json.dumps({"q": np.asarray(tr.q).tolist(), "backend": tr.meta["backend"]}))
"""


def test_a_run_with_fma_agrees_with_the_default_to_round_off(tmp_path):
    runs, objects = [], []
    for flags in ("-O1 -march=native", "-O1 -march=native -ffp-contract=fast"):
        env = dict(os.environ, FLEXCONTACT_CFLAGS=flags, FLEXCONTACT_C_CACHE=str(tmp_path))
        res = subprocess.run([sys.executable, "-c", _RUN], capture_output=True, text=True,
                             env=env, timeout=600)
        assert res.returncode == 0, res.stderr[-3000:]
        out = json.loads(res.stdout.strip().splitlines()[-1])
        assert out["backend"] == "c"
        runs.append(np.asarray(out["q"]))
        objects.append(len(list(tmp_path.glob("fc_*.so"))))
    # the second flags built objects of their own (the flags name the objects)
    assert objects[1] >= 2 * objects[0] > 0
    # paper-8.1's first second: free motion (no impact before t = 2.18 s)
    np.testing.assert_allclose(runs[1], runs[0], rtol=0, atol=1e-12)
    sc = fc.scenarios.load("paper-8.1", rounds=1)
    np.testing.assert_allclose(runs[0][0], np.asarray(jnp.asarray(sc.q0)), rtol=0, atol=0)
