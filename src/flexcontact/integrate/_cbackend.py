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
import functools
import hashlib
import math
import os
import time
import warnings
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
)
from .._scalarize._c import (
    _Aval,
    _cast,
    array_leaves,
    as_float64,
    emit_traced,
    ffi_include_dir,
    prelude,
    quick_compiler_setting,
    quick_parts,
    trace_function,
    trig,
)
from .._scalarize._lanes import LaneEmitter, lane_prelude, lanes
from .._warm import load_entry, save_entry, signature, warm_key
from ._loop import _one_step
from ._stepper import STEP_STATUS

# ----- the simulation chunk -------------------------------------------------------------
#: ``fc_run``: ``n_windows`` windows of ``save_every`` steps from ``carry`` (updated), each
#: window's row of ``n_row`` saved values into ``saved``: row w at ``saved + w * n_row``
#: where ``cols`` is NULL, else value j of row w at ``saved[cols[j] + w * cols[n_row + j]]``
#: (each field into an array of its own, ``CChunk.run_fields``).
_DRIVER = """
int fc_run(const double *restrict params, double *restrict carry, int64_t n_windows,
           int64_t save_every, double *restrict saved, const int64_t *restrict cols)
{{
  double in[{n_in}], out[{n_out}], acc[{n_acc}], st_in[{n_par} + 2 * {n_q}], buf[{n_row}];
  memcpy(in, params, sizeof(double) * {n_par});
  memcpy(st_in, params, sizeof(double) * {n_par});
  memcpy(in + {n_par}, carry, sizeof(double) * {n_carry});
  for (int64_t w = 0; w < n_windows; ++w) {{
    double *row = cols ? buf : saved + w * {n_row};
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
    if (cols)
      for (int j = 0; j < {n_row}; ++j) saved[cols[j] + w * cols[{n_row} + j]] = buf[j];
  }}
  memcpy(carry, in + {n_par}, sizeof(double) * {n_carry});
  return 0;
}}
"""


#: ``fc_run`` on vectors of ``FC_W`` members (``_scalarize._lanes``): the parameters
#: ``(n_par, FC_W)`` and the carry ``(n_carry, FC_W)`` (updated), each entry's members
#: side by side; member l's saved row w at ``saved + (l * member_stride + w) * n_row``,
#: for the first ``n_members`` lanes (the others are a padded group's copies).
_LANE_DRIVER = """
extern "C" int fc_run(const double *params, double *carry, int64_t n_windows,
                      int64_t save_every, double *saved, int64_t member_stride,
                      int64_t n_members)
{{
  vd in[{n_in}], out[{n_out}], acc[{n_acc}], st_in[{n_par} + 2 * {n_q}], row[{n_row}];
  memcpy(in, params, sizeof(vd) * {n_par});
  memcpy(st_in, params, sizeof(vd) * {n_par});
  memcpy(in + {n_par}, carry, sizeof(vd) * {n_carry});
  for (int64_t w = 0; w < n_windows; ++w) {{
    for (int64_t s = 0; s < save_every; ++s) {{
      if (s == 0) {{
        fc_step(in, out);
        memcpy(row, out + {o_first}, sizeof(vd) * {n_first});
        memcpy(acc, out + {o_acc}, sizeof(vd) * {n_acc});
      }} else {{
        {inner_step}(in, out);
        for (int j = 0; j < {n_imp}; ++j) acc[j] += out[{o_acc} + j];
        for (int j = {n_imp}; j < 2 * {n_imp}; ++j)
          acc[j] = (acc[j] != 0 || out[{o_acc} + j] != 0) ? fc_d(1.0) : fc_d(0.0);
        for (int j = 2 * {n_imp}; j < {n_acc}; ++j) acc[j] = fmax(acc[j], out[{o_acc} + j]);
      }}
      memcpy(in + {n_par}, out, sizeof(vd) * {n_carry});
    }}
    memcpy(row + {n_first}, acc, sizeof(vd) * {n_acc});
    vd *end = row + {n_first} + {n_acc};
    memcpy(end, in + {n_par} + {o_q}, sizeof(vd) * {n_q});
    memcpy(end + {n_q}, in + {n_par} + {o_v}, sizeof(vd) * {n_q});
    memcpy(end + 2 * {n_q}, in + {n_par} + {o_g}, sizeof(vd) * {n_g});
    memcpy(st_in + {n_par}, in + {n_par} + {o_q}, sizeof(vd) * {n_q});
    memcpy(st_in + {n_par} + {n_q}, in + {n_par} + {o_v}, sizeof(vd) * {n_q});
    fc_state(st_in, end + 2 * {n_q} + {n_g});
    for (int l = 0; l < n_members; ++l) {{  /* member l's row w (the first n_members) */
      double *dst = saved + (l * member_stride + w) * {n_row};
      for (int j = 0; j < {n_row}; ++j) dst[j] = row[j][l];
    }}
  }}
  memcpy(carry, in + {n_par}, sizeof(vd) * {n_carry});
  return 0;
}}
"""


