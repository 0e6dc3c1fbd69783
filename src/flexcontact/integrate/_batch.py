"""simulate_batch(): many runs of one structure as one vmapped program (or C loops on
threads), returned as one batched ``Trajectory``."""

from __future__ import annotations

import os
import threading
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._checks import ConfigError, as_array, check_int, check_spd
from ._cbackend import (
    CBackendUnsupported,
    _structure_key,
    resolve_backend,
    run_batch,
    run_batch_traced,
)
from ._controller import Controller, ZeroInput
from ._loop import _initial_carry, _run_chunk, _window
from ._simulate import (
    INITIAL_GAP_TOLERANCE,
    MAX_STEPS,
    _check_arguments,
    _check_t0,
    resolve_steps,
)
from ._stepper import MoreauJean, _tracing
from ._trajectory import Trajectory, assemble_trajectory


def stack_trees(trees):
    """Stack a list of pytrees with identical structure along a new leading axis.

    ``stack_trees([system_1, ..., system_B])`` gives the batched ``ContactSystem`` of
    ``simulate_batch`` (array leaves ``(B, ...)``; static fields must agree).
    """
    return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *trees)


def _batch_member(systems):
    """The first member of a batch built by ``stack_trees`` (array leaves indexed [0])."""
    return jax.tree_util.tree_map(lambda x: x[0] if eqx.is_array(x) else x, systems)


def _initial_values(system, q0, v0):
    """What the checks and the trajectory's first point need at an initial state."""
    return dict(mass=system.model.mass_matrix(q0), gap=system.gap(q0),
                normal_velocity=system.gap_jacobian(q0) @ v0,
                ke=system.model.kinetic_energy(q0, v0))


# One compiled program per structure and batch size (vmapped over the members).
_initial_values_batch = eqx.filter_jit(eqx.filter_vmap(_initial_values))


def _check_finite_states(q0, v0) -> None:
    for name, arr in (("q0 (initial positions)", np.asarray(q0)),
                      ("v0 (initial velocities)", np.asarray(v0))):
        bad = ~np.all(np.isfinite(arr), axis=1)
        if np.any(bad):
            i = int(np.argmax(bad))
            raise ConfigError(f"{name} of batch member {i} must be finite; got {arr[i]}")


def _check_batch_initial_state(systems, v0, init: dict) -> None:
    """``check_initial_state`` for every member of a batch (an SPD inertia, a finite
    kinetic energy, admissible gaps), from the initial values ``init``; the message
    names the member."""
    vn = np.asarray(v0)
    names = _batch_member(systems).constraint_names()
    for i in range(vn.shape[0]):
        check_spd(f"mass matrix M(q0) of batch member {i} at its initial state",
                  init["mass"][i])
        if not np.isfinite(init["ke"][i]):
            raise ConfigError(f"the kinetic energy of batch member {i} at its initial state "
                              f"must be finite; got {float(init['ke'][i])} (v0 = {vn[i]})")
        for j, g in enumerate(init["gap"][i]):
            if not g >= -INITIAL_GAP_TOLERANCE:
                raise ConfigError(
                    f"q0 of batch member {i}: the initial state violates constraint {j + 1} "
                    f"({names[j]}): F = {g:.6g}; an initial state must satisfy F(X(0)) >= 0")


def _batch_meta(meta, n_batch: int) -> dict:
    """``simulate_batch``'s ``meta`` as the batched trajectory's: a dict as it is, a list
    of one dict per member as ``{"members": [...]}``."""
    if meta is None:
        return {}
    if isinstance(meta, dict):
        return dict(meta)
    if isinstance(meta, Sequence) and not isinstance(meta, str):
        if len(meta) != n_batch or not all(isinstance(m, dict) for m in meta):
            raise ConfigError(f"meta must be a dict or a list of {n_batch} dicts (one per "
                              f"batch member); got {type(meta).__name__} of {len(meta)} "
                              f"({', '.join(sorted({type(m).__name__ for m in meta}))})")
        return {"members": [dict(m) for m in meta]}
    raise ConfigError(f"meta must be a dict, a list of dicts (one per batch member) or None; "
                      f"got {type(meta).__name__} {meta!r:.200}")


def _batched_run(system, stepper, controller, t0, q0, v0, n_steps, save_every):
    carry = _initial_carry(system, stepper, controller, t0, q0, v0)
    k_end = jnp.asarray(n_steps, jnp.int64)
    carry, saved = _run_chunk(system, stepper, controller, t0, carry, n_steps // save_every,
                              save_every, k_end)
    # The input and records at t_N: the controller call of one more (frozen) step, in
    # the same program, as ``simulate`` makes its last window.
    _, last = _window(system, stepper, controller, t0, carry, 1, k_end)
    saved["u"] = jnp.concatenate([saved["u"], last["u"][None]])
    saved["rec"] = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b[None]]),
                                          saved["rec"], last["rec"])
    return carry, saved


