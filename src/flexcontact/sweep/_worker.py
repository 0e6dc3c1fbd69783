"""The work of one chunk: build the scenarios, one batched ``simulate_batch`` call, metrics.

``run_chunk`` takes and returns plain data only (dicts, lists, numbers, strings),
so it runs unchanged in this process or on any Dask worker that has flexcontact
installed; nothing is written to disk here (the driver writes the results).
"""

from __future__ import annotations

import os
import socket
import time

import jax
import numpy as np

from .. import compilation_cache, scenarios
from .._checks import ConfigError
from ..integrate import resolve_steps, simulate_batch, stack_trees
from ._metrics import batch_rows


def payload(spec, chunk, cache_dir: str | None) -> dict:
    """The plain-data task for ``run_chunk``."""
    return {
        "chunk_id": chunk.chunk_id, "scenario": spec.scenario, "t_final": spec.t_final,
        "save_every": spec.save_every, "batch_size": chunk.batch_size, "cache_dir": cache_dir,
        "runs": [{"run_id": r.run_id, "params": r.params} for r in chunk.runs],
    }


def _signature(sc, n_steps):
    tree = (sc.system, sc.controller)
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    shapes = tuple((np.shape(x), np.asarray(x).dtype.str) for x in leaves)
    step_leaves, step_def = jax.tree_util.tree_flatten(sc.stepper)
    stepper = (step_def, tuple(float(x) for x in step_leaves))
    return (treedef, shapes, stepper, n_steps, np.shape(sc.q0))


def run_chunk(task: dict) -> dict:
    """Run the chunk ``task`` (see ``payload``); returns ``{"chunk_id", "rows", ...}``.

    A run whose scenario cannot be built gets a ``config_error`` row; the others are
    grouped by their actual structure (normally one group, the driver grouped them)
    and each group runs as one ``simulate_batch`` call, padded to ``batch_size``.
    """
    t_start = time.perf_counter()
    if task.get("cache_dir"):  # None: the worker keeps its own setting
        compilation_cache.enable(task["cache_dir"])
    rows: dict[str, dict] = {}
    groups: list[tuple[tuple, list]] = []
    for run in task["runs"]:
        rid = run["run_id"]
        try:
            sc = scenarios.load(task["scenario"], **run["params"])
            t_final = task["t_final"] if task["t_final"] is not None else sc.t_final
            n_steps = resolve_steps(sc.stepper, t_final, save_every=task["save_every"])
        except ConfigError as exc:
            rows[rid] = {"run_id": rid, "status": "config_error", "message": str(exc)}
            continue
        sig = _signature(sc, n_steps)
        for key, members in groups:
            if key == sig:
                members.append((rid, sc))
                break
        else:
            groups.append((sig, [(rid, sc)]))
    t_built = time.perf_counter()
    t_sim = 0.0
    for sig, members in groups:
        n_steps = sig[3]
        scs = [sc for _, sc in members]
        # Pad to the chunk's batch size (one compiled shape per structure and worker).
        pad = max(0, task["batch_size"] - len(scs)) if len(groups) == 1 else 0
        batch = scs + [scs[-1]] * pad
        metas = [s.meta() for s in scs]
        systems = stack_trees([s.system for s in batch])
        q0 = np.stack([np.asarray(s.q0) for s in batch])
        v0 = np.stack([np.asarray(s.v0) for s in batch])
        kwargs = {}
        if batch[0].controller is not None:
            kwargs = dict(controllers=stack_trees([s.controller for s in batch]),
                          batched_controller=True)
        t0 = time.perf_counter()
        traj = simulate_batch(systems, q0, v0, stepper=batch[0].stepper, n_steps=n_steps,
                              save_every=task["save_every"], meta=metas + metas[-1:] * pad,
                              **kwargs)
        traj = jax.block_until_ready(traj)
        t_sim += time.perf_counter() - t0
        # metrics of the real members only (the padding copies are dropped)
        out = batch_rows(scs, systems, traj)
        for (rid, _), row in zip(members, out, strict=True):
            rows[rid] = {"run_id": rid, **row}
    t_end = time.perf_counter()
    ordered = [rows[r["run_id"]] for r in task["runs"]]
    return {
        "chunk_id": task["chunk_id"], "rows": ordered, "n_groups": len(groups),
        "batch_size": task["batch_size"], "host": socket.gethostname(), "pid": os.getpid(),
        "build_s": t_built - t_start, "simulate_s": t_sim,
        "metrics_s": t_end - t_built - t_sim, "wall_s": t_end - t_start,
    }