#: The ``jax.ffi`` handler of ``fc_run`` (XLA's FFI C API): arguments the parameters
#: ``(..., n_par)``, the carry ``(..., n_carry)`` and ``save_every`` (int64, any shape);
#: results the new carry and the saved rows ``(..., n_windows, n_row)``; the leading axes
#: are members, each run as its own loop. The metadata query of the registration is
#: answered with the API version the header declares.
_FFI_HEAD = """
#include "xla/ffi/api/c_api.h"

{linkage}XLA_FFI_Error *fc_ffi(XLA_FFI_CallFrame *cf)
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
"""
_FFI_DRIVER = _FFI_HEAD.replace("{linkage}", "") + """
  for (int64_t b = 0; b < n_batch; ++b) {{
    memcpy(co + b * {n_carry}, c + b * {n_carry}, sizeof(double) * {n_carry});
    fc_run(p + b * {n_par}, co + b * {n_carry}, n_windows, save_every,
           rows + b * n_windows * {n_row}, NULL);
  }}
  return NULL;
}}
"""
#: The ``jax.ffi`` handler of the vector object's ``fc_run``: the members ``FC_W`` at a
#: time, gathered side by side (the last group filled with copies of the last member,
#: whose rows are not written).
_LANE_FFI_DRIVER = _FFI_HEAD.replace("{linkage}", 'extern "C" ') + """
  double pg[{n_par} * FC_W + 1], cg[{n_carry} * FC_W + 1];
  for (int64_t first = 0; first < n_batch; first += FC_W) {{
    const int64_t n = n_batch - first < FC_W ? n_batch - first : FC_W;
    for (int l = 0; l < FC_W; ++l) {{
      const int64_t m = first + (l < n ? l : n - 1);
      for (int j = 0; j < {n_par}; ++j) pg[j * FC_W + l] = p[m * {n_par} + j];
      for (int j = 0; j < {n_carry}; ++j) cg[j * FC_W + l] = c[m * {n_carry} + j];
    }}
    fc_run(pg, cg, n_windows, save_every, rows + first * n_windows * {n_row}, n_windows, n);
    for (int64_t l = 0; l < n; ++l)
      for (int j = 0; j < {n_carry}; ++j) co[(first + l) * {n_carry} + j] = cg[j * FC_W + l];
  }}
  return NULL;
}}
"""
#: ``jax.ffi`` targets registered in this process (one per shared object).
_FFI_TARGETS: set = set()


def _register(source: str, lib) -> str | None:
    """The ``jax.ffi`` target of ``lib.fc_ffi``, named by a hash of its source and
    registered once per process; None where this jax cannot register it."""
    name = "flexcontact_" + hashlib.sha256(source.encode()).hexdigest()[:20]
    try:
        if name not in _FFI_TARGETS:
            jax.ffi.register_ffi_target(name, jax.ffi.pycapsule(lib.fc_ffi), platform="cpu")
            _FFI_TARGETS.add(name)
    except Exception:  # noqa: BLE001  (a jax without this API: ctypes only)
        return None
    return name


