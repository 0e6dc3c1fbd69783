"""The C emitter on vectors of members: the same scalar program, every variable a vector
of ``width`` members (GCC's vector extensions, in C++), so that one statement computes
it for ``width`` members of a batch at once (AVX2: four doubles per instruction).

What changes against the scalar C (``_c``):
- Types: a float64 is a ``vd`` (``width`` doubles); every integer and boolean is a
  ``vl`` (``width`` int64; a boolean is -1 or 0, as vector comparisons give it).
  Narrower integers are computed in 64-bit lanes and reduced to their type after
  every conversion and every operation that can leave its range (two's complement, as
  a C cast or an unsigned type's arithmetic gives it). float32 and uint64 are refused.
- Selects, comparisons and logical operators are elementwise (C++ vector ``?:``,
  ``&&``, ``||``, ``!``; an order of booleans compares the masks the other way round).
- The C library's functions are applied lane by lane (the compiler turns those it has
  instructions for, the square root, floor, rounding, into vector instructions); the
  sine and cosine are the scalar program's (``fc_sin``, ``fc_cos``: the same reduction
  and kernels, both kernels computed, the quadrant by selects).
- No FMA contraction, as in the scalar program (``CFLAGS``).
- A while loop runs while its predicate holds in any member; a member whose predicate
  fails keeps its carry from then on (its predicate, a function of the carry and of
  loop constants, stays false). A member's loop therefore runs exactly the iterations
  it runs alone.
- A ``lax.cond`` on a run-time index computes each branch that some member takes and
  selects the results member by member.
- Inside a loop's body or a branch, a loop runs only for the members the body or the
  branch is for (their mask), so that a member that does not take a branch never
  iterates there, and a loop never runs longer than its members need.
- Integer division and remainder divide by 1 where the divisor is 0 (a member that
  does not take a branch must not trap there).

Every lane computes the operations the scalar program computes for that member, in the
same order, with the same rounding: the results are the scalar object's bit for bit
(``tests/test_lanes.py``).
"""

from __future__ import annotations

import contextlib
import ctypes
import os

import jax
import numpy as np

from .._errors import ConfigError
from ._c import (
    _SIN_COS_KERNELS,
    CBackendUnsupported,
    _cast,
    _CEmitter,
    _is_const,
    _literal,
    build,
    emit_function,
    trig,
)

#: Lane widths allowed for ``FLEXCONTACT_C_LANES`` (0: no member vectors).
LANE_CHOICES = (0, 2, 4, 8)
#: The default width: four doubles, one AVX2 register.
DEFAULT_LANES = 4


def lanes() -> int:
    """The number of members computed together by one vector statement in a C batch:
    ``FLEXCONTACT_C_LANES`` (0, 2, 4 or 8; 0 turns member vectors off), default 4."""
    raw = os.environ.get("FLEXCONTACT_C_LANES")
    if raw is None or raw.strip() == "":
        return DEFAULT_LANES
    try:
        width = int(raw)
    except ValueError:
        width = -1
    if width not in LANE_CHOICES or str(width) != raw.strip():
        raise ConfigError(f"FLEXCONTACT_C_LANES = {raw!r}: expected one of "
                          f"{', '.join(map(str, LANE_CHOICES))} (0: no member vectors)")
    return width


_LIBM_1 = ("sqrt", "cbrt", "tan", "exp", "exp2", "log", "log1p", "expm1", "tanh", "sinh",
           "cosh", "asin", "acos", "atan", "asinh", "acosh", "atanh", "floor", "ceil",
           "lgamma", "erf", "erfc", "round", "nearbyint", "fabs")
_LIBM_2 = ("pow", "atan2", "fmod", "nextafter", "fmax")

