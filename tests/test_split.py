"""Functions of the emitted C cut into parts compiled in parallel (``_scalarize._split``):
the same statements in the same order, and the same results bit for bit, against the
uncut function and against JAX."""

import ctypes
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flexcontact as fc
from flexcontact._scalarize import _c, _split, compiler, emit_function
from flexcontact._scalarize._split import split_source
from flexcontact.integrate import _cbackend, _loop

pytestmark = pytest.mark.skipif(compiler() is None, reason="no C compiler")

DP = ctypes.POINTER(ctypes.c_double)


def _mixed(x, k):
    """Straight-line code, a while loop whose carry is declared before it, a run-time
    cond, integers and booleans: every construct a cut can fall around."""
    y = jnp.sin(x) * jnp.cos(x[::-1]) + jnp.cumsum(x)
    for _ in range(6):
        y = jnp.tanh(y) + 0.5 * y[::-1] * x

    def body(c):
        z, n = c
        return 0.5 * (z + 2.0 / z), n + 1
    root, iters = jax.lax.while_loop(lambda c: (c[1] < 40) & (jnp.abs(c[0] ** 2 - 2.0) > 1e-15),
                                     body, (jnp.abs(y[0]) + 1.0, k))
    w = jax.lax.cond(y[1] > 0, lambda v: v * root, lambda v: v - root, y)
    for _ in range(6):
        w = jnp.exp(-w * w) + w[::-1] / (1.0 + y * y)
    return w, root, iters, (w > 0.5) ^ (y < 0), jnp.sum(w * y)


def _load(cc_source: str, tmp, parts: int, name: str, whole: bool = False):
    out = tmp / f"{name}.so"
    include = _c.ffi_include_dir()
    flags = [*_c.QUICK_CFLAGS, *(["-I", include] if include else [])]
    _c._compile(_c.compiler(), flags, cc_source, tmp, out, parts, whole=whole)
    return ctypes.CDLL(str(out))


def _call(lib, n_in: int, n_out: int, args):
    f = lib.fc_step
    f.argtypes, f.restype = [DP, DP], None
    buf = np.ascontiguousarray(np.concatenate([np.ravel(np.asarray(a, np.float64))
                                               for a in args]))
    assert buf.size == n_in
    out = np.zeros(n_out)
    f(buf.ctypes.data_as(DP), out.ctypes.data_as(DP))
    return out


def test_cut_parts_keep_every_statement_in_order(monkeypatch):
    """The parts hold the function's statements, in order, each once; around them only
    loads from and stores to the struct, or the inputs read again from ``in``."""
    x = np.linspace(0.3, 1.7, 6)
    src = emit_function(_mixed, (x, np.int32(0)))[0]
    main, parts = split_source(_c.prelude() + src, 3, min_lines=40)
    assert len(parts) == 3
    body = src[src.index("{\n") + 2:src.rindex("\n}\n")].split("\n")
    kept = []
    for part in parts:
        lines = part[part.index("*restrict L)\n{\n") + len("*restrict L)\n{\n"):
                     part.rindex("\n}\n")].split("\n")
        kept += [ln for ln in lines if "L->" not in ln]
    # declarations of nothing but inputs and constants, which a part declares again
    inputs = {ln for ln in body if re.match(r"^  const \w+ [vcnbi]\d+ = ", ln)
              and len(re.findall(r"\b[vcnbi]\d+\b", ln)) == 1}
    extra = [ln for ln in kept if ln not in body or ln in inputs]
    assert [ln for ln in kept if ln not in inputs] == [ln for ln in body if ln not in inputs]
    assert all(ln in inputs for ln in extra)
    # the caller calls the parts in order and declares nothing else
    assert re.findall(r"fc_step__part(\d)\(in, out, &L\)", main) == ["0", "1", "2"]


def test_a_function_with_a_scan_is_kept_whole(tmp_path):
    """A scan's rows are C arrays, which no cut can pass: such a function is not cut,
    and compiled whole it agrees with JAX."""
    def scanned(x):
        y = _mixed(x, np.int32(0))[0]
        return jax.lax.scan(lambda c, t: (jnp.sin(c) + t, c * t), y, jnp.outer(x, x))

    x = np.linspace(0.3, 1.7, 6)
    src = emit_function(scanned, (x,))[0]
    assert "xs" in src and "ys" in src  # the scan's arrays
    main, parts = split_source(_c.prelude() + src, 3, min_lines=40)
    assert parts == [] and main == _c.prelude() + src
    lib = _load(main, tmp_path, 3, "scan")
    n_out = 6 + 36
    got = _call(lib, 6, n_out, [x])
    want = np.concatenate([np.ravel(np.asarray(a)) for a in jax.tree_util.tree_leaves(
        jax.jit(scanned)(x))])
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_a_cut_function_gives_the_same_bits_and_agrees_with_jax(tmp_path, monkeypatch):
    x = np.linspace(0.3, 1.7, 6)
    src, n_in, n_out, _, _ = emit_function(_mixed, (x, np.int32(0)))
    source = _c.prelude() + src
    whole = _load(source, tmp_path, 1, "whole")
    monkeypatch.setattr(_split, "MIN_PART_LINES", 40)
    assert len(split_source(source, 3)[1]) == 3
    cut = _load(source, tmp_path, 3, "cut")
    assert hasattr(cut, "fc_step__part2") and not hasattr(whole, "fc_step__part0")
    want = jax.tree_util.tree_leaves(jax.jit(_mixed)(x, np.int32(0)))
    for sample in (x, -x[::-1], 3.0 * x):
        a = _call(whole, n_in, n_out, (sample, 0))
        b = _call(cut, n_in, n_out, (sample, 0))
        np.testing.assert_array_equal(a, b)  # bit for bit
    got = _call(cut, n_in, n_out, (x, 0))
    flat = np.concatenate([np.ravel(np.asarray(w, np.float64)) for w in want])
    np.testing.assert_allclose(got, flat, rtol=1e-12, atol=1e-12)


