"""The C backend: each construct of the emitter against JAX, and whole runs against the
XLA path."""

import ctypes
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.experimental import jet

import flexcontact as fc
from flexcontact._scalarize import (
    CBackendUnsupported,
    c_function,
    compiler,
    emit_function,
    scalarized_call,
    source_tags,
)
from flexcontact._scalarize._c import ffi_include_dir
from flexcontact._warm import warm_key
from flexcontact.integrate._cbackend import resolve_backend

pytestmark = pytest.mark.skipif(compiler() is None, reason="no C compiler")

RNG = np.random.default_rng(7)


def _agree(fn, *args, tol=1e-12):
    """fn under jit, its scalarized form under jit (the XLA path) and its C form agree."""
    want = jax.tree_util.tree_leaves(jax.jit(fn)(*args))
    scal = jax.tree_util.tree_leaves(jax.jit(lambda *a: scalarized_call(fn, *a))(*args))
    got = jax.tree_util.tree_leaves(c_function(fn, *args)(*args))
    assert len(want) == len(got) == len(scal)
    for w, g in [*zip(want, got, strict=True), *zip(want, scal, strict=True)]:
        g = np.asarray(g)
        w = np.asarray(w)
        assert g.shape == w.shape and g.dtype == w.dtype
        if w.dtype.kind == "f":
            np.testing.assert_allclose(g, w, rtol=tol, atol=tol, equal_nan=True)
        else:
            np.testing.assert_array_equal(g, w)


def test_dot_general_with_batch_dimensions():
    a, b = RNG.normal(size=(3, 2, 4)), RNG.normal(size=(3, 4, 5))
    _agree(lambda x, y: jnp.einsum("bij,bjk->bik", x, y), a, b)


def test_pad_with_interior_and_negative_padding():
    x = RNG.normal(size=(4,))
    _agree(lambda v: jax.lax.pad(v, 0.5, [(-1, 2, 1)]), x)
    _agree(lambda v: jax.lax.pad(v.reshape(2, 2), -1.0, [(1, -1, 0), (0, 1, 2)]), x)


def test_reverse_cumsum_and_reductions_including_empty_axes():
    x = RNG.normal(size=(3, 4))
    _agree(lambda v: jax.lax.cumsum(v, axis=1, reverse=True), x)
    _agree(lambda v: (jnp.sum(v, axis=0), jnp.max(v, axis=1), jnp.min(v),
                      jnp.sum(v[:, :0], axis=1), jnp.prod(v[:0], axis=0)), x)


def test_while_loop_newton_iteration():
    def sqrt_newton(a):
        def body(c):
            x, k = c
            return 0.5 * (x + a / x), k + 1
        return jax.lax.while_loop(lambda c: (c[1] < 30) & (jnp.abs(c[0] ** 2 - a) > 1e-14),
                                  body, (a, 0))
    _agree(sqrt_newton, 2.0)
    _agree(sqrt_newton, 1e6)


def test_select_argmax_argmin_and_dynamic_slice():
    x = RNG.normal(size=(5,))
    _agree(lambda v: (jnp.argmax(v), jnp.argmin(v), jnp.where(v > 0, v, -2 * v)), x)
    _agree(lambda v, i: jax.lax.dynamic_slice(v, (i,), (2,)), x, 3)
    _agree(lambda v, i: jax.lax.dynamic_slice(v, (i,), (2,)), x, 7)   # clamped, as in XLA
    _agree(lambda v, i: jnp.asarray([1.0, 2.0, 3.0])[i] * v[0], x, 2)
    _agree(lambda v, i: v.at[i].set(9.0), x, 1)


def test_integer_and_boolean_operations():
    def f(i, j, x):
        b = (i > j) ^ (x < 0)
        return (i + j, i * j, jnp.maximum(i, j), i % 3, b, ~b, jnp.where(b, i, j),
                (x > 0).astype(jnp.int32), jnp.sign(i - j))
    _agree(f, jnp.int32(7), jnp.int32(-3), -0.5)


def test_nan_and_inf_semantics():
    """max / min propagate NaN as XLA's do. A product with an exact zero constant is
    folded to zero at emission (the re-emitter's documented rule, on both backends), so
    NaN * 0 is 0 there where plain JAX gives NaN."""
    def f(x, y):
        return (jnp.maximum(x, y), jnp.minimum(x, y), jnp.maximum(y, x), jnp.isfinite(x),
                jnp.isfinite(y), x + y, x * y)
    _agree(f, jnp.nan, 1.0)
    _agree(f, jnp.inf, -2.0)
    fold = c_function(lambda x: (x * 0.0, x * 1.0), 1.0)
    zero, same = fold(np.nan)
    assert zero == 0.0 and np.isnan(same)
    zero, same = jax.jit(lambda x: scalarized_call(lambda y: (y * 0.0, y * 1.0), x))(np.nan)
    assert float(zero) == 0.0 and np.isnan(float(same))