_HEAD = """#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#define FC_W {width}
typedef double vd __attribute__((vector_size(8 * FC_W)));
typedef int64_t vl __attribute__((vector_size(8 * FC_W)));
static inline vd fc_d(double a) {{ return vd{{}} + a; }}
static inline vl fc_l(int64_t a) {{ return vl{{}} + a; }}
static inline int fc_any(vl m)
{{
  int64_t r = 0;
  for (int l = 0; l < FC_W; ++l) r |= m[l];
  return r != 0;
}}
#define FC_LANE1(f) static inline vd f(vd x) \\
  {{ vd r; for (int l = 0; l < FC_W; ++l) r[l] = ::f(x[l]); return r; }}
#define FC_LANE2(f) static inline vd f(vd x, vd y) \\
  {{ vd r; for (int l = 0; l < FC_W; ++l) r[l] = ::f(x[l], y[l]); return r; }} \\
  static inline vd f(vd x, double y) {{ return f(x, fc_d(y)); }} \\
  static inline vd f(double x, vd y) {{ return f(fc_d(x), y); }}
"""

_SIN_COS_LANES = r"""
/* the scalar program's reduction (fc_reduce) on vectors: x - k pi/2 = *hi + *lo, the
   quadrant k mod 4; |x| < pi/4 is not reduced (its sign of zero kept), as fc_sin does */
static inline __attribute__((always_inline)) void fc_reduce(vd x, vd *hi, vd *lo, vl *quadrant)
{
  const vd k = nearbyint(x * 6.36619772367581382433e-01);
  const vd t = x - k * 1.57079632673412561417e+00;
  const vd w2 = k * 6.07710050630396597660e-11;
  const vd r2 = t - w2, e2 = (t - r2) - w2;
  const vd w3 = k * 2.02226624871116645580e-21;
  const vd r3 = r2 - w3, e3 = (r2 - r3) - w3;
  const vd tail = (k * 8.47842766036889956997e-32 - e3) - e2;
  const vd h = r3 - tail;
  const vl small = fabs(x) < 0.7853981633974483;
  *hi = small ? x : h;
  *lo = small ? fc_d(0.0) : (r3 - h) - tail;
  *quadrant = small ? fc_l(0) : (__builtin_convertvector(k, vl) & 3);
}
/* the C library's value in the members beyond the reduction's range (and inf, NaN) */
#define FC_WIDE(f, x, r) do { const vl wide = !(fabs(x) <= 524288.0); \
  if (fc_any(wide)) for (int l = 0; l < FC_W; ++l) if (wide[l]) r[l] = ::f(x[l]); } while (0)
static inline __attribute__((always_inline)) vd fc_sin(vd x)
{
  vd h, lo; vl q;
  fc_reduce(x, &h, &lo, &q);
  const vd s = fc_sin_kernel(h, lo), c = fc_cos_kernel(h, lo);
  vd r = (q & 1) ? c : s;
  r = (q & 2) ? -r : r;
  FC_WIDE(sin, x, r);
  return r;
}
static inline __attribute__((always_inline)) vd fc_cos(vd x)
{
  vd h, lo; vl q;
  fc_reduce(x, &h, &lo, &q);
  const vd s = fc_sin_kernel(h, lo), c = fc_cos_kernel(h, lo);
  vd r = (q & 1) ? s : c;
  r = ((q + 1) & 2) ? -r : r;
  FC_WIDE(cos, x, r);
  return r;
}
"""
_LIBM_SIN_COS_LANES = "FC_LANE1(sin)\nFC_LANE1(cos)\n#define fc_sin sin\n#define fc_cos cos\n"


def lane_prelude(width: int) -> str:
    """The C++ before the vector functions: the types, the lane-by-lane C library, the
    sine and cosine (``_c.trig``)."""
    text = _HEAD.format(width=width)
    text += "".join(f"FC_LANE1({f})\n" for f in _LIBM_1)
    text += "".join(f"FC_LANE2({f})\n" for f in _LIBM_2)
    if trig() == "libm":
        return text + _LIBM_SIN_COS_LANES
    return text + _SIN_COS_KERNELS.replace("double", "vd") + _SIN_COS_LANES


