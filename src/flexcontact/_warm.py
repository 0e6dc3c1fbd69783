"""Warm starts: what one process traced, another process reuses without tracing.

A key from the *structure* of the arguments (their static parts, the shapes and dtypes of
their arrays), a hash of flexcontact's own source and the versions of JAX, NumPy and
Python identifies a program across processes; the values of the arrays are inputs of
the program and are not part of the key. Two things are kept under such keys in the C
cache folder (``flexcontact._scalarize.cache_dir``):

- the C backend's emitted step (``integrate._cbackend``), so that a new process skips
  the trace and the emission;
- the small JAX programs of a run (the initial quantities and the initial carry of
  ``simulate``, the controller's path check, the tip path of the figures), as
  ``jax.export`` serializations (``warm_jit``): a new process deserializes the lowered
  program instead of tracing and lowering the Python function again, and XLA's
  persistent cache gives the compiled code. JAX initialises its CPU LAPACK kernels for
  every exported program it lowers, in case the program calls them, and that imports
  ``scipy.linalg`` (0.35-0.4 s, most of a warm process's cost of these programs). A
  program whose lowered module calls no LAPACK kernel is lowered without that
  (``_lapack_skipped``); one that calls one initialises them as JAX does.

Structures holding functions of the user's own (a ``LagrangianModel`` of user functions,
lambdas, closures) have no key (``warm_key`` returns None): a function cannot be
identified across processes, so they are traced in every process.
``FLEXCONTACT_WARM=0`` (or ``FLEXCONTACT_C_WARM=0``) turns the reuse off.
"""

from __future__ import annotations

import functools
import hashlib
import os
import pickle
import platform
import tempfile
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._scalarize import cache_dir
from ._scalarize._c import array_leaves
from ._source import package_hash
from ._threads import switched

try:  # JAX's export module (its LAPACK set-up for exported calls: _install_lapack_guard)
    from jax._src.export import _export
except ImportError:
    _export = None
try:  # jaxlib's CPU LAPACK kernels (their custom-call names: _lapack_targets)
    from jaxlib.cpu import _lapack
except ImportError:
    _lapack = None

__all__ = ["load_entry", "save_entry", "signature", "warm_enabled", "warm_jit", "warm_key"]

CHECK_OPTIONS = {"xla_backend_optimization_level": 0}
"""XLA's options for a ``warm_jit(fn, check=True)`` program, one whose outputs only decide
a check (the controller's path check): it runs once per run (milliseconds), so LLVM's
optimisation is not worth its compile time. paper-8.1's path check compiles in 0.53 s
instead of 0.79 s (a loaded 2-core machine). Level 0 can round differently (the initial
quantities of flexible-joint-stop: 1.8e-15 in one value), so programs whose outputs are
recorded keep the default."""

#: The thread of ``warm_jit.start`` (one: the compiles it overlaps are of one run).
_POOL = ThreadPoolExecutor(max_workers=1, thread_name_prefix="flexcontact-compile")


_SKIP = threading.local()


def _install_lapack_guard() -> bool:
    """Wrap JAX's initialisation of its CPU LAPACK kernels for exported programs
    (``jax._src.export._export._ensure_backends_initialized``, called by the lowering of
    every exported call) so that it is skipped inside ``_lapack_skipped``; elsewhere it
    runs as before. False where this JAX has no such function (nothing is changed)."""
    if _export is None:  # another JAX layout: every exported call initialises LAPACK
        return False
    original = getattr(_export, "_ensure_backends_initialized", None)
    if original is None:
        return False
    if getattr(original, "_flexcontact_guard", False):
        return True

    def ensure_backends_initialized(platforms):
        if getattr(_SKIP, "on", False):
            return None
        return original(platforms)

    ensure_backends_initialized._flexcontact_guard = True
    _export._ensure_backends_initialized = ensure_backends_initialized
    return True


_GUARDED = _install_lapack_guard()


def _lapack_skipped(skip: bool):
    """Within (``skip``): this thread's lowerings of exported calls do not initialise
    LAPACK (for a program whose module calls no LAPACK kernel: ``_calls_lapack``)."""
    return switched(_SKIP, "on", skip)


@functools.cache
def _lapack_targets() -> tuple:
    """The custom-call targets of jaxlib's CPU LAPACK kernels (those the set-up
    registers), and "lapack" for any other of their names."""
    try:
        names = tuple(_lapack.registrations())
    except Exception:  # noqa: BLE001  (another jaxlib: the name test alone)
        names = ()
    return (*names, "lapack")


def _calls_lapack(exported) -> bool:
    """Whether an exported program's module calls one of jaxlib's LAPACK kernels
    (``_lapack_targets``); True where that cannot be read."""
    try:
        text = exported.mlir_module()
    except Exception:  # noqa: BLE001  (unreadable: initialise, as JAX would)
        return True
    return any(name in text for name in _lapack_targets())