class _LaneObject:
    """A ``CChunk``'s program on vectors of ``width`` members (``_scalarize._lanes``):
    the same inputs, carry and saved rows, each entry the members' side by side."""

    def __init__(self, chunk: CChunk, width: int):
        self.width = width
        key = None if chunk._key is None else f"{chunk._key}-lanes{width}-{trig()}"
        meta = load_entry(key)
        if meta is None:
            step_t, state_t = chunk._traced()
            timings = {}
            src = emit_traced(step_t[0], "fc_step", timings, chunk._variants(True),
                              LaneEmitter)[0]
            src += emit_traced(state_t[0], "fc_state", timings, None, LaneEmitter)[0]
            save_entry(key, dict(src=src))
        else:
            src = meta["src"]
        inner = "fc_step_inner" if "fc_step_inner(" in src else "fc_step"
        self.source = lane_prelude(width) + src + _LANE_DRIVER.format(inner_step=inner,
                                                                       **chunk._layout)
        start = time.perf_counter()
        lib, self.ffi_name = self._build(chunk._layout)
        self._run = lib.fc_run
        self.compile_s = time.perf_counter() - start
        self._run.restype = ctypes.c_int
        dp = ctypes.POINTER(ctypes.c_double)
        self._run.argtypes = [dp, dp, ctypes.c_int64, ctypes.c_int64, dp, ctypes.c_int64,
                              ctypes.c_int64]
        self._n_row = chunk._row

    def _build(self, layout: dict):
        """The loaded object, with its ``jax.ffi`` handler where jaxlib's FFI header
        compiles here, and the name of its registered target (None: ctypes only)."""
        self.source, lib, target = _build_with_ffi(
            self.source, _LANE_FFI_DRIVER.format(**layout), cxx=True)
        return lib, target

    def run_group(self, params: np.ndarray, cbuf: np.ndarray, n_windows: int,
                  save_every: int, saved: np.ndarray, first: int = 0) -> None:
        """Run ``width`` members: ``params`` (width, n_par), ``cbuf`` (width, n_carry),
        updated in place; their saved rows into ``saved[:, first:first + n_windows]``
        (``saved``: (width, n, n_row), C-contiguous). Releases the GIL."""
        assert saved.flags.c_contiguous and saved.shape[0] == self.width
        assert saved.shape[2] == self._n_row and first + n_windows <= saved.shape[1]
        pbuf = np.ascontiguousarray(params.T, dtype=np.float64)
        cb = np.ascontiguousarray(cbuf.T)
        dp = ctypes.POINTER(ctypes.c_double)
        self._run(pbuf.ctypes.data_as(dp), cb.ctypes.data_as(dp), n_windows, save_every,
                  saved[:, first:].ctypes.data_as(dp), saved.shape[1], self.width)
        cbuf[...] = cb.T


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

        self.timings: dict = {}
        self._static, self._c_leaves, self._trace_cache = static, c_leaves, None
        key = warm_key((system, stepper, controller, t0, k_end, carry))
        src, st_src, n_st, n_in, n_out, out_tree, out_avals = self._sources(
            key, windowed=not quick)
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
        self._layout = dict(n_in=n_in, n_out=n_out, n_acc=n_acc, n_par=self._n_par,
                            n_carry=self._n_carry, n_row=self._row,
                            o_first=int(offs[first_ids[0]]), n_first=n_first,
                            o_acc=int(offs[acc_ids[0]]), n_imp=n_imp, n_st=n_st,
                            o_q=self._carry_fields["q"][0], o_v=self._carry_fields["v"][0],
                            o_g=self._carry_fields["gap"][0], n_q=n_q, n_g=n_g)
        self._key, self._lanes = key, {}
        driver = _DRIVER.format(inner_step=inner, **self._layout)
        self.source = prelude() + src + st_src + driver
        self.n_equations = len(src.splitlines())
        if before_build is not None:
            before_build()
        self._quick, self._lib, self._ffi_name, self._build_error = quick, None, None, None

    def ensure_built(self) -> None:
        """Compile (or load) the object, once: ``chunk_runner`` does it at once; a batch
        whose members run in vectors (``lanes``) does not need it."""
        if self._lib is not None:
            return
        if self._build_error is not None:  # failed before: not compiled again
            raise CBackendUnsupported(self._build_error)
        start = time.perf_counter()
        try:
            self._lib, self._ffi_name = self._build(self._quick)
        except CBackendUnsupported as exc:
            self._build_error = str(exc)
            raise
        self.timings["compile_s"] = time.perf_counter() - start
        self._run = self._lib.fc_run
        self._run.restype = ctypes.c_int
        self._run.argtypes = [ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_double),
                              ctypes.c_int64, ctypes.c_int64, ctypes.POINTER(ctypes.c_double),
                              ctypes.POINTER(ctypes.c_int64)]

    def _build(self, quick: bool):
        """The loaded object, with the ``jax.ffi`` handler where jaxlib's FFI header
        compiles here, and the name of its registered target (None: ctypes only)."""
        self.source, lib, target = _build_with_ffi(
            self.source, _FFI_DRIVER.format(n_par=self._n_par, n_carry=self._n_carry,
                                            n_row=self._row), quick=quick)
        return lib, target

    def _sources(self, key, windowed: bool):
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
        step_t, state_t = self._traced()
        src, n_in, n_out, out_avals = emit_traced(step_t[0], "fc_step", self.timings,
                                                  self._variants(windowed))
        out_tree = step_t[1]
        out_avals = [_Aval(a.shape, a.dtype) for a in out_avals]
        st_src, _, n_st, _ = emit_traced(state_t[0], "fc_state", self.timings)
        save_entry(key_w if windowed else key,
                   dict(src=src, st_src=st_src, n_st=n_st, n_in=n_in, n_out=n_out,
                        out_tree=out_tree,
                        out_avals=[(a.shape, str(a.dtype)) for a in out_avals]))
        return src, st_src, n_st, n_in, n_out, out_tree, out_avals

    def _variants(self, windowed: bool):
        # the outputs: the new carry's leaves, then u and the records, then 4 accumulated
        n_carry = len(self._carry_avals)
        return {"fc_step_inner": lambda i, n: i < n_carry or i >= n - 4} if windowed \
            else None

    def _traced(self):
        """The step's and the state quantities' traces ((closed jaxpr, output tree) each),
        traced once per runner."""
        if self._trace_cache is None:
            par_tree, static = self._par_tree, self._static
            carry_tree, c_static = self._carry_tree, self._carry_static

            def step(par, cl):
                sys_, stp, ctrl, t0_, k_ = eqx.combine(
                    jax.tree_util.tree_unflatten(par_tree, par), static)
                c = eqx.combine(jax.tree_util.tree_unflatten(carry_tree, cl), c_static)
                new, (u, rec, imp, act, it, st) = _one_step(sys_, stp, ctrl, t0_, c, k_)
                new_leaves = jax.tree_util.tree_leaves(eqx.filter(new, eqx.is_array))
                return new_leaves, (u, rec), (imp, act, it, st)

            def state(par, q, v):
                sys_ = eqx.combine(jax.tree_util.tree_unflatten(par_tree, par), static)[0]
                return sys_.gap_jacobian(q) @ v, sys_.model.kinetic_energy(q, v)

            q_aval = self._carry_fields["q"][1]
            zeros = np.zeros(q_aval.shape, q_aval.dtype)
            with direct_emission():
                step_t = trace_function(step, (self._par_leaves, self._c_leaves), self.timings)
            state_t = trace_function(state, (self._par_leaves, zeros, zeros), self.timings)
            self._trace_cache = (step_t, state_t)
        return self._trace_cache

    def lanes(self, width: int):
        """The member-vector object of this structure (``width`` members per statement,
        ``_scalarize._lanes``), built once per runner; None where it cannot be built
        here (the reason in ``lanes_unavailable``)."""
        if width not in self._lanes:
            try:
                self._lanes[width] = _LaneObject(self, width)
            except CBackendUnsupported as exc:
                self._lanes[width] = None
                self.lanes_unavailable = str(exc)
        return self._lanes[width]

    def parameters_of(self, system, stepper, controller, t0, k_end) -> np.ndarray:
        return flat_leaves((system, stepper, controller, t0, k_end))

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
                    save_every: int, saved: np.ndarray | None = None) -> np.ndarray:
        """Run from the flat carry ``cbuf`` (updated in place); the raw saved rows (into
        ``saved``, C-contiguous ``(n_windows, row)``, where given). Releases the GIL
        (ctypes), so members of a batch run on several threads."""
        self.ensure_built()
        pbuf = np.ascontiguousarray(params, dtype=np.float64)
        if saved is None:
            saved = np.zeros((n_windows, self._row))
        assert saved.flags.c_contiguous and saved.shape == (n_windows, self._row)
        dp = ctypes.POINTER(ctypes.c_double)
        self._run(pbuf.ctypes.data_as(dp), cbuf.ctypes.data_as(dp), n_windows, save_every,
                  saved.ctypes.data_as(dp), None)
        return saved

    def run_traced(self, params, carry_buf, n_windows: int, save_every: int,
                   target: str | None = None):
        """``run_buffers`` as a JAX operation (``jax.ffi``), for arrays traced by a caller's
        ``jit``: (new flat carry, saved rows), leading axes of ``carry_buf`` as members.
        ``target``: another registered handler of the same layout (the vector
        object's, ``_LaneObject.ffi_name``)."""
        if target is None:
            self.ensure_built()
            target = self._ffi_name
        if target is None:
            raise CBackendUnsupported("this jaxlib ships no XLA FFI header")
        lead = carry_buf.shape[:-1]
        out = (jax.ShapeDtypeStruct(carry_buf.shape, jnp.float64),
               jax.ShapeDtypeStruct((*lead, n_windows, self._row), jnp.float64))
        call = jax.ffi.ffi_call(target, out, vmap_method="broadcast_all")
        return call(params, carry_buf, jnp.asarray(save_every, jnp.int64))

    #: The saved fields after the input and records, in row order (``_segments``).
    _TAIL = ("impulse", "active", "iterations", "status", "q", "v", "gap",
             "normal_velocity", "ke")

    @functools.cached_property
    def _segments(self) -> list:
        """(offset in the row, shape, dtype, shift) of each saved field, in row order: the
        input and the records' leaves (shift 0: window w's values at its start), then the
        impulses, the active flags, the Newton iterations, the status (accumulated over
        the window), q, v, the gaps, the gap velocities and the kinetic energy (at its
        end: shift 1, the row after the initial point's)."""
        segs = [(int(o), tuple(a.shape), a.dtype, 0) for o, a in self._first[1]]
        pos = self._n_first
        ends = [self._carry_fields[name][1] for name in ("q", "v", "gap")]
        for a in [*self._acc_avals, *ends, _Aval((self._n_state - 1,), np.float64),
                  _Aval((), np.float64)]:
            segs.append((pos, tuple(a.shape), a.dtype, 1))
            pos += math.prod(a.shape)
        assert pos == self._row
        return segs

    def _named(self, arrays: list, xp) -> dict:
        """The saved dict of the XLA path from one array per ``_segments`` entry (the
        window's rows, leading axes kept), the integer and boolean fields cast."""
        n_first = len(self._first[1])
        firsts = [_cast(x, a.dtype) for x, (_, a) in zip(arrays[:n_first], self._first[1],
                                                           strict=True)]
        u, rec = jax.tree_util.tree_unflatten(
            jax.tree_util.tree_structure(self._first[0]), firsts)
        imp, act, it, st, q, v, gap, nv, ke = arrays[n_first:]  # (_TAIL)
        # as on the XLA path: a finite state whose energy, gap or gap velocity overflows
        finite = xp.isfinite(ke) & xp.all(xp.isfinite(gap), axis=-1) & \
            xp.all(xp.isfinite(nv), axis=-1)
        status = st.astype(xp.int32)
        status = xp.where((status == STEP_STATUS.OK) & ~finite, int(STEP_STATUS.NONFINITE),
                          status).astype(xp.int32)
        return dict(u=u, rec=rec, impulse=imp, active=act != 0,
                    iterations=it.astype(xp.int32), status=status, normal_velocity=nv,
                    ke=ke, q=_cast(q, self._carry_fields["q"][1].dtype),
                    v=_cast(v, self._carry_fields["v"][1].dtype),
                    gap=_cast(gap, self._carry_fields["gap"][1].dtype))

    def unpack(self, saved, final_point: bool = False) -> dict:
        """The saved dict of the XLA path from raw rows (shape ``batch + (n_windows, row)``;
        NumPy, or traced JAX arrays from ``run_traced``). ``final_point``: the last row
        is one more window of one frozen step (k = n_steps), whose input and records
        only are taken (as ``simulate``'s last window)."""
        xp = jnp if isinstance(saved, jax.core.Tracer) else np
        ends = saved[..., :-1, :] if final_point else saved
        arrays = []
        for o, shape, _, shift in self._segments:
            rows = saved if shift == 0 else ends
            arrays.append(rows[..., o:o + math.prod(shape)].reshape(
                (*rows.shape[:-1], *shape)))
        return self._named(arrays, xp)

    def run_fields(self, params: np.ndarray, carry, n_windows: int, save_every: int,
                   chunk: int, start: dict, advance=None) -> dict:
        """``n_windows`` windows of one run, ``chunk`` windows per C call (``advance(steps)``
        after each): the saved dict of the XLA path with the initial point prepended,
        each field written by the C into an array of its own (no copy of the rows
        after the run). ``start``: the values at the initial point (``q``, ``v``,
        ``gap``, ``normal_velocity``, ``ke``; the impulses, flags, iterations and status
        there are 0). Every field has ``n_windows`` rows: the input and records at each
        window's start, the others at the initial point, then at the end of every window
        but the last (the last window gives the input and records at the run's end)."""
        self.ensure_built()
        segs = self._segments
        sizes = [math.prod(shape) for _, shape, _, _ in segs]
        offsets = np.cumsum([0] + [size * (n_windows + shift) for size, (*_, shift) in
                                   zip(sizes, segs, strict=True)])
        buf = np.empty(int(offsets[-1]))
        base = np.full(self._row, -1, np.int64)
        stride = np.full(self._row, -1, np.int64)
        for (o, _, _, shift), size, off in zip(segs, sizes, offsets, strict=False):
            base[o:o + size] = off + shift * size + np.arange(size)
            stride[o:o + size] = size
        assert (base >= 0).all() and (stride > 0).all()  # every value has its place
        arrays = [buf[off:off + size * (n_windows + shift)].reshape((n_windows + shift,
                                                                      *shape))
                  for (_, shape, _, shift), size, off in zip(segs, sizes, offsets,
                                                             strict=False)]
        for a, name in zip(arrays[len(self._first[1]):], self._TAIL, strict=True):
            a[0] = start.get(name, 0.0)
        pbuf = np.ascontiguousarray(params, dtype=np.float64)
        cbuf = self.carry_buffer(carry)
        dp, ip = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int64)
        for w0 in range(0, n_windows, chunk):
            n = min(chunk, n_windows - w0)
            cols = np.concatenate([base + w0 * stride, stride])
            self._run(pbuf.ctypes.data_as(dp), cbuf.ctypes.data_as(dp), n, save_every,
                      buf.ctypes.data_as(dp), cols.ctypes.data_as(ip))
            if advance is not None:
                advance(n * save_every)
        saved = self._named([a if shift == 0 else a[:n_windows] for a, (*_, shift) in
                             zip(arrays, segs, strict=True)], np)
        saved["status"][0] = 0  # the initial point's, as prepended on the XLA path
        return saved


