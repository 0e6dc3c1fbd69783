"""The re-emitter writing C: a jaxpr evaluated on scalars that are C variables, every
scalar operation one C statement, while loops and scans C loops (a scan's scanned inputs
and stacked outputs C arrays; see the package docstring for the contract), and the
system C compiler to build and cache the result."""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import math
import os
import platform
import re
import shutil
import subprocess
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import equinox as eqx
import jax
import numpy as np
from jax._src import source_info_util
from jax._src.interpreters import partial_eval as pe

from .._errors import ConfigError
from ._jax import _is_const, _Scalarizer
from ._split import separate_functions, split_source
from ._version import supported_jax, unsupported_message


def _user_cflags() -> str:
    """``FLEXCONTACT_CFLAGS`` when it holds a flag; blank (spaces only) counts as unset (a
    blank value used to give no flags at all: an -O0 build)."""
    return (os.environ.get("FLEXCONTACT_CFLAGS") or "").strip()


#: Compiler flags (the hash of the source, the compiler, these flags and the CPU model
#: names the cached object: ``-march=native`` objects are built for the machine they run
#: on). Measured on paper-8.1's step (2-core machine, shared; noisy): -O1 2.3 s to
#: compile, 4.0 us/step; -O2 2.8 s, 3.6 us/step; -O2 -march=native 2.9 s, 2.9 us/step;
#: -O3 -march=native 3.4 s, 2.3 us/step; later, the same source under each flag set
#: alternating in one process (minimum of 15 runs): -O2 -march=native 2.08 us/step,
#: -O3 -march=native 2.10, -O1 -march=native 2.74. The compile is paid once per
#: structure (the object is cached), the run per step: ``FLEXCONTACT_CFLAGS`` replaces
#: the first two (and turns ``QUICK_CFLAGS`` off).
#: No contraction of products and sums into fused multiply-adds (``-ffp-contract=off``):
#: every operation rounds as in eager JAX, bit for bit. ``FLEXCONTACT_CFLAGS`` with a
#: ``-ffp-contract=`` of its own chooses otherwise: ``-ffp-contract=fast`` (FMA on a CPU
#: that has it) measured 1.62 against 1.78 us/step on paper-8.1's step (the same source,
#: both objects alternating in one process), its runs differing at round-off
#: (docs/performance.md).
_USER_CFLAGS = tuple((_user_cflags() or "-O2 -march=native").split())
CFLAGS = _USER_CFLAGS + ("-fPIC", "-shared") + (
    () if any(f.startswith("-ffp-contract=") for f in _USER_CFLAGS) else ("-ffp-contract=off",)
) + ("-fno-math-errno",)
#: The flags of a short run's object (``build(..., quick=True)``), where no object with
#: ``CFLAGS`` exists yet: about half the compile (paper-8.1: 1.4 s instead of 2.6 s) for
#: a quarter more time per step (3.1 instead of 2.5 us), which a run of fewer than about
#: two million steps gains back.
QUICK_CFLAGS = ("-O1", "-march=native") + CFLAGS[2:] if not _user_cflags() else CFLAGS


#: Most entries (scanned inputs and stacked outputs together) of a ``lax.scan`` that the
#: C emitter writes: its arrays are automatic (512 KiB of doubles at most, on a thread's
#: stack of 8 MiB).
SCAN_MAX_ENTRIES = 65_536


def _cpu_model() -> str:

    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith(("model name", "Model", "cpu model")):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.machine() + " " + platform.processor()


class CBackendUnsupported(Exception):
    """The step uses something the C emitter cannot express."""


class CVar:
    """A scalar of the emitted program: a C variable name and its NumPy dtype."""

    __slots__ = ("name", "dtype")

    def __init__(self, name: str, dtype):
        self.name = name
        self.dtype = np.dtype(dtype)

    def __repr__(self):
        return f"CVar({self.name}, {self.dtype})"


def _ctype(dtype) -> str:
    dt = np.dtype(dtype)
    if dt == np.float64:
        return "double"
    if dt == np.float32:
        return "float"
    if dt == np.bool_:
        return "int"
    if dt.kind in "iu":
        return f"{'u' if dt.kind == 'u' else ''}int{dt.itemsize * 8}_t"
    raise CBackendUnsupported(f"dtype {dt} has no C type here")


def _literal(value, dtype) -> str:
    dt = np.dtype(dtype)
    v = np.asarray(value).astype(dt)[()]
    if dt.kind == "f":
        f = float(v)
        if math.isnan(f):
            return "NAN"
        if math.isinf(f):
            return "INFINITY" if f > 0 else "(-INFINITY)"
        return repr(f) if dt == np.float64 else repr(f) + "f"
    if dt == np.bool_:
        return "1" if bool(v) else "0"
    i = int(v)
    if dt == np.int64 and i == -2**63:
        return "INT64_MIN"  # -9223372036854775808 is no C constant (its magnitude is)
    if dt.itemsize == 8:
        return f"INT64_C({i})" if dt.kind == "i" else f"UINT64_C({i})"
    return str(i)


_UNARY_F = {
    "neg": "(-{0})", "abs": "fabs({0})", "sqrt": "sqrt({0})", "cbrt": "cbrt({0})",
    "sin": "fc_sin({0})", "cos": "fc_cos({0})", "tan": "tan({0})", "exp": "exp({0})",
    "exp2": "exp2({0})", "log": "log({0})", "log1p": "log1p({0})", "expm1": "expm1({0})",
    "tanh": "tanh({0})", "sinh": "sinh({0})", "cosh": "cosh({0})", "asin": "asin({0})",
    "acos": "acos({0})", "atan": "atan({0})", "asinh": "asinh({0})", "acosh": "acosh({0})",
    "atanh": "atanh({0})", "floor": "floor({0})", "ceil": "ceil({0})", "lgamma": "lgamma({0})",
    "rsqrt": "(1.0 / sqrt({0}))", "logistic": "(1.0 / (1.0 + exp(-{0})))",
    "square": "({0} * {0})", "copy": "{0}", "copy_p": "{0}", "is_finite": "(isfinite({0}) != 0)",
    "sign": "({0} > 0 ? 1.0 : ({0} < 0 ? -1.0 : {0}))",
    "erf": "erf({0})", "erfc": "erfc({0})",
}
_SINCOS = {"sin": "cos", "cos": "sin"}
_BINARY = {"add": "({0} + {1})", "add_any": "({0} + {1})", "sub": "({0} - {1})",
           "mul": "({0} * {1})", "div": "({0} / {1})", "eq": "({0} == {1})",
           "ne": "({0} != {1})", "lt": "({0} < {1})", "le": "({0} <= {1})",
           "gt": "({0} > {1})", "ge": "({0} >= {1})"}
_BINARY_F = {"pow": "pow({0}, {1})", "atan2": "atan2({0}, {1})", "rem": "fmod({0}, {1})",
             "nextafter": "nextafter({0}, {1})",
             "max": "(({0} != {0}) ? {0} : (({1} != {1}) ? {1} : ({0} > {1} ? {0} : {1})))",
             "min": "(({0} != {0}) ? {0} : (({1} != {1}) ? {1} : ({0} < {1} ? {0} : {1})))"}