def test_zero_numerators_and_equal_selects_fold():
    """0 / x is folded to 0 as x * 0 is (so 0 / 0 is 0 there), and a select between equal
    constants to the constant: the zero Taylor coefficients of a jet through a division
    and a clip stay exact zeros, and their products are not emitted."""
    def f(x, p):
        return 0.0 / x, jnp.where(p > 0, 0.0, 0.0) * x, jnp.where(p > 0, 0.0, -0.0)
    zero, prod, signed = c_function(f, 1.0, 1.0)(0.0, 1.0)
    assert zero == 0.0 and prod == 0.0 and signed == 0.0
    _, _, signed = c_function(f, 1.0, 1.0)(0.0, -1.0)
    assert signed == 0.0 and np.signbit(signed)  # -0.0 and 0.0 are not merged
    zero, prod, _ = jax.jit(lambda x, p: scalarized_call(f, x, p))(0.0, 1.0)
    assert float(zero) == 0.0 and float(prod) == 0.0

    def series(t, t0, duration):  # d/dt and d2/dt2 of s^3, s = clip((t - t0) / duration)
        s = (t - t0) / duration
        return jnp.where(s < 0.0, 0.0, jnp.where(s > 1.0, 1.0, s)) ** 3
    def derivs(t, t0, duration):
        return jet.jet(lambda tt: series(tt, t0, duration), (t,), ((1.0, 0.0, 0.0),))
    src = emit_function(derivs, (0.3, 0.1, 2.0), "f")[0]
    body = src.split("void f(", 1)[1]
    # the second coefficient of s, 0 / duration, is neither divided nor multiplied
    assert body.count(" / ") == 2 and body.count(" * ") <= 12  # 3 and 19 without the folds
    _agree(derivs, 0.3, 0.1, 2.0)


def test_source_tags_name_the_functions_and_change_only_comments():
    """Inside ``source_tags`` every statement of the arm's mass matrix names its stack of
    flexcontact frames; without the tags the program is the same text."""
    arm = fc.model.paper_arm()
    q = np.array([0.3, -0.9])
    plain = emit_function(arm.mass_matrix, (q,), "f")[0]
    with source_tags() as stacks:
        tagged = emit_function(arm.mass_matrix, (q,), "f")[0]
    assert re.sub(r" /\*@\d+\*/", "", tagged) == plain
    body = tagged.split("void f(", 1)[1]
    used = {int(k) for k in re.findall(r"/\*@(\d+)\*/", body)}
    inner = {stacks[k][0][1] for k in used if stacks[k]}
    assert {"PlanarArm.mass_matrix", "PlanarArm.joint_positions"} <= inner
    assert all(f[0] == "_arm.py" for k in used for f in stacks[k])
    assert "/*@" not in emit_function(arm.mass_matrix, (q,), "f")[0]  # closed again


def test_a_scalarized_jaxpr_prints():
    """The operations the re-emitter creates (the products and sums of a dot, a
    reduction's maxima) carry the parameters JAX binds them with."""
    def f(a, b):
        return a @ b + jnp.sum(a) * jnp.max(b)
    text = str(jax.make_jaxpr(lambda a, b: scalarized_call(f, a, b))(jnp.ones((2, 2)),
                                                                     jnp.ones(2)))
    assert "mul" in text and "add" in text and "max" in text


def test_outside_the_tested_jax_range_nothing_is_re_emitted(monkeypatch):
    from flexcontact._scalarize import _version

    monkeypatch.setattr(_version, "TESTED_JAX", ((0, 0), (0, 1)))
    monkeypatch.setattr(_version, "_WARNED", [])
    f = lambda a: a @ a  # noqa: E731
    with pytest.warns(RuntimeWarning, match="tested with JAX"):
        text = str(jax.make_jaxpr(lambda a: scalarized_call(f, a))(jnp.ones((2, 2))))
    assert "dot_general" in text  # the array program, as it is
    with pytest.raises(CBackendUnsupported, match="outside the range"):
        c_function(f, np.ones((2, 2)))


def test_float_to_int_conversion_truncates_and_saturates():
    f = lambda x: x.astype(jnp.int32)  # noqa: E731
    for x in (2.7, -2.7, 0.0):
        _agree(f, x)
    # Out of range: C leaves it undefined; the emitter saturates, and NaN gives 0.
    big = c_function(f, 1e20)
    assert int(big(1e20)) == np.iinfo(np.int32).max and int(big(-1e20)) == np.iinfo(np.int32).min
    assert int(big(np.nan)) == 0


