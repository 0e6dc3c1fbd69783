"""The results store of a sweep: a folder of Parquet files and a manifest.

    DIR/.lock                         held (flock) by the sweep writing into DIR
    DIR/manifest.json                 the spec, its hash, settings, counts, status, timings
    DIR/plan.parquet                  one row per planned run: run_id, index, varied parameters
    DIR/chunks/chunk-<id>.parquet     results, one row per run (written once per chunk)

Every file is written to a temporary name in the same folder and renamed into
place (``os.replace``) after an ``fsync``, so a killed sweep leaves complete files
and possibly a hidden ``.chunk-*.tmp`` temporary, never a partial ``chunk-*.parquet``.
A run is present when a chunk file holds its ``run_id``; reading the store keeps
one row per planned run.

One sweep at a time writes into a folder: it holds an exclusive ``flock`` on
``DIR/.lock`` for its whole run (released by the kernel if it is killed), and a
second sweep into the same folder is refused at once. The manifest of a new sweep
is created exclusively, so two sweeps can never both claim a folder.
"""

from __future__ import annotations

import contextlib
import datetime
import errno
import fcntl
import json
import os
from pathlib import Path

from .._checks import ConfigError
from ..io import atomic_path, write_json

FORMAT = "flexcontact-sweep"
FORMAT_VERSION = 1
CHUNK_DIR = "chunks"
LOCK_FILE = ".lock"


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def _fsync(path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _arrow():
    """(pyarrow, pyarrow.parquet, pandas): the sweep extra's table libraries, imported on
    first use (``pip install 'flexcontact[sweep]'``)."""
    try:
        import pandas
        import pyarrow
        import pyarrow.parquet
    except ImportError as exc:
        raise ConfigError(f"sweeps need the sweep extra ({exc.name} is missing): pip install "
                          "'flexcontact[sweep]'") from None
    return pyarrow, pyarrow.parquet, pandas


def write_parquet(path, rows: list[dict]) -> None:
    """Write ``rows`` (dicts, missing keys -> null) as one Parquet file, atomically."""
    pa, pq, _ = _arrow()
    keys: list[str] = []
    for row in rows:
        keys.extend(k for k in row if k not in keys)
    table = pa.Table.from_pylist([{k: row.get(k) for k in keys} for row in rows])
    with atomic_path(path, ".parquet") as tmp:
        pq.write_table(table, tmp)
        _fsync(tmp)


def chunk_path(out: Path, chunk_id: str) -> Path:
    return Path(out) / CHUNK_DIR / f"chunk-{chunk_id}.parquet"


def chunk_files(out) -> list[Path]:
    """The result files ``OUT/chunks/chunk-*.parquet`` of a sweep folder, sorted."""
    folder = Path(out) / CHUNK_DIR
    if not folder.is_dir():
        return []
    return sorted(folder.glob("chunk-*.parquet"))


def clean_temporaries(out) -> list[Path]:
    """Remove the temporaries a killed writer left behind (hidden ``.*.tmp`` files)."""
    removed = []
    for folder in (Path(out), Path(out) / CHUNK_DIR):
        if folder.is_dir():
            for p in folder.glob(".*.tmp"):
                p.unlink(missing_ok=True)
                removed.append(p)
    return removed


def read_manifest(out) -> dict | None:
    """The sweep's ``OUT/manifest.json`` as a dict, or None where there is none.

    Raises:
        ConfigError: for a file that is not valid JSON or not a flexcontact sweep manifest.
    """
    path = Path(out) / "manifest.json"
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path} is not valid JSON ({exc}); not a sweep folder?") from exc
    if data.get("format") != FORMAT:
        raise ConfigError(f"{path} is not a flexcontact sweep manifest")
    return data


def write_manifest(out, data: dict, *, create: bool = False) -> None:
    """Write the manifest atomically; ``create``: it must not exist yet (exclusive)."""
    data = {"format": FORMAT, "format_version": FORMAT_VERSION, **data, "updated": _now()}
    path = Path(out) / "manifest.json"
    try:
        write_json(path, data, exclusive=create)
    except FileExistsError:
        raise ConfigError(f"--out {str(out)!r} already holds a sweep (another one created "
                          f"{path.name} first); choose another folder") from None