_BINARY_I = {"rem": "({0} % {1})", "max": "({0} > {1} ? {0} : {1})",
             "min": "({0} < {1} ? {0} : {1})", "and": "({0} & {1})", "or": "({0} | {1})",
             "xor": "({0} ^ {1})"}
_BINARY_B = {"and": "({0} && {1})", "or": "({0} || {1})", "xor": "({0} != {1})",
             "max": "({0} || {1})", "min": "({0} && {1})"}


# Elementwise primitives the XLA re-emitter leaves whole (they have C functions).
_EXTRA_ELEMENTWISE = frozenset({"lgamma", "erf", "erfc"})


#: The tables of the open ``source_tags()`` blocks, innermost last (empty: no tags).
_TAGS: list[dict] = []


@contextlib.contextmanager
def source_tags():
    """Tag every C statement emitted inside the block with where it comes from.

    Each statement ends with a comment ``/*@k*/``; entry k of the yielded list is the
    stack of flexcontact's frames of the jaxpr equation it computes, innermost first,
    as ``(file name, function, line)`` tuples (JAX's frames and the re-emitter's own left
    out). For profiles of the emitted code: ``benchmarks/step_profile.py`` counts the
    statements and the instructions executed per function with it. The tags are
    comments: the program is the same, but its source (and so the cached object)
    differs.
    """
    table: list = []
    _TAGS.append({"stacks": table, "ids": {}})
    try:
        yield table
    finally:
        _TAGS.pop()


def _stack_of(eqn) -> tuple:
    tb = eqn.source_info.traceback
    if tb is None:
        return ()
    return tuple((os.path.basename(f.file_name), f.function_name, f.start_line)
                 for f in source_info_util.user_frames(tb)
                 if f.file_name.startswith(_PACKAGE_DIR) and not f.file_name.startswith(_OWN_DIR))


_OWN_DIR = os.path.dirname(os.path.abspath(__file__))
_PACKAGE_DIR = os.path.dirname(_OWN_DIR)


