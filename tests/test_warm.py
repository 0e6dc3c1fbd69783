"""Warm starts of the small JAX programs (``flexcontact._warm.warm_jit``): a second
process reuses the program the first one exported, without tracing the function, and
gets the same values, bit for bit."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest

import flexcontact as fc
from flexcontact._warm import warm_jit, warm_key

# The start of a child process: ``warm`` is the warm_jit under test, its function
# replaced by one that counts its traces (the key keeps the function's name).
_COUNTING = r"""
import json
import jax.numpy as jnp
import numpy as np
import flexcontact as fc
from flexcontact.integrate import _loop, _simulate

warm = {warm}
inner = warm._fn
traced = []

def counting(*args):
    traced.append(1)
    return inner(*args)

warm._fn = counting
sc = fc.scenarios.load("flexible-joint-stop")
"""

_CHILD = _COUNTING.format(warm="_simulate._initial_quantities_jit") + r"""
args = (sc.system, jnp.asarray(sc.q0), jnp.asarray(sc.v0), sc.controller)
got = warm(*args)
ref = warm._jit(*args)  # plain filter_jit of the function, traced in this process
same = sorted(got) == sorted(ref) and all(
    np.array_equal(np.asarray(got[k]), np.asarray(ref[k]), equal_nan=True) for k in ref)
print(json.dumps({"traced": len(traced), "same": bool(same), "kept": len(warm._programs)}))
"""


def _child(cache, script=_CHILD, **env):
    full = dict(os.environ, FLEXCONTACT_C_CACHE=str(cache), **env)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         env=full, check=True, timeout=600)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_a_second_process_calls_the_exported_program_without_tracing(tmp_path):
    first = _child(tmp_path)
    assert first == {"traced": 1, "same": True, "kept": 1}
    assert list(tmp_path.glob("fc_*.export")), "nothing was saved"
    second = _child(tmp_path)
    assert second == {"traced": 0, "same": True, "kept": 1}
    # turned off: plain filter_jit (of the function itself), nothing kept
    off = _child(tmp_path, FLEXCONTACT_WARM="0")
    assert off == {"traced": 0, "same": True, "kept": 0}


def _double(x):
    return {"y": 2.0 * x["a"], "z": jnp.sum(x["a"])}


def test_warm_jit_matches_filter_jit_and_keys_by_structure(tmp_path, monkeypatch):
    monkeypatch.setenv("FLEXCONTACT_C_CACHE", str(tmp_path))
    fn = warm_jit(_double)
    a = {"a": jnp.asarray(np.arange(3.0))}
    np.testing.assert_array_equal(fn(a)["y"], [0.0, 2.0, 4.0])
    assert float(fn(a)["z"]) == 3.0
    # another shape is another program; other values are the same program
    assert fn({"a": jnp.asarray(np.ones(5))})["y"].shape == (5,)
    assert float(fn({"a": jnp.asarray(np.full(3, 2.0))})["z"]) == 6.0
    assert len(list(tmp_path.glob("fc_*.export"))) == 2
    assert warm_key(("name", a)) == warm_key(("name", {"a": jnp.zeros(3)}))
    assert warm_key(("name", a)) != warm_key(("name", {"a": jnp.zeros(4)}))
    with pytest.raises(ValueError, match="named module-level function"):
        warm_jit(lambda x: x)


def test_a_structure_of_user_functions_is_traced_in_every_process(tmp_path, monkeypatch):
    """A model of the user's own functions has no key: plain filter_jit, nothing saved."""
    from flexcontact.integrate import _simulate
    from flexcontact.model import ContactSystem, HalfPlane, LagrangianModel

    monkeypatch.setenv("FLEXCONTACT_C_CACHE", str(tmp_path))
    model = LagrangianModel(lambda q, p: jnp.eye(2) * p["m"],
                            lambda q, p: 9.81 * p["m"] * q[1], n=2, params={"m": 1.0})
    system = ContactSystem(model, [HalfPlane([0.0, 1.0], 0.0)])
    q0, v0 = np.array([0.0, 1.0]), np.zeros(2)
    q, v = fc.integrate.check_initial_state(system, q0, v0)
    np.testing.assert_array_equal(q, q0)
    init = _simulate._initial_quantities_jit(system, jnp.asarray(q0), jnp.asarray(v0))
    assert float(init["gap"][0]) == 1.0 and float(init["ke"]) == 0.0
    assert not list(tmp_path.glob("fc_*.export"))


_CHILD_CARRY = _COUNTING.format(warm="_loop._init_jit") + r"""
carry = warm(sc.system, sc.stepper, sc.controller, jnp.asarray(0.0), jnp.asarray(sc.q0),
             jnp.asarray(sc.v0))
print(json.dumps({"traced": len(traced), "k": int(carry.k), "kept": warm._programs.popitem()[1]}))
"""


def test_an_equinox_output_is_refused_once_and_the_refusal_kept(tmp_path):
    """The initial carry (an Equinox module: its tree does not survive pickling) is not
    exported; the first process finds that out (one export attempt), the next ones read
    the refusal and go straight to filter_jit."""
    assert _child(tmp_path, _CHILD_CARRY) == {"traced": 1, "k": 0, "kept": False}
    assert _child(tmp_path, _CHILD_CARRY) == {"traced": 0, "k": 0, "kept": False}