_BATCHED_INIT = {
    batched_controller: eqx.filter_jit(eqx.filter_vmap(
        _initial_carry, in_axes=(0, None, 0 if batched_controller else None, None, 0, 0)))
    for batched_controller in (False, True)
}

_BATCHED = {
    batched_controller: eqx.filter_jit(eqx.filter_vmap(
        _batched_run,
        in_axes=(0, None, 0 if batched_controller else None, None, 0, 0, None, None)))
    for batched_controller in (False, True)
}


def simulate_batch(systems, q0, v0, *, stepper: MoreauJean | None = None, n_steps: int,
                   controllers: Controller | None = None, batched_controller: bool = False,
                   t0: float = 0.0, save_every: int | None = None,
                   backend: str | None = None, meta: dict | Sequence[dict] | None = None,
                   ) -> Trajectory:
    """Run a batch of simulations with ``vmap``: one compiled program for the whole batch.

    Args:
        systems: a ``ContactSystem`` whose array leaves carry a leading batch axis
            (build it with ``stack_trees([system_1, ..., system_B])``).
        q0: initial positions, ``(B, ndof)``.
        v0: initial velocities, ``(B, ndof)``.
        stepper: shared by the whole batch.
        n_steps: number of steps of every run, at most ``MAX_STEPS``.
        controllers: one controller for all runs, or (``batched_controller=True``) one
            whose array leaves carry the batch axis.
        batched_controller: whether ``controllers`` carries the batch axis.
        t0: time at the start (finite), shared by the batch.
        save_every: keep one point every ``save_every`` steps (default: only the end).
        backend: as for ``simulate``; with "c" (or "auto" on a CPU with a C compiler)
            the members run four at a time in vector statements (with a C++ compiler;
            else one by one; ``FLEXCONTACT_C_LANES``), the groups split over the cores. Inside a
            caller's ``jax.jit`` the same C program runs as a ``jax.ffi`` target (the
            members one after the other), or as XLA where jaxlib has no FFI header.
        meta: the run context: one dict for every member, or a list of B dicts, one per
            member (``Scenario.meta()`` of each); ``Trajectory.meta`` adds the backend used.

    Returns:
        a batched ``Trajectory``: every array with the leading axes ``(B, N+1)``, N =
        ``n_steps / save_every`` (index 0 the initial state, as for ``simulate``);
        ``traj[i]`` is member i, equal to ``simulate`` of that member (the input and
        the records at the final point included). Each member's failed steps are in
        its ``status`` row; ``traj.failure_message()`` lists one message (or None) per
        member. Usable inside ``jax.jit`` (traced arrays, the same static fields).
    """
    stepper = MoreauJean() if stepper is None else stepper
    controllers = ZeroInput() if controllers is None else controllers
    _check_arguments(systems, stepper, controllers, what="systems")
    n_steps = check_int("n_steps", n_steps, maximum=MAX_STEPS)
    save_every = n_steps if save_every is None else save_every
    n_steps = resolve_steps(stepper, None, n_steps, save_every)
    _check_t0(t0, n_steps, float(stepper.h))
    concrete = not _tracing((q0, v0))
    if concrete:
        q0 = as_array("q0 (initial positions)", q0)
        v0 = as_array("v0 (initial velocities)", v0)
    q0 = jnp.asarray(q0, jnp.float64)
    v0 = jnp.asarray(v0, jnp.float64)
    # ``systems.ndof`` may read the shape of a batched leaf (e.g. the link lengths of
    # a stacked arm), so ask one member of the batch.
    ndof = _batch_member(systems).ndof
    if q0.ndim != 2 or q0.shape != v0.shape or q0.shape[1] != ndof:
        raise ConfigError(f"q0 and v0 must have shape (B, {ndof}); "
                          f"got {q0.shape} and {v0.shape}")
    meta = _batch_meta(meta, q0.shape[0])
    tracing = _tracing((systems, controllers, q0, v0))
    if concrete:
        _check_finite_states(q0, v0)
    init = _initial_values_batch(systems, q0, v0)
    if concrete and not _tracing(systems):
        init = jax.tree_util.tree_map(np.asarray, init)
        _check_batch_initial_state(systems, v0, init)
    saved, used = _run(systems, stepper, controllers, bool(batched_controller),
                       jnp.asarray(t0, jnp.float64), q0, v0, n_steps, save_every, backend,
                       tracing)
    if not tracing:
        saved = jax.tree_util.tree_map(np.asarray, saved)
        q0, v0 = np.asarray(q0), np.asarray(v0)
    u, records = saved.pop("u"), saved.pop("rec")  # (B, N+1, ...): also at t_N
    return assemble_trajectory(t0, float(stepper.h), save_every, q0, v0, init["gap"],
                               init["normal_velocity"], init["ke"], saved, u, records,
                               {**meta, **used})


