"""The simulation loop as C (the ``"c"`` backend of ``simulate``).

The step (controller call, Moreau–Jean step, gap) is traced once and emitted as one C
function by ``flexcontact._scalarize`` (its contract and semantics are documented
there); this module adds the driver that runs whole chunks of steps with the same
saved quantities as the XLA program (inputs and records at each window's start,
impulses summed, statuses and Newton iterations maxed, the state, gaps, gap
velocities and kinetic energy at its end), builds it, and calls it through ctypes;
the same object holds a ``jax.ffi`` handler of the driver (XLA's FFI C API, the header
shipped with jaxlib), so that a batch traced by a caller's ``jit`` runs it as a JAX
operation (``CChunk.run_traced``).
The array leaves of the system, the stepper and the controller are inputs of the
program, so a change of parameters reuses the compiled object; a change of structure
(another model, task or number of constraints) emits and compiles again.
"""

from __future__ import annotations

import ctypes
import hashlib
import math
import os
import time
from concurrent.futures import ThreadPoolExecutor

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._checks import ConfigError
from .._scalarize import (
    CBackendUnsupported,
    build,
    compiler,
    direct_emission,
    emit_function,
)
from .._scalarize._c import _Aval, _cast, ffi_include_dir, prelude, quick_parts, trig
from .._warm import load_entry, save_entry, warm_key
from ._loop import _one_step
from ._stepper import STEP_STATUS

# ----- the simulation chunk -------------------------------------------------------------
_DRIVER = """
int fc_run(const double *restrict params, double *restrict carry, int64_t n_windows,
           int64_t save_every, double *restrict saved)
{{
  double in[{n_in}], out[{n_out}], acc[{n_acc}], st_in[{n_par} + 2 * {n_q}];
  memcpy(in, params, sizeof(double) * {n_par});
  memcpy(st_in, params, sizeof(double) * {n_par});
  memcpy(in + {n_par}, carry, sizeof(double) * {n_carry});
  for (int64_t w = 0; w < n_windows; ++w) {{
    double *row = saved + w * {n_row};
    for (int64_t s = 0; s < save_every; ++s) {{
      if (s == 0) {{
        fc_step(in, out);
        memcpy(row, out + {o_first}, sizeof(double) * {n_first});
        memcpy(acc, out + {o_acc}, sizeof(double) * {n_acc});
      }} else {{
        {inner_step}(in, out);
        for (int j = 0; j < {n_imp}; ++j) acc[j] += out[{o_acc} + j];
        for (int j = {n_imp}; j < 2 * {n_imp}; ++j) acc[j] = (acc[j] != 0 || out[{o_acc} + j] != 0);
        for (int j = 2 * {n_imp}; j < {n_acc}; ++j) acc[j] = fmax(acc[j], out[{o_acc} + j]);
      }}
      memcpy(in + {n_par}, out, sizeof(double) * {n_carry});
    }}
    memcpy(row + {n_first}, acc, sizeof(double) * {n_acc});
    double *end = row + {n_first} + {n_acc};
    memcpy(end, in + {n_par} + {o_q}, sizeof(double) * {n_q});
    memcpy(end + {n_q}, in + {n_par} + {o_v}, sizeof(double) * {n_q});
    memcpy(end + 2 * {n_q}, in + {n_par} + {o_g}, sizeof(double) * {n_g});
    memcpy(st_in + {n_par}, in + {n_par} + {o_q}, sizeof(double) * {n_q});
    memcpy(st_in + {n_par} + {n_q}, in + {n_par} + {o_v}, sizeof(double) * {n_q});
    fc_state(st_in, end + 2 * {n_q} + {n_g});
  }}
  memcpy(carry, in + {n_par}, sizeof(double) * {n_carry});
  return 0;
}}
"""