def _check_dtype(dtype) -> None:
    dt = np.dtype(dtype)
    if dt.kind == "f" and dt != np.float64 or dt.kind not in "fiub" or dt == np.uint64:
        raise CBackendUnsupported(f"dtype {dt} has no member-vector type here")


def _wrap(x: str, dt) -> str:
    """The int64 lanes ``x`` reduced to the integer type ``dt`` (two's complement, as a
    C cast or the wrapping arithmetic of that type gives it)."""
    bits = 8 * np.dtype(dt).itemsize
    if bits == 64:
        return x
    if np.dtype(dt).kind == "u":
        return f"({x} & fc_l(INT64_C({(1 << bits) - 1})))"
    return f"(({x} << {64 - bits}) >> {64 - bits})"


#: integer operations whose result can leave the range of a narrower type
_WRAPPING = frozenset({"add", "add_any", "sub", "mul", "neg", "integer_pow", "div", "abs"})


_FLIPPED = {"lt": "gt", "le": "ge", "gt": "lt", "ge": "le"}


class LaneEmitter(_CEmitter):
    """``_CEmitter`` writing vectors of members (see the module docstring)."""

    def __init__(self):
        super().__init__()
        #: the mask of the members the statements being emitted are for (inside a loop's
        #: body or a branch; None: all of them)
        self._active = None

    def _masked(self, mask: str) -> str:
        """``mask`` within the active members, as a variable."""
        if self._active is None:
            return mask
        both = self.fresh(np.bool_, "m")
        self.emit(f"const vl {both.name} = ({mask} && {self._active});")
        return both.name

    def ctype(self, dtype) -> str:
        _check_dtype(dtype)
        return "vd" if np.dtype(dtype).kind == "f" else "vl"

    def ref(self, a, dtype) -> str:
        if not (_is_const(a) or isinstance(a, (bool, int, float))):
            return a.name
        dt = np.dtype(dtype)
        _check_dtype(dt)
        if dt == np.bool_:
            return "fc_l(-1)" if bool(np.asarray(a)) else "fc_l(0)"
        return f"fc_d({_literal(a, dt)})" if dt.kind == "f" else f"fc_l({_literal(a, dt)})"

    def to_double(self, a, dtype) -> str:
        dt = np.dtype(dtype)
        x = self.ref(a, dt)
        if dt == np.bool_:
            return f"({x} ? fc_d(1.0) : fc_d(0.0))"
        return x if dt.kind == "f" else f"__builtin_convertvector({x}, vd)"

    def frame(self, name: str, body: str) -> str:
        return (f'extern "C" void {name}(const vd *__restrict in, vd *__restrict out)\n'
                f"{{\n{body}\n}}\n")

    def _expr(self, name, args, params, dtypes, out_dtype) -> str:
        for d in (*dtypes, out_dtype):
            _check_dtype(d)
        kind = np.dtype(dtypes[0]).kind if dtypes else "f"
        if kind in "iu" and name == "rem":
            a, b = (self.ref(x, d) for x, d in zip(args, dtypes, strict=True))
            return f"({a} % ({b} == 0 ? fc_l(1) : {b}))"
        if kind in "iu" and name == "sign":
            x = self.ref(args[0], dtypes[0])
            return f"({x} > 0 ? fc_l(1) : ({x} < 0 ? fc_l(-1) : fc_l(0)))"
        if kind == "f" and name == "is_finite":
            x = self.ref(args[0], dtypes[0])
            return f"(({x} - {x}) == 0.0)"
        if kind in "iu" and name in _WRAPPING:
            return _wrap(self._int_expr(name, args, params, dtypes, out_dtype), out_dtype)
        if kind == "f" and name == "integer_pow" and int(params["y"]) == 0:
            return "fc_d(1.0)"
        if kind == "f" and name == "integer_pow" and abs(int(params["y"])) > 4:
            x, y = self.ref(args[0], dtypes[0]), int(params["y"])
            return f"(1.0 / pow({x}, {float(abs(y))!r}))" if y < 0 else f"pow({x}, {float(y)!r})"
        if kind == "b" and name in _FLIPPED:  # true is -1 here: the order reversed
            name = _FLIPPED[name]
        return super()._expr(name, args, params, dtypes, out_dtype)

    def _int_expr(self, name, args, params, dtypes, out_dtype) -> str:
        """An integer operation of ``_WRAPPING`` on int64 lanes (before ``_wrap``)."""
        r = [self.ref(x, d) for x, d in zip(args, dtypes, strict=True)]
        if name == "div":  # a member that does not take a branch must not trap there
            return f"({r[0]} / ({r[1]} == 0 ? fc_l(1) : {r[1]}))"
        if name == "integer_pow":
            y = int(params["y"])
            if y < 0:
                raise CBackendUnsupported("integer_pow of an integer with a negative power")
            return "fc_l(1)" if y == 0 else "(" + " * ".join([r[0]] * y) + ")"
        return super()._expr(name, args, params, dtypes, out_dtype)

    def _arg(self, x, axes, index_dtype, dtype, cmp):
        if np.dtype(dtype) == np.bool_:  # true is -1 here: the order reversed
            cmp = {">": "<", "<": ">"}[cmp]
        return super()._arg(x, axes, index_dtype, dtype, cmp)

    @staticmethod
    def _convert(x: str, src, dst) -> str:
        _check_dtype(src)
        _check_dtype(dst)
        if dst == np.bool_:
            return f"({x} != 0)"
        if src == np.bool_:  # -1 / 0
            return f"({x} ? fc_d(1.0) : fc_d(0.0))" if dst.kind == "f" else f"(-{x})"
        if dst.kind in "iu" and src.kind in "iu":
            return _wrap(x, dst) if dst.itemsize < src.itemsize or dst.kind != src.kind \
                else x
        if dst.kind == src.kind:
            return x
        if dst.kind == "f":
            return f"__builtin_convertvector({x}, vd)"
        info = np.iinfo(dst)
        lo, hi = _literal(info.min, np.float64), _literal(info.max, np.float64)
        top, bottom = _literal(info.max, np.int64), _literal(info.min, np.int64)
        return (f"(({x}) != ({x}) ? fc_l(0) : (({x}) >= {hi} ? fc_l({top})"
                f" : (({x}) <= {lo} ? fc_l({bottom}) : __builtin_convertvector({x}, vl))))")

    def _loop_exit(self, pred: str):
        # a member whose loop has ended, or that is not active here (another branch, an
        # enclosing loop that has ended for it), keeps its carry
        mask = self._masked(pred)
        self.emit(f"if (!fc_any({mask})) break;")
        return mask

    @contextlib.contextmanager
    def _only(self, mask):
        if mask is None:
            yield
            return
        active, self._active = self._active, mask
        try:
            yield
        finally:
            self._active = active

    def _kept(self, value: str, old: str, mask) -> str:
        return value if mask is None else f"({mask} ? {value} : {old})"

    def rule_scan(self, eqn, ins, aval, **_):
        # (the scalar program's loop of arrays is not written for member vectors; no
        # batched program has a scan)
        raise CBackendUnsupported("lax.scan in a program of member vectors")

    def rule_cond(self, eqn, ins, aval, branches, **_):
        """Each branch some member takes (the index clamped to the branches, as
        ``lax.switch`` does), its results selected member by member."""
        index = ins[0][()]
        if _is_const(index):
            return super().rule_cond(eqn, ins, aval, branches)
        if len(branches) == 1:
            return self.eval(branches[0].jaxpr, [self.split(c) for c in branches[0].consts],
                             ins[1:])
        avals = [v.aval for v in eqn.outvars]
        results = self._declare(avals, "b", [lambda idx, a=a: self.ref(0, a.dtype)
                                             for a in avals])
        outer = self._memo
        last = len(branches) - 1
        for b, branch in enumerate(branches):
            take = self.fresh(np.bool_, "m")
            test = (f"{index.name} <= 0" if b == 0 else f"{index.name} >= {b}" if b == last
                    else f"{index.name} == {b}")
            self.emit(f"const vl {take.name} = ({test});")
            mask = self._masked(take.name)
            self.emit(f"if (fc_any({mask})) {{")
            self._indent += 1
            self._memo = dict(outer)
            with self._only(mask):
                outs = self.eval(branch.jaxpr, [self.split(c) for c in branch.consts],
                                 ins[1:])
            for arr, new, a in zip(results, outs, avals, strict=True):
                for idx in np.ndindex(*a.shape):
                    value = self.ref(np.asarray(new, dtype=object)[idx], a.dtype)
                    self.emit(f"{arr[idx].name} = {take.name} ? {value} : {arr[idx].name};")
            self._indent -= 1
            self.emit("}")
        self._memo = outer
        return results