def warm_enabled() -> bool:
    """False where ``FLEXCONTACT_WARM`` or ``FLEXCONTACT_C_WARM`` is "0"."""
    return all(os.environ.get(name, "1") != "0"
               for name in ("FLEXCONTACT_WARM", "FLEXCONTACT_C_WARM"))


def _stable(leaf) -> str | None:
    """A text for a static leaf that is the same in every process, or None."""
    if leaf is None or isinstance(leaf, (str, bytes, bool, int, float, complex)):
        return repr(leaf)
    if callable(leaf) and not isinstance(leaf, type):
        module = getattr(leaf, "__module__", "") or ""
        name = getattr(leaf, "__qualname__", "") or ""
        if module.split(".")[0] not in ("flexcontact", "jax", "numpy") or "<" in name \
                or getattr(leaf, "__closure__", None):
            return None  # a user's function, a lambda or a closure: not cacheable
        return f"{module}.{name}"
    text = repr(leaf)
    return None if " at 0x" in text or "<" in text else text


def _static_text(value) -> str | None:
    """``_stable`` through tuples, lists and dicts (the static data of a pytree node)."""
    if isinstance(value, (tuple, list)):
        items = [_static_text(v) for v in value]
        return None if None in items else f"{type(value).__name__}({','.join(items)})"
    if isinstance(value, dict):
        items = [(_static_text(k), _static_text(v)) for k, v in value.items()]
        if any(None in kv for kv in items):
            return None
        return "{" + ",".join(f"{k}:{v}" for k, v in items) + "}"
    return _stable(value)


def _describe(treedef) -> str | None:
    """The structure of a pytree as text that is the same in every process: node types by
    module and name, their static data by ``_stable`` (a model's functions of
    flexcontact by their names, not by their addresses); None where a part is not
    reproducible."""
    data = treedef.node_data()
    if data is None:
        return "*"
    kind, aux = data
    aux_text = _static_text(aux)
    children = [_describe(c) for c in treedef.children()]
    if aux_text is None or None in children:
        return None
    return f"{kind.__module__}.{kind.__qualname__}[{aux_text}]({','.join(children)})"


