"""The member-vector C++ emitter (``_scalarize._lanes``): every lane gives the scalar C
program's result for that member bit for bit, construct by construct and for whole
batches of closed-loop runs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flexcontact as fc
from flexcontact._checks import ConfigError
from flexcontact._scalarize import CBackendUnsupported, c_function, compiler
from flexcontact._scalarize._c import cxx_compiler, ffi_include_dir
from flexcontact._scalarize._lanes import lanes, lanes_function

pytestmark = pytest.mark.skipif(compiler() is None or cxx_compiler() is None,
                                reason="no C and C++ compilers")

RNG = np.random.default_rng(11)


def _same_per_member(fn, *batch, width=4):
    """lanes_function(fn) on the batch equals c_function(fn) member by member, bit for
    bit (NaN where NaN)."""
    first = [np.asarray(b)[0] for b in batch]
    scalar = c_function(fn, *first)
    got = jax.tree_util.tree_leaves(lanes_function(fn, *first, width=width)(*batch))
    n = np.shape(batch[0])[0]
    for m in range(n):
        want = jax.tree_util.tree_leaves(scalar(*[np.asarray(b)[m] for b in batch]))
        assert len(want) == len(got)
        for k, (w, g) in enumerate(zip(want, got, strict=True)):
            w, g = np.asarray(w), np.asarray(g)[m]
            assert w.dtype == g.dtype and w.shape == g.shape, (k, w.dtype, g.dtype)
            bits = (lambda a: np.atleast_1d(a).view(np.uint64)) if w.dtype.kind == "f" \
                else np.asarray
            assert np.array_equal(bits(w), bits(g)), (m, k, w, g)


def _loops_and_branches(x, k):
    """A while loop whose trip count differs between members, a switch with members in
    every branch (and out of range), an integer division inside a branch whose divisor
    is zero for the members that do not take it."""
    y = jnp.sin(x) * jnp.cos(x[::-1]) + jnp.sqrt(jnp.abs(x))

    def cond(c):
        return (c[1] < 25) & (jnp.abs(c[0]) > 1e-3)

    def body(c):
        return c[0] * 0.5 + jnp.where(c[0] > 4.0, -1.0, 0.0), c[1] + 1

    z, n = jax.lax.while_loop(cond, body, (y.sum() * 7.0, 0))
    safe = jnp.where(k == 1, 3, 0)
    w = jax.lax.switch(k, [lambda a, d: (a * 2, d), lambda a, d: (a - 1, 10 // d),
                           lambda a, d: (jnp.exp(a), d + 1)], y, safe)
    return z, n, w


@pytest.mark.parametrize("width", [2, 4])
def test_loops_and_branches_per_member(width):
    x = RNG.normal(size=(9, 3)) * 3
    k = np.array([0, 1, 2, 5, -1, 1, 0, 2, 1], np.int32)
    _same_per_member(_loops_and_branches, x, k, width=width)


def test_elementwise_semantics_per_member():
    """Conversions (NaN, out of range, booleans), comparisons and orders of booleans,
    argmax with NaN and on booleans, signs, integer powers, is_finite, sine and cosine
    far out and at -0.0, inf and NaN."""
    def f(x, i):
        b = x > 0.25
        return (x.astype(jnp.int32), (x * 1e12).astype(jnp.int32), b.astype(jnp.float64),
                b.astype(jnp.int32), jnp.argmax(x), jnp.argmax(b), jnp.argmin(x),
                b[0] < b[1], b[1] >= b[2], jnp.maximum(b[0], b[2]), jnp.sign(x),
                jnp.sign(i), jnp.isfinite(x), x ** 0, x ** 5, x ** -6, jnp.sin(x),
                jnp.cos(x), jnp.floor(x), jnp.round(x), jnp.arctan2(x, x[::-1]),
                jnp.where(b, i // 3, i % 4), jnp.maximum(x, x[::-1]), jnp.clip(x, -1.0, 1.0))

    x = np.concatenate([RNG.normal(size=(6, 4)) * 2,
                        np.array([[np.nan, -0.0, 0.0, 1.0], [np.inf, -np.inf, 3e5, 7e5],
                                  [1e300, -1e300, 0.3, 0.3], [0.7853981633974483,
                                                              -1.5707963267948966, 2.0, -2.0]])])
    i = RNG.integers(-20, 20, size=(10, 4)).astype(np.int32)
    _same_per_member(f, x, i)


def test_float32_is_refused():
    with pytest.raises(CBackendUnsupported, match="float32"):
        lanes_function(lambda x: x * 2, np.ones(2, np.float32))


def test_the_lane_setting_is_checked(monkeypatch):
    monkeypatch.setenv("FLEXCONTACT_C_LANES", "3")
    with pytest.raises(ConfigError, match="FLEXCONTACT_C_LANES = '3'"):
        lanes()
    from flexcontact.integrate._cbackend import resolve_backend
    with pytest.raises(ConfigError, match="FLEXCONTACT_C_LANES"):
        resolve_backend("c")
    monkeypatch.setenv("FLEXCONTACT_C_LANES", "0")
    assert lanes() == 0


_MEMBERS = {
    "paper-8.1": ("K", "gamma1", ((2000.0, 10.0), (1500.0, 12.0), (2500.0, 8.0),
                                  (1000.0, 10.0), (3000.0, 11.0))),
    "flexible-joint-stop": ("K", "e", ((100.0, 0.0), (150.0, 0.5), (120.0, 0.2),
                                       (90.0, 0.9), (200.0, 0.3))),
}


def _batch(name: str, n_steps: int):
    """(systems, q0, v0, simulate_batch keywords) of 5 members of ``name``, one round,
    each its own controller (the last group of four padded)."""
    from flexcontact.integrate import stack_trees

    a, b, values = _MEMBERS[name]
    members = [fc.scenarios.load(name, rounds=1, **{a: x, b: y}) for x, y in values]
    systems = stack_trees([m.system for m in members])
    q0 = np.stack([np.asarray(m.q0) for m in members])
    v0 = np.stack([np.asarray(m.v0) for m in members])
    kw = dict(stepper=members[0].stepper, n_steps=n_steps, save_every=5, backend="c",
              controllers=stack_trees([m.controller for m in members]),
              batched_controller=True)
    return systems, q0, v0, kw


def _same_trajectory(got, want):
    """Every saved array and every record of ``want``, bit for bit."""
    for key in ("t", "q", "v", "gaps", "impulses", "active", "kinetic_energy",
                "normal_velocity", "newton_iterations", "status", "u"):
        np.testing.assert_array_equal(np.asarray(getattr(got, key)),
                                      np.asarray(getattr(want, key)), err_msg=key)
    for key in want.records:
        np.testing.assert_array_equal(np.asarray(got.records[key]),
                                      np.asarray(want.records[key]), err_msg=key)


@pytest.mark.parametrize("name", ["paper-8.1", "flexible-joint-stop"])
def test_a_batch_in_member_vectors_is_the_batch_member_by_member(name, monkeypatch):
    """simulate_batch with members four by four in vectors (the default) against the
    same batch run member by member (FLEXCONTACT_C_LANES=0): every saved array and
    record the same bit for bit; 5 members, so the last group is padded."""
    from flexcontact.integrate import _cbackend, simulate_batch

    systems, q0, v0, kw = _batch(name, 4000)
    monkeypatch.setenv("FLEXCONTACT_C_LANES", "4")
    vec = simulate_batch(systems, q0, v0, **kw)
    assert any(r._lanes.get(4) is not None for r in _cbackend._CHUNKS.values())
    monkeypatch.setenv("FLEXCONTACT_C_LANES", "0")
    one = simulate_batch(systems, q0, v0, **kw)
    assert np.asarray(one.status).max() == 0
    assert sorted(vec.records) == sorted(one.records)
    _same_trajectory(vec, one)


def test_without_a_cxx_compiler_a_batch_runs_member_by_member(monkeypatch):
    """No C++ compiler: a warning names the reason, and the batch runs member by member
    with the same results as with one."""
    from flexcontact._scalarize import _c
    from flexcontact.integrate import _cbackend, simulate_batch, stack_trees

    members = [fc.scenarios.load("bouncing-ball", e=e) for e in (0.0, 0.5, 0.9)]
    systems = stack_trees([m.system for m in members])
    q0 = np.stack([np.asarray(m.q0) for m in members])
    v0 = np.stack([np.asarray(m.v0) for m in members])
    kw = dict(stepper=members[0].stepper, n_steps=600, save_every=3, backend="c")
    monkeypatch.setattr(_cbackend, "_CHUNKS", {})
    vec = simulate_batch(systems, q0, v0, **kw)
    monkeypatch.setattr(_cbackend, "_CHUNKS", {})
    monkeypatch.setattr(_c, "cxx_compiler", lambda: None)
    with pytest.warns(RuntimeWarning, match="no C\\+\\+ compiler found"):
        one = simulate_batch(systems, q0, v0, **kw)
    for key in ("q", "v", "impulses", "status", "newton_iterations"):
        np.testing.assert_array_equal(np.asarray(getattr(vec, key)),
                                      np.asarray(getattr(one, key)), err_msg=key)


_UNBOUNDED = r"""
import jax, jax.numpy as jnp, numpy as np
import flexcontact
from flexcontact._scalarize._lanes import lanes_function