class _CEmitter(_Scalarizer):
    """Evaluates a jaxpr on object arrays of ``CVar`` / NumPy scalars, writing C."""

    def __init__(self):
        super().__init__()
        self.lines: list[str] = []
        self._count = 0
        self._indent = 1
        self._tags = _TAGS[-1] if _TAGS else None
        self._tag = None

    # ---- program text
    def ctype(self, dtype) -> str:
        """The C type of a variable of ``dtype``."""
        return _ctype(dtype)

    def fresh(self, dtype, prefix="v") -> CVar:
        self._count += 1
        return CVar(f"{prefix}{self._count}", dtype)

    def emit(self, text: str) -> None:
        tag = "" if self._tag is None else f" /*@{self._tag}*/"
        self.lines.append("  " * self._indent + text + tag)

    def ref(self, a, dtype) -> str:
        return _literal(a, dtype) if _is_const(a) or isinstance(a, (bool, int, float)) \
            else a.name

    def to_double(self, a, dtype) -> str:
        """``a`` (a variable or a constant of ``dtype``) as an output entry."""
        return f"(double) {self.ref(a, dtype)}"

    def frame(self, name: str, body: str) -> str:
        """The function ``name`` around the statements ``body``."""
        return f"void {name}(const double *restrict in, double *restrict out)\n{{\n{body}\n}}\n"

    def define(self, expr: str, dtype) -> CVar:
        out = self.fresh(dtype)
        self.emit(f"const {self.ctype(dtype)} {out.name} = {expr};")
        return out

    # ---- arrays: nothing is ever a JAX value here
    def split(self, x):
        if isinstance(x, np.ndarray) and x.dtype == object:
            return x
        return super().split(np.asarray(x))

    def join(self, obj, aval):
        return np.asarray(obj, dtype=object).reshape(aval.shape)

    def eqn(self, eqn, ins):
        if self._tags is not None:
            outer, stack = self._tag, _stack_of(eqn)
            ids, stacks = self._tags["ids"], self._tags["stacks"]
            if stack not in ids:
                ids[stack] = len(stacks)
                stacks.append(stack)
            self._tag = ids[stack]
            try:
                return self._eqn(eqn, ins)
            finally:
                self._tag = outer
        return self._eqn(eqn, ins)

    def _eqn(self, eqn, ins):
        if eqn.primitive.name in _EXTRA_ELEMENTWISE:
            return [self.elementwise(eqn, ins)]
        return super().eqn(eqn, ins)

    def fallback(self, eqn, ins):
        raise CBackendUnsupported(f"primitive {eqn.primitive.name!r} "
                                  f"({', '.join(str(v.aval) for v in eqn.invars)})")

    # ---- scalar operations (folding and sharing are the evaluator's)
    def emit_op(self, prim, args, params, dtypes, out_dtype):
        out = self.define(self._expr(prim.name, args, params, dtypes, out_dtype), out_dtype)
        partner = _SINCOS.get(prim.name)
        if partner is not None and np.dtype(out_dtype) == np.float64:
            # the other of sin / cos at once, beside it: the compiler shares their argument
            # reduction (and drops the one never used); a later use finds it here
            key = self.memo_key(partner, args, params)
            if key not in self._memo:
                other = self.define(_UNARY_F[partner].format(self.ref(args[0], dtypes[0])),
                                    out_dtype)
                self._memo[key] = (other, args)
        return out

    def _expr(self, name, args, params, dtypes, out_dtype) -> str:
        r = [self.ref(a, d) for a, d in zip(args, dtypes, strict=True)]
        kind = np.dtype(dtypes[0]).kind if dtypes else "f"
        if name == "select_n":
            pred, *cases = r
            expr = cases[-1]
            for i in range(len(cases) - 2, -1, -1):
                expr = f"(({pred}) == {i} ? {cases[i]} : {expr})" if len(cases) > 2 else \
                    f"(({pred}) ? {cases[1]} : {cases[0]})"
                if len(cases) == 2:
                    break
            return expr
        if name == "convert_element_type":
            return self._convert(r[0], np.dtype(dtypes[0]), np.dtype(out_dtype))
        if name == "integer_pow" and kind in "iu":  # exact, wrapping as JAX's
            y = int(params["y"])
            if y < 0:
                raise CBackendUnsupported("integer_pow of an integer with a negative power")
            return f"(({_ctype(out_dtype)}) 1)" if y == 0 else "(" + " * ".join([r[0]] * y) + ")"
        if name == "integer_pow":
            return self._integer_pow(r[0], int(params["y"]))
        if name == "clamp":
            lo, x, hi = r
            return f"({x} < {lo} ? {lo} : ({x} > {hi} ? {hi} : {x}))"
        if name == "round":
            method = int(getattr(params.get("rounding_method"), "value",
                                 params.get("rounding_method", 0)))
            return f"round({r[0]})" if method == 0 else f"nearbyint({r[0]})"
        if name == "not":
            return f"(!{r[0]})" if kind == "b" else f"(~{r[0]})"
        if len(r) == 1 and kind == "f" and name in _UNARY_F:
            return _UNARY_F[name].format(*r)
        if len(r) == 1 and kind in "iu" and name in ("neg", "abs", "sign", "copy", "copy_p"):
            return {"neg": "(-{0})", "abs": "({0} < 0 ? -{0} : {0})",
                    "sign": "(({0} > 0) - ({0} < 0))"}.get(name, "{0}").format(*r)
        if len(r) == 2:
            if kind == "b" and name in _BINARY_B:
                return _BINARY_B[name].format(*r)
            if kind in "iu" and name in _BINARY_I:
                return _BINARY_I[name].format(*r)
            if kind == "f" and name in _BINARY_F:
                return _BINARY_F[name].format(*r)
            if name in _BINARY:
                return _BINARY[name].format(*r)
        raise CBackendUnsupported(f"scalar primitive {name!r} on {dtypes}")

    @staticmethod
    def _convert(x: str, src, dst) -> str:
        if dst == np.bool_:
            return f"({x} != 0)"
        if dst.kind == "f":
            return f"(({_ctype(dst)}) {x})"
        if src.kind == "f":
            info = np.iinfo(dst)
            lo, hi = _literal(info.min, np.float64), _literal(info.max, np.float64)
            ct = _ctype(dst)
            top, bottom = _literal(info.max, dst), _literal(info.min, dst)
            return (f"(({x}) != ({x}) ? ({ct}) 0 : (({x}) >= {hi} ? ({ct}) {top}"
                    f" : (({x}) <= {lo} ? ({ct}) {bottom} : ({ct}) ({x}))))")
        return f"(({_ctype(dst)}) {x})"

    @staticmethod
    def _integer_pow(x: str, y: int) -> str:
        if y == 0:
            return "1.0"
        n = abs(y)
        expr = " * ".join([x] * n) if n <= 4 else f"pow({x}, {n}.0)"
        return f"(1.0 / ({expr}))" if y < 0 else f"({expr})"

    # ---- rules the XLA re-emitter leaves to XLA
    def rule_optimization_barrier(self, eqn, ins, aval, **_):
        return list(ins)

    def rule_dynamic_slice(self, eqn, ins, aval, slice_sizes, **_):
        x, starts = ins[0], [s[()] for s in ins[1:]]
        idx_dtypes = [v.aval.dtype for v in eqn.invars[1:]]
        out = np.empty(tuple(slice_sizes), dtype=object)
        clamped = []
        for d, (s, size) in enumerate(zip(starts, slice_sizes, strict=True)):
            hi = x.shape[d] - size
            if _is_const(s):
                clamped.append(int(np.clip(int(s), 0, hi)))
            else:
                dt = idx_dtypes[d]
                c = self.define(f"({s.name} < 0 ? ({_ctype(dt)}) 0 : ({s.name} > {hi} ? "
                                f"({_ctype(dt)}) {hi} : {s.name}))", dt)
                clamped.append(c)
        for idx in np.ndindex(*slice_sizes):
            out[idx] = self._select_index(x, clamped, idx, idx_dtypes, aval.dtype)
        return [out]

    def _select_index(self, x, starts, offset, idx_dtypes, dtype):
        """x[starts + offset] for symbolic starts: a chain of selects over the candidates."""
        options = []
        for pos in np.ndindex(*x.shape):
            ok = True
            conds = []
            for d, s in enumerate(starts):
                want = pos[d] - offset[d]
                if _is_const(s) or isinstance(s, int):
                    ok &= int(s) == want
                else:
                    if want < 0:
                        ok = False
                    conds.append(f"{s.name} == {want}")
            if ok:
                options.append((conds, x[pos]))
        if len(options) == 1:
            return options[0][1]
        expr = self.ref(options[-1][1], dtype)
        for conds, val in reversed(options[:-1]):
            expr = f"(({' && '.join(conds)}) ? {self.ref(val, dtype)} : {expr})"
        return self.define(expr, dtype)

    def rule_argmax(self, eqn, ins, aval, axes, index_dtype, **_):
        return self._arg(ins[0], axes, index_dtype, eqn.invars[0].aval.dtype, ">")

    def rule_argmin(self, eqn, ins, aval, axes, index_dtype, **_):
        return self._arg(ins[0], axes, index_dtype, eqn.invars[0].aval.dtype, "<")

    def _arg(self, x, axes, index_dtype, dtype, cmp):
        (axis,) = axes
        xt = np.moveaxis(x, axis, -1)
        out = np.empty(xt.shape[:-1], dtype=object)
        for idx in np.ndindex(*xt.shape[:-1]):
            row = xt[idx]
            best_v, best_i = row[0], np.asarray(0, index_dtype)[()]
            for i in range(1, row.shape[0]):
                # the first extremum wins; a NaN is an extremum (as in NumPy / XLA)
                bv, rv = self.ref(best_v, dtype), self.ref(row[i], dtype)
                take = self.define(f"(({rv} {cmp} {bv}) || (({rv} != {rv}) && ({bv} == {bv})))",
                                   np.bool_)
                best_v = self.define(f"({take.name} ? {rv} : {bv})", dtype)
                best_i = self.define(f"({take.name} ? ({_ctype(index_dtype)}) {i} : "
                                     f"{self.ref(best_i, index_dtype)})", index_dtype)
            out[idx] = best_i
        return [out]

    def _declare(self, avals, prefix: str, initial) -> list:
        """Mutable C variables (a loop's carry, a branch's results), one per entry of
        each aval, declared with ``initial[k](index)`` as their first value."""
        out = []
        for a, first in zip(avals, initial, strict=True):
            arr = np.empty(a.shape, dtype=object)
            for idx in np.ndindex(*a.shape):
                var = self.fresh(a.dtype, prefix)
                self.emit(f"{self.ctype(a.dtype)} {var.name} = {first(idx)};")
                arr[idx] = var
            out.append(arr)
        return out

    # hooks of the loops and branches (``_lanes.LaneEmitter`` masks its members)
    def _loop_exit(self, pred: str):
        """Leave the loop where its run-time predicate ``pred`` is false; the mask of
        what its body runs for (None: all of it, the scalar program)."""
        self.emit(f"if (!{pred}) break;")
        return None

    @contextlib.contextmanager
    def _only(self, mask):
        """The statements emitted inside are for ``mask`` only (None: for all)."""
        yield

    def _kept(self, value: str, old: str, mask) -> str:
        """A loop's new carry ``value`` where ``mask`` holds, ``old`` elsewhere."""
        return value

    def _stage(self, carry, outs, avals, mask) -> list:
        """A loop's new carry values in temporaries (``_kept``: where ``mask`` holds), so
        that no carry is overwritten before every new value is computed; ``[(carry
        variable, temporary)]`` for ``_commit``."""
        staged = []
        for arr, new, a in zip(carry, outs, avals, strict=True):
            for idx in np.ndindex(*a.shape):
                tmp = self.fresh(a.dtype, "n")
                value = self._kept(self.ref(np.asarray(new, dtype=object)[idx], a.dtype),
                                   arr[idx].name, mask)
                self.emit(f"const {self.ctype(a.dtype)} {tmp.name} = {value};")
                staged.append((arr[idx], tmp))
        return staged

    def _commit(self, staged: list) -> None:
        for var, tmp in staged:
            self.emit(f"{var.name} = {tmp.name};")

    def rule_while(self, eqn, ins, aval, cond_jaxpr, body_jaxpr, cond_nconsts, body_nconsts,
                   **_):
        cc, bc = ins[:cond_nconsts], ins[cond_nconsts:cond_nconsts + body_nconsts]
        init = ins[cond_nconsts + body_nconsts:]
        avals = [v.aval for v in eqn.outvars]
        carry = self._declare(avals, "c", [lambda idx, x=x, a=a: self.ref(x[idx], a.dtype)
                                           for x, a in zip(init, avals, strict=True)])
        outer = self._memo
        self._memo = dict(outer)
        self.emit("for (;;) {")
        self._indent += 1
        (pred,) = self.eval(cond_jaxpr.jaxpr, [self.split(c) for c in cond_jaxpr.consts],
                            [*cc, *carry])
        p = pred[()]
        mask = None
        if _is_const(p):
            if not bool(p):
                self.emit("break;")
        else:
            mask = self._loop_exit(p.name)
        # loop-carried variables are rewritten: nothing computed from them may be shared
        self._memo = dict(outer)
        with self._only(mask):
            outs = self.eval(body_jaxpr.jaxpr, [self.split(c) for c in body_jaxpr.consts],
                             [*bc, *carry])
        self._commit(self._stage(carry, outs, avals, mask))
        self._indent -= 1
        self.emit("}")
        self._memo = outer
        return carry

    def rule_scan(self, eqn, ins, aval, jaxpr, length, reverse, **params):
        """lax.scan as a C loop of ``length`` iterations: the carry in variables (as a
        while loop's), each scanned input in a C array read at the iteration's row, each
        stacked output in a C array written at it (its entries are the outputs' scalars
        after the loop)."""
        if "ft_in" in params:  # JAX 0.12: the groups (consts, carry, xs) as a flat tree
            groups = params["ft_in"].update(list(range(len(ins)))).unpack()
            num_consts, num_carry = (len(list(g)) for g in groups[:2])
        else:
            num_consts, num_carry = params["num_consts"], params["num_carry"]
        consts = ins[:num_consts]
        init = ins[num_consts:num_consts + num_carry]
        xs = ins[num_consts + num_carry:]
        x_avals = [v.aval for v in eqn.invars[num_consts + num_carry:]]
        c_avals = [v.aval for v in eqn.outvars[:num_carry]]
        y_avals = [v.aval for v in eqn.outvars[num_carry:]]
        entries = sum(int(np.prod(a.shape, dtype=np.int64)) for a in [*x_avals, *y_avals])
        if entries > SCAN_MAX_ENTRIES:  # the arrays live on the C stack
            raise CBackendUnsupported(f"a scan of {entries} scanned and stacked entries (at "
                                      f"most {SCAN_MAX_ENTRIES} in C)")
        it = self.fresh(np.int64, "t").name
        rows = []  # each scanned input at row ``it``
        for x, a in zip(xs, x_avals, strict=True):
            inner = int(np.prod(a.shape[1:], dtype=np.int64))
            name = self.fresh(a.dtype, "xs").name
            items = ", ".join(self.ref(np.asarray(x, dtype=object)[idx], a.dtype)
                              for idx in np.ndindex(*a.shape))
            self.emit(f"const {self.ctype(a.dtype)} {name}[{max(length * inner, 1)}] = "
                      f"{{{items or _literal(0, a.dtype)}}};")
            row = np.empty(a.shape[1:], dtype=object)
            for j, idx in enumerate(np.ndindex(*a.shape[1:])):
                row[idx] = CVar(f"{name}[{it} * {inner} + {j}]", a.dtype)
            rows.append(row)
        ys = []
        for a in y_avals:
            name = self.fresh(a.dtype, "ys").name
            self.emit(f"{self.ctype(a.dtype)} {name}[{max(int(np.prod(a.shape)), 1)}];")
            ys.append(name)
        carry = self._declare(c_avals, "c", [lambda idx, x=x, a=a: self.ref(x[idx], a.dtype)
                                             for x, a in zip(init, c_avals, strict=True)])
        first, step = (length - 1, "--") if reverse else (0, "++")
        end = f"{it} >= 0" if reverse else f"{it} < {length}"
        outer = self._memo
        self.emit(f"for (int64_t {it} = {first}; {end}; {step}{it}) {{")
        self._indent += 1
        # loop-carried and row variables change at each iteration: nothing computed from
        # them may be shared with what follows
        self._memo = dict(outer)
        outs = self.eval(jaxpr.jaxpr, [self.split(c) for c in jaxpr.consts],
                         [*consts, *carry, *rows])
        staged = self._stage(carry, outs[:num_carry], c_avals, None)
        for name, new, a in zip(ys, outs[num_carry:], y_avals, strict=True):
            inner = int(np.prod(a.shape[1:], dtype=np.int64))
            for j, idx in enumerate(np.ndindex(*a.shape[1:])):
                value = self.ref(np.asarray(new, dtype=object)[idx], a.dtype)
                self.emit(f"{name}[{it} * {inner} + {j}] = {value};")
        self._commit(staged)
        self._indent -= 1
        self.emit("}")
        self._memo = outer
        stacked = []
        for name, a in zip(ys, y_avals, strict=True):
            arr = np.empty(a.shape, dtype=object)
            for k, idx in enumerate(np.ndindex(*a.shape)):
                arr[idx] = CVar(f"{name}[{k}]", a.dtype)
            stacked.append(arr)
        return [*carry, *stacked]

    def rule_cond(self, eqn, ins, aval, branches, **_):
        """A run-time index: the branches as an if / else-if chain (the index clamped to
        the branches, as ``lax.switch`` does); only the branch taken is computed. Its
        results are assigned to variables declared before the chain; nothing computed
        inside a branch is shared with what follows."""
        index = ins[0][()]
        if _is_const(index):
            return super().rule_cond(eqn, ins, aval, branches)
        avals = [v.aval for v in eqn.outvars]
        results = self._declare(avals, "b", [lambda idx, a=a: _literal(0, a.dtype)
                                             for a in avals])
        outer = self._memo
        for b, branch in enumerate(branches):
            if b == 0:
                self.emit(f"if ({index.name} <= 0) {{")
            elif b < len(branches) - 1:
                self.emit(f"}} else if ({index.name} == {b}) {{")
            else:
                self.emit("} else {")
            self._indent += 1
            self._memo = dict(outer)
            outs = self.eval(branch.jaxpr, [self.split(c) for c in branch.consts], ins[1:])
            for arr, new, a in zip(results, outs, avals, strict=True):
                for idx in np.ndindex(*a.shape):
                    self.emit(f"{arr[idx].name} = "
                              f"{self.ref(np.asarray(new, dtype=object)[idx], a.dtype)};")
            self._indent -= 1
        self.emit("}")
        self._memo = outer
        return results

    def rule_scatter(self, eqn, ins, aval, dimension_numbers, mode=None, **params):
        """x.at[idx].set(v) with one scalar per index (window-less scatter): each update
        goes to its operand position; with indices known only at run time, every
        candidate position selects between the update and what it held."""
        x, idx, upd = ins
        dn = dimension_numbers
        if dn.update_window_dims or tuple(dn.inserted_window_dims) != tuple(range(x.ndim)) \
                or getattr(dn, "operand_batching_dims", ()) or idx.shape[-1] != x.ndim:
            raise CBackendUnsupported(f"scatter with windows or batching ({dn})")
        out = np.array(x, dtype=object, copy=True)
        dims = list(dn.scatter_dims_to_operand_dims)
        clip = "CLIP" in str(mode)
        idx_dt = eqn.invars[1].aval.dtype
        for pos in np.ndindex(*idx.shape[:-1]):
            where = [None] * x.ndim
            for j, d in enumerate(dims):
                where[d] = idx[pos + (j,)]
            value = upd[pos]
            if all(_is_const(w) for w in where):
                target = [int(w) for w in where]
                if clip:
                    target = [int(np.clip(t, 0, x.shape[d] - 1)) for d, t in enumerate(target)]
                if all(0 <= t < x.shape[d] for d, t in enumerate(target)):
                    out[tuple(target)] = value
                continue
            if clip:
                raise CBackendUnsupported("scatter with run-time indices in CLIP mode")
            for cand in np.ndindex(*x.shape):
                conds = [f"{self.ref(w, idx_dt)} == {c}" for w, c in zip(where, cand, strict=True)
                         if not _is_const(w)]
                if any(_is_const(w) and int(w) != c for w, c in zip(where, cand, strict=True)):
                    continue
                out[cand] = self.define(
                    f"(({' && '.join(conds)}) ? {self.ref(value, aval.dtype)} : "
                    f"{self.ref(out[cand], aval.dtype)})", aval.dtype)
        return [out]