def signature(tree):
    """The structure of ``tree`` as a hashable value for this process: its tree (and its
    text, with the static fields' values), the shape, dtype and weak type of each array
    leaf, every other leaf itself (a float by its text, so that -0.0 and 0.0 differ);
    None where a leaf is not hashable. Two trees with
    equal signatures have the same ``warm_key``, and trace to the same program."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    desc = []
    for x in leaves:
        if eqx.is_array(x):
            desc.append((np.shape(x), x.dtype, bool(getattr(x, "weak_type", False))))
        elif isinstance(x, float):
            desc.append(("float", repr(x)))
        else:
            desc.append((type(x), x))
    # the tree's text too: its equality compares static fields by ==, so that 0.0 and
    # -0.0, or 2 and True, would be the same tree
    key = (treedef, str(treedef), tuple(desc))
    try:
        hash(key)
    except TypeError:
        return None
    return key


#: ``warm_key`` of the signatures seen in this process.
_KEYS: dict = {}


def warm_key(tree) -> str | None:
    """A key from the structure of ``tree`` (static parts, leaf shapes and dtypes), the
    package source and the versions, under which a process may reuse the program another
    one emitted (no trace); None where a part of the structure is not reproducible across
    processes (functions of the user's own, lambdas, closures). Computed once per
    ``signature`` in a process."""
    sig = signature(tree)
    if sig is not None and sig in _KEYS:
        return _KEYS[sig]
    key = _warm_key(tree)
    if sig is not None:
        _KEYS[sig] = key
    return key


def _warm_key(tree) -> str | None:
    dyn, static = eqx.partition(tree, eqx.is_array)
    leaves, treedef = jax.tree_util.tree_flatten(dyn)
    s_leaves, s_def = jax.tree_util.tree_flatten(static)
    parts = []
    for leaf in s_leaves:
        text = _stable(leaf)
        if text is None:
            return None
        parts.append(text)
    defs = [_describe(treedef), _describe(s_def)]
    if None in defs:
        return None
    shapes = ";".join(f"{np.shape(x)}:{jnp.result_type(x)}" for x in leaves)
    text = "\0".join([package_hash(), jax.__version__, np.__version__,
                      platform.python_version(), *defs, shapes, *parts])
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def _entry_path(key: str, suffix: str) -> Path:
    return cache_dir() / f"fc_{key}{suffix}"


def load_entry(key: str | None, suffix: str = ".program.pkl"):
    """The object saved under ``key`` (pickled), or None (no key, reuse turned off, no
    entry, or a damaged one: then it is made again)."""
    if key is None or not warm_enabled():
        return None
    path = _entry_path(key, suffix)
    if not path.exists():
        return None
    try:
        with open(path, "rb") as f:
            return pickle.load(f)
    except Exception:  # noqa: BLE001  (a damaged entry is made again)
        return None


def save_entry(key: str | None, value, suffix: str = ".program.pkl") -> None:
    """Save ``value`` under ``key``, atomically (never a half-written entry); a folder
    that cannot be written is skipped (the next process traces again)."""
    if key is None:
        return
    path = _entry_path(key, suffix)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=suffix)
        with os.fdopen(fd, "wb") as f:
            pickle.dump(value, f)
        os.replace(tmp, path)
    except OSError:
        pass


class warm_jit:
    """``equinox.filter_jit`` of ``fn`` whose lowered program is also kept on disk
    (``jax.export``) under the structure of the arguments (``warm_key``), so that another
    process calls it without tracing ``fn``. Its output is a pytree of arrays whose
    structure survives pickling (dicts, lists, tuples of arrays); for other outputs (an
    Equinox module) the function is traced in every process, as by ``filter_jit``.

    Falls back to ``filter_jit`` inside a trace (traced arguments), where the structure
    has no key, where reuse is off, and where the export or its serialization is not
    available. The exported program is the program ``jit`` would compile (the same jaxpr,
    lowered the same way): the results are those of ``filter_jit``, bit for bit, except
    for a program made with ``check=True``, compiled with ``CHECK_OPTIONS`` (its outputs
    decide a check, and may round differently).
    """

    def __init__(self, fn, check: bool = False):
        self._fn = fn
        self._check = check
        self._jit = eqx.filter_jit(fn)
        self._name = f"{fn.__module__}.{fn.__qualname__}"
        if "<" in self._name:
            raise ValueError(f"warm_jit needs a named module-level function; got {self._name}")
        self._programs: dict = {}

    def __call__(self, *args):
        return self._prepare(args)()

    def start(self, *args) -> Future:
        """The call, with its compile and run in a background thread: a future of the
        output. What needs this thread (the trace, where there is one) is done before it
        returns, so that the compile overlaps the caller's next Python work (XLA compiles
        without the interpreter lock)."""
        return _POOL.submit(self._prepare(args))

    def _prepare(self, args):
        """A function of no argument giving the output: the program found or exported
        here; the call (compile, run) left to the function."""
        plain = functools.partial(self._jit, *args)
        if not warm_enabled():
            return plain
        leaves = array_leaves(args)
        if any(isinstance(x, jax.core.Tracer) for x in leaves):
            return plain
        weak = tuple(bool(getattr(x, "weak_type", False)) for x in leaves)
        key = warm_key((self._name, jax.default_backend(), str(weak), args))
        if key is None:
            return plain
        program = self._programs.get(key)
        if program is None:
            found = self._load(key)
            if found is None:
                dyn, static = eqx.partition(args, eqx.is_array)
                found = self._export(key, jax.tree_util.tree_structure(dyn), static, leaves)
            if found is not False:  # the exported program, as one jit for this process
                exported, out_def, out_static, lapack = found
                found = (jax.jit(exported.call,
                                 compiler_options=CHECK_OPTIONS if self._check else None),
                         out_def, out_static, lapack)
            self._programs[key] = program = found
        if program is False:
            return plain
        call, out_def, out_static, lapack = program

        def finish():
            with _lapack_skipped(not lapack):
                out = call(*leaves)
            return eqx.combine(jax.tree_util.tree_unflatten(out_def, out), out_static)

        return finish

    @staticmethod
    def _load(key):
        """The program saved under ``key``; False where an earlier process found that
        the output cannot be restored from a file; None where nothing is saved."""
        entry = load_entry(key, ".export")
        if entry is None or entry is False:
            return entry
        try:
            blob, out_def, out_static, lapack = entry
            return (jax.export.deserialize(bytearray(blob)), out_def, out_static,
                    bool(lapack))
        except Exception:  # noqa: BLE001  (a damaged or foreign entry: exported again)
            return None

    def _export(self, key, treedef, static, leaves):
        """(exported program of the output's array leaves, their tree, the output's other
        parts, whether it calls LAPACK), saved under ``key``; False where that cannot be
        done."""
        fn = self._fn
        out_parts = []

        def flat(*xs):
            out = fn(*eqx.combine(jax.tree_util.tree_unflatten(treedef, xs), static))
            dyn_out, static_out = eqx.partition(out, eqx.is_array)
            out_leaves, out_def = jax.tree_util.tree_flatten(dyn_out)
            out_parts[:] = [out_def, static_out]
            return out_leaves

        try:
            program = jax.export.export(jax.jit(flat))(*leaves)
            lapack = _calls_lapack(program)
            entry = (bytes(program.serialize()), *out_parts, lapack)
            out_def, out_static = out_parts
            # the output's structure must come back from the file as it is (the nodes of
            # an Equinox module do not: their sentinels are compared by identity)
            if pickle.loads(pickle.dumps(out_def)) != out_def or \
                    jax.tree_util.tree_leaves(out_static):
                save_entry(key, False, ".export")  # the next processes skip the attempt
                return False
        except Exception:  # noqa: BLE001  (not exportable here: plain filter_jit)
            return False
        save_entry(key, entry, ".export")
        return (program, *out_parts, lapack)
