"""The scalar re-emitter: a JAX function of a few small arrays, traced to a jaxpr and
evaluated again with every array split into 0-d scalars.

Why. For a few degrees of freedom a simulation step is a few thousand scalar operations
spread over a few hundred tiny array operations (cumsums of 2 angles, 2 x 2 dots,
concatenations, the batched tangents of ``jacfwd``). XLA compiles each array
operation into its own loop or library call, and their overhead, not the arithmetic,
is the cost of a step. Split into scalars, the structural operations cost nothing and
what is left is straight-line scalar code.

Two targets share one evaluator (``_jax.Scalarizer``): ``scalarized_call`` binds the
scalar operations again inside the current JAX trace (XLA compiles the result), and
``emit_function`` writes them as C (``_c``; the system C compiler builds it).

Contract.
- Preserved: every value, up to the order of additions in the sums the rules write
  out (dot_general, reductions, cumulative sums: left to right over the contracted
  entries); the control flow of while loops (kept as loops; their bodies are
  scalarized); integer and boolean semantics; the dtypes of every output.
- Resolved at emission: structural operations (reshape, squeeze, broadcast_in_dim,
  transpose, rev, slice, concatenate, stack, split, pad with interior and negative
  padding, iota), dynamic_slice and window-less scatter with indices known at
  emission (C: also at run time, by selects), lax.cond whose index is known.
- lax.scan: C writes it as a loop of its length (the carry in variables, each scanned
  input and stacked output a C array, at most ``SCAN_MAX_ENTRIES`` entries); the XLA
  target and member vectors (``_lanes``) leave a scan whole (on the XLA target it is
  bound again on the re-assembled arrays; the member-vector emitter refuses it).
- lax.cond / lax.switch on a run-time index: C keeps it as control flow (an if / else
  chain, only the branch taken is computed); the XLA target computes every branch and
  selects each output scalar (a conditional of scalarized branches passes each scalar
  as a buffer of its own: 4-6 times slower on paper-8.1's closed loop); the index
  clamped to the branches as lax.switch does.
- Folded: operations whose operands are all constants (by NumPy's IEEE arithmetic, or by
  JAX), x + 0, x * 1, x / 1, select_n with a constant predicate or equal cases, and **x * 0 = 0
  and 0 / x = 0 for any x** (floating point): a NaN or inf that reaches a product or a
  quotient only through an exact zero constant (the one-hot tangents of ``jacfwd``, the
  zero Taylor coefficients of ``jet``) does not propagate there. A step that
  goes non-finite still reports it (its residual and state are checked).
- Shared: identical operations on identical operands are computed once.
- Empty reductions give the operation's identity (0, 1, -inf, +inf, True, False).
- Not supported: a primitive without a rule. ``scalarized_call`` applies it to the
  re-assembled arrays (any model works); the C target raises ``CBackendUnsupported``.
- Sine and cosine: the C target computes them itself (``fc_sin``, ``fc_cos`` in
  ``_c``: within 0.8 ulp, against the C library's 0.52, so results can differ from
  the XLA target's in the last bit); ``FLEXCONTACT_C_TRIG=libm`` takes the C
  library's.
- Member vectors (``_lanes``): the same program with every variable a vector of batch
  members (C++, GCC's vector extensions); loops run while a member needs them, run-time
  branches are computed where a member takes them and selected: each member's results
  are the scalar program's bit for bit.
- C objects: ``build`` may compile a source's large functions cut into parts, one
  compiler process per part at once (``_split``): the same statements in the same
  order, the variables that cross a cut stored and loaded, so the same results bit
  for bit.
- JAX versions: tested for ``TESTED_JAX`` (``_version``); outside it nothing is
  re-emitted (``scalarized_call`` calls the function as it is; the C target refuses).
"""

from ._c import (
    CFLAGS,
    CBackendUnsupported,
    build,
    c_function,
    cache_dir,
    compiler,
    emit_function,
    source_tags,
)
from ._jax import (
    SCALARIZE_MAX_ELEMENTS,
    _is_const,
    _scalarized,
    _Scalarizer,
    _tracing,
    default_params,
    direct_emission,
    scalarized_call,
)
from ._version import TESTED_JAX, supported_jax

__all__ = [
    "CBackendUnsupported",
    "CFLAGS",
    "SCALARIZE_MAX_ELEMENTS",
    "TESTED_JAX",
    "build",
    "c_function",
    "cache_dir",
    "compiler",
    "default_params",
    "direct_emission",
    "emit_function",
    "scalarized_call",
    "source_tags",
    "supported_jax",
    "_Scalarizer",
    "_is_const",
    "_scalarized",
    "_tracing",
]