#: The ``jax.ffi`` handler of ``fc_run`` (XLA's FFI C API): arguments the parameters
#: ``(..., n_par)``, the carry ``(..., n_carry)`` and ``save_every`` (int64, any shape);
#: results the new carry and the saved rows ``(..., n_windows, n_row)``; the leading axes
#: are members, each run as its own loop. The metadata query of the registration is
#: answered with the API version the header declares.
_FFI_DRIVER = """
#include "xla/ffi/api/c_api.h"

XLA_FFI_Error *fc_ffi(XLA_FFI_CallFrame *cf)
{{
  for (XLA_FFI_InternalExtension *e = cf->extension_start; e != NULL; e = e->next) {{
    if (e->type == XLA_FFI_Extension_Metadata) {{
      XLA_FFI_Metadata *m = ((XLA_FFI_Metadata_Extension *) e)->metadata;
      m->api_version.major_version = XLA_FFI_API_MAJOR;
      m->api_version.minor_version = XLA_FFI_API_MINOR;
      m->traits = 0;
      return NULL;
    }}
  }}
  if (cf->stage != XLA_FFI_ExecutionStage_EXECUTE) return NULL;
  const XLA_FFI_Buffer *par = (const XLA_FFI_Buffer *) cf->args.args[0];
  const XLA_FFI_Buffer *car = (const XLA_FFI_Buffer *) cf->args.args[1];
  const XLA_FFI_Buffer *every = (const XLA_FFI_Buffer *) cf->args.args[2];
  XLA_FFI_Buffer *car_out = (XLA_FFI_Buffer *) cf->rets.rets[0];
  XLA_FFI_Buffer *saved = (XLA_FFI_Buffer *) cf->rets.rets[1];
  int64_t n_batch = 1;
  for (int64_t i = 0; i + 1 < car->rank; ++i) n_batch *= car->dims[i];
  const int64_t n_windows = saved->dims[saved->rank - 2];
  const int64_t save_every = ((const int64_t *) every->data)[0];
  const double *p = (const double *) par->data;
  const double *c = (const double *) car->data;
  double *co = (double *) car_out->data, *rows = (double *) saved->data;
  for (int64_t b = 0; b < n_batch; ++b) {{
    memcpy(co + b * {n_carry}, c + b * {n_carry}, sizeof(double) * {n_carry});
    fc_run(p + b * {n_par}, co + b * {n_carry}, n_windows, save_every,
           rows + b * n_windows * {n_row});
  }}
  return NULL;
}}
"""
#: ``jax.ffi`` targets registered in this process (one per shared object).
_FFI_TARGETS: set = set()