def test_a_check_program_agrees_with_filter_jit_to_round_off(tmp_path, monkeypatch):
    """The controller's path check (``check=True``: XLA at ``CHECK_OPTIONS``) gives the
    Newton path of ``filter_jit`` at XLA's default level to round-off."""
    from flexcontact.control import _switching

    monkeypatch.setenv("FLEXCONTACT_C_CACHE", str(tmp_path))
    sc = fc.scenarios.load("paper-8.1", rounds=1)
    warm = _switching._path_check_jit
    assert warm._check
    args = (sc.controller, jnp.asarray(sc.q0[:2]), jnp.asarray(np.linspace(0.0, 10.0, 50)))
    got, ref = warm(*args), warm._jit(*args)
    for a, b in zip(got, ref, strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-13)


def test_the_in_process_signature_separates_what_the_key_separates():
    """``signature`` (the in-process memo of ``warm_key``): equal for other array values,
    different for another shape, dtype, weak type or static value (-0.0 against 0.0
    included), and the memo gives the key computed afresh."""
    from flexcontact import _warm

    sc = fc.scenarios.load("bouncing-ball")
    strong, weak = jnp.asarray(np.float64(2.0)), jnp.asarray(2.0)
    assert weak.weak_type and not strong.weak_type
    a = (sc.system, np.zeros(3), strong, 0.0)
    same = (sc.system, np.ones(3), jnp.asarray(np.float64(5.0)), 0.0)
    others = [(sc.system, np.zeros(4), strong, 0.0),
              (sc.system, np.zeros(3, np.int32), strong, 0.0),
              (sc.system, np.zeros(3), weak, 0.0), (sc.system, np.zeros(3), strong, -0.0),
              (fc.scenarios.load("bouncing-ball", e=0.3).system, np.zeros(3), strong, 0.0)]
    assert _warm.signature(a) == _warm.signature(same)
    assert warm_key(a) == warm_key(same) == _warm._warm_key(same)
    for other in others[:4]:
        assert _warm.signature(other) != _warm.signature(a)
        assert warm_key(other) == _warm._warm_key(other)
    assert warm_key(others[3]) != warm_key(a)  # a static -0.0 is not a static 0.0
    # another parameter value of the same structure (an array leaf): the same key
    assert warm_key(others[4]) == warm_key(a)


def test_the_signature_separates_static_fields_by_their_text():
    """Static fields compare with == in a tree's equality (0.0 == -0.0, 2 == True): the
    signature tells them apart, as the key does."""
    import equinox as eqx

    from flexcontact import _warm

    class Offset(eqx.Module):
        offset: object = eqx.field(static=True)
        x: object = None

    trees = [(Offset(0.0, np.zeros(2)),), (Offset(-0.0, np.zeros(2)),),
             (Offset(2, np.zeros(2)),), (Offset(True, np.zeros(2)),)]
    sigs = [_warm.signature(t) for t in trees]
    assert len(set(sigs)) == 4
    assert warm_key(trees[1]) == _warm._warm_key(trees[1]) != warm_key(trees[0])


_LAPACK_CHILD = r"""
import json, sys
import jax.numpy as jnp
import numpy as np
import flexcontact as fc
from flexcontact._warm import warm_jit
from flexcontact.integrate import _simulate

from flexcontact import _warm

warm = _simulate._initial_quantities_jit
inner, traced = warm._fn, []
warm._fn = lambda *args: traced.append(1) or inner(*args)
sc = fc.scenarios.load("flexible-joint-stop")  # the controller's path check
init = warm(sc.system, jnp.asarray(sc.q0), jnp.asarray(sc.v0), sc.controller)
plain = "scipy.linalg" not in sys.modules

def solve(a, b):
    return jnp.linalg.solve(a, b)  # 10 x 10: LAPACK's getrf

a = np.eye(10) * 3.0 + np.arange(100.0).reshape(10, 10) / 100.0
b = np.arange(10.0)
x = np.asarray(warm_jit(solve)(jnp.asarray(a), jnp.asarray(b)))
print(json.dumps({"plain": plain, "rate": _simulate.control_rate(init["control_rate"]),
                  "error": float(np.max(np.abs(x - np.linalg.solve(a, b)))),
                  "traced": len(traced), "guarded": _warm._GUARDED}))
"""


def test_a_warm_process_lowers_programs_without_lapack_without_initialising_it(tmp_path):
    """The initial quantities and the path check call no LAPACK kernel, so a process
    that finds them exported does not initialise JAX's LAPACK kernels (which imports
    scipy.linalg, about 0.4 s); a program that calls one still gets them. The loop rate,
    its eigenvalues by NumPy, is the controller's own ``loop_rate``."""
    first = _child(tmp_path, _LAPACK_CHILD)
    second = _child(tmp_path, _LAPACK_CHILD)
    assert first["traced"] == 1 and second["traced"] == 0  # exported, then loaded
    assert second["guarded"] is True and second["plain"] is True
    assert first["error"] < 1e-12 and second["error"] < 1e-12
    sc = fc.scenarios.load("flexible-joint-stop")
    want = float(sc.controller.loop_rate(jnp.asarray(sc.q0)))
    assert second["rate"] == pytest.approx(want, rel=1e-12) and want > 0