# ----- the program around the step ------------------------------------------------------
#: The emitted C's sine and cosine (``fc_sin``, ``fc_cos``; inline). For |x| <= 2^19 the
#: argument is reduced modulo pi/2 with pi/2 in four parts (the first three of 33 bits,
#: so that their products with the quadrant are exact; the rounding errors of the
#: subtractions kept; the reduced argument a head and a tail), then a
#: polynomial on [-pi/4, pi/4] gives the sine or the cosine (fdlibm's minimax
#: coefficients); beyond, and for inf and NaN, the C library's. Within 0.78 ulp of the
#: exact values (the C library's: 0.52), measured against long double on 2 x 10^6
#: random points per range up to 5 x 10^5, and within 0.5 ulp at every multiple of
#: pi/2 up to 2^19 and its neighbours (``tests/test_cbackend.py`` checks 0.8 ulp on
#: fewer random points and on those). Inline, a sine and a
#: cosine of the same argument (the emitter writes them side by side) share the
#: reduction: paper-8.1's step, 13.9k -> 12.3k instructions. ``fc_sin`` and ``fc_cos`` are
#: written out apiece: one function of a quarter-turn shift (sin(x + k pi/2)) gave the
#: same bits for 12.4k-12.9k instructions per step.
_SIN_COS_KERNELS = r"""
static inline __attribute__((always_inline)) double fc_sin_kernel(double x, double y)
{
  const double z = x * x, v = z * x;
  const double r = 8.33333333332248946124e-03 + z * (-1.98412698298579493134e-04
                   + z * (2.75573137070700676789e-06 + z * (-2.50507602534068634195e-08
                   + z * 1.58969099521155010221e-10)));
  return x - ((z * (0.5 * y - v * r) - y) - v * -1.66666666666666324348e-01);
}
static inline __attribute__((always_inline)) double fc_cos_kernel(double x, double y)
{
  const double z = x * x;
  const double r = z * (4.16666666666666019037e-02 + z * (-1.38888888888741095749e-03
                   + z * (2.48015872894767294178e-05 + z * (-2.75573143513906633035e-07
                   + z * (2.08757232129817482790e-09 + z * -1.13596475577881948265e-11)))));
  const double hz = 0.5 * z, w = 1.0 - hz;
  return w + (((1.0 - w) - hz) + (z * r - x * y));
}
"""
_SIN_COS = _SIN_COS_KERNELS + r"""
/* x - k pi/2 = *hi + *lo, |x| <= 2^19, k the nearest integer; returns k mod 4 */
static inline __attribute__((always_inline)) int fc_reduce(double x, double *hi, double *lo)
{
  const double k = nearbyint(x * 6.36619772367581382433e-01);
  const double t = x - k * 1.57079632673412561417e+00;  /* exact: 33 bits times k */
  const double w2 = k * 6.07710050630396597660e-11;     /* exact: the next 33 bits */
  const double r2 = t - w2, e2 = (t - r2) - w2;          /* r2 + e2 = t - w2 */
  const double w3 = k * 2.02226624871116645580e-21;     /* exact: the next 33 bits */
  const double r3 = r2 - w3, e3 = (r2 - r3) - w3;        /* r3 + e3 = r2 - w3 */
  const double tail = (k * 8.47842766036889956997e-32 - e3) - e2;
  *hi = r3 - tail;
  *lo = (r3 - *hi) - tail;
  return (int) ((long long) k & 3);
}
static inline __attribute__((always_inline)) double fc_sin(double x)
{
  if (!(fabs(x) <= 524288.0)) return sin(x);
  if (fabs(x) < 0.7853981633974483) return fc_sin_kernel(x, 0.0);
  double h, l;
  switch (fc_reduce(x, &h, &l)) {
    case 0: return fc_sin_kernel(h, l);
    case 1: return fc_cos_kernel(h, l);
    case 2: return -fc_sin_kernel(h, l);
    default: return -fc_cos_kernel(h, l);
  }
}
static inline __attribute__((always_inline)) double fc_cos(double x)
{
  if (!(fabs(x) <= 524288.0)) return cos(x);
  if (fabs(x) < 0.7853981633974483) return fc_cos_kernel(x, 0.0);
  double h, l;
  switch (fc_reduce(x, &h, &l)) {
    case 0: return fc_cos_kernel(h, l);
    case 1: return -fc_sin_kernel(h, l);
    case 2: return -fc_cos_kernel(h, l);
    default: return fc_sin_kernel(h, l);
  }
}
"""