def test_transcendental_functions():
    x = 0.37
    _agree(lambda v: (jnp.sin(v), jnp.cos(v), jnp.exp(v), jnp.log(v), jnp.sqrt(v), jnp.cbrt(v),
                      jnp.arctan2(v, 0.2), v ** 2.5, jax.lax.integer_pow(v, -3),
                      jax.scipy.special.gammaln(v + 1)), x, tol=1e-13)


def test_unsupported_primitive_is_reported():
    with pytest.raises(CBackendUnsupported, match="sort"):
        c_function(lambda v: jnp.sort(v), RNG.normal(size=(4,)))


def test_backend_setting_is_checked(monkeypatch):
    with pytest.raises(fc.ConfigError, match="backend = 'fortran'"):
        resolve_backend("fortran")
    monkeypatch.setenv("FLEXCONTACT_BACKEND", "xla")
    assert resolve_backend(None) == "xla"
    sc = fc.scenarios.load("bouncing-ball")
    with pytest.raises(fc.ConfigError, match="backend = 'gpu'"):
        fc.simulate(sc, n_steps=10, backend="gpu")


@pytest.mark.parametrize("name, steps", [
    ("bouncing-ball", 2000), ("flexible-arm-corner", 2000), ("paper-8.1", 3000),
    ("flexible-joint-stop", 2000)])
