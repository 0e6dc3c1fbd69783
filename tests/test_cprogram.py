"""Small programs on the C backend (``flexcontact._cprogram.CProgram``): simulate's
quantities at the initial state computed by a C object agree with XLA's program to
round-off, a second process reuses the emitted source without tracing, and where C
cannot be used the run takes XLA."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flexcontact as fc
from flexcontact._cprogram import CProgram
from flexcontact._scalarize import CBackendUnsupported, compiler
from flexcontact.integrate import _simulate

pytestmark = pytest.mark.skipif(compiler() is None, reason="no C compiler")


def _args(name):
    sc = fc.scenarios.load(name)
    return sc, (sc.system, jnp.asarray(sc.q0), jnp.asarray(sc.v0), sc.controller)


@pytest.mark.parametrize("name", ["paper-8.1", "flexible-arm-corner", "bouncing-ball",
                                  "flexible-joint-stop"])
def test_initial_quantities_by_c_agree_with_xla(name, tmp_path, monkeypatch):
    monkeypatch.setenv("FLEXCONTACT_C_CACHE", str(tmp_path))
    _, args = _args(name)
    got = CProgram(_simulate._initial_quantities)(*args)
    ref = _simulate._initial_quantities_jit._jit(*args)  # XLA, traced here
    got_leaves, got_def = jax.tree_util.tree_flatten(got)
    ref_leaves, ref_def = jax.tree_util.tree_flatten(ref)
    assert got_def == ref_def
    for a, b in zip(got_leaves, ref_leaves, strict=True):
        a, b = np.asarray(a), np.asarray(b)
        assert a.shape == b.shape and a.dtype == b.dtype
        scale = max(1.0, float(np.max(np.abs(b), initial=0.0)))
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-13 * scale, equal_nan=True)


def _module_level_double(x, y):
    return {"sum": 2.0 * x + y, "max": jnp.max(x)}


def test_a_program_is_emitted_once_per_structure_and_reused_from_the_cache(tmp_path,
                                                                           monkeypatch):
    monkeypatch.setenv("FLEXCONTACT_C_CACHE", str(tmp_path))
    prog = CProgram(_module_level_double)
    x, y = jnp.arange(3.0), jnp.ones(3)
    out = prog(x, y)
    np.testing.assert_array_equal(out["sum"], 2.0 * np.arange(3.0) + 1.0)
    assert float(out["max"]) == 2.0
    assert list(tmp_path.glob("fc_*.cprogram.pkl")), "the source was not kept"
    # a new object (as a new process has) finds the source: nothing is traced
    import flexcontact._cprogram as cp

    def no_trace(*a, **k):
        raise AssertionError("traced again")

    monkeypatch.setattr(cp, "emit_function", no_trace)
    again = CProgram(_module_level_double)(x + 1.0, y)  # new values, same structure
    np.testing.assert_array_equal(again["sum"], 2.0 * (np.arange(3.0) + 1.0) + 1.0)
    with pytest.raises(AssertionError, match="traced again"):
        CProgram(_module_level_double)(jnp.arange(4.0), jnp.ones(4))  # another shape


def _module_level_eigh(a):
    return jnp.linalg.eigh(a)[0]


def test_what_c_cannot_express_is_refused_before_any_compile(tmp_path, monkeypatch):
    monkeypatch.setenv("FLEXCONTACT_C_CACHE", str(tmp_path))
    prog = CProgram(_module_level_eigh)
    for _ in range(2):  # the refusal is kept
        with pytest.raises(CBackendUnsupported):
            prog.start(jnp.eye(2))
    assert not list(tmp_path.glob("fc_*.so"))


def test_an_object_that_cannot_be_built_gives_the_fallback(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("FLEXCONTACT_C_CACHE", str(blocker / "cache"))
    prog = CProgram(_module_level_double)
    x = jnp.arange(3.0)
    out = prog.start(x, x, fallback=lambda: "from the fallback").result()
    assert out == "from the fallback"
    with pytest.raises(CBackendUnsupported, match="cannot be used"):
        prog.start(x, x)  # not tried again in this process


_CHILD = r"""
import json, sys
import jax.numpy as jnp, numpy as np
import flexcontact as fc
from flexcontact.integrate import _simulate
import flexcontact._cprogram as cp
traced = []
inner = cp.emit_function
def counting(*a, **k):
    traced.append(1)
    return inner(*a, **k)
cp.emit_function = counting
def no_xla(*a, **k):
    raise AssertionError("XLA used for the initial quantities")
_simulate._initial_quantities_jit._prepare = no_xla  # start and the fallback's call
sc = fc.scenarios.load("paper-8.1", rounds=1)
tr = fc.simulate(sc, t_final=0.2, backend="c", progress=False)
print(json.dumps({"traced": len(traced), "gap0": [float(g) for g in tr.gaps[0]],
                  "backend": tr.meta["backend"]}))