_INCLUDES = """#include <math.h>
#include <stdint.h>
#include <string.h>
"""
#: The C library's sine and cosine instead (``FLEXCONTACT_C_TRIG=libm``).
_LIBM_SIN_COS = "#define fc_sin sin\n#define fc_cos cos\n"
TRIG_CHOICES = ("own", "libm")


def trig() -> str:
    """The sine and cosine of the emitted C: ``"own"`` (``fc_sin`` and ``fc_cos``, inline,
    the default) or ``"libm"`` (the C library's), from ``FLEXCONTACT_C_TRIG``."""
    raw = os.environ.get("FLEXCONTACT_C_TRIG") or "own"
    if raw not in TRIG_CHOICES:
        raise ConfigError(f"FLEXCONTACT_C_TRIG = {raw!r}: expected one of "
                          f"{', '.join(map(repr, TRIG_CHOICES))}")
    return raw


def prelude() -> str:
    """What the emitted functions need before them: the C headers and the sine and
    cosine (``trig``)."""
    return _INCLUDES + (_LIBM_SIN_COS if trig() == "libm" else _SIN_COS)


def emit_function(fn, args, name: str = "fc_step", timings: dict | None = None,
                  variants: dict | None = None, emitter=None):
    """C source of ``void name(const double *in, double *out)`` computing ``fn(*args)``.

    ``args``: a pytree of arrays (the inputs, flattened in order into ``in`` as doubles);
    the outputs are flattened into ``out``. Returns (source, n_in, n_out, out_tree,
    out_avals).

    ``variants``: more functions of the same trace, ``{name: keep}`` with ``keep(i, n)``
    whether output leaf i (of n) is written: each is
    the program of the kept outputs only (the operations that only the others need are
    removed, loops included), with the same ``in`` and ``out`` layout (the other entries
    of ``out`` are left as they are).

    ``emitter``: a function of no arguments returning the emitter (default ``_CEmitter``;
    ``_lanes.LaneEmitter`` writes the same program on vectors of members).
    """
    closed, out_tree = trace_function(fn, args, timings)
    src, pos, k, out_avals = emit_traced(closed, name, timings, variants, emitter)
    return src, pos, k, out_tree, out_avals


