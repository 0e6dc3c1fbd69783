"""Parameter sweeps: a TOML spec expanded into runs, batched with vmap, spread over Dask.

    from flexcontact import sweep
    spec = sweep.load_spec("sweep.toml")          # or "example:table2", or a dict
    sweep.run_sweep(spec, "runs/my-sweep", workers=2)
    df = sweep.read_results("runs/my-sweep")     # pandas, one row per run

See docs/sweeps.md for the spec format, the store layout and resume semantics.
"""

from ._plot import plot_sweep
from ._runner import connect, run_sweep, validate_builds
from ._spec import (
    DEFAULT_CHUNK_SIZE,
    MAX_RUNS,
    Chunk,
    Run,
    SweepSpec,
    count_runs,
    example_path,
    examples,
    expand,
    load_spec,
    make_chunks,
    parse_spec,
    run_id,
    structure_key,
)
from ._store import chunk_files, read_manifest
from ._store import read_store as read_results
from ._worker import run_chunk

__all__ = ["DEFAULT_CHUNK_SIZE", "MAX_RUNS", "Chunk", "Run", "SweepSpec", "chunk_files",
           "connect", "count_runs", "example_path", "examples", "expand", "load_spec",
           "make_chunks", "parse_spec", "plot_sweep", "read_manifest", "read_results",
           "run_chunk", "run_id", "run_sweep", "structure_key", "validate_builds"]