"""


def test_simulate_on_c_computes_the_initial_quantities_by_c_and_warm_reuses_them(tmp_path):
    env = dict(os.environ, FLEXCONTACT_C_CACHE=str(tmp_path))
    runs = []
    for _ in range(2):
        res = subprocess.run([sys.executable, "-c", _CHILD], capture_output=True, text=True,
                             env=env, timeout=600)
        assert res.returncode == 0, res.stderr[-3000:]
        runs.append(json.loads(res.stdout.strip().splitlines()[-1]))
    # the first process traces the path check (scenario load) and the initial quantities
    assert [r["traced"] for r in runs] == [2, 0]
    assert runs[0]["backend"] == runs[1]["backend"] == "c"
    sc = fc.scenarios.load("paper-8.1", rounds=1)
    ref = np.asarray(sc.system.gap(jnp.asarray(sc.q0)))  # eager JAX
    np.testing.assert_allclose(runs[0]["gap0"], ref, rtol=0, atol=1e-14)
    assert runs[0]["gap0"] == runs[1]["gap0"]


@pytest.mark.parametrize("name", ["paper-8.1", "paper-8.3"])
def test_the_path_check_by_c_agrees_with_xla(name, tmp_path, monkeypatch):
    from flexcontact.control import _switching

    monkeypatch.setenv("FLEXCONTACT_C_CACHE", str(tmp_path))
    sc = fc.scenarios.load(name)
    ctrl = sc.controller
    x0 = jnp.asarray(sc.q0[: ctrl.n])
    ts = jnp.asarray(np.linspace(0.0, float(sc.t_final), 400))
    got = CProgram(_switching._path_check_c)(ctrl, x0, ts)
    ref = _switching._path_check_jit._jit(ctrl, x0, ts)  # XLA: the Jacobians by vmap
    assert len(got) == len(ref) == 6  # (the loop-rate terms at the samples last)
    got, ref = jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(ref)
    for a, b in zip(got, ref, strict=True):
        assert np.shape(a) == np.shape(b)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def test_an_unreachable_task_is_refused_alike_on_either_backend(tmp_path, monkeypatch):
    monkeypatch.setenv("FLEXCONTACT_C_CACHE", str(tmp_path))
    messages = {}
    for backend in ("c", "xla"):
        monkeypatch.setenv("FLEXCONTACT_BACKEND", backend)
        with pytest.raises(fc.ConfigError, match=r"unreachable at t = 6\.04 s") as err:
            fc.scenarios.load("paper-8.1", wall_x=1.3)
        messages[backend] = str(err.value)
        if backend == "c":
            assert list(tmp_path.glob("fc_*.so")), "the C program was not built"
    assert messages["c"] == messages["xla"]


def test_a_function_without_a_name_of_its_own_is_refused():
    with pytest.raises(ValueError, match="module-level"):
        CProgram(lambda v: 2.0 * v)


def test_a_foreign_entry_under_the_key_is_not_used(tmp_path, monkeypatch):
    import pickle

    monkeypatch.setenv("FLEXCONTACT_C_CACHE", str(tmp_path))
    x = jnp.arange(3.0)
    CProgram(_module_level_double)(x, x)
    (entry,) = tmp_path.glob("fc_*.cprogram.pkl")
    src, n_in, n_out, avals, out_def, out_static = pickle.loads(entry.read_bytes())
    entry.write_bytes(pickle.dumps((src, n_in + 1, n_out, avals, out_def, out_static)))
    out = CProgram(_module_level_double)(x, x)  # emitted again, not the wrong layout
    np.testing.assert_array_equal(out["sum"], 3.0 * np.arange(3.0))


def test_a_build_that_failed_is_not_tried_again_by_a_call_in_flight(tmp_path, monkeypatch):
    import threading

    import flexcontact._cprogram as cp

    monkeypatch.setenv("FLEXCONTACT_C_CACHE", str(tmp_path))
    builds, submitted = [], threading.Event()

    def failing(*a, **k):
        builds.append(1)
        submitted.wait(60)  # the second call is waiting when the build fails
        raise CBackendUnsupported("the C compiler failed: test")

    monkeypatch.setattr(cp, "build", failing)
    prog = CProgram(_module_level_double)
    x = jnp.arange(3.0)
    first = prog.start(x, x, fallback=lambda: "one")
    second = prog.start(x, x, fallback=lambda: "two")  # submitted before the first fails
    submitted.set()
    assert (first.result(), second.result()) == ("one", "two")
    assert builds == [1]


def test_a_scan_too_large_for_the_c_stack_is_refused():
    from flexcontact._scalarize import emit_function
    from flexcontact._scalarize._c import SCAN_MAX_ENTRIES

    xs = jnp.zeros((SCAN_MAX_ENTRIES + 1,))
    with pytest.raises(CBackendUnsupported, match="at most"):
        emit_function(lambda a, b: jax.lax.scan(lambda c, x: (c + x, c), a, b), (1.0, xs))


def test_a_run_whose_step_falls_back_to_xla_has_xla_first_values(tmp_path, monkeypatch):
    """With the step on XLA (Lemke's method has no C form), the first point is XLA's too,
    as in a run with backend = "xla", bit for bit (three-link-floor: C's initial gap
    velocity and kinetic energy differ from XLA's by about 1e-17)."""
    from flexcontact.integrate import MoreauJean, ZeroInput

    monkeypatch.setenv("FLEXCONTACT_C_CACHE", str(tmp_path))
    sc = fc.scenarios.load("three-link-floor")
    stepper = MoreauJean(h=float(sc.stepper.h), lcp_method="lemke")
    kw = dict(stepper=stepper, controller=ZeroInput(), t_final=0.02, progress=False)
    auto = fc.simulate(sc, backend="auto", **kw)
    xla = fc.simulate(sc, backend="xla", **kw)
    assert auto.meta["backend"] == "xla" and "does not apply" in auto.meta["backend_note"]
    for field in ("gaps", "normal_velocity", "kinetic_energy"):
        np.testing.assert_array_equal(np.asarray(getattr(auto, field))[0],
                                      np.asarray(getattr(xla, field))[0])