class CChunk:
    """``_run_chunk`` of the XLA path, as compiled C (same inputs, same saved dict); also
    a ``jax.ffi`` target, so that a caller's ``jit`` can run it (``run_traced``)."""

    def __init__(self, system, stepper, controller, t0, carry, k_end, quick: bool = False,
                 before_build=None):
        dyn, static = eqx.partition((system, stepper, controller, t0, k_end), eqx.is_array)
        c_dyn, c_static = eqx.partition(carry, eqx.is_array)
        self._par_leaves, self._par_tree = jax.tree_util.tree_flatten(dyn)
        c_leaves, self._carry_tree = jax.tree_util.tree_flatten(c_dyn)
        self._carry_static = c_static
        self._carry_avals = [_Aval(np.shape(x), jnp.asarray(x).dtype) for x in c_leaves]
        tagged = eqx.combine(jax.tree_util.tree_unflatten(
            self._carry_tree, list(range(len(c_leaves)))), c_static)
        offs_c = np.concatenate([[0], np.cumsum([int(np.prod(a.shape))
                                                 for a in self._carry_avals])]).astype(int)
        self._carry_fields = {name: (int(offs_c[i]), self._carry_avals[i]) for name, i in
                              (("q", tagged.q), ("v", tagged.v), ("gap", tagged.contact.gap))}

        def step(par, cl):
            sys_, stp, ctrl, t0_, k_ = eqx.combine(
                jax.tree_util.tree_unflatten(self._par_tree, par), static)
            c = eqx.combine(jax.tree_util.tree_unflatten(self._carry_tree, cl), c_static)
            new, (u, rec, imp, act, it, st) = _one_step(sys_, stp, ctrl, t0_, c, k_)
            new_leaves = jax.tree_util.tree_leaves(eqx.filter(new, eqx.is_array))
            first = (u, rec)
            return new_leaves, first, (imp, act, it, st)

        self.timings: dict = {}
        key = warm_key((system, stepper, controller, t0, k_end, carry))
        src, st_src, n_st, n_in, n_out, out_tree, out_avals = self._sources(
            key, step, static, c_leaves, windowed=not quick)
        self._n_par = sum(int(np.prod(np.shape(x))) for x in self._par_leaves)
        self._n_carry = sum(int(np.prod(np.shape(x))) for x in c_leaves)
        new_t, first_t, acc_t = jax.tree_util.tree_unflatten(
            out_tree, list(range(len(out_avals))))
        sizes = [int(np.prod(a.shape)) for a in out_avals]
        offs = np.concatenate([[0], np.cumsum(sizes)])
        first_ids = jax.tree_util.tree_leaves(first_t)
        acc_ids = jax.tree_util.tree_leaves(acc_t)
        self._first = (first_t, [(offs[i] - offs[first_ids[0]], out_avals[i]) for i in first_ids])
        self._acc_avals = [out_avals[i] for i in acc_ids]
        n_first = int(sum(sizes[i] for i in first_ids))
        n_acc = int(sum(sizes[i] for i in acc_ids))
        n_imp = sizes[acc_ids[0]]
        self._n_first, self._n_acc = n_first, n_acc
        n_q = int(np.prod(self._carry_fields["q"][1].shape))
        self._n_state = n_st
        n_g = int(np.prod(self._carry_fields["gap"][1].shape))
        self._n_end = 2 * n_q + n_g
        self._row = n_first + n_acc + self._n_end + n_st
        inner = "fc_step_inner" if "fc_step_inner(" in src else "fc_step"
        driver = _DRIVER.format(inner_step=inner, n_in=n_in, n_out=n_out, n_acc=n_acc,
                                n_par=self._n_par, n_carry=self._n_carry, n_row=self._row,
                                o_first=int(offs[first_ids[0]]), n_first=n_first,
                                o_acc=int(offs[acc_ids[0]]), n_imp=n_imp,
                                o_q=self._carry_fields["q"][0], o_v=self._carry_fields["v"][0],
                                o_g=self._carry_fields["gap"][0], n_q=n_q, n_g=n_g)
        self.source = prelude() + src + st_src + driver
        self.n_equations = len(src.splitlines())
        if before_build is not None:
            before_build()
        start = time.perf_counter()
        self._lib, self._ffi_name = self._build(quick)
        self.timings["compile_s"] = time.perf_counter() - start
        self._run = self._lib.fc_run
        self._run.restype = ctypes.c_int
        self._run.argtypes = [ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_double),
                              ctypes.c_int64, ctypes.c_int64, ctypes.POINTER(ctypes.c_double)]

    def _build(self, quick: bool):
        """The loaded object, with the ``jax.ffi`` handler where jaxlib's FFI header
        compiles here, and the name of its registered target (None: ctypes only)."""
        include = ffi_include_dir()
        if include is not None:
            ffi_source = self.source + _FFI_DRIVER.format(
                n_par=self._n_par, n_carry=self._n_carry, n_row=self._row)
            try:
                lib = build(ffi_source, include, quick=quick)
            except CBackendUnsupported:  # the header does not compile here: ctypes only
                include = None
            else:
                self.source = ffi_source
        if include is None:
            return build(self.source, quick=quick), None
        name = "flexcontact_" + hashlib.sha256(self.source.encode()).hexdigest()[:20]
        try:
            if name not in _FFI_TARGETS:
                jax.ffi.register_ffi_target(name, jax.ffi.pycapsule(lib.fc_ffi), platform="cpu")
                _FFI_TARGETS.add(name)
        except Exception:  # noqa: BLE001  (a jax without this API: ctypes only)
            return lib, None
        return lib, name

    def _sources(self, key, step, static, c_leaves, windowed: bool):
        """The C sources of the step and of the state quantities (gap velocities, kinetic
        energy) with the step's output layout: from the warm cache under ``key`` (no
        trace), else emitted from the traced functions and cached.

        ``windowed``: the source also has ``fc_step_inner``, the step without its input
        and records (they are saved at a window's first step only), for the other steps
        of a window: the optimised objects of sweeps and long runs, which save a point
        every few steps. A quick object takes that source too where it is cached (so
        that it finds the optimised object already built from it)."""
        key_w = None if key is None else key + "-windowed"
        meta = load_entry(key_w) or (None if windowed else load_entry(key))
        self.warm = meta is not None
        if meta is not None:
            return (meta["src"], meta["st_src"], meta["n_st"], meta["n_in"], meta["n_out"],
                    meta["out_tree"], [_Aval(shape, dtype) for shape, dtype in meta["out_avals"]])
        n_carry = len(c_leaves)
        # the outputs: the new carry's leaves, then u and the records, then 4 accumulated
        variants = {"fc_step_inner": lambda i, n: i < n_carry or i >= n - 4} if windowed \
            else None
        with direct_emission():
            src, n_in, n_out, out_tree, out_avals = emit_function(
                step, (self._par_leaves, c_leaves), timings=self.timings, variants=variants)
        out_avals = [_Aval(a.shape, a.dtype) for a in out_avals]

        def state(par, q, v):
            sys_ = eqx.combine(jax.tree_util.tree_unflatten(self._par_tree, par), static)[0]
            return sys_.gap_jacobian(q) @ v, sys_.model.kinetic_energy(q, v)

        q_aval = self._carry_fields["q"][1]
        zeros = np.zeros(q_aval.shape, q_aval.dtype)
        st_src, _, n_st, _, _ = emit_function(state, (self._par_leaves, zeros, zeros),
                                              name="fc_state", timings=self.timings)
        save_entry(key_w if windowed else key,
                   dict(src=src, st_src=st_src, n_st=n_st, n_in=n_in, n_out=n_out,
                        out_tree=out_tree,
                        out_avals=[(a.shape, str(a.dtype)) for a in out_avals]))
        return src, st_src, n_st, n_in, n_out, out_tree, out_avals

    def parameters_of(self, system, stepper, controller, t0, k_end) -> np.ndarray:
        return flat_leaves((system, stepper, controller, t0, k_end))

    def run(self, params: np.ndarray, carry, n_windows: int, save_every: int):
        """(new carry, saved dict) after ``n_windows`` windows of ``save_every`` steps."""
        cbuf = self.carry_buffer(carry)
        saved = self.run_buffers(params, cbuf, n_windows, save_every)
        return self.carry_from_buffer(cbuf), self.unpack(saved)

    def carry_buffer(self, carry) -> np.ndarray:
        return flat_leaves(carry)

    def carry_from_buffer(self, cbuf: np.ndarray, batch: tuple = ()):
        """The carry pytree from ``cbuf`` (shape ``batch + (n_carry,)``)."""
        new_leaves, pos = [], 0
        for a in self._carry_avals:
            size = int(np.prod(a.shape))
            new_leaves.append(_cast(cbuf[..., pos:pos + size].reshape((*batch, *a.shape)),
                                    a.dtype))
            pos += size
        return eqx.combine(jax.tree_util.tree_unflatten(self._carry_tree, new_leaves),
                           self._carry_static)

    def run_buffers(self, params: np.ndarray, cbuf: np.ndarray, n_windows: int,
                    save_every: int) -> np.ndarray:
        """Run from the flat carry ``cbuf`` (updated in place); the raw saved rows.
        Releases the GIL (ctypes), so members of a batch run on several threads."""
        pbuf = np.ascontiguousarray(params, dtype=np.float64)
        saved = np.zeros((n_windows, self._row))
        dp = ctypes.POINTER(ctypes.c_double)
        self._run(pbuf.ctypes.data_as(dp), cbuf.ctypes.data_as(dp), n_windows, save_every,
                  saved.ctypes.data_as(dp))
        return saved

    def run_traced(self, params, carry_buf, n_windows: int, save_every: int):
        """``run_buffers`` as a JAX operation (``jax.ffi``), for arrays traced by a caller's
        ``jit``: (new flat carry, saved rows), leading axes of ``carry_buf`` as members."""
        if self._ffi_name is None:
            raise CBackendUnsupported("this jaxlib ships no XLA FFI header")
        lead = carry_buf.shape[:-1]
        out = (jax.ShapeDtypeStruct(carry_buf.shape, jnp.float64),
               jax.ShapeDtypeStruct((*lead, n_windows, self._row), jnp.float64))
        call = jax.ffi.ffi_call(self._ffi_name, out, vmap_method="broadcast_all")
        return call(params, carry_buf, jnp.asarray(save_every, jnp.int64))

    def unpack(self, saved) -> dict:
        """The saved dict of the XLA path from raw rows (shape ``batch + (n_windows, row)``;
        NumPy, or traced JAX arrays from ``run_traced``)."""
        xp = jnp if isinstance(saved, jax.core.Tracer) else np
        lead = saved.shape[:-1]
        first_t, slots = self._first
        firsts = [_cast(saved[..., o:o + math.prod(a.shape)].reshape((*lead, *a.shape)),
                        a.dtype) for o, a in slots]
        u, rec = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(first_t), firsts)
        accs, pos = [], self._n_first
        for a in self._acc_avals:
            size = math.prod(a.shape)
            accs.append(saved[..., pos:pos + size].reshape((*lead, *a.shape)))
            pos += size
        imp, act, it, st = accs
        ends = {}
        for name in ("q", "v", "gap"):
            a = self._carry_fields[name][1]
            size = math.prod(a.shape)
            ends[name] = _cast(saved[..., pos:pos + size].reshape((*lead, *a.shape)), a.dtype)
            pos += size
        nv = saved[..., pos:pos + self._n_state - 1]
        ke = saved[..., pos + self._n_state - 1]
        status = st.astype(xp.int32)
        # as on the XLA path: a finite state whose energy, gap or gap velocity overflows
        finite = xp.isfinite(ke) & xp.all(xp.isfinite(ends["gap"]), axis=-1) & \
            xp.all(xp.isfinite(nv), axis=-1)
        status = xp.where((status == STEP_STATUS.OK) & ~finite, int(STEP_STATUS.NONFINITE),
                          status).astype(xp.int32)
        return dict(u=u, rec=rec, impulse=imp, active=act != 0,
                    iterations=it.astype(xp.int32), status=status,
                    normal_velocity=nv, ke=ke, **ends)