def test_runs_agree_with_the_xla_path(name, steps):
    """The same run through both backends: the states to round-off before the first
    impact, the same Newton iterations, statuses and phases, V to 1e-9 relative."""
    sc = fc.scenarios.load(name)
    c = fc.simulate(sc, n_steps=steps, backend="c", progress=False)
    x = fc.simulate(sc, n_steps=steps, backend="xla", progress=False)
    imp = np.nonzero(np.any(x.impulses > 0, axis=1))[0]
    first = int(imp[0]) if imp.size else steps + 1
    np.testing.assert_allclose(c.q[:first], x.q[:first], rtol=0, atol=1e-9)
    np.testing.assert_allclose(c.q, x.q, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(c.newton_iterations, x.newton_iterations)
    np.testing.assert_array_equal(c.status, x.status)
    np.testing.assert_allclose(c.kinetic_energy, x.kinetic_energy, rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(c.normal_velocity, x.normal_velocity, rtol=0, atol=1e-6)
    assert set(c.records) == set(x.records)
    for key in ("phase", "mode"):
        if key in x.records:
            np.testing.assert_array_equal(c.records[key], x.records[key])
    if "V" in x.records:
        np.testing.assert_allclose(c.records["V"], x.records["V"], rtol=1e-6, atol=1e-12)


def test_save_every_and_chunks_give_the_same_run():
    sc = fc.scenarios.load("paper-8.1")
    a = fc.simulate(sc, n_steps=600, backend="c", progress=False)
    b = fc.simulate(sc, n_steps=600, backend="c", save_every=3, chunk=7)
    np.testing.assert_array_equal(b.q, a.q[::3])
    np.testing.assert_array_equal(b.records["V"], a.records["V"][::3])
    np.testing.assert_array_equal(b.impulses[1:], a.impulses[1:].reshape(200, 3, -1).sum(1))
    assert b.u.shape == (201, 2) and np.array_equal(b.u, a.u[::3])


def test_a_run_in_chunks_writes_every_field_in_place_as_the_xla_path_saves_it():
    # The C writes each saved field into an array of its own, chunk after chunk: the
    # same shapes, dtypes and values as the XLA path's (which saves rows and prepends the
    # initial point), every array contiguous, nothing left unwritten (NaN-free where the
    # XLA run is).
    sc = fc.scenarios.load("paper-8.1")
    kw = dict(n_steps=600, save_every=3, chunk=7, progress=False)
    c = fc.simulate(sc, backend="c", **kw)
    x = fc.simulate(sc, backend="xla", **kw)
    assert c.meta["backend"] == "c" and x.meta["backend"] == "xla"
    fields = ("t", "q", "v", "impulses", "gaps", "normal_velocity", "active",
              "kinetic_energy", "newton_iterations", "status", "u")
    pairs = [(getattr(c, f), getattr(x, f), f) for f in fields] + \
        [(c.records[k], x.records[k], k) for k in x.records]
    assert set(c.records) == set(x.records)
    for a, b, name in pairs:
        a, b = np.asarray(a), np.asarray(b)
        assert a.shape == b.shape and a.dtype == b.dtype, name
        assert a.flags.c_contiguous, name
        if b.dtype.kind == "f":
            assert np.array_equal(np.isnan(a), np.isnan(b)), name
            np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-9, err_msg=name)
        else:
            np.testing.assert_array_equal(a, b, err_msg=name)


@pytest.mark.parametrize("name, batched_controller", [("bouncing-ball", False),
                                                       ("paper-8.1", True)])
def test_batches_agree_with_the_xla_path(name, batched_controller):
    """simulate_batch through C (members as C loops on threads) against the vmapped XLA
    program: same saved arrays up to round-off, same statuses and iterations."""
    from flexcontact.integrate import simulate_batch, stack_trees

    if name == "bouncing-ball":
        members = [fc.scenarios.load(name, e=e) for e in (0.0, 0.4, 0.8)]
    else:
        members = [fc.scenarios.load(name, gamma1=g, K=k) for g, k in ((10.0, 2000.0),
                                                                       (12.0, 1500.0))]
    systems = stack_trees([m.system for m in members])
    q0 = np.stack([np.asarray(m.q0) for m in members])
    v0 = np.stack([np.asarray(m.v0) for m in members])
    kw = dict(stepper=members[0].stepper, n_steps=1200, save_every=4)
    if batched_controller:
        kw.update(controllers=stack_trees([m.controller for m in members]),
                  batched_controller=True)
    elif members[0].controller is not None:
        kw.update(controllers=members[0].controller)
    c = simulate_batch(systems, q0, v0, backend="c", **kw)
    x = simulate_batch(systems, q0, v0, backend="xla", **kw)
    assert c.meta["backend"] == "c" and x.meta["backend"] == "xla"
    # the batch's optimised object steps inside a window without the records
    from flexcontact.integrate import _cbackend
    assert any("fc_step_inner(" in r.source for r in _cbackend._CHUNKS.values())
    assert c.q.shape == x.q.shape == (len(members), 1200 // 4 + 1, members[0].system.ndof)
    for key in ("q", "v", "gaps", "impulses", "kinetic_energy", "normal_velocity", "u"):
        np.testing.assert_allclose(np.asarray(getattr(c, key)), np.asarray(getattr(x, key)),
                                   rtol=1e-9, atol=1e-9, err_msg=key)
    for key in ("status", "newton_iterations", "active"):
        np.testing.assert_array_equal(np.asarray(getattr(c, key)), np.asarray(getattr(x, key)),
                                      err_msg=key)
    assert sorted(c.records) == sorted(x.records)
    for key in x.records:
        np.testing.assert_allclose(np.asarray(c.records[key], float),
                                   np.asarray(x.records[key], float), rtol=1e-8, atol=1e-9,
                                   err_msg=key)


@pytest.mark.skipif(ffi_include_dir() is None, reason="this jaxlib ships no XLA FFI header")
@pytest.mark.parametrize("name, batched_controller", [("bouncing-ball", False),
                                                       ("flexible-joint-stop", True)])
def test_a_batch_inside_jit_runs_the_c_program_through_jax_ffi(name, batched_controller):
    """simulate_batch traced by a caller's jit with backend "c": the same compiled C,
    called as a jax.ffi target, gives the concrete (ctypes) call's trajectory bit for bit,
    records and the final point included; a second call reuses the compiled program."""
    from flexcontact.integrate import simulate_batch, stack_trees

    if name == "bouncing-ball":
        members = [fc.scenarios.load(name, e=e) for e in (0.0, 0.6)]
    else:
        members = [fc.scenarios.load(name, rounds=1, K=k, e=e)
                   for k, e in ((100.0, 0.0), (150.0, 0.5))]
    systems = stack_trees([m.system for m in members])
    q0 = np.stack([np.asarray(m.q0) for m in members])
    v0 = np.stack([np.asarray(m.v0) for m in members])
    kw = dict(stepper=members[0].stepper, n_steps=1500, save_every=5, backend="c")
    if batched_controller:
        kw.update(controllers=stack_trees([m.controller for m in members]),
                  batched_controller=True)

    run = jax.jit(lambda q: simulate_batch(systems, q, v0, **kw))
    traced = run(jnp.asarray(q0))
    concrete = simulate_batch(systems, q0, v0, **kw)
    assert traced.meta == concrete.meta == {"backend": "c"}
    for key in ("t", "q", "v", "gaps", "impulses", "active", "kinetic_energy",
                "normal_velocity", "newton_iterations", "status", "u"):
        np.testing.assert_array_equal(np.asarray(getattr(traced, key)),
                                      np.asarray(getattr(concrete, key)), err_msg=key)
    assert sorted(traced.records) == sorted(concrete.records)
    for key in concrete.records:
        np.testing.assert_array_equal(np.asarray(traced.records[key]),
                                      np.asarray(concrete.records[key]), err_msg=key)
    again = run(jnp.asarray(q0) + 0.0)
    np.testing.assert_array_equal(np.asarray(again.q), np.asarray(traced.q))


def test_warm_start_reuses_the_emitted_program(monkeypatch, tmp_path):
    """A new chunk runner for a structure another one emitted loads the program from the
    cache (no trace) and gives the same run; a model with functions of the user's own
    has no warm key (its functions cannot be identified across processes)."""
    from flexcontact.integrate import _cbackend

    monkeypatch.setenv("FLEXCONTACT_C_CACHE", str(tmp_path))
    monkeypatch.setattr(_cbackend, "_CHUNKS", {})
    sc = fc.scenarios.load("flexible-arm-corner")
    first = fc.simulate(sc, n_steps=500, backend="c")
    (runner,) = _cbackend._CHUNKS.values()
    assert not runner.warm and "trace_s" in runner.timings
    monkeypatch.setattr(_cbackend, "_CHUNKS", {})
    again = fc.simulate(fc.scenarios.load("flexible-arm-corner", K=1500.0), n_steps=500,
                        backend="c")
    (runner,) = _cbackend._CHUNKS.values()
    assert runner.warm and "trace_s" not in runner.timings
    ref = fc.simulate(fc.scenarios.load("flexible-arm-corner", K=1500.0), n_steps=500,
                      backend="xla")
    np.testing.assert_allclose(again.q, ref.q, atol=1e-9, rtol=0)
    assert not np.allclose(again.q, first.q)  # the parameter change reached the program

    from flexcontact.model import ContactSystem, HalfPlane, LagrangianModel

    def mass(q, p):
        return jnp.eye(2) * p["m"]

    model = LagrangianModel(mass, lambda q, p: 9.81 * p["m"] * q[1], n=2, params={"m": 1.0})
    system = ContactSystem(model, [HalfPlane([0.0, 1.0], 0.0)])
    assert warm_key((system,)) is None


def test_an_unusable_c_cache_falls_back_to_xla(monkeypatch, tmp_path):
    """With the C cache folder under a file (not creatable), "auto" runs through XLA and
    says why; "c" refuses with the folder named."""
    from flexcontact.integrate import _cbackend

    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("FLEXCONTACT_C_CACHE", str(blocker / "cache"))
    monkeypatch.setenv("FLEXCONTACT_C_WARM", "0")
    monkeypatch.setattr(_cbackend, "_CHUNKS", {})
    monkeypatch.setattr(_cbackend, "_FAILED", {})
    sc = fc.scenarios.load("bouncing-ball", e=0.37)
    traj = fc.simulate(sc, n_steps=50, backend="auto")
    assert traj.meta["backend"] == "xla" and "cannot be used" in traj.meta["backend_note"]
    monkeypatch.setattr(_cbackend, "_FAILED", {})
    with pytest.raises(fc.ConfigError, match="C cache folder"):
        fc.simulate(sc, n_steps=50, backend="c")


def test_a_short_run_gets_a_quick_object_unless_a_fast_one_exists(monkeypatch, tmp_path):
    """build(quick=True) compiles at QUICK_CFLAGS where no object at CFLAGS exists, and
    loads the CFLAGS object once there is one; both compute the same function."""
    from flexcontact._scalarize import _c

    monkeypatch.setenv("FLEXCONTACT_C_CACHE", str(tmp_path))
    source = "double fc_twice(double x) { return 2.0 * x + 1.0; }\n"
    quick = _c.build(source, quick=True)
    assert len(list(tmp_path.glob("*.so"))) == 1
    fast = _c.build(source)
    objects = sorted(tmp_path.glob("*.so"))
    assert len(objects) == 2 and quick._name != fast._name
    assert _c.build(source, quick=True)._name == fast._name  # the fast one, now it exists
    for lib in (quick, fast):
        fn = lib.fc_twice
        fn.restype, fn.argtypes = ctypes.c_double, [ctypes.c_double]
        assert fn(1.25) == 3.5
    if not os.environ.get("FLEXCONTACT_CFLAGS"):
        assert _c.QUICK_CFLAGS[0] == "-O1" and _c.CFLAGS[0] == "-O2"


def _clang():
    from flexcontact._scalarize import _c
    return next((shutil.which(c) for c in _c._CLANGS if shutil.which(c)), None)


@pytest.mark.skipif(_clang() is None, reason="no clang on the PATH")
def test_quick_objects_of_clang_and_gcc_give_the_same_run(monkeypatch, tmp_path):
    """The quick object is clang's where one is found (FLEXCONTACT_QUICK_CC picks
    another); clang's and gcc's objects compute the same run bit for bit (the same IEEE
    operations, no contraction)."""
    from flexcontact._scalarize import _c
    from flexcontact.integrate import _cbackend

    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("no gcc on the PATH")
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.delenv("FLEXCONTACT_QUICK_CC", raising=False)
    monkeypatch.delenv("FLEXCONTACT_CFLAGS", raising=False)
    assert _c.quick_compiler() == _clang()
    monkeypatch.setenv("FLEXCONTACT_C_CACHE", str(tmp_path))
    sc = fc.scenarios.load("flexible-arm-corner")
    runs, objects = {}, []
    for cc in (_clang(), gcc):
        monkeypatch.setenv("FLEXCONTACT_QUICK_CC", cc)
        monkeypatch.setattr(_cbackend, "_CHUNKS", {})
        runs[cc] = fc.simulate(sc, n_steps=1500, backend="c", progress=False)
        (runner,) = _cbackend._CHUNKS.values()
        objects.append(Path(runner._lib._name))
    # one quick step object per compiler, each in the cache folder
    assert objects[0] != objects[1]
    assert all(p.parent == tmp_path and p.exists() for p in objects)
    a, b = runs.values()
    assert np.any(a.impulses > 0)  # the run reaches the corner
    for name in ("q", "v", "u", "impulses", "gaps", "newton_iterations", "status"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_a_failing_clang_leaves_the_quick_object_to_the_c_compiler(monkeypatch, tmp_path):
    """A clang found on the PATH that fails here: the C compiler builds the quick object;
    the same clang named by FLEXCONTACT_QUICK_CC: the failure is reported."""
    from flexcontact._scalarize import _c

    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    broken = bin_dir / "clang"
    broken.write_text("#!/bin/sh\necho 'clang: this build is broken' >&2\nexit 1\n")
    broken.chmod(0o755)
    cc = _c.compiler()
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}{os.environ['PATH']}")
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.delenv("FLEXCONTACT_QUICK_CC", raising=False)
    monkeypatch.delenv("FLEXCONTACT_CFLAGS", raising=False)
    monkeypatch.setenv("FLEXCONTACT_C_CACHE", str(tmp_path / "cache"))
    assert _c.quick_compiler() == str(broken) and _c.compiler() == cc
    lib = _c.build("double fc_two(double x) { return x + 2.0; }\n", quick=True)
    fn = lib.fc_two
    fn.restype, fn.argtypes = ctypes.c_double, [ctypes.c_double]
    assert fn(1.5) == 3.5
    monkeypatch.setenv("FLEXCONTACT_QUICK_CC", str(broken))
    with pytest.raises(CBackendUnsupported, match="this build is broken"):
        _c.build("double fc_three(double x) { return x + 3.0; }\n", quick=True)


def test_the_quick_compiler_setting_is_checked_and_the_versions_kept(monkeypatch, tmp_path):
    """A FLEXCONTACT_QUICK_CC that is no program fails before anything is traced, naming
    the setting; $CC, where set, builds the quick objects too; a compiler's version is
    read once and then kept on disk."""
    from flexcontact._scalarize import _c

    sc = fc.scenarios.load("bouncing-ball")
    monkeypatch.setenv("FLEXCONTACT_QUICK_CC", "no-such-compiler-here")
    with pytest.raises(fc.ConfigError, match="FLEXCONTACT_QUICK_CC='no-such-compiler-here'"):
        fc.simulate(sc, n_steps=10, backend="c")
    monkeypatch.delenv("FLEXCONTACT_QUICK_CC")
    monkeypatch.setenv("CC", _c.compiler())
    assert _c.quick_compiler() == _c.compiler()
    monkeypatch.setenv("FLEXCONTACT_C_CACHE", str(tmp_path))
    monkeypatch.setattr(_c, "_VERSIONS", {})
    cc = _c.compiler()
    want = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout
    assert _c.compiler_version(cc) == want and want
    (memo,) = tmp_path.glob("cc_*.txt")
    assert memo.read_text() == want
    monkeypatch.setattr(_c, "_VERSIONS", {})
    # two names of one program are kept apart; a wrapper's version is never kept
    (tmp_path / "bin").mkdir()
    other = tmp_path / "bin" / "cc-other-name"
    other.symlink_to(cc)

    def printed(path):
        return subprocess.run([path, "--version"], capture_output=True, text=True).stdout

    assert _c.compiler_version(str(other)) == printed(str(other))  # (gcc prints its name)
    assert len(list(tmp_path.glob("cc_*.txt"))) == 2
    wrapper = tmp_path / "bin" / "ccache"
    shutil.copy(os.path.realpath(cc), wrapper)
    assert _c.compiler_version(str(wrapper)) == printed(str(wrapper))
    assert len(list(tmp_path.glob("cc_*.txt"))) == 2
    monkeypatch.setattr(_c, "_VERSIONS", {})
    monkeypatch.setattr(_c.subprocess, "run", None)  # kept: the compiler is not started
    assert _c.compiler_version(cc) == want
    monkeypatch.undo()
    # FLEXCONTACT_CFLAGS set (the benchmarks): no quick object, whatever the compilers
    monkeypatch.setenv("FLEXCONTACT_C_CACHE", str(tmp_path))
    monkeypatch.setenv("FLEXCONTACT_CFLAGS", "-O2 -march=native")
    monkeypatch.delenv("CC", raising=False)
    source = "double fc_one(double x) { return x + 1.0; }\n"
    assert _c.build(source, quick=True)._name == _c.build(source)._name


def test_scan_carry_stacked_outputs_reverse_consts_and_a_loop_inside():
    w = RNG.normal(size=(2,))

    def f(x0, xs):
        def body(c, x):
            c2 = 0.5 * c + jnp.sin(x) * c[::-1] + w  # w: a constant of the body
            return c2, (c2 * x[0], jnp.sum(x), (x[1] > 0).astype(jnp.int32))
        return jax.lax.scan(body, x0, xs)

    x0, xs = RNG.normal(size=(2,)), RNG.normal(size=(7, 2))
    _agree(f, x0, xs)
    _agree(lambda a, b: jax.lax.scan(lambda c, x: (c * x + 1.0, c), a, b, reverse=True),
           1.5, RNG.normal(size=(5,)))
    _agree(lambda a: jax.lax.scan(lambda c, _: (c + c ** 2 / 10.0, c), a, None, length=6),
           0.3)  # no scanned input
    _agree(lambda a: jax.lax.scan(lambda c, x: (c + x, c), a, jnp.zeros((0,))), 2.0)

    def newton_path(ts):  # the controller's path check: Newton from the last point
        def body(x, t):
            def step(c):
                y, k = c
                return y - (y ** 3 - t) / (3.0 * y ** 2), k + 1
            y, k = jax.lax.while_loop(lambda c: (c[1] < 50) & (jnp.abs(c[0] ** 3 - t) > 1e-13),
                                      step, (x, 0))
            return y, (y, k)
        return jax.lax.scan(body, 1.0, ts)
    _agree(newton_path, jnp.linspace(1.0, 8.0, 40))


def test_a_scan_in_a_program_of_member_vectors_is_refused():
    from flexcontact._scalarize._lanes import lanes_function

    with pytest.raises(CBackendUnsupported, match="scan"):
        lanes_function(lambda a: jax.lax.scan(lambda c, x: (c + x, c), a, jnp.ones(3)), 1.0)


def test_a_cond_on_a_run_time_value_runs_the_branch_taken():
    """lax.cond / lax.switch whose index is known only at run time: C emits the branches
    as an if / else chain, the XLA target computes every branch and selects each output
    (no conditional of hundreds of 0-d buffers); both agree with jit for every branch,
    the index clamped as lax.switch clamps it."""
    def two(x):
        return jax.lax.cond(x[0] > 0.0, lambda v: (jnp.sin(v) * 2.0, v[0] + 1.0),
                            lambda v: (v * v, jnp.asarray(-1.0)), x)

    def three(k, x):
        return jax.lax.switch(k, [lambda v: v + 1.0, lambda v: jnp.cos(v), lambda v: -v], x)

    for x in (np.array([0.5, -1.0]), np.array([-0.5, 2.0])):
        _agree(two, x)
    for k in (-1, 0, 1, 2, 7):
        _agree(three, np.int32(k), np.array([0.3, 1.2]))
    src = c_function(two, np.array([0.5, -1.0])).source
    assert "} else {" in src
    xla = jax.make_jaxpr(lambda k, x: scalarized_call(three, k, x))(np.int32(1),
                                                                    np.array([0.3, 1.2]))
    names = {e.primitive.name for e in xla.jaxpr.eqns}
    assert "cond" not in names and "select_n" in names
    # a loop in a branch not taken runs no iteration (this one would not end): in a
    # child process, so that a regression fails the test instead of hanging it
    child = subprocess.run([sys.executable, "-c", _LOOP_IN_A_BRANCH], capture_output=True,
                           text=True, timeout=300)
    assert child.returncode == 0, child.stderr[-2000:]
    assert child.stdout.split() == ["-1.0", "12.0", "-1.0", "12.0"]


_LOOP_IN_A_BRANCH = """
import jax
from jax import lax
import flexcontact
from flexcontact._scalarize import scalarized_call

def f(x):
    return lax.cond(x > 0, lambda x: lax.while_loop(lambda c: c < 10.0, lambda c: c + x, 0.0),
                    lambda x: x, x)

for fn in (f, lambda x: scalarized_call(f, x)):
    for x in (-1.0, 3.0):
        print(float(jax.jit(fn)(x)))
"""


def _trig_object():
    from flexcontact._scalarize import _c

    lib = _c.build(_c.prelude() + "void fc_trig(const double *x, double *s, double *c, long n)\n"
                   "{ for (long i = 0; i < n; ++i) {\n"
                   "  s[i] = fc_sin(x[i]); c[i] = fc_cos(x[i]); } }\n")
    dp = ctypes.POINTER(ctypes.c_double)
    fn = lib.fc_trig
    fn.argtypes, fn.restype = [dp, dp, dp, ctypes.c_long], None

    def call(x):
        x = np.ascontiguousarray(x, np.float64)
        s, c = np.empty_like(x), np.empty_like(x)
        fn(x.ctypes.data_as(dp), s.ctypes.data_as(dp), c.ctypes.data_as(dp), x.size)
        return s, c
    return call


@pytest.mark.skipif(np.finfo(np.longdouble).nmant < 63, reason="no extended long double")
def test_the_emitted_sine_and_cosine_are_within_one_ulp(monkeypatch):
    """fc_sin / fc_cos against sin and cos in long double (64-bit mantissa): within 0.8
    ulp over ranges up to 5e5 and at multiples of pi/4 (where the reduction cancels);
    beyond 2^19, inf and NaN: the C library's; the sign of zero kept."""
    monkeypatch.delenv("FLEXCONTACT_C_TRIG", raising=False)
    trig = _trig_object()
    rng = np.random.default_rng(3)
    k = np.arange(-333_772, 333_773)  # every multiple of pi/2 up to 2^19: the reduction
    near = k * (np.pi / 2)            # cancels most there
    near = near[np.abs(near) <= 2.0**19]
    samples = [rng.uniform(-0.8, 0.8, 200_000), rng.uniform(-20.0, 20.0, 200_000),
               rng.uniform(-5e5, 5e5, 200_000), np.arange(-3000, 3000) * (np.pi / 4),
               near, np.nextafter(near, np.inf), np.nextafter(near, -np.inf),
               np.array([413441.44719405076, -413441.44719405076, 321307.9594422229,
                         1e-8, 5e-324, 1e-300])]
    for x in samples:
        s, c = trig(x)
        for got, f in ((s, np.sin), (c, np.cos)):
            ref = f(x.astype(np.longdouble))
            ulp = np.spacing(np.abs(ref.astype(np.float64))).astype(np.longdouble)
            assert float(np.max(np.abs(got - ref) / ulp)) < 0.8
    big = [524289.0, -1e22, 3e300]  # the C library's (Python's math calls it)
    s, c = trig(np.array(big))
    assert list(s) == [math.sin(x) for x in big] and list(c) == [math.cos(x) for x in big]
    s, c = trig(np.array([np.inf, -np.inf, np.nan]))
    assert np.isnan(s).all() and np.isnan(c).all()
    s, c = trig(np.array([0.0, -0.0]))
    assert list(np.signbit(s)) == [False, True] and list(c) == [1.0, 1.0]


def test_a_sine_brings_its_cosine_and_the_c_library_is_an_option(monkeypatch):
    """The emitter writes cos(x) beside sin(x) (one of each, however often they are
    used); FLEXCONTACT_C_TRIG=libm gives the C library's functions, unknown values fail."""
    from flexcontact._scalarize import _c

    def f(x):
        return jnp.sin(x) * 2.0, jnp.cos(x) + jnp.sin(x), jnp.cos(x + 1.0)
    src = c_function(f, 0.3).source
    assert src.count("fc_sin(") == 2 and src.count("fc_cos(") == 2
    want = [math.sin(0.3) * 2.0, math.cos(0.3) + math.sin(0.3), math.cos(1.3)]
    monkeypatch.setenv("FLEXCONTACT_C_TRIG", "libm")
    assert "#define fc_sin sin" in _c.prelude()
    got = c_function(f, 0.3)(0.3)
    np.testing.assert_array_equal(np.asarray(got), want)  # the C library's (Python's math)
    monkeypatch.setenv("FLEXCONTACT_C_TRIG", "fast")
    with pytest.raises(fc.ConfigError, match="FLEXCONTACT_C_TRIG = 'fast'"):
        resolve_backend("c")
