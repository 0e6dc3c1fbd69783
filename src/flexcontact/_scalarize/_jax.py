"""The re-emitter on JAX: a jaxpr evaluated with every array split into 0-d scalars and
every scalar operation bound again (see the package docstring for the contract)."""

from __future__ import annotations

import threading

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.extend import core as jcore

from .._threads import switched
from ._version import supported_jax

#: Skip the scalarization when the traced step has more array elements than this, summed
#: over all its intermediate values (the trace and the compile time grow with it).
SCALARIZE_MAX_ELEMENTS = 200_000

_ELEMENTWISE = frozenset({
    "abs", "acos", "acosh", "add", "add_any", "and", "asin", "asinh", "atan", "atan2",
    "atanh", "cbrt", "ceil", "clamp", "convert_element_type", "copy", "copy_p", "cos",
    "cosh", "div", "eq", "exp", "exp2", "expm1", "floor", "ge", "gt", "integer_pow",
    "is_finite", "le", "log", "log1p", "logistic", "lt", "max", "min", "mul", "ne", "neg",
    "nextafter", "not", "or", "pow", "rem", "round", "rsqrt", "select_n", "sign", "sin",
    "sinh", "sqrt", "square", "sub", "tan", "tanh", "xor",
})
# Materialized once (an optimization barrier) rather than recomputed in every fusion
# that uses them.
_EXPENSIVE = frozenset({
    "acos", "acosh", "asin", "asinh", "atan", "atan2", "atanh", "cbrt", "cos", "cosh",
    "div", "exp", "exp2", "expm1", "log", "log1p", "logistic", "pow", "rsqrt", "sin", "sinh",
    "sqrt", "tan", "tanh",
})
# Reductions written out as chains of the binary operation (left to right).
_REDUCTIONS = {"reduce_sum": lax.add_p, "reduce_prod": lax.mul_p, "reduce_max": lax.max_p,
               "reduce_min": lax.min_p, "reduce_and": lax.and_p, "reduce_or": lax.or_p}
_CALLS = frozenset({"jit", "pjit", "closed_call", "core_call"})
# Constant folding done by NumPy (IEEE arithmetic and comparisons, as in XLA); other
# primitives on constants are evaluated by JAX.
_NUMPY = {
    "add": np.add, "add_any": np.add, "sub": np.subtract, "mul": np.multiply,
    "div": np.divide, "neg": np.negative, "max": np.maximum, "min": np.minimum,
    "abs": np.abs, "eq": np.equal, "ne": np.not_equal, "lt": np.less, "le": np.less_equal,
    "gt": np.greater, "ge": np.greater_equal, "and": np.bitwise_and, "or": np.bitwise_or,
    "xor": np.bitwise_xor, "not": np.invert, "is_finite": np.isfinite, "sign": np.sign,
    "copy": np.copy, "copy_p": np.copy,
}


_DEFAULT_PARAMS: dict = {}


def default_params(prim, dtypes) -> dict:
    """The parameters JAX itself binds ``prim`` with on scalars of ``dtypes`` (the
    re-emitter creates adds, products, maxima of its own: bound with empty parameters,
    a jaxpr would not print where JAX expects some, e.g. ``mul``'s ``out_dtype``)."""
    try:  # the dtypes as given (hashable): no conversion on the frequent hit
        hit = _DEFAULT_PARAMS.get((prim.name, *dtypes))
    except TypeError:
        hit = None
    if hit is not None:
        return hit
    key = (prim.name, tuple(str(np.dtype(d)) for d in dtypes))
    hit = _DEFAULT_PARAMS.get(key)
    if hit is None:
        fn = getattr(lax, prim.name, None)
        hit = {}
        if callable(fn):
            try:
                closed = jax.make_jaxpr(fn)(*[np.zeros((), d) for d in dtypes])
                eqns = [e for e in closed.jaxpr.eqns if e.primitive is prim]
                hit = dict(eqns[0].params) if eqns else {}
            except Exception:  # noqa: BLE001  (a primitive lax does not expose plainly)
                hit = {}
        _DEFAULT_PARAMS[key] = hit
    try:
        _DEFAULT_PARAMS[(prim.name, *dtypes)] = hit
    except TypeError:
        pass
    return hit


def _tracing(tree) -> bool:
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(tree))