def trace_function(fn, args, timings: dict | None = None):
    """(closed jaxpr, output tree) of ``fn(*args)``, for ``emit_traced`` (once for
    several emissions)."""
    if not supported_jax():
        raise CBackendUnsupported(unsupported_message())
    timings = {} if timings is None else timings
    start = time.perf_counter()
    leaves, _ = jax.tree_util.tree_flatten(args)
    closed, out_shape = jax.make_jaxpr(lambda *xs: fn(*jax.tree_util.tree_unflatten(
        jax.tree_util.tree_structure(args), xs)), return_shape=True)(*leaves)
    if closed.effects:
        raise CBackendUnsupported("the step has side effects")
    timings["trace_s"] = timings.get("trace_s", 0.0) + time.perf_counter() - start
    return closed, jax.tree_util.tree_structure(out_shape)


def emit_traced(closed, name: str, timings: dict | None = None, variants: dict | None = None,
                emitter=None):
    """(source, n_in, n_out, out_avals) of ``closed`` (``trace_function``), as
    ``emit_function`` writes them."""
    timings = {} if timings is None else timings
    start = time.perf_counter()
    src, pos, k = _emit_jaxpr(closed, name, emitter=emitter)
    n_out = len(closed.jaxpr.outvars)
    for other, keep in (variants or {}).items():
        src += _emit_jaxpr(closed, other, [bool(keep(i, n_out)) for i in range(n_out)],
                           emitter)[0]
    out_avals = [v.aval for v in closed.jaxpr.outvars]
    timings["emit_s"] = timings.get("emit_s", 0.0) + time.perf_counter() - start
    return src, pos, k, out_avals


def _emit_jaxpr(closed, name: str, keep: list | None = None, emitter=None):
    """(source, n_in, n_out) of the C function of ``closed``; with ``keep`` (a flag per
    output), of the kept outputs only. JAX's dead-code elimination goes first."""
    keep = [True] * len(closed.jaxpr.outvars) if keep is None else keep
    # the operations no output needs are not emitted (nor scalarized)
    jaxpr, _ = pe.dce_jaxpr(closed.jaxpr, keep, instantiate=True)
    out_index = [i for i, kept in enumerate(keep) if kept]
    em = _CEmitter() if emitter is None else emitter()
    ins, pos = [], 0
    for v in jaxpr.invars:
        a = v.aval
        arr = np.empty(a.shape, dtype=object)
        for idx in np.ndindex(*a.shape):
            var = em.fresh(a.dtype, "i")
            conv = em._convert(f"in[{pos}]", np.dtype(np.float64), np.dtype(a.dtype))
            em.emit(f"const {em.ctype(a.dtype)} {var.name} = {conv};")
            arr[idx] = var
            pos += 1
        ins.append(arr)
    consts = [em.split(np.asarray(c)) for c in closed.consts]
    outs = em.eval(jaxpr, consts, ins)
    offsets = np.concatenate([[0], np.cumsum([int(np.prod(v.aval.shape))
                                              for v in closed.jaxpr.outvars])])
    for i, o, v in zip(out_index, outs, jaxpr.outvars, strict=True):
        arr = np.asarray(o, dtype=object).reshape(v.aval.shape)
        _emit_output(em, arr.reshape(-1), int(offsets[i]), v.aval.dtype)
    return em.frame(name, "\n".join(em.lines)), pos, int(offsets[-1])


_ROW = re.compile(r"^(ys\d+)\[(\d+)\]$")  # an entry of a scan's stacked output


def _emit_output(em, flat, offset: int, dtype) -> None:
    """``out[offset + j] = flat[j]``, one statement per entry; a run of consecutive
    entries of one of a scan's stacked outputs as a loop (a scan of 400 rows would
    otherwise add a statement per entry, and the compile time with them)."""
    j, n = 0, len(flat)
    while j < n:
        m = _ROW.match(getattr(flat[j], "name", ""))
        run = 1
        if m:
            while j + run < n and getattr(flat[j + run], "name", "") == \
                    f"{m.group(1)}[{int(m.group(2)) + run}]":
                run += 1
        if run >= 8:
            k = em.fresh(np.int64, "k").name
            row = CVar(f"{m.group(1)}[{int(m.group(2))} + {k}]", flat[j].dtype)
            em.emit(f"for (int64_t {k} = 0; {k} < {run}; ++{k}) "
                    f"out[{offset + j} + {k}] = {em.to_double(row, dtype)};")
        else:
            for r in range(run):
                em.emit(f"out[{offset + j + r}] = {em.to_double(flat[j + r], dtype)};")
        j += run


def compiler() -> str | None:
    """The C compiler used (``$CC``, else cc / gcc / clang on the PATH), or None."""
    for cand in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if cand and shutil.which(cand):
            return shutil.which(cand)
    return None


#: clang's names on the PATH tried for a quick object, the unversioned one first.
_CLANGS = ("clang", *(f"clang-{v}" for v in range(22, 10, -1)))


def quick_compiler_setting() -> str | None:
    """The program ``$FLEXCONTACT_QUICK_CC`` names (None where it is not set).

    Raises:
        ConfigError: it names no program on the PATH.
    """
    raw = os.environ.get("FLEXCONTACT_QUICK_CC")
    if not raw:
        return None
    found = shutil.which(raw)
    if found is None:
        raise ConfigError(f"FLEXCONTACT_QUICK_CC={raw!r} is not a program on the PATH "
                          f"(the C compiler of quick objects; unset it for the default)")
    return found