def f(x, k):
    def count_down(x):  # ends only from x >= 0: the members of branch 1
        return jax.lax.while_loop(lambda c: c[0] != 0, lambda c: (c[0] - 1, c[1] + 1),
                                  (x, 0))[1]
    return jax.lax.switch(k, [lambda x: x * 0 - 1, count_down], x)

x = np.array([3, -5, 7, -1, 0, -9], np.int64)
k = np.array([1, 0, 1, 0, 1, 0], np.int32)
print(np.asarray(lanes_function(f, x[0], k[0])(x, k)).tolist())
"""


def test_a_loop_in_a_branch_runs_only_for_the_members_that_take_it():
    """A while loop inside a switch branch that would never end for the members of the
    other branch: it runs for the members taking it only (in a child process, so that a
    loop that does not end fails the test instead of hanging it)."""
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-c", _UNBOUNDED], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip().splitlines()[-1] == "[3, -1, 7, -1, 0, -1]"


def test_the_c_librarys_sine_and_cosine_per_member(monkeypatch):
    """FLEXCONTACT_C_TRIG=libm: the vector program calls the C library's sine and cosine
    lane by lane, as the scalar program calls them."""
    monkeypatch.setenv("FLEXCONTACT_C_TRIG", "libm")
    x = np.concatenate([RNG.normal(size=(5, 3)) * 10, [[1e6, -0.0, np.nan]]])
    _same_per_member(lambda v: (jnp.sin(v), jnp.cos(v) * v), x)


@pytest.mark.skipif(ffi_include_dir() is None, reason="this jaxlib ships no XLA FFI header")
def test_a_batch_inside_jit_runs_in_member_vectors_through_jax_ffi(monkeypatch):
    """simulate_batch traced by a caller's jit: the vector object's jax.ffi handler (5
    members: a group of four and one padded) gives the member-by-member handler's
    trajectory bit for bit."""
    from flexcontact.integrate import _cbackend, simulate_batch

    systems, q0, v0, kw = _batch("flexible-joint-stop", 1500)
    out = {}
    for width in ("4", "0"):
        monkeypatch.setenv("FLEXCONTACT_C_LANES", width)
        out[width] = jax.jit(lambda q: simulate_batch(systems, q, v0, **kw))(jnp.asarray(q0))
    assert any(r._lanes.get(4) is not None and r._lanes[4].ffi_name
               for r in _cbackend._CHUNKS.values())
    _same_trajectory(out["4"], out["0"])


def test_narrow_integers_wrap_as_in_the_scalar_program():
    """Integers narrower than 64 bits: conversions and arithmetic that leave the type's
    range wrap (two's complement) member by member as in the scalar C; integer powers."""
    def f(i, j):
        big = i.astype(jnp.int64) * 3_000_000_000
        u = j.astype(jnp.uint32)
        return (big.astype(jnp.int32), big.astype(jnp.uint8), (i * 1_000_003) * 4_001,
                u + jnp.uint32(4_000_000_000), u * u, (-i).astype(jnp.uint32),
                i ** 0, i ** 3, i ** 5, jnp.abs(i), i // jnp.where(j == 0, 1, j))

    i = RNG.integers(-50_000, 50_000, size=(7, 3)).astype(np.int32)
    j = RNG.integers(-7, 70_000, size=(7, 3)).astype(np.int32)
    i[0] = [np.iinfo(np.int32).min, np.iinfo(np.int32).max, 0]
    _same_per_member(f, i, j)
    # and JAX's own values (XLA wraps the same way)
    want = jax.tree_util.tree_leaves(jax.jit(jax.vmap(f))(i, j))
    got = jax.tree_util.tree_leaves(lanes_function(f, i[0], j[0])(i, j))
    for k, (w, g) in enumerate(zip(want, got, strict=True)):
        np.testing.assert_array_equal(np.asarray(g), np.asarray(w), err_msg=str(k))
    with pytest.raises(CBackendUnsupported, match="uint64"):
        lanes_function(lambda x: x + 1, np.ones(2, np.uint64))


def test_a_compile_that_failed_is_not_tried_again(tmp_path, monkeypatch):
    """A C compiler that fails (a script that counts its calls): the batch runs on XLA,
    with the reason in its meta, and a second batch of the same structure does not call
    the compiler again."""
    from flexcontact.integrate import _cbackend, simulate_batch, stack_trees

    calls = tmp_path / "calls"
    cc = tmp_path / "cc"
    cc.write_text(f"#!/bin/sh\necho x >> {calls}\nexit 1\n")
    cc.chmod(0o755)
    monkeypatch.setenv("CC", str(cc))
    monkeypatch.setenv("FLEXCONTACT_C_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("FLEXCONTACT_C_LANES", "0")
    monkeypatch.setattr(_cbackend, "_CHUNKS", {})
    members = [fc.scenarios.load("bouncing-ball", e=e) for e in (0.2, 0.7)]
    systems = stack_trees([m.system for m in members])
    q0 = np.stack([np.asarray(m.q0) for m in members])
    v0 = np.stack([np.asarray(m.v0) for m in members])
    kw = dict(stepper=members[0].stepper, n_steps=200, save_every=2)
    first = simulate_batch(systems, q0, v0, **kw)
    assert first.meta["backend"] == "xla" and "C compiler failed" in first.meta["backend_note"]
    n = len(calls.read_text().splitlines())
    assert n >= 1
    second = simulate_batch(systems, q0, v0, **kw)
    assert second.meta["backend"] == "xla"
    assert len(calls.read_text().splitlines()) == n
    np.testing.assert_array_equal(np.asarray(first.q), np.asarray(second.q))