# ----- choosing and caching ---------------------------------------------------------------
BACKENDS = ("auto", "xla", "c")
ENV_BACKEND = "FLEXCONTACT_BACKEND"
_CHUNKS: dict = {}
_FAILED: dict = {}


def resolve_backend(backend: str | None) -> str:
    """"xla" or "c" for ``backend`` (None: ``$FLEXCONTACT_BACKEND``, else "auto"; "auto":
    C on a CPU-only JAX with a C compiler on the PATH, XLA otherwise)."""
    if backend is None:
        backend = os.environ.get(ENV_BACKEND, "auto") or "auto"
    if backend not in BACKENDS:
        raise ConfigError(f"backend = {backend!r}: expected one of "
                          f"{', '.join(map(repr, BACKENDS))} (or set {ENV_BACKEND})")
    if backend == "auto":
        on_cpu = jax.default_backend() == "cpu"
        backend = "c" if on_cpu and compiler() is not None else "xla"
    if backend == "c":  # a bad FLEXCONTACT_C_JOBS or _C_TRIG fails before anything is traced
        quick_parts()
        trig()
    return backend


def _structure_key(tree):
    dyn, static = eqx.partition(tree, eqx.is_array)
    leaves, treedef = jax.tree_util.tree_flatten(dyn)
    s_leaves, s_def = jax.tree_util.tree_flatten(static)
    key = (treedef, tuple((np.shape(x), str(jnp.result_type(x))) for x in leaves), s_def,
           tuple(s_leaves))
    try:
        hash(key)
    except TypeError:
        return None
    return key