def quick_compiler() -> str | None:
    """The C compiler of a quick object (``build(..., quick=True)``):
    ``$FLEXCONTACT_QUICK_CC`` where set; else ``$CC`` where set; else clang where one is
    on the PATH; else ``compiler()``.

    clang compiles a large step about twice as fast as gcc at ``QUICK_CFLAGS``
    (paper-8.1's quick object in two parts on 2 cores: 0.9-1.1 s against 2.2-2.4 s);
    its steps are slower, which a short run does not feel. Both compile the same IEEE
    operations (no FMA contraction, no fast-math), so the runs are the same bit for bit.

    Raises:
        ConfigError: ``$FLEXCONTACT_QUICK_CC`` names no program on the PATH.
    """
    found = quick_compiler_setting()
    if found is not None:
        return found
    if os.environ.get("CC"):
        return compiler()
    for cand in _CLANGS:
        found = shutil.which(cand)
        if found:
            return found
    return compiler()


_VERSIONS: dict = {}
#: Programs that run another compiler (its version is not theirs): never memoized.
_WRAPPERS = ("ccache", "sccache", "distcc", "icecc")


def compiler_version(cc: str) -> str:
    """What ``cc --version`` prints: part of an object's cache key. Kept on disk by the
    compiler's name, the program it resolves to and that program's size and
    modification time, so that a warm process does not start the compiler (clang's
    ``--version`` takes about 40 ms); asked every time of a compiler wrapper
    (``_WRAPPERS``), whose own file does not change with the compiler it runs."""
    real = os.path.realpath(cc)
    try:
        st = os.stat(real)
        ident = f"{cc}|{real}|{st.st_size}|{st.st_mtime_ns}"
    except OSError:
        ident = None
    if os.path.basename(real) in _WRAPPERS:
        ident = None
    if ident is not None and ident in _VERSIONS:
        return _VERSIONS[ident]
    memo = None if ident is None else cache_dir() / (
        "cc_" + hashlib.sha256(ident.encode()).hexdigest()[:24] + ".txt")
    try:
        version = memo.read_text() if memo is not None else None
    except OSError:
        version = None
    if version is None:
        version = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout
        if memo is not None:
            with contextlib.suppress(OSError):
                memo.parent.mkdir(parents=True, exist_ok=True)
                fd, tmp = tempfile.mkstemp(dir=memo.parent, prefix=".tmp-", suffix=".txt")
                with os.fdopen(fd, "w") as f:
                    f.write(version)
                os.replace(tmp, memo)  # atomic: a half-written version is never read
    if ident is not None:
        _VERSIONS[ident] = version
    return version


def cxx_compiler() -> str | None:
    """The C++ compiler of the member-vector objects (``_lanes``: ``$CXX``, else c++ /
    g++ / clang++ on the PATH), or None."""
    for cand in (os.environ.get("CXX"), "c++", "g++", "clang++"):
        if cand and shutil.which(cand):
            return shutil.which(cand)
    return None


def cache_dir() -> Path:
    base = os.environ.get("FLEXCONTACT_C_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"),
        "flexcontact", "c")
    return Path(base)


def ffi_include_dir() -> str | None:
    """The folder of XLA's FFI C header (``xla/ffi/api/c_api.h``, shipped with jaxlib), or
    None where this jaxlib has none (then no ``jax.ffi`` handler is built)."""
    try:
        folder = jax.ffi.include_dir()
    except Exception:  # noqa: BLE001  (an older or stripped jaxlib)
        return None
    return folder if os.path.isfile(os.path.join(folder, "xla", "ffi", "api", "c_api.h")) \
        else None


def _object(source: str, cc: str, version: str, flags: list, headers: str) -> Path:
    key = hashlib.sha256("\0".join([source, cc, version, *flags, headers, _cpu_model()]
                                    ).encode()).hexdigest()[:24]
    return cache_dir() / f"fc_{key}.so"


def build(source: str, include: str | None = None, quick: bool = False,
          cxx: bool = False) -> ctypes.CDLL:
    """Compile ``source`` into a shared object (cached by a hash of the source, the
    compiler, its flags and the include folder with the jaxlib version) and load it.

    Args:
        source: the C source.
        include: a folder of headers (``ffi_include_dir()`` for a ``jax.ffi`` handler).
        quick: for a short run: an object built with ``CFLAGS`` is loaded if there is
            one, else one is built (or loaded) with ``QUICK_CFLAGS`` by
            ``quick_compiler()``.
        cxx: the source is C++ (``cxx_compiler``), built with ``CFLAGS``.
    """
    cc = cxx_compiler() if cxx else compiler()
    quick = quick and not _user_cflags()  # set: no quick objects
    if cc is None:
        raise CBackendUnsupported("no C++ compiler found (set CXX, or install g++)" if cxx
                                  else "no C compiler found (set CC, or install gcc)")
    extra = [] if include is None else ["-I", include]
    headers = "" if include is None else f"{include}|{jax.lib.__version__}"
    # the optimised object: its functions whole, in up to compile_jobs() units at once
    flags, parts, whole = [*CFLAGS, *extra], compile_jobs(), True
    version = compiler_version(cc)
    so = _object(source, cc, version, flags, headers)
    if quick and not so.exists():
        flags, parts = [*QUICK_CFLAGS, *extra], quick_parts()
        tags = [f"parts={parts}"] if parts > 1 else []
        # a clang found on the PATH that fails here leaves it to the C compiler
        chosen = quick_compiler()
        tried = [chosen] if chosen == cc or quick_compiler_setting() else [chosen, cc]
        for k, qcc in enumerate(tried):
            try:
                return _built(source, qcc, flags, parts, False, cxx,
                              _object(source, qcc, compiler_version(qcc), flags + tags,
                                      headers))
            except CBackendUnsupported:
                if k == len(tried) - 1:
                    raise
    return _built(source, cc, flags, parts, whole, cxx, so)


def _built(source: str, cc: str, flags: list, parts: int, whole: bool, cxx: bool,
           so: Path) -> ctypes.CDLL:
    """The object ``so``, loaded; compiled first where it does not exist yet."""
    d = so.parent
    try:
        d.mkdir(parents=True, exist_ok=True)
        if not so.exists():
            with tempfile.TemporaryDirectory(dir=d) as tmp:
                out = Path(tmp) / "step.so"
                _compile(cc, flags, source, Path(tmp), out, parts, ".cc" if cxx else ".c",
                         whole)
                os.replace(out, so)  # atomic: a half-written object is never loaded
        return ctypes.CDLL(str(so))
    except OSError as exc:  # an unwritable cache folder, a full disk, a bad object
        raise CBackendUnsupported(f"the C cache folder {d} cannot be used "
                                  f"(FLEXCONTACT_C_CACHE picks another): {exc}") from exc


def quick_parts() -> int:
    """Into how many parts a quick object's large functions are cut, each compiled by a
    compiler process of its own, all at once (``split_source``): ``compile_jobs()``; 1
    where ``FLEXCONTACT_CFLAGS`` is set (then there is no quick object).

    Measured on paper-8.1's step (2 cores, ``benchmarks/compile_time.py``): the C
    compile 2.9 s in one part, 1.9 s in two. The parts pass the variables that cross a
    cut through memory and gcc optimises each part alone: 8 % more instructions per step
    (valgrind's cachegrind, 13.9k -> 15.0k), so the optimised object (``CFLAGS``), which
    runs long, is not cut: its functions are compiled whole, each in a unit of its own
    (``separate_functions``), up to ``compile_jobs()`` at once."""
    jobs = compile_jobs()  # checked also where FLEXCONTACT_CFLAGS is set
    return 1 if os.environ.get("FLEXCONTACT_CFLAGS") else jobs