def _busy(out) -> ConfigError:
    return ConfigError(f"--out {str(out)!r} is in use by another sweep (it holds "
                       f"{str(Path(out) / LOCK_FILE)!r}); wait for it to finish or choose "
                       f"another folder")


def _try_lock(fd: int) -> bool:
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            return False
        raise
    return True


def check_not_locked(out) -> None:
    """``ConfigError`` if a sweep holds the lock of ``out`` now (creates nothing)."""
    try:
        fd = os.open(Path(out) / LOCK_FILE, os.O_RDONLY)
    except OSError:  # no lock file (or not readable): the locked write below decides
        return
    try:
        if not _try_lock(fd):
            raise _busy(out)
    finally:
        os.close(fd)  # also releases the probe's lock


@contextlib.contextmanager
def locked(out):
    """Hold the exclusive lock of the results folder ``out`` (created if needed).

    Refused at once with ``ConfigError`` when another process holds it.
    """
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd = os.open(out / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError as exc:
        raise ConfigError(f"--out {str(out)!r}: cannot create the results folder "
                          f"({exc.strerror or exc})") from None
    try:
        if not _try_lock(fd):
            raise _busy(out)
        yield
    finally:
        os.close(fd)


def write_plan(out, runs) -> None:
    write_parquet(Path(out) / "plan.parquet",
                  [{"run_id": r.run_id, "index": r.index, **r.varied} for r in runs])


def _read_chunks(out, on_corrupt=None):
    """DataFrames of the readable chunk files (unreadable ones are reported, not used)."""
    _, pq, _ = _arrow()
    frames = []
    for path in chunk_files(out):
        try:
            frames.append(pq.read_table(path).to_pandas())
        except Exception as exc:  # noqa: BLE001  (any unreadable file is skipped)
            if on_corrupt is not None:
                on_corrupt(path, exc)
    return frames


def present_run_ids(out, on_corrupt=None) -> set[str]:
    """The run_ids that already have a result row in ``out``."""
    ids: set[str] = set()
    for df in _read_chunks(out, on_corrupt):
        ids.update(df["run_id"].tolist())
    return ids


def read_store(out, *, include_missing: bool = False, all_results: bool = False):
    """The results of the sweep in ``out`` as a pandas DataFrame, one row per run.

    Rows are ordered as the plan (``index``); a run present in several chunk files
    (a chunk re-run after a kill) appears once. ``include_missing``: add planned runs
    without a result, with status "missing". ``all_results``: also keep results of
    runs that are not in the current plan (from an earlier spec resumed in ``out``).
    """
    _, pq, pd = _arrow()
    out = Path(out)
    if read_manifest(out) is None:
        raise ConfigError(f"{out} holds no sweep (no manifest.json)")
    if not (out / "plan.parquet").is_file():
        raise ConfigError(f"{out} holds a sweep that has not written its plan yet")
    plan = pq.read_table(out / "plan.parquet").to_pandas()
    frames = _read_chunks(out)
    if frames:
        full = pd.concat(frames, ignore_index=True).drop_duplicates("run_id", keep="first")
        extra = full[~full["run_id"].isin(plan["run_id"])]
        varied = [c for c in plan.columns if c not in ("run_id", "index")]
        res = full.drop(columns=[c for c in varied + ["index"] if c in full.columns])
    else:
        res = pd.DataFrame({"run_id": pd.Series([], dtype=object),
                            "status": pd.Series([], dtype=object)})
        extra = res
    how = "left" if include_missing else "inner"
    df = plan.merge(res, on="run_id", how=how)
    if include_missing:
        df["status"] = df["status"].fillna("missing")
    if all_results:
        df = pd.concat([df, extra.drop(columns=["index"], errors="ignore")],
                       ignore_index=True)
    return df.sort_values("index", kind="stable", na_position="last").reset_index(drop=True)