#: Steps of a single run below which a structure without an object at ``CFLAGS`` gets one
#: at ``QUICK_CFLAGS`` (see there): the shorter compile wins below about 2e6 steps.
QUICK_STEPS = 2_000_000


def chunk_runner(system, stepper, controller, t0, carry, k_end, quick: bool = False,
                 before_build=None) -> CChunk:
    """The compiled C chunk for this structure (built once per process and structure;
    the shared object is also cached on disk). ``quick``: for a short run (``build``).
    ``before_build()``: called after the emission, before the object is compiled or
    loaded (the checks of a run that must not wait for a compile)."""
    key = _structure_key((system, stepper, controller, t0, k_end, carry))
    key = None if key is None else (key, bool(quick))
    if key is not None and key in _FAILED:
        raise CBackendUnsupported(_FAILED[key])
    hit = _CHUNKS.get(key) if key is not None else None
    if hit is not None:
        return hit
    try:
        runner = CChunk(system, stepper, controller, t0, carry, k_end, quick=quick,
                        before_build=before_build)
    except CBackendUnsupported as exc:
        if key is not None:
            _FAILED[key] = str(exc)
        raise
    if key is not None:
        _CHUNKS[key] = runner
    return runner


def flat_leaves(tree, batch: int | None = None, xp=np):
    """The array leaves of ``tree`` as one float64 buffer, in flattening order (the C
    program's input order): shape (n,), or (batch, n) for leaves with a leading batch
    axis. ``xp``: NumPy (a contiguous buffer for ctypes) or ``jax.numpy`` (traced arrays
    of a caller's ``jit``)."""
    lead = () if batch is None else (batch,)
    leaves = jax.tree_util.tree_leaves(eqx.filter(tree, eqx.is_array))
    if not leaves:
        return xp.zeros((*lead, 0))
    flat = xp.concatenate([xp.asarray(x, xp.float64).reshape((*lead, -1)) for x in leaves],
                          axis=-1)
    return np.ascontiguousarray(flat) if xp is np else flat