def test_a_cut_between_a_loop_carry_and_its_loop(tmp_path, monkeypatch):
    """Cut where a while loop's carries are declared in one part and the loop runs in the
    next: the carries are loaded, updated and stored again; the same bits."""
    x = np.linspace(0.3, 1.7, 6)
    src, n_in, n_out, _, _ = emit_function(_mixed, (x, np.int32(0)))
    source = _c.prelude() + src
    body = src[src.index("{\n") + 2:src.rindex("\n}\n")].split("\n")
    loop = next(k for k, ln in enumerate(body) if ln.startswith("  for (;;) {"))
    assert re.match(r"^  \w+ c\d+ = ", body[loop - 1])  # a carry, just before its loop
    monkeypatch.setattr(_split, "_cuts", lambda body_, segs, parts: [loop])
    monkeypatch.setattr(_split, "MIN_PART_LINES", 1)
    main, parts = split_source(source, 2)
    assert len(parts) == 2 and "L->c" in parts[1]
    whole = _load(source, tmp_path, 1, "whole")
    cut = _load(source, tmp_path, 2, "cut")
    assert hasattr(cut, "fc_step__part1")
    for sample in (x, -x[::-1]):
        np.testing.assert_array_equal(_call(whole, n_in, n_out, (sample, 0)),
                                      _call(cut, n_in, n_out, (sample, 0)))


def test_a_quick_object_in_parts_runs_the_same_steps(tmp_path, monkeypatch):
    """A closed loop's windowed step (the controller's Newton solves, its phase branches,
    the LCP, the stepper's Newton loop) cut into parts, and its functions kept whole in
    two units (the optimised object): the same saved rows, bit for bit, as the object in
    one part."""
    sc = fc.scenarios.load("paper-8.1", rounds=1)
    system, stepper, ctrl = sc.system, sc.stepper, sc.controller
    t0, k_end = jnp.asarray(0.0), jnp.asarray(400, jnp.int64)
    carry = _loop._init_jit(system, stepper, ctrl, t0, jnp.asarray(sc.q0), jnp.asarray(sc.v0))
    monkeypatch.setenv("FLEXCONTACT_C_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("FLEXCONTACT_WARM", "0")
    # the windowed source (fc_step and fc_step_inner); its own object quickly compiled
    monkeypatch.setattr(_c, "CFLAGS", ("-O0", *_c.CFLAGS[2:]))
    runner = _cbackend.chunk_runner(system, stepper, ctrl, t0, carry, k_end, quick=False)
    assert "void fc_step_inner(" in runner.source
    params = np.ascontiguousarray(runner.parameters_of(system, stepper, ctrl, t0, k_end))
    rows = {}
    main, units = _split.separate_functions(runner.source, 2)
    assert len(units) == 2 and sum(u.count("\nvoid fc_step_inner(") for u in units) == 1
    assert "void fc_step(const double *restrict in, double *restrict out);" in main
    for parts, whole in ((1, False), (3, False), (2, True)):
        lib = _load(runner.source, tmp_path, parts, f"run{parts}{whole}", whole)
        assert hasattr(lib, "fc_step_inner__part1") == (parts > 1 and not whole)
        run = lib.fc_run
        run.restype = ctypes.c_int
        run.argtypes = [DP, DP, ctypes.c_int64, ctypes.c_int64, DP, ctypes.c_void_p]
        cbuf = np.ascontiguousarray(runner.carry_buffer(carry), dtype=np.float64)
        saved = np.zeros((40, runner._row))
        assert run(params.ctypes.data_as(DP), cbuf.ctypes.data_as(DP), 40, 10,
                   saved.ctypes.data_as(DP), None) == 0  # (the rows one after the other)
        rows[parts] = (saved, cbuf)
    for parts in (3, 2):
        np.testing.assert_array_equal(rows[parts][0], rows[1][0])
        np.testing.assert_array_equal(rows[parts][1], rows[1][1])
    assert np.isfinite(rows[1][0]).all()


def test_the_number_of_parts_is_checked(monkeypatch):
    monkeypatch.delenv("FLEXCONTACT_CFLAGS", raising=False)
    for bad in ("0", "two", "-1", "1.5"):
        monkeypatch.setenv("FLEXCONTACT_C_JOBS", bad)
        with pytest.raises(fc.ConfigError, match=f"FLEXCONTACT_C_JOBS.*{re.escape(repr(bad))}"):
            _c.quick_parts()
        with pytest.raises(fc.ConfigError, match="FLEXCONTACT_C_JOBS"):
            _cbackend.resolve_backend("c")
    monkeypatch.setenv("FLEXCONTACT_C_JOBS", "3")
    assert _c.quick_parts() == 3
    monkeypatch.setenv("FLEXCONTACT_CFLAGS", "-O2")  # no quick object: nothing is cut
    assert _c.quick_parts() == 1