def _run(systems, stepper, controllers, batched_controller: bool, t0, q0, v0, n_steps: int,
         save_every: int, backend, tracing: bool):
    """The saved windows of the batch (leading axes ``(B, n_saved)``) on the backend that
    applies, and what was used (``backend``, ``backend_note``)."""
    requested = backend
    backend = resolve_backend(backend)
    used = {"backend": "xla"}
    if backend == "c":
        carries = _BATCHED_INIT[batched_controller](systems, stepper, controllers, t0, q0, v0)
        try:
            if tracing:  # the same C program as a jax.ffi target
                saved = run_batch_traced(systems, stepper, controllers, batched_controller,
                                         t0, carries, n_steps, save_every)
            else:  # members in vectors (or one by one) as C loops on threads (ctypes)
                _, saved = run_batch(systems, stepper, controllers, batched_controller, t0,
                                     carries, n_steps, save_every, _n_workers())
        except CBackendUnsupported as exc:
            if requested == "c":
                raise ConfigError(f"backend = 'c': {exc}") from exc
            where = "traced inside a caller's jit" if tracing else "the C backend does not apply"
            used["backend_note"] = f"{where} ({exc}); XLA used"
        else:
            return saved, {"backend": "c"}
    fn = _BATCHED[batched_controller]
    # Threads only for concrete inputs (a call traced inside the caller's jit stays one).
    n_parts = 1 if tracing else _n_parts(q0.shape[0])
    if n_parts == 1:
        _, saved = fn(systems, stepper, controllers, t0, q0, v0, n_steps, save_every)
    else:
        _, saved = _run_parts(fn, n_parts, systems, stepper, controllers, batched_controller,
                              t0, q0, v0, n_steps, save_every)
    return saved, used


def _run_parts(fn, n_parts: int, systems, stepper, controllers, batched_controller: bool, t0,
               q0, v0, n_steps: int, save_every: int):
    """The XLA batch in ``n_parts`` parts on threads, the outputs concatenated.

    The members are independent, so the batch is cut into equal parts (the last one
    padded with copies of the last member) that run concurrently, one per core: a
    vmapped step runs on one thread, and a part of a few hundred members also stays in
    cache. Every part has the same shape, so one compiled program serves them all.
    """
    n_batch = q0.shape[0]
    size = -(-n_batch // n_parts)

    def part(i):
        index = np.minimum(np.arange(i * size, (i + 1) * size), n_batch - 1)
        take = lambda tree: jax.tree_util.tree_map(  # noqa: E731
            lambda x: x[index] if eqx.is_array(x) else x, tree)
        ctrl = take(controllers) if batched_controller else controllers
        return take(systems), stepper, ctrl, t0, q0[index], v0[index], n_steps, save_every

    def run(args):
        return jax.block_until_ready(fn(*args))

    parts = [part(i) for i in range(n_parts)]
    key = _signature(batched_controller, parts[0])
    with _COMPILED_LOCK:
        if key is None or key not in _COMPILED:
            fn.lower(*parts[0]).compile()  # fills the cache the calls below use
        if key is not None:
            _COMPILED.add(key)
    with ThreadPoolExecutor(max_workers=_n_workers()) as pool:
        outs = list(pool.map(run, parts))
    return jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs)[:n_batch], *outs)


#: Smallest number of members per part worth a thread of its own.
_MIN_PART = 32
#: Largest part (beyond a few hundred members the working set leaves the cache).
_MAX_PART = 256
# Signatures already compiled: a new one is compiled once before the parts run, so that
# concurrent parts do not compile the same program twice.
_COMPILED: set = set()
_COMPILED_LOCK = threading.Lock()


def _n_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _n_parts(n_batch: int) -> int:
    if jax.default_backend() != "cpu":  # an accelerator takes the whole batch at once
        return 1
    workers = min(_n_workers(), n_batch // _MIN_PART)
    if workers <= 1:
        return 1
    per_worker = max(1, -(-n_batch // (workers * _MAX_PART)))
    return workers * per_worker


def _signature(batched_controller, args):
    """The compile key of a part: the structure of its arguments (``_structure_key``)."""
    key = _structure_key(args)
    return None if key is None else (batched_controller, key)