def _build_with_ffi(source: str, ffi_driver: str, **options):
    """(the source built, its loaded object, the name of its registered ``jax.ffi``
    target): ``source`` with ``ffi_driver`` where jaxlib's FFI header compiles here,
    else ``source`` alone (ctypes only, target None). ``options``: of ``build``."""
    include = ffi_include_dir()
    if include is not None:
        try:
            lib = build(source + ffi_driver, include, **options)
        except CBackendUnsupported:  # the header does not compile here: ctypes only
            pass
        else:
            return source + ffi_driver, lib, _register(source + ffi_driver, lib)
    return source, build(source, **options), None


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
    if backend == "c":  # a bad FLEXCONTACT_C_JOBS, _QUICK_CC, _C_TRIG or _C_LANES
        quick_parts()    # fails before anything is traced
        quick_compiler_setting()
        trig()
        lanes()
    return backend


def _structure_key(tree):
    """The in-process key of a structure (``_warm.signature``), or None."""
    return signature(tree)


#: Steps of a single run below which a structure without an object at ``CFLAGS`` gets one
#: at ``QUICK_CFLAGS`` (see there): the shorter compile wins below about 2e6 steps.
QUICK_STEPS = 2_000_000


def chunk_runner(system, stepper, controller, t0, carry, k_end, quick: bool = False,
                 before_build=None, build_now: bool = True) -> CChunk:
    """The compiled C chunk for this structure (built once per process and structure;
    the shared object is also cached on disk). ``quick``: for a short run (``build``).
    ``before_build()``: called after the emission, before the object is compiled or
    loaded (the checks of a run that must not wait for a compile). ``build_now``: False
    leaves the compile to the first call that needs the object (``ensure_built``)."""
    key = _structure_key((system, stepper, controller, t0, k_end, carry))
    key = None if key is None else (key, bool(quick))
    if key is not None and key in _FAILED:
        raise CBackendUnsupported(_FAILED[key])
    hit = _CHUNKS.get(key) if key is not None else None
    try:
        runner = hit if hit is not None else CChunk(
            system, stepper, controller, t0, carry, k_end, quick=quick,
            before_build=before_build)
        if build_now:
            runner.ensure_built()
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
    leaves = array_leaves(tree)
    if not leaves:
        return xp.zeros((*lead, 0))
    if xp is np and batch is None:
        return np.concatenate([as_float64(x) for x in leaves])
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
    runner = chunk_runner(member(systems), stepper, ctrl0, t0, member(carries), k_end,
                          build_now=False)
    parts = [flat_leaves(tree, n_batch if batched else None, xp) for tree, batched in
             zip((systems, stepper, controllers, t0, k_end),
                 (True, False, bool(batched_controller), False, False), strict=True)]
    params = xp.concatenate(
        [p if p.ndim == 2 else xp.broadcast_to(p, (n_batch, p.size)) for p in parts], axis=1)
    return runner, n_batch, (np.ascontiguousarray(params) if xp is np else params)


