"""Running a sweep: validate everything, then run the chunks on Dask, writing as they finish.

Order of work in ``run_sweep`` (nothing is compiled before step 5):

1. read the spec, expand it into runs (every run's parameters resolved; the size limit);
2. check the output folder (a sweep there needs ``resume``; one being written by
   another sweep, i.e. locked, is refused);
3. connect to ``scheduler`` (short timeout) when one is given;
4. build a few representative scenarios (one per structure group and the extreme
   value of every varied parameter), so bad values fail here and not on a worker;
5. run the chunks not yet present: each one ``simulate_batch`` call, on an embedded
   ``LocalCluster`` (``workers`` processes, one thread each), an existing scheduler,
   or in this process (``workers=0``); each finished chunk is written at once.
   The folder's lock is held from the first write to the last (see ``_store``).
"""

from __future__ import annotations

import contextlib
import logging
import time
import uuid
from pathlib import Path

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from .. import __version__, scenarios
from .._checks import ConfigError
from ..compilation_cache import default_cache_dir
from ..compilation_cache import prepare as prepare_cache
from ..integrate import resolve_steps
from . import _store
from ._spec import MAX_RUNS, SweepSpec, expand, load_spec, make_chunks, structure_key
from ._worker import payload, run_chunk

#: Seconds to wait for an existing scheduler (and for it to have a worker).
CONNECT_TIMEOUT = 5.0

#: Saved points per chunk (batch size x saved points per run) above which the spec is
#: refused: about 340 bytes a point for paper-8.1, so 4e6 points are about 1.4 GB.
MAX_POINTS_PER_CHUNK = 4_000_000

#: Representative scenarios built in the driver to validate the values.
MAX_VALIDATION_BUILDS = 24

log = logging.getLogger(__name__)


def _distributed():
    """The ``distributed`` package (the sweep extra), imported on first use."""
    try:
        import distributed
    except ImportError:
        raise ConfigError("sweeps on Dask need the sweep extra (distributed is missing): pip "
                          "install 'flexcontact[sweep]'") from None
    return distributed