def _is_const(x) -> bool:
    return isinstance(x, np.generic)


def _sub_jaxprs(jaxpr):
    for eqn in jaxpr.eqns:
        for value in eqn.params.values():
            for item in value if isinstance(value, (tuple, list)) else (value,):
                if isinstance(item, jcore.ClosedJaxpr):
                    yield item.jaxpr
                elif isinstance(item, jcore.Jaxpr):
                    yield item


def _n_elements(jaxpr) -> int:
    total = 0
    for eqn in jaxpr.eqns:
        for v in eqn.outvars:
            total += int(np.prod(getattr(v.aval, "shape", ()), dtype=np.int64))
    return total + sum(_n_elements(j) for j in _sub_jaxprs(jaxpr))


def scalarized_call(fn, *args):
    """``fn(*args)`` (arrays in, a pytree of arrays out), as a scalar program while
    tracing (plain call otherwise, or where the program is too large)."""
    out = _scalarized(fn, *args) if _tracing(args) else None
    return fn(*args) if out is None else out


_STATE = threading.local()


def direct_emission():
    """Within this context ``scalarized_call`` and ``_scalarized`` leave functions as
    they are: the trace keeps the array program, for a target (the C emitter) that
    scalarizes the whole trace itself. Tracing is then several times faster."""
    return switched(_STATE, "direct", True)


def _scalarized(fn, *args):
    """``fn(*args)`` evaluated as a scalar program, or None where that does not apply."""
    if getattr(_STATE, "direct", False) or not supported_jax():
        return None
    closed, out_shape = jax.make_jaxpr(fn, return_shape=True)(*args)
    if closed.effects or _n_elements(closed.jaxpr) > SCALARIZE_MAX_ELEMENTS:
        return None
    ev = _Scalarizer()
    outs = ev.run(closed, jax.tree_util.tree_leaves(args))
    return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(out_shape), outs)