def compile_jobs() -> int:
    """Compiler processes at once: ``FLEXCONTACT_C_JOBS`` (a whole number >= 1), else the
    cores this process may use, at most 8."""
    raw = os.environ.get("FLEXCONTACT_C_JOBS")
    if raw is None or raw == "":
        try:
            jobs = max(1, min(8, len(os.sched_getaffinity(0))))
        except (AttributeError, OSError):  # not on Linux
            jobs = max(1, min(8, os.cpu_count() or 1))
    else:
        try:
            jobs = int(raw)
        except ValueError:
            jobs = 0
        if jobs < 1 or str(jobs) != raw.strip():
            raise ConfigError(f"FLEXCONTACT_C_JOBS must be a whole number >= 1 (compiler "
                              f"processes at once); got {raw!r}")
    return jobs


def _compile(cc: str, flags: list, source: str, tmp: Path, out: Path, parts: int = 1,
             suffix: str = ".c", whole: bool = False) -> None:
    """Compile ``source`` into the shared object ``out``; with ``parts`` > 1, its large
    functions cut into up to that many parts (``split_source``; ``whole``: its functions
    kept whole, in up to that many units, ``separate_functions``), one compiler process
    per unit at once, then linked."""
    main, part_srcs = (separate_functions if whole else split_source)(source, parts)
    if not part_srcs:
        c_file = tmp / ("step" + suffix)
        c_file.write_text(source)
        _check(subprocess.run([cc, *flags, "-o", str(out), str(c_file), "-lm"],
                              capture_output=True, text=True))
        return
    files = []
    for k, text in enumerate([main, *part_srcs]):
        files.append(tmp / f"step{k}{suffix}")
        files[-1].write_text(text)
    def one(f: Path):
        try:
            return subprocess.run([cc, *flags, "-c", "-o", str(f.with_suffix(".o")), str(f)],
                                  capture_output=True, text=True)
        except OSError as exc:  # the compiler could not be started
            return subprocess.CompletedProcess([cc], 1, "", f"{cc} could not run: {exc}")

    # at most ``parts`` compilers at once; all have ended before a failure is raised
    with ThreadPoolExecutor(max_workers=parts) as pool:
        results = list(pool.map(one, files))
    for res in results:
        _check(res)
    _check(subprocess.run([cc, *flags, "-o", str(out), *(str(f.with_suffix(".o"))
                                                          for f in files), "-lm"],
                          capture_output=True, text=True))


def _check(res: subprocess.CompletedProcess) -> None:
    if res.returncode != 0:
        raise CBackendUnsupported(f"the C compiler failed: {res.stderr[-2000:]}")


class _Aval:
    __slots__ = ("shape", "dtype")

    def __init__(self, shape, dtype):
        self.shape, self.dtype = tuple(shape), np.dtype(dtype)


def _cast(x, dtype):
    dt = np.dtype(dtype)
    if dt == np.bool_:
        return x != 0
    return x.astype(dt, copy=False) if isinstance(x, np.ndarray) else x.astype(dt)


def entry_point(lib: ctypes.CDLL, name: str):
    """The emitted function ``void name(const double *in, double *out)`` of ``lib``."""
    fn = getattr(lib, name)
    dp = ctypes.POINTER(ctypes.c_double)
    fn.argtypes = [dp, dp]
    fn.restype = None
    return fn


def array_leaves(tree) -> list:
    """The array leaves of ``tree`` in flattening order: those of
    ``tree_leaves(equinox.filter(tree, equinox.is_array))``, without building the
    filtered tree (a fifth of the time for a closed loop's system and controller)."""
    return [x for x in jax.tree_util.tree_leaves(tree) if eqx.is_array(x)]


#: ``as_float64``'s conversions of JAX arrays: id -> (the array, its float64 values).
_HOST: dict = {}
_HOST_ENTRIES = 1024
_HOST_MAX_SIZE = 1024


def as_float64(x) -> np.ndarray:
    """``x`` as a flat float64 NumPy array. A JAX array (immutable) of at most
    ``_HOST_MAX_SIZE`` entries is converted once and kept, with the array itself (so that
    its id is not reused while kept), for the next calls that pass the same array: a
    system's and a controller's parameters are passed again at every ``simulate``, 87
    arrays for paper-8.1, 2-3 us each to convert. NumPy arrays (which can change in
    place) are converted at every call. The values kept are read-only; at most
    ``_HOST_ENTRIES`` are kept (then all are dropped; 8 MiB of values at most)."""
    hit = _HOST.get(id(x))
    if hit is not None and hit[0] is x and not x.is_deleted():
        return hit[1]
    value = np.asarray(x, np.float64).reshape(-1)
    if value.size <= _HOST_MAX_SIZE and isinstance(x, jax.Array) and \
            not isinstance(x, jax.core.Tracer):
        value.flags.writeable = False
        if len(_HOST) >= _HOST_ENTRIES:
            _HOST.clear()
        _HOST[id(x)] = (x, value)
    return value


def call_flat(fn, leaves, n_in: int, avals) -> list:
    """``fn`` (``entry_point``) on the array ``leaves`` flattened into its ``in`` (as
    doubles, in order): its outputs split by ``avals`` (objects or pairs of a shape and
    a dtype), each cast to its dtype."""
    flat = [as_float64(x) for x in leaves]
    buf = np.ascontiguousarray(np.concatenate(flat) if flat else np.zeros(0))
    if buf.size != n_in:
        raise ValueError(f"expected {n_in} input scalars, got {buf.size}")
    pairs = [(a.shape, a.dtype) if hasattr(a, "shape") else tuple(a) for a in avals]
    sizes = [int(np.prod(shape)) for shape, _ in pairs]
    out = np.zeros(max(sum(sizes), 1))
    dp = ctypes.POINTER(ctypes.c_double)
    fn(buf.ctypes.data_as(dp), out.ctypes.data_as(dp))
    res, pos = [], 0
    for (shape, dtype), size in zip(pairs, sizes, strict=True):
        res.append(_cast(out[pos:pos + size].reshape(shape), dtype))
        pos += size
    return res


def c_function(fn, *args):
    """``fn`` (arrays in, a pytree of arrays out) compiled through the C emitter, as a
    Python function of arrays shaped like ``args`` (for tests and for checking a model's
    functions against JAX)."""
    src, n_in, n_out, out_tree, out_avals = emit_function(fn, args)
    f = entry_point(build(prelude() + src), "fc_step")

    def call(*xs):
        res = call_flat(f, jax.tree_util.tree_leaves(xs), n_in, out_avals)
        return jax.tree_util.tree_unflatten(out_tree, res)

    call.source = src
    return call