def connect(address: str, timeout: float = CONNECT_TIMEOUT):
    """A ``distributed.Client`` on ``address`` with at least one worker, or ``ConfigError``."""
    try:
        client = _distributed().Client(address, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConfigError(f"--scheduler {address!r}: cannot connect within {timeout:g} s "
                          f"({type(exc).__name__}: {exc}); give the address of a running "
                          f"dask scheduler, e.g. tcp://host:8786, or leave --scheduler out "
                          f"to start a local cluster") from None
    try:
        client.wait_for_workers(1, timeout=timeout)
    except (TimeoutError, OSError):
        client.close()
        raise ConfigError(f"--scheduler {address!r}: the scheduler has no worker "
                          f"(waited {timeout:g} s); start dask workers for it") from None
    return client


def _representatives(spec: SweepSpec, runs) -> list:
    """One run per structure group, and runs with the extreme value of each parameter."""
    picked: dict[str, object] = {}
    groups: set[str] = set()
    for run in runs:
        key = structure_key(spec, run)
        if key not in groups:
            groups.add(key)
            picked.setdefault(run.run_id, run)
    for name in spec.varied_names:
        values = [r.varied[name] for r in runs]
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            targets = [min(values), max(values)]
        else:  # lists, strings, booleans: every distinct value
            targets = list({repr(v): v for v in values}.values())
        for target in targets:
            run = next(r for r in runs if r.varied[name] == target)
            picked.setdefault(run.run_id, run)
    return list(picked.values())[:MAX_VALIDATION_BUILDS]


def validate_builds(spec: SweepSpec, runs) -> dict:
    """Build the representative scenarios; returns {structure key: n_steps}."""

    steps: dict[str, int] = {}
    for run in _representatives(spec, runs):
        try:
            sc = scenarios.load(spec.scenario, **run.params)
            t_final = spec.t_final if spec.t_final is not None else sc.t_final
            n = resolve_steps(sc.stepper, t_final, save_every=spec.save_every)
        except ConfigError as exc:
            raise ConfigError(f"run {run.varied}: {exc}") from None
        steps[structure_key(spec, run)] = n
    return steps


def _check_out(out: Path, resume: bool, *, probe_lock: bool = True) -> dict | None:
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {str(out)!r} is a file; give a folder")
    if probe_lock and out.is_dir():
        _store.check_not_locked(out)
    manifest = _store.read_manifest(out) if out.is_dir() else None
    if manifest is not None and not resume:
        raise ConfigError(f"--out {str(out)!r} already holds a sweep; pass --resume to "
                          f"complete it or choose another folder")
    if manifest is None and out.is_dir() and any(p.name != _store.LOCK_FILE
                                                 for p in out.iterdir()):
        raise ConfigError(f"--out {str(out)!r} is not empty and holds no sweep "
                          f"(no manifest.json); choose an empty or new folder")
    return manifest


class _Progress:
    def __init__(self, enabled: bool, total: int, done: int, console):
        self._p = None
        if not enabled:
            return
        self._p = Progress(TextColumn("sweep"), BarColumn(), MofNCompleteColumn(),
                           TextColumn("runs"), TimeElapsedColumn(), TimeRemainingColumn(),
                           console=console)
        self._p.start()
        self._task = self._p.add_task("runs", total=total, completed=done)

    def advance(self, n: int) -> None:
        if self._p is not None:
            self._p.advance(self._task, n)

    def close(self) -> None:
        if self._p is not None:
            self._p.stop()


def run_sweep(spec, out, *, scheduler: str | None = None, workers: int = 2,
              resume: bool = False, yes: bool = False, progress: bool = True,
              cache_dir: str | None = None, console=None, on_chunk=None) -> dict:
    """Run a sweep and write its results store in ``out``; returns a summary dict.

    Args:
        spec: a ``SweepSpec``, a dict, a TOML path or ``"example:NAME"``.
        out: the results folder (see ``flexcontact.sweep.read_results``).
        scheduler: address of a running dask scheduler (default: a local cluster).
        workers: worker processes of the local cluster (0: run in this process).
        resume: continue the sweep in ``out``, skipping the runs present there.
        yes: allow more than ``MAX_RUNS`` runs.
        cache_dir: JAX persistent compilation cache of the workers (default
            ``~/.cache/flexcontact/jax``; "none" disables it). In-process runs
            (``workers=0``) use it only when given.
        on_chunk: called with each finished chunk's result dict (after it is written).

    Raises:
        ConfigError: on any problem found before running.
    """
    t_start = time.perf_counter()
    console = console or Console(stderr=True)
    spec = spec if isinstance(spec, SweepSpec) else load_spec(spec)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise ConfigError(f"--workers must be an integer >= 0 (0: in this process); "
                          f"got {workers!r}")
    runs = expand(spec, max_runs=None if yes else MAX_RUNS)
    if out is None or str(out).strip() == "":
        raise ConfigError(f"--out must name a folder; got {out!r}")
    out = Path(out)
    _check_out(out, resume)  # at once; again under the folder's lock below
    client = connect(scheduler) if scheduler else None
    try:
        steps = validate_builds(spec, runs)
        n_workers = (workers if client is None
                     else max(1, sum(w["nthreads"] for w in
                                     client.scheduler_info()["workers"].values())))
        chunks_all = make_chunks(spec, runs, max(1, n_workers))
        for ch in chunks_all:
            n_saved = steps.get(ch.structure, 0) // spec.save_every
            if ch.batch_size * n_saved > MAX_POINTS_PER_CHUNK:
                raise ConfigError(
                    f"chunk_size = {spec.chunk_size}: a chunk of {ch.batch_size} runs would "
                    f"save {ch.batch_size * n_saved:,} points (more than "
                    f"{MAX_POINTS_PER_CHUNK:,}); lower chunk_size or raise save_every")
        if cache_dir is None and (workers > 0 or client is not None):
            cache_dir = default_cache_dir()
        if cache_dir and cache_dir != "none" and client is None:
            prepare_cache(cache_dir)  # the local workers would fail on it one by one

        with _store.locked(out):
            return _run_locked(spec, runs, out, resume=resume, scheduler=scheduler,
                               client=client, workers=workers, n_workers=n_workers,
                               cache_dir=cache_dir, progress=progress, console=console,
                               on_chunk=on_chunk, t_start=t_start)
    finally:
        if client is not None:
            client.close()


def _run_locked(spec, runs, out: Path, *, resume, scheduler, client, workers, n_workers,
                cache_dir, progress, console, on_chunk, t_start) -> dict:
    """The part of ``run_sweep`` that writes into ``out`` (its lock held)."""
    manifest = _check_out(out, resume, probe_lock=False)
    done: set[str] = set()
    if manifest is not None or resume:
        _store.clean_temporaries(out)

        def corrupt(path, exc):
            bad = path.with_name(path.name + ".corrupt")
            path.replace(bad)
            console.print(f"[yellow]unreadable result file {path.name} moved to "
                          f"{bad.name}: {exc}[/]")

        done = _store.present_run_ids(out, corrupt) & {r.run_id for r in runs}
    todo = [r for r in runs if r.run_id not in done]
    base = {"spec": spec.source, "spec_hash": spec.spec_hash(), "scenario": spec.scenario,
            "name": spec.name, "varied": spec.varied_names, "settings": spec.settings(),
            "chunk_size": spec.chunk_size, "n_runs": len(runs),
            "created": (manifest or {}).get("created", _store._now())}

    base["flexcontact_version"] = __version__
    # A new sweep claims the folder by creating its manifest exclusively.
    _store.write_manifest(out, {**base, "status": "running", "n_present": len(done)},
                          create=manifest is None)
    _store.write_plan(out, runs)
    chunks = make_chunks(spec, todo, max(1, n_workers))
    where = ("this process" if client is None and workers == 0
             else scheduler if client is not None
             else f"a local cluster of {workers} worker process{'es' if workers > 1 else ''}")
    console.print(f"{spec.name}: {len(runs)} runs ({len(done)} present), "
                  f"{len(todo)} to run in {len(chunks)} chunk(s) on {where}")
    bar = _Progress(progress, len(runs), len(done), console)
    stats = {"chunks_done": 0, "chunks_failed": [], "runs_written": 0}
    try:
        for result, chunk, error in _execute(chunks, spec, client, workers, cache_dir):
            if error is not None:
                stats["chunks_failed"].append({"chunk_id": chunk.chunk_id,
                                               "error": repr(error)})
                console.print(f"[red]chunk {chunk.chunk_id} failed:[/] {error!r}")
                continue
            _write_chunk(out, chunk, result)
            stats["chunks_done"] += 1
            stats["runs_written"] += len(chunk.runs)
            bar.advance(len(chunk.runs))
            if on_chunk is not None:
                on_chunk(result)
    finally:
        bar.close()
    present = _store.present_run_ids(out) & {r.run_id for r in runs}
    missing = len(runs) - len(present)
    summary = {"n_runs": len(runs), "n_present_before": len(done),
               "n_run": stats["runs_written"], "n_missing": missing,
               "chunks": len(chunks), "chunks_failed": stats["chunks_failed"],
               "wall_s": time.perf_counter() - t_start}
    _store.write_manifest(out, {**base, "status": "complete" if missing == 0 else "incomplete",
                                "n_present": len(present), "last_run": summary})
    return summary


def _write_chunk(out: Path, chunk, result: dict) -> None:
    by_id = {r.run_id: r for r in chunk.runs}
    rows = []
    for row in result["rows"]:
        run = by_id[row["run_id"]]
        rows.append({"run_id": run.run_id, "index": run.index, **run.varied, **{
            k: v for k, v in row.items() if k != "run_id"}, "chunk_id": chunk.chunk_id,
            "batch_size": result["batch_size"], "chunk_wall_s": result["wall_s"]})
    _store.write_parquet(_store.chunk_path(out, chunk.chunk_id), rows)


def _execute(chunks, spec, client, workers: int, cache_dir):
    """Yield (result, chunk, error) as chunks finish."""
    if not chunks:
        return
    if client is None and workers == 0:
        for ch in chunks:
            yield run_chunk(payload(spec, ch, cache_dir)), ch, None
        return
    with contextlib.ExitStack() as stack:
        if client is None:
            dask = _distributed()
            cluster = stack.enter_context(dask.LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True,
                dashboard_address=None, silence_logs=logging.ERROR))
            client = stack.enter_context(dask.Client(cluster, set_as_default=False))
        yield from _execute_dask(chunks, spec, client, cache_dir)


def _execute_dask(chunks, spec, client, cache_dir):
    futures = {}
    token = uuid.uuid4().hex[:8]
    for ch in chunks:
        fut = client.submit(run_chunk, payload(spec, ch, cache_dir), pure=False, retries=1,
                            key=f"flexcontact-chunk-{ch.chunk_id}-{token}")
        futures[fut] = ch
    try:
        for fut in _distributed().as_completed(list(futures), loop=client.loop):
            ch = futures[fut]
            try:
                result = fut.result()
            except Exception as exc:  # noqa: BLE001  (reported per chunk, the sweep goes on)
                yield None, ch, exc
                continue
            finally:
                fut.release()
            yield result, ch, None
    finally:
        for fut in futures:
            if not fut.done():
                fut.cancel()
