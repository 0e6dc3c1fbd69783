"""Small programs of a run on the C backend: a function of arrays emitted as C by the
scalarizer (``_scalarize.emit_function``) and built at the quick flags, instead of an
XLA program.

``simulate``'s quantities at the initial state (inertia, gaps and their rates, the
potential's Hessian, the controller's loop-rate terms) are a few hundred scalar
operations: XLA compiles them in 1.7-3 s of a core (2-core machine), the C compiler in
0.13 s. Where a run goes through the C backend, they are computed by C too, so that a
cold ``simulate`` compiles one XLA program fewer.

The emitted source is kept in the warm-start cache under the arguments' structure
(``_warm.warm_key``), so that another process does not trace; the object is cached by
the hash of its source (``_scalarize.build``). Where the C emitter cannot express the
function (a LAPACK call, an unsupported JAX), ``start`` raises ``CBackendUnsupported``
before anything is compiled, and the caller takes XLA.
"""

from __future__ import annotations

import pickle
import threading
from concurrent.futures import Future, ThreadPoolExecutor

import equinox as eqx
import jax
import numpy as np

from ._scalarize import CBackendUnsupported, build, emit_function
from ._scalarize._c import array_leaves, call_flat, entry_point, prelude
from ._warm import load_entry, save_entry, signature, warm_key

__all__ = ["CProgram"]

#: The thread that builds and runs the programs (one: those it overlaps are of one run).
_POOL = ThreadPoolExecutor(max_workers=1, thread_name_prefix="flexcontact-c-program")

_SUFFIX = ".cprogram.pkl"


class _Program:
    """One structure's emitted program: its source, layout and output structure; the
    object built on its first call."""

    def __init__(self, src: str, n_in: int, n_out: int, avals: list, out_def, out_static):
        self.src, self.n_in, self.n_out = src, n_in, n_out
        self.avals = [(tuple(shape), np.dtype(dtype)) for shape, dtype in avals]
        self.out_def, self.out_static = out_def, out_static
        self._fn = None
        self._failed: CBackendUnsupported | None = None  # a build that failed, not retried
        self._lock = threading.Lock()

    def _function(self):
        with self._lock:
            if self._failed is not None:
                raise self._failed
            if self._fn is None:
                try:
                    lib = build(prelude() + self.src, quick=True)
                except CBackendUnsupported as exc:
                    self._failed = exc
                    raise
                self._fn = entry_point(lib, "fc_program")
        return self._fn

    def call(self, leaves: list):
        """The output for the argument leaves ``leaves`` (built first where needed)."""
        res = call_flat(self._function(), leaves, self.n_in, self.avals)
        return eqx.combine(jax.tree_util.tree_unflatten(self.out_def, res), self.out_static)


class CProgram:
    """``fn`` (a module-level function of pytrees of arrays and static parts, returning a
    pytree of arrays) as a C program per structure of its arguments.

    ``start(*args, fallback=...)`` traces and emits it here (or finds its source in the
    warm cache) and returns a future of the output, built and run in a background thread;
    ``CBackendUnsupported`` where the C emitter cannot express it, or its arguments'
    structure cannot be told apart in this process (a leaf that is not hashable). Where
    the object then cannot be built (no usable cache folder, a compiler that fails), the
    future gives ``fallback()`` (computed in that thread), and this structure is not
    built again in this process."""

    def __init__(self, fn, xla=None):
        self._fn = fn
        self._xla = xla
        self._name = f"{fn.__module__}.{fn.__qualname__}"
        if "<" in self._name:  # the name keys the cache: two lambdas would share an entry
            raise ValueError(f"CProgram needs a named module-level function; got {self._name}")
        self._programs: dict = {}  # signature -> _Program, or the reason it has none

    def start_or_xla(self, *args, c: bool = True) -> tuple[Future, bool]:
        """(a future of the output, whether C computes it): C where ``c`` and the C
        emitter can express the function, else (also where its object cannot be built)
        ``xla``, the ``warm_jit`` of the same quantities given at construction."""
        if c:
            try:
                return self.start(*args, fallback=lambda: self._xla(*args)), True
            except CBackendUnsupported:
                pass
        return self._xla.start(*args), False

    def __call__(self, *args, fallback=None):
        # (the one pool thread runs the program: not to be called from a program or a
        # fallback, which run in that thread)
        return self.start(*args, fallback=fallback).result()

    def start(self, *args, fallback=None) -> Future:
        leaves = array_leaves(args)
        if any(isinstance(x, jax.core.Tracer) for x in leaves):
            raise CBackendUnsupported(f"{self._name}: called inside a trace")
        sig = signature(args)
        if sig is None:
            raise CBackendUnsupported(f"{self._name}: the arguments' structure has an "
                                      "unhashable part")
        program = self._programs.get(sig)
        if program is None:
            try:
                program = self._load_or_emit(args, leaves)
            except CBackendUnsupported as exc:
                program = str(exc)
            self._programs[sig] = program
        if isinstance(program, str):
            raise CBackendUnsupported(program)

        def run():
            try:
                return program.call(leaves)
            except CBackendUnsupported as exc:
                self._programs[sig] = str(exc)
                if fallback is None:
                    raise
                return fallback()

        return _POOL.submit(run)

    def _load_or_emit(self, args, leaves) -> _Program:
        weak = tuple(bool(getattr(x, "weak_type", False)) for x in leaves)
        key = warm_key((self._name, "c", str(weak), args))
        entry = load_entry(key, _SUFFIX)
        if entry is not None:
            try:
                found = _Program(*entry)
                n_in = sum(int(np.prod(np.shape(x))) for x in leaves)
                if found.n_in == n_in and found.out_def.num_leaves == len(found.avals) and \
                        found.n_out == sum(int(np.prod(s)) for s, _ in found.avals):
                    return found
            except Exception:  # noqa: BLE001  (a damaged or foreign entry: emitted again)
                pass
        out_parts = []
        dyn, static = eqx.partition(args, eqx.is_array)
        treedef = jax.tree_util.tree_structure(dyn)

        def flat(*xs):
            out = self._fn(*eqx.combine(jax.tree_util.tree_unflatten(treedef, xs), static))
            dyn_out, static_out = eqx.partition(out, eqx.is_array)
            out_leaves, out_def = jax.tree_util.tree_flatten(dyn_out)
            out_parts[:] = [out_def, static_out]
            return out_leaves

        src, n_in, n_out, _, out_avals = emit_function(flat, tuple(leaves), "fc_program")
        avals = [(tuple(a.shape), str(np.dtype(a.dtype))) for a in out_avals]
        out_def, out_static = out_parts
        entry = (src, n_in, n_out, avals, out_def, out_static)
        # saved where the output's structure comes back from the file as it is (an
        # Equinox module's nodes do not: their sentinels are compared by identity)
        if _survives_pickling(out_def) and not jax.tree_util.tree_leaves(out_static):
            save_entry(key, entry, _SUFFIX)
        return _Program(*entry)


def _survives_pickling(out_def) -> bool:
    try:
        return pickle.loads(pickle.dumps(out_def)) == out_def
    except Exception:  # noqa: BLE001
        return False