def _batch_runner(systems, stepper, controllers, batched_controller: bool, t0, carries,
                  n_steps: int, xp):
    """The chunk runner of the batch's structure (built from member 0), the batch size,
    and every member's parameters, ``(B, n_par)``: the batched leaves indexed, the shared
    ones repeated."""
    leaves = jax.tree_util.tree_leaves(eqx.filter(carries, eqx.is_array))
    n_batch = int(np.shape(leaves[0])[0])
    k_end = jnp.asarray(n_steps, jnp.int64)

    def member(tree):
        return jax.tree_util.tree_map(lambda x: x[0] if eqx.is_array(x) else x, tree)

    ctrl0 = member(controllers) if batched_controller else controllers
    runner = chunk_runner(member(systems), stepper, ctrl0, t0, member(carries), k_end)
    parts = [flat_leaves(tree, n_batch if batched else None, xp) for tree, batched in
             zip((systems, stepper, controllers, t0, k_end),
                 (True, False, bool(batched_controller), False, False), strict=True)]
    params = xp.concatenate(
        [p if p.ndim == 2 else xp.broadcast_to(p, (n_batch, p.size)) for p in parts], axis=1)
    return runner, n_batch, (np.ascontiguousarray(params) if xp is np else params)


def _with_final_point(runner, rows, last_rows, xp) -> dict:
    """The saved dict of the batch's windows, its input and records extended by those of
    the frozen window at t_N (``last_rows``), as ``simulate``'s last window gives them."""
    saved, last = runner.unpack(rows), runner.unpack(last_rows)
    saved["u"] = xp.concatenate([saved["u"], last["u"]], axis=1)
    saved["rec"] = jax.tree_util.tree_map(lambda a, b: xp.concatenate([a, b], axis=1),
                                          saved["rec"], last["rec"])
    return saved


def run_batch(systems, stepper, controllers, batched_controller: bool, t0, carries,
              n_steps: int, save_every: int, workers: int):
    """``simulate_batch`` through C: one compiled step for the batch's structure, each
    member a C loop with its own parameters and carry, the members split over
    ``workers`` threads (the C calls release the GIL). Returns (final carries, saved
    dict) with a leading batch axis, as the XLA path does."""
    runner, n_batch, params = _batch_runner(systems, stepper, controllers, batched_controller,
                                            t0, carries, n_steps, np)
    cbuf = flat_leaves(carries, n_batch)
    n_windows = n_steps // save_every
    rows, last = [None] * n_batch, [None] * n_batch

    def one(b):
        buf = np.ascontiguousarray(cbuf[b])
        rows[b] = runner.run_buffers(params[b], buf, n_windows, save_every)
        cbuf[b] = buf
        # One more window of one frozen step (k = n_steps): its input and records are
        # those at t_N, as simulate's last window.
        last[b] = runner.run_buffers(params[b], np.array(buf), 1, 1)

    with ThreadPoolExecutor(max_workers=max(1, int(workers))) as pool:
        list(pool.map(one, range(n_batch)))
    saved = _with_final_point(runner, np.stack(rows), np.stack(last), np)
    return runner.carry_from_buffer(cbuf, (n_batch,)), saved


def run_batch_traced(systems, stepper, controllers, batched_controller: bool, t0, carries,
                     n_steps: int, save_every: int):
    """``run_batch`` inside a caller's ``jit``: the same compiled C, called through
    ``jax.ffi`` on the traced arrays (the members one after the other in one call).
    Returns the saved dict with a leading batch axis, the final input and records (one
    more frozen step) included, as ``run_batch``."""
    runner, n_batch, params = _batch_runner(systems, stepper, controllers, batched_controller,
                                            t0, carries, n_steps, jnp)
    cbuf, rows = runner.run_traced(params, flat_leaves(carries, n_batch, jnp),
                                   n_steps // save_every, save_every)
    _, last = runner.run_traced(params, cbuf, 1, 1)
    return _with_final_point(runner, rows, last, jnp)