def lanes_function(fn, *args, width: int = DEFAULT_LANES):
    """``fn`` (arrays in, a pytree of arrays out) compiled through the member-vector
    emitter, as a Python function of batches: arrays shaped like ``args`` with a leading
    axis of members (any number: the last group is padded). For tests, against
    ``c_function`` member by member."""
    if width not in LANE_CHOICES or width == 0:
        raise ConfigError(f"width = {width!r}: expected one of {LANE_CHOICES[1:]}")
    src, n_in, n_out, out_tree, out_avals = emit_function(fn, args, emitter=LaneEmitter)
    lib = build(lane_prelude(width) + src + _GROUP_CALL, cxx=True)
    f = lib.fc_groups
    dp = ctypes.POINTER(ctypes.c_double)
    f.argtypes = [dp, dp, ctypes.c_int64, ctypes.c_int64, ctypes.c_int64]
    f.restype = None

    def call(*xs):
        flat = [np.asarray(x, np.float64) for x in jax.tree_util.tree_leaves(xs)]
        n = flat[0].shape[0]
        buf = np.concatenate([x.reshape(n, -1) for x in flat], axis=1)
        if buf.shape[1] != n_in:
            raise ValueError(f"expected {n_in} input scalars per member, got {buf.shape[1]}")
        groups = -(-n // width)
        padded = np.concatenate([buf, np.repeat(buf[-1:], groups * width - n, axis=0)])
        soa = np.ascontiguousarray(padded.reshape(groups, width, n_in).transpose(0, 2, 1))
        out = np.zeros((groups, max(n_out, 1), width))
        f(soa.ctypes.data_as(dp), out.ctypes.data_as(dp), groups, n_in, max(n_out, 1))
        res_flat = out.transpose(0, 2, 1).reshape(groups * width, -1)[:n]
        res, pos = [], 0
        for a in out_avals:
            size = int(np.prod(a.shape))
            res.append(_cast(res_flat[:, pos:pos + size].reshape((n, *a.shape)), a.dtype))
            pos += size
        return jax.tree_util.tree_unflatten(out_tree, res)

    call.source = src
    return call


#: ``fc_step`` over groups of members: inputs ``(groups, n_in, width)``, outputs
#: ``(groups, n_out, width)``, each group through aligned buffers.
_GROUP_CALL = """
extern "C" void fc_groups(const double *in, double *out, int64_t groups, int64_t n_in,
                          int64_t n_out)
{
  /* aligned for vd (64 bytes covers every width; the size a multiple of it) */
  const size_t na = sizeof(vd) * (n_in > 0 ? n_in : 1), nb = sizeof(vd) * n_out;
  vd *a = (vd *) aligned_alloc(64, (na + 63) / 64 * 64);
  vd *b = (vd *) aligned_alloc(64, (nb + 63) / 64 * 64);
  for (int64_t g = 0; g < groups; ++g) {
    memcpy(a, in + g * n_in * FC_W, sizeof(vd) * n_in);
    memset(b, 0, sizeof(vd) * n_out);
    fc_step(a, b);
    memcpy(out + g * n_out * FC_W, b, sizeof(vd) * n_out);
  }
  free(a);
  free(b);
}
"""