class _Scalarizer:
    """Evaluates a jaxpr on NumPy object arrays whose entries are 0-d JAX values
    (traced) or NumPy scalars (constants, folded at trace time)."""

    def __init__(self):
        self._memo = {}
        self._params_keys: dict = {}

    # ---- conversion between arrays and object arrays of scalars
    def split(self, x):
        shape = np.shape(x)
        out = np.empty(shape, dtype=object)
        if not isinstance(x, jax.core.Tracer):
            a = np.asarray(x)
            for idx in np.ndindex(*shape):
                out[idx] = a[idx]
            return out
        if not shape:
            out[()] = x
            return out
        flat = jnp.reshape(x, (-1,))
        for i, idx in enumerate(np.ndindex(*shape)):
            out[idx] = lax.squeeze(lax.slice(flat, (i,), (i + 1,)), (0,))
        return out

    def join(self, obj, aval):
        flat = list(np.asarray(obj, dtype=object).reshape(-1))
        if all(_is_const(e) for e in flat):
            return jnp.asarray(np.asarray(flat, dtype=aval.dtype).reshape(aval.shape))
        return jnp.stack([jnp.asarray(e, dtype=aval.dtype) for e in flat]).reshape(aval.shape)

    def run(self, closed, args):
        consts = [self.split(c) for c in closed.consts]
        outs = self.eval(closed.jaxpr, consts, [self.split(a) for a in args])
        return [self.join(o, v.aval) for o, v in zip(outs, closed.jaxpr.outvars, strict=True)]

    # ---- scalar operations, with folding and sharing
    def op(self, prim, args, params, dtypes, out_dtype):
        name = prim.name
        if not params:
            params = default_params(prim, dtypes)
        args = [np.asarray(a, d)[()] if isinstance(a, (bool, int, float)) else a
                for a, d in zip(args, dtypes, strict=True)]
        if all(_is_const(a) for a in args):
            args = [np.asarray(a, d)[()] for a, d in zip(args, dtypes, strict=True)]
            fold = _NUMPY.get(name)
            if fold is not None and (name != "div" or np.dtype(out_dtype).kind == "f"):
                val = fold(*args)
            elif name == "convert_element_type":
                val = np.asarray(args[0]).astype(params["new_dtype"])
            elif name == "select_n":
                val = args[1 + int(args[0])]
            else:  # rare: evaluated by XLA itself, op by op
                with jax.ensure_compile_time_eval():
                    val = prim.bind(*args, **params)
            return np.asarray(val, dtype=out_dtype)[()]
        folded = self._fold(name, args, out_dtype)
        if folded is not None:
            return folded
        key = self.memo_key(name, args, params)
        hit = self._memo.get(key)
        if hit is not None:
            return hit[0]
        out = self.emit_op(prim, args, params, dtypes, out_dtype)
        self._memo[key] = (out, args)  # args kept alive: their ids stay unique
        return out

    def memo_key(self, name, args, params) -> tuple:
        """The sharing key of the operation ``name`` on ``args`` with ``params``."""
        cached = self._params_keys.get(id(params))
        if cached is None or cached[0] is not params:  # the dict kept: its id stays its own
            cached = (params, tuple(sorted((k, repr(v)) for k, v in params.items())))
            self._params_keys[id(params)] = cached
        return (name, tuple((a.dtype.str, a.item()) if _is_const(a) else id(a) for a in args),
                cached[1])

    def emit_op(self, prim, args, params, dtypes, out_dtype):
        """The target's scalar operation (not constant, not folded, not seen before):
        here bound again in the current JAX trace."""
        out = prim.bind(*[jnp.asarray(a, d) if _is_const(a) else a
                          for a, d in zip(args, dtypes, strict=True)], **params)
        if prim.name in _EXPENSIVE:
            out = lax.optimization_barrier(out)
        return out

    def _fold(self, name, args, dtype):
        def const(a, value):
            return _is_const(a) and a == value

        if name in ("add", "add_any"):
            a, b = args
            return b if const(a, 0) else a if const(b, 0) else None
        if name == "sub" and const(args[1], 0):
            return args[0]
        if name == "mul":
            a, b = args
            if const(a, 0) or const(b, 0):
                return np.zeros((), dtype)[()]
            return b if const(a, 1) else a if const(b, 1) else None
        if name == "div" and const(args[1], 1):
            return args[0]
        if name == "div" and const(args[0], 0) and np.dtype(dtype).kind == "f":
            return np.zeros((), dtype)[()]
        if name == "select_n":
            pred, *cases = args
            if _is_const(pred):
                return cases[int(pred)]
            if all(c is cases[0] for c in cases):
                return cases[0]
            if all(_is_const(c) for c in cases) and len(
                    {np.asarray(c).tobytes() for c in cases}) == 1:
                return cases[0]  # equal constants (bit for bit: -0.0 and NaNs kept apart)
        if name == "convert_element_type" and not _is_const(args[0]) \
                and args[0].dtype == dtype:
            return args[0]
        return None

    def add(self, a, b, dtype):
        return self.op(lax.add_p, [a, b], {}, [dtype, dtype], dtype)

    # ---- array rules
    def eval(self, jaxpr, consts, args):
        env = {}

        def read(v):
            if isinstance(v, jcore.Literal):
                return self.split(np.asarray(v.val, dtype=v.aval.dtype))
            return env[v]

        for v, x in zip(jaxpr.constvars, consts, strict=True):
            env[v] = x
        for v, x in zip(jaxpr.invars, args, strict=True):
            env[v] = x
        for eqn in jaxpr.eqns:
            outs = self.eqn(eqn, [read(v) for v in eqn.invars])
            for v, x in zip(eqn.outvars, outs, strict=True):
                if not isinstance(v, jcore.DropVar):
                    env[v] = x
        return [read(v) for v in jaxpr.outvars]

    def eqn(self, eqn, ins):
        name, params = eqn.primitive.name, eqn.params
        out_aval = eqn.outvars[0].aval
        rule = getattr(self, "rule_" + name, None)
        if name in _ELEMENTWISE:
            return [self.elementwise(eqn, ins)]
        if name in _REDUCTIONS:
            return self._reduce(ins[0], tuple(params["axes"]), _REDUCTIONS[name], out_aval)
        sub = params.get("jaxpr", params.get("call_jaxpr")) if name in _CALLS else None
        if isinstance(sub, jcore.ClosedJaxpr):
            return self.eval(sub.jaxpr, [self.split(c) for c in sub.consts], ins)
        if isinstance(sub, jcore.Jaxpr) and not sub.constvars:
            return self.eval(sub, [], ins)
        if rule is not None:
            out = rule(eqn, ins, out_aval, **params)
            if out is not None:
                return out
        return self.fallback(eqn, ins)

    def fallback(self, eqn, ins):
        """Apply the primitive to whole arrays re-assembled from the scalars."""
        arrays = [self.join(x, v.aval) for x, v in zip(ins, eqn.invars, strict=True)]
        bind = eqn.primitive.get_bind_params(eqn.params)
        subfuns, params = bind if isinstance(bind, tuple) else ((), bind)
        ctx = getattr(getattr(eqn, "ctx", None), "manager", None)
        if ctx is None:
            outs = eqn.primitive.bind(*subfuns, *arrays, **params)
        else:
            with ctx:
                outs = eqn.primitive.bind(*subfuns, *arrays, **params)
        outs = outs if eqn.primitive.multiple_results else [outs]
        return [self.split(o) for o in outs]

    def elementwise(self, eqn, ins):
        aval = eqn.outvars[0].aval
        shape, dtype, prim, params = aval.shape, aval.dtype, eqn.primitive, eqn.params
        dtypes = [v.aval.dtype for v in eqn.invars]
        flat = [np.reshape(x if np.shape(x) == shape else np.broadcast_to(x, shape), -1)
                for x in ins]
        out = np.empty(len(flat[0]) if flat else 1, dtype=object)
        for i in range(out.shape[0]):
            out[i] = self.op(prim, [x[i] for x in flat], params, dtypes, dtype)
        return out.reshape(shape)

    # structural (exact, no arithmetic)
    def rule_broadcast_in_dim(self, eqn, ins, aval, shape, broadcast_dimensions, **_):
        x = np.asarray(ins[0], dtype=object)
        dims = list(broadcast_dimensions)
        shaped = x.reshape([x.shape[dims.index(d)] if d in dims else 1
                            for d in range(len(shape))])
        return [np.broadcast_to(shaped, shape).copy()]

    def rule_reshape(self, eqn, ins, aval, dimensions=None, **_):
        return None if dimensions is not None else [ins[0].reshape(aval.shape)]

    def rule_squeeze(self, eqn, ins, aval, **_):
        return [ins[0].reshape(aval.shape)]

    def rule_transpose(self, eqn, ins, aval, permutation, **_):
        return [np.transpose(ins[0], permutation).copy()]

    def rule_rev(self, eqn, ins, aval, dimensions, **_):
        return [np.flip(ins[0], axis=tuple(dimensions)).copy()]

    def rule_slice(self, eqn, ins, aval, start_indices, limit_indices, strides=None, **_):
        strides = strides or (1,) * len(start_indices)
        index = tuple(slice(a, b, c) for a, b, c in
                      zip(start_indices, limit_indices, strides, strict=True))
        return [ins[0][index].copy()]

    def rule_concatenate(self, eqn, ins, aval, dimension, **_):
        return [np.concatenate(ins, axis=dimension)]

    def rule_stack(self, eqn, ins, aval, axis, **_):
        return [np.stack(ins, axis=axis)]

    def rule_unstack(self, eqn, ins, aval, axis, **_):
        parts = np.split(ins[0], ins[0].shape[axis], axis=axis)  # keeps 0-d object arrays
        return [np.squeeze(p, axis=axis).copy() for p in parts]

    def rule_split(self, eqn, ins, aval, sizes, axis, **_):
        return [p.copy() for p in np.split(ins[0], np.cumsum(sizes)[:-1], axis=axis)]

    def rule_pad(self, eqn, ins, aval, padding_config, **_):
        x, fill = ins[0], ins[1][()]
        for d, (lo, hi, interior) in enumerate(padding_config):
            if interior and x.shape[d] > 1:
                gap = list(x.shape)
                gap[d] = interior
                parts = []
                for i in range(x.shape[d]):
                    parts += [np.take(x, [i], axis=d)] + (
                        [np.full(gap, fill, dtype=object)] if i < x.shape[d] - 1 else [])
                x = np.concatenate(parts, axis=d)
            for amount, before in ((lo, True), (hi, False)):
                if amount < 0:
                    n = x.shape[d]
                    x = np.take(x, range(-amount, n) if before else range(n + amount), axis=d)
                elif amount > 0:
                    edge = list(x.shape)
                    edge[d] = amount
                    block = np.full(edge, fill, dtype=object)
                    x = np.concatenate([block, x] if before else [x, block], axis=d)
        return [x]

    def rule_iota(self, eqn, ins, aval, dtype, shape, dimension, **_):
        ramp = np.arange(shape[dimension], dtype=dtype)
        ramp = ramp.reshape([-1 if d == dimension else 1 for d in range(len(shape))])
        return [self.split(np.broadcast_to(ramp, shape))]

    def rule_optimization_barrier(self, eqn, ins, aval, **_):
        flat = [np.asarray(x, dtype=object).reshape(-1).copy() for x in ins]
        where = [(k, i) for k, f in enumerate(flat) for i in range(f.size) if not _is_const(f[i])]
        values = lax.optimization_barrier(tuple(flat[k][i] for k, i in where))
        for (k, i), value in zip(where, values, strict=True):
            flat[k][i] = value
        return [f.reshape(np.shape(x)) for f, x in zip(flat, ins, strict=True)]

    # arithmetic
    def rule_dot_general(self, eqn, ins, aval, dimension_numbers, preferred_element_type=None,
                     **_):
        x, y = ins
        dt = aval.dtype
        if any(v.aval.dtype != dt for v in eqn.invars):
            return None
        (lc, rc), (lb, rb) = dimension_numbers
        lf = [d for d in range(x.ndim) if d not in lc and d not in lb]
        rf = [d for d in range(y.ndim) if d not in rc and d not in rb]
        xt = np.transpose(x, [*lb, *lf, *lc])
        yt = np.transpose(y, [*rb, *rf, *rc])
        nb = len(lb)
        bshape, lshape = xt.shape[:nb], xt.shape[nb:nb + len(lf)]
        rshape = yt.shape[nb:nb + len(rf)]
        k = int(np.prod(xt.shape[nb + len(lf):], dtype=np.int64))
        xt = xt.reshape((*bshape, *lshape, k))
        yt = yt.reshape((*bshape, *rshape, k))
        out = np.empty(aval.shape, dtype=object)
        for b in np.ndindex(*bshape):
            for i in np.ndindex(*lshape):
                for j in np.ndindex(*rshape):
                    acc = np.zeros((), dt)[()]
                    for t in range(k):
                        prod = self.op(lax.mul_p, [xt[(*b, *i, t)], yt[(*b, *j, t)]], {},
                                       [dt, dt], dt)
                        acc = self.add(acc, prod, dt)
                    out[(*b, *i, *j)] = acc
        return [out]

    _IDENTITY = {"add": 0, "mul": 1, "max": -np.inf, "min": np.inf, "and": True, "or": False}

    def _reduce(self, x, axes, prim, aval):
        if any(x.shape[a] == 0 for a in axes):
            # an empty reduction is the operation's identity
            ident = self._IDENTITY[prim.name]
            dt = np.dtype(aval.dtype)
            if dt.kind in "iu" and prim.name in ("max", "min"):
                info = np.iinfo(dt)
                ident = info.min if prim.name == "max" else info.max
            return [self.split(np.full(aval.shape, ident, dtype=dt))]
        keep = [d for d in range(x.ndim) if d not in axes]
        xt = np.transpose(x, [*keep, *axes]).reshape((*aval.shape, -1))
        dt = aval.dtype
        out = np.empty(aval.shape, dtype=object)
        for idx in np.ndindex(*aval.shape):
            acc = xt[(*idx, 0)]
            for t in range(1, xt.shape[-1]):
                acc = self.op(prim, [acc, xt[(*idx, t)]], {}, [dt, dt], dt)
            out[idx] = acc
        return [out]

    def _cumulative(self, x, axis, reverse, prim, aval):
        dt = aval.dtype
        xm = np.moveaxis(x, axis, -1)
        out = np.empty(xm.shape, dtype=object)
        n = xm.shape[-1]
        for idx in np.ndindex(*xm.shape[:-1]):
            acc = None
            for t in (range(n - 1, -1, -1) if reverse else range(n)):
                e = xm[(*idx, t)]
                acc = e if acc is None else self.op(prim, [acc, e], {}, [dt, dt], dt)
                out[(*idx, t)] = acc
        return [np.moveaxis(out, -1, axis)]

    def rule_cumsum(self, eqn, ins, aval, axis, reverse, **_):
        return self._cumulative(ins[0], axis, reverse, lax.add_p, aval)

    def rule_cumprod(self, eqn, ins, aval, axis, reverse, **_):
        return self._cumulative(ins[0], axis, reverse, lax.mul_p, aval)

    def rule_cummax(self, eqn, ins, aval, axis, reverse, **_):
        return self._cumulative(ins[0], axis, reverse, lax.max_p, aval)

    def rule_cummin(self, eqn, ins, aval, axis, reverse, **_):
        return self._cumulative(ins[0], axis, reverse, lax.min_p, aval)

    # control flow: loops keep their structure, their bodies are scalarized
    def rule_while(self, eqn, ins, aval, cond_jaxpr, body_jaxpr, cond_nconsts, body_nconsts,
               **_):
        cc, bc = ins[:cond_nconsts], ins[cond_nconsts:cond_nconsts + body_nconsts]
        init = ins[cond_nconsts + body_nconsts:]
        carry_avals = [v.aval for v in eqn.outvars]

        guards = list(getattr(self, "_guards", ()))  # inside branches not always taken

        def cond(carry):
            ev = _Scalarizer()
            (out,) = ev.eval(cond_jaxpr.jaxpr, [ev.split(c) for c in cond_jaxpr.consts],
                             [*cc, *(ev.split(c) for c in carry)])
            pred = ev.join(out, cond_jaxpr.jaxpr.outvars[0].aval)
            for g in guards:  # a loop of a branch not taken runs no iteration
                pred = jnp.logical_and(jnp.asarray(g, bool), pred)
            return pred

        def body(carry):
            ev = _Scalarizer()
            outs = ev.eval(body_jaxpr.jaxpr, [ev.split(c) for c in body_jaxpr.consts],
                           [*bc, *(ev.split(c) for c in carry)])
            return [ev.join(o, a) for o, a in zip(outs, carry_avals, strict=True)]

        outs = lax.while_loop(cond, body, [self.join(x, a)
                                           for x, a in zip(init, carry_avals, strict=True)])
        return [self.split(o) for o in outs]

    def rule_cond(self, eqn, ins, aval, branches, **_):
        index = ins[0][()]
        if _is_const(index):
            branch = branches[int(np.clip(index, 0, len(branches) - 1))]
            return self.eval(branch.jaxpr, [self.split(c) for c in branch.consts], ins[1:])
        # A run-time index: every branch is computed in the scalar program and each output
        # scalar selected by the index, clamped to the branches as lax.switch clamps it.
        # (A lax.switch of scalarized branches passes each of its hundreds of scalars as
        # a buffer of its own: paper-8.1's closed loop ran 4-6 times slower through XLA.)
        # A while loop inside a branch runs only where that branch is taken (its
        # predicate is and-ed with the branch's), so a loop the branch's guard was meant
        # to keep from running (one that would not end) runs no iteration.
        i32 = np.dtype(np.int32)
        idx_dtype = np.dtype(eqn.invars[0].aval.dtype)
        if idx_dtype != i32:
            index = self.op(lax.convert_element_type_p, [index],
                            {"new_dtype": i32, "weak_type": False, "sharding": None},
                            [idx_dtype], i32)
        index = self.op(lax.max_p, [index, np.int32(0)], {}, [i32, i32], i32)
        index = self.op(lax.min_p, [index, np.int32(len(branches) - 1)], {}, [i32, i32], i32)
        if not hasattr(self, "_guards"):
            self._guards = []
        outs = []
        for k, b in enumerate(branches):
            self._guards.append(self.op(lax.eq_p, [index, np.int32(k)], {}, [i32, i32],
                                        np.dtype(np.bool_)))
            try:
                outs.append(self.eval(b.jaxpr, [self.split(c) for c in b.consts], ins[1:]))
            finally:
                self._guards.pop()
        picked = []
        for j, v in enumerate(eqn.outvars):
            dtype = v.aval.dtype
            cases = [np.reshape(np.asarray(o[j], dtype=object), -1) for o in outs]
            flat = np.empty(cases[0].shape[0], dtype=object)
            for k in range(flat.shape[0]):
                flat[k] = self.op(lax.select_n_p, [index, *[c[k] for c in cases]], {},
                                  [i32, *[dtype] * len(cases)], dtype)
            picked.append(flat.reshape(v.aval.shape))
        return picked