def _with_final_point(runner, rows, last_rows, xp) -> dict:
    """The saved dict of the batch's windows, its input and records extended by those of
    the frozen window at t_N (``last_rows``), as ``simulate``'s last window gives them."""
    return runner.unpack(xp.concatenate([rows, last_rows], axis=-2), final_point=True)


def _warn_once(runner) -> None:
    if not getattr(runner, "_warned", False):
        runner._warned = True
        warnings.warn(f"C backend: the batch's members run one by one, not in vectors "
                      f"({runner.lanes_unavailable}; FLEXCONTACT_C_LANES=0 turns vectors "
                      f"off)", RuntimeWarning, stacklevel=4)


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
    width = lanes()
    lane = runner.lanes(width) if width and n_batch > 1 else None
    if lane is None:
        if width and n_batch > 1:
            _warn_once(runner)
        runner.ensure_built()
    size = 1 if lane is None else width
    groups = -(-n_batch // size)
    if groups * size > n_batch:  # the last group filled with copies of the last member
        pad = groups * size - n_batch
        params = np.concatenate([params, np.repeat(params[-1:], pad, axis=0)])
        cbuf = np.concatenate([cbuf, np.repeat(cbuf[-1:], pad, axis=0)])
    # each member's windows, then one more window of one frozen step (k = n_steps):
    # its input and records are those at t_N, as simulate's last window
    rows = np.empty((groups * size, n_windows + 1, runner._row))

    def one(g):
        sl = slice(g * size, (g + 1) * size)
        buf = np.array(cbuf[sl])
        if lane is None:
            runner.run_buffers(params[g], buf[0], n_windows, save_every, rows[g, :-1])
            runner.run_buffers(params[g], np.array(buf[0]), 1, 1, rows[g, -1:])
        else:
            lane.run_group(params[sl], buf, n_windows, save_every, rows[sl])
            lane.run_group(params[sl], np.array(buf), 1, 1, rows[sl], n_windows)
        cbuf[sl] = buf

    with ThreadPoolExecutor(max_workers=max(1, int(workers))) as pool:
        list(pool.map(one, range(groups)))
    saved = runner.unpack(rows[:n_batch], final_point=True)
    return runner.carry_from_buffer(cbuf[:n_batch], (n_batch,)), saved


def run_batch_traced(systems, stepper, controllers, batched_controller: bool, t0, carries,
                     n_steps: int, save_every: int):
    """``run_batch`` inside a caller's ``jit``: the same compiled C, called through
    ``jax.ffi`` on the traced arrays (the members one after the other in one call).
    Returns the saved dict with a leading batch axis, the final input and records (one
    more frozen step) included, as ``run_batch``."""
    runner, n_batch, params = _batch_runner(systems, stepper, controllers, batched_controller,
                                            t0, carries, n_steps, jnp)
    width = lanes()
    lane = runner.lanes(width) if width and n_batch > 1 else None
    target = None if lane is None else lane.ffi_name
    cbuf, rows = runner.run_traced(params, flat_leaves(carries, n_batch, jnp),
                                   n_steps // save_every, save_every, target)
    _, last = runner.run_traced(params, cbuf, 1, 1, target)
    return _with_final_point(runner, rows, last, jnp)
