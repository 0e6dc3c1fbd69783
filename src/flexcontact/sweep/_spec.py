"""Sweep specifications: a TOML file (or dict) expanded into a list of runs.

A spec names a scenario, fixed overrides and the parameters to vary::

    scenario = "paper-8.1"
    chunk_size = 64          # runs per batched (vmapped) call
    save_every = 1           # steps between saved points the metrics are computed from
    # t_final = 2.0          # run length in s instead of the scenario's own

    [fixed]                  # overrides shared by every run
    rounds = 1

    [grid]                   # cartesian product of the axes
    K = [200.0, 1000.0, 2000.0]
    e = {start = 0.0, stop = 0.9, num = 4}        # linspace, both ends included
    # gamma1 = {start = 5, stop = 20, step = 5}   # start, start + step, ... <= stop

    [zip]                    # lists advanced together (equal lengths)
    gamma1 = [5.0, 10.0]
    gamma2 = [1.0, 2.0]

    [random]                 # samples drawn with numpy's default_rng(seed)
    samples = 8
    seed = 0
    nu = {uniform = [5.0, 15.0]}
    kf = {log_uniform = [0.1, 1.0]}

The runs are the cartesian product grid x zip x random (each absent block is
one empty factor). Every run gets a ``run_id``: a hash of the scenario, its full
resolved parameters and the sweep settings that change results (``t_final``,
``save_every``), so the same parameters always give the same id.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .. import scenarios
from .._checks import ConfigError

MAX_RUNS = 10_000
"""Above this many runs a sweep needs an explicit confirmation (``--yes``)."""

#: Most runs a sweep may have even with ``--yes`` (checked before any list is built).
HARD_MAX_RUNS = 1_000_000

#: Most values one range (``num`` or ``step``) may give.
MAX_AXIS_VALUES = 10 * MAX_RUNS

#: Limits on the spec itself: file size, nesting depth of tables and arrays, string length.
MAX_SPEC_BYTES = 1_000_000
MAX_DEPTH = 8
MAX_NAME = 200
MAX_DESCRIPTION = 2_000

DEFAULT_CHUNK_SIZE = 64
"""Default number of runs per batched call (``chunk_size`` of a spec)."""

_TOP_KEYS = {"scenario", "name", "description", "chunk_size", "save_every", "t_final",
             "fixed", "grid", "zip", "random"}
_RANGE_HELP = ("a non-empty list of values, {start, stop, num} (linspace, num >= 1) or "
               "{start, stop, step} (step != 0, towards stop)")
_RANDOM_HELP = "{uniform = [lo, hi]} or {log_uniform = [lo, hi]} with lo < hi (log: lo > 0)"

#: Parameters that (may) change the compiled program or the run length, whatever their type.
_STRUCTURAL_NAMES = ("h", "theta", "t_final", "rounds", "period", "rigid")


@dataclasses.dataclass(frozen=True)
class Run:
    """One run of a sweep: the values of the varied parameters and the resolved parameters."""

    run_id: str
    """Stable hash id of the run (``run_id(scenario, params, settings)``)."""
    varied: dict
    """The varied parameters of this run, name -> value."""
    params: dict
    """All parameters of the scenario, resolved (defaults, fixed and varied)."""
    index: int
    """Position of the run in ``expand(spec)``."""


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """A validated sweep specification (see the module docstring for the TOML form)."""

    scenario: str
    """Name of the scenario every run builds."""
    fixed: dict
    """Overrides shared by every run, name -> value (``[fixed]``)."""
    grid: dict
    """Axes of the cartesian product, name -> list of values (``[grid]``)."""
    zip: dict
    """Lists advanced together, name -> list of values, equal lengths (``[zip]``)."""
    random: dict
    """Random parameters, name -> (kind, lo, hi) with kind "uniform" or
    "log_uniform" (``[random]``).
    """
    samples: int
    """Number of random draws (0 without ``[random]``)."""
    seed: int | None
    """Seed of numpy's ``default_rng`` for the draws."""
    chunk_size: int
    """Runs per batched (vmapped) call."""
    save_every: int
    """Steps between saved points the metrics are computed from."""
    t_final: float | None
    """Run length in s, or None for the scenario's own."""
    name: str
    """Name of the sweep (the scenario's by default)."""
    description: str
    """Free text."""
    source: dict
    """The spec as given, as plain JSON data (for the manifest and ``spec_hash``)."""

    @property
    def varied_names(self) -> list[str]:
        """Names of the varied parameters: grid, then zip, then random."""
        return [*self.grid, *self.zip, *self.random]

    def settings(self) -> dict:
        """The settings that change results (part of every run_id)."""
        return {"t_final": self.t_final, "save_every": self.save_every}

    def spec_hash(self) -> str:
        """A 16-hex-digit hash of ``source``."""
        return _hash(self.source)


def _hash(obj: Any, n: int = 16) -> str:
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=_json_default)
    return hashlib.sha256(text.encode()).hexdigest()[:n]


def _json_default(x):
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.floating):
        return float(x)
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serializable: {x!r}")


def run_id(scenario: str, params: dict, settings: dict) -> str:
    """Stable id of a run: a hash of the scenario, its resolved parameters and settings."""
    return _hash({"scenario": scenario, "params": params, "settings": settings})


# ---------------------------------------------------------------------------- parsing


def examples() -> list[str]:
    """Names of the example specs shipped with flexcontact."""
    folder = resources.files(__package__).joinpath("examples")
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def example_path(name: str):
    """The TOML file of the shipped example spec ``name`` (an importlib resource path).

    Raises:
        ConfigError: for an unknown name (the message lists ``examples()``).
    """
    if name not in examples():
        raise ConfigError(f"unknown example spec {name!r}; available: {', '.join(examples())}")
    return resources.files(__package__).joinpath("examples", f"{name}.toml")


def load_spec(source: str | Path | dict) -> SweepSpec:
    """Read and validate a spec from a TOML file path, an example name (``example:NAME``)
    or an already parsed dict. Raises ``ConfigError`` naming the field on any problem."""
    if isinstance(source, dict):
        data = source
        origin = "spec"
    else:
        text_source = str(source)
        if text_source.startswith("example:"):
            path = example_path(text_source.split(":", 1)[1])
        else:
            path = Path(text_source)
            if path.is_dir():
                raise ConfigError(f"spec file {text_source!r} is a folder; give a TOML file")
            if not path.is_file():
                raise ConfigError(f"spec file {text_source!r} does not exist")
        origin = str(source)
        data = _read_toml(path, origin)
    return parse_spec(data, origin)


def _read_toml(path, origin: str) -> dict:
    """Parse a spec file: at most ``MAX_SPEC_BYTES``, UTF-8, valid and not too deep TOML."""
    with path.open("rb") as f:
        raw = f.read(MAX_SPEC_BYTES + 1)
    if len(raw) > MAX_SPEC_BYTES:
        raise ConfigError(f"{origin}: the spec file is larger than {MAX_SPEC_BYTES:,} bytes; "
                          f"a sweep spec is a short TOML file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{origin}: not a text file (TOML must be UTF-8; byte "
                          f"{exc.start} is not)") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{origin}: not valid TOML: {exc}") from exc
    except RecursionError:
        raise ConfigError(f"{origin}: tables or arrays nested too deeply (at most "
                          f"{MAX_DEPTH} levels)") from None


def _check_depth(data, origin: str) -> None:
    """Refuse tables/arrays nested deeper than ``MAX_DEPTH`` (checked without recursion)."""
    stack = [(data, 1)]
    while stack:
        node, depth = stack.pop()
        if depth > MAX_DEPTH:
            raise ConfigError(f"{origin}: tables or arrays nested too deeply (at most "
                              f"{MAX_DEPTH} levels)")
        children = node.values() if isinstance(node, dict) else node
        stack.extend((c, depth + 1) for c in children if isinstance(c, (dict, list, tuple)))


def parse_spec(data: dict, origin: str = "spec") -> SweepSpec:
    """Validate a parsed spec (the TOML table as a dict) into a ``SweepSpec``.

    Args:
        data: the spec's top-level table (keys ``scenario``, ``name``, ``description``,
            ``chunk_size``, ``save_every``, ``t_final`` and the blocks ``fixed``, ``grid``,
            ``zip``, ``random``; docs/sweeps.md gives the form).
        origin: where the spec came from, prefixed to every error message.

    Raises:
        ConfigError: naming the key at fault (unknown keys, parameters the scenario lacks,
            bad ranges or distributions, unequal ``zip`` lengths).
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{origin}: a spec is a TOML table; got {type(data).__name__}")
    _check_depth(data, origin)
    unknown = sorted(map(str, set(data) - _TOP_KEYS))
    if unknown:
        raise ConfigError(f"{origin}: unknown key {', '.join(repr(k[:100]) for k in unknown)}; "
                          f"allowed: {', '.join(sorted(_TOP_KEYS))}")
    if "scenario" not in data:
        raise ConfigError(f"{origin}: give the scenario, e.g. scenario = \"bouncing-ball\"; "
                          f"available: {', '.join(scenarios.names())}")
    name = data["scenario"]
    if not isinstance(name, str) or len(name) > MAX_NAME:
        raise ConfigError(f"{origin}: scenario must be a scenario name; got {name!r:.200}; "
                          f"available: {', '.join(scenarios.names())}")
    defaults = scenarios.spec(name).defaults  # unknown scenario -> ConfigError

    chunk_size = _positive_int(data, "chunk_size", DEFAULT_CHUNK_SIZE, origin)
    save_every = _positive_int(data, "save_every", 1, origin)
    t_final = _settings(data, origin)
    blocks, samples, seed = _blocks(data, origin, name, defaults, t_final)
    grid = {k: _axis(f"{origin}: [grid] {k}", v, defaults[k]) for k, v in blocks["grid"].items()}
    zipped = {k: _axis(f"{origin}: [zip] {k}", v, defaults[k]) for k, v in blocks["zip"].items()}
    if zipped:
        lengths = {k: len(v) for k, v in zipped.items()}
        if len(set(lengths.values())) > 1:
            raise ConfigError(f"{origin}: [zip] lists must have equal lengths; got "
                              + ", ".join(f"{k}: {n}" for k, n in lengths.items()))
    random = {k: _distribution(f"{origin}: [random] {k}", v, defaults[k])
              for k, v in blocks["random"].items()}
    _check_draws(origin, random, samples, seed)
    return SweepSpec(scenario=name, fixed=blocks["fixed"], grid=grid, zip=zipped, random=random,
                     samples=int(samples or 0), seed=seed, chunk_size=chunk_size,
                     save_every=save_every, t_final=t_final,
                     name=data.get("name", name), description=data.get("description", ""),
                     source=_plain(data))


def _settings(data: dict, origin: str):
    """The spec's ``t_final`` (s, or None) after checking it, ``name`` and
    ``description``."""
    t_final = data.get("t_final")
    if t_final is not None:
        if isinstance(t_final, bool) or not isinstance(t_final, (int, float)) or not (
                math.isfinite(t_final) and t_final > 0):
            raise ConfigError(f"{origin}: t_final must be a number > 0 (s); got {t_final!r}")
        t_final = float(t_final)
    for key, limit in (("name", MAX_NAME), ("description", MAX_DESCRIPTION)):
        if key in data and not isinstance(data[key], str):
            raise ConfigError(f"{origin}: {key} must be a string; got {data[key]!r:.200}")
        if key in data and len(data[key]) > limit:
            raise ConfigError(f"{origin}: {key} must be at most {limit:,} characters; got "
                              f"{len(data[key]):,}")
    return t_final


def _blocks(data: dict, origin: str, name: str, defaults: dict, t_final):
    """The blocks ``fixed``, ``grid``, ``zip``, ``random`` (tables of the scenario's
    parameters, each given once), with ``samples`` and ``seed`` taken out of ``random``."""
    blocks = {}
    for block in ("fixed", "grid", "zip", "random"):
        value = data.get(block, {})
        if not isinstance(value, dict):
            raise ConfigError(f"{origin}: [{block}] must be a table of parameters; got {value!r}")
        blocks[block] = dict(value)
    samples = blocks["random"].pop("samples", None)
    seed = blocks["random"].pop("seed", None)
    seen: dict[str, str] = {}
    for block in ("fixed", "grid", "zip", "random"):
        for key in blocks[block]:
            if key not in defaults:
                raise ConfigError(
                    f"{origin}: [{block}] {key!r} is not a parameter of scenario {name!r}; "
                    f"allowed: {', '.join(sorted(defaults))}")
            if key in seen:
                raise ConfigError(f"{origin}: parameter {key!r} appears in both [{seen[key]}] "
                                  f"and [{block}]; give it once")
            seen[key] = block
    if "t_final" in defaults and t_final is not None and "t_final" in seen:
        raise ConfigError(f"{origin}: t_final is given both as a sweep setting and in "
                          f"[{seen['t_final']}]; give it once")
    return blocks, samples, seed


def _check_draws(origin: str, random: dict, samples, seed) -> None:
    """``[random]``: parameters to draw, ``samples`` >= 1 and a ``seed`` >= 0."""
    if not (random or samples is not None or seed is not None):
        return
    if not random:
        raise ConfigError(f"{origin}: [random] has samples/seed but no parameter to draw; "
                          f"add e.g. e = {{uniform = [0.0, 1.0]}}")
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise ConfigError(f"{origin}: [random] samples must be an integer >= 1; "
                          f"got {samples!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"{origin}: [random] seed must be an integer >= 0 (the draws "
                          f"are reproducible only with a seed); got {seed!r}")


def _plain(data):
    """The spec as JSON-ready plain data (for the manifest and the spec hash)."""
    return json.loads(json.dumps(data, default=str))


def _positive_int(data: dict, key: str, default: int, origin: str) -> int:
    value = data.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(f"{origin}: {key} must be an integer >= 1; got {value!r}")
    return value


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _is_finite(x) -> bool:
    return _is_number(x) and math.isfinite(x)


def _axis(where: str, value: Any, default: Any) -> list:
    """The values of one grid/zip axis: a list or a range table."""
    if isinstance(value, dict):
        if isinstance(default, (list, str, bool)):
            raise ConfigError(f"{where}: a range is only allowed for a number parameter; "
                              f"give a list of values")
        keys = set(value)
        if keys == {"start", "stop", "num"}:
            start, stop, num = value["start"], value["stop"], value["num"]
            if not (_is_finite(start) and _is_finite(stop)):
                raise ConfigError(f"{where}: start and stop must be finite numbers; "
                                  f"got {value!r}")
            if isinstance(num, bool) or not isinstance(num, int) or num < 1:
                raise ConfigError(f"{where}: empty range {value!r}: num must be an integer "
                                  f">= 1; allowed: {_RANGE_HELP}")
            if num > MAX_AXIS_VALUES:
                raise ConfigError(f"{where}: num = {num:,} values; at most "
                                  f"{MAX_AXIS_VALUES:,} allowed")
            vals = [float(x) for x in np.linspace(start, stop, num)]
        elif keys == {"start", "stop", "step"}:
            start, stop, step = value["start"], value["stop"], value["step"]
            if not (_is_finite(start) and _is_finite(stop) and _is_finite(step)):
                raise ConfigError(f"{where}: start, stop and step must be finite numbers; "
                                  f"got {value!r}")
            if step == 0 or (stop - start) * step < 0:
                raise ConfigError(f"{where}: empty range {value!r}: step must be != 0 and "
                                  f"point from start to stop; allowed: {_RANGE_HELP}")
            ratio = (stop - start) / step
            if not ratio < MAX_AXIS_VALUES:  # also inf: (stop - start) / step overflows
                raise ConfigError(f"{where}: range {value!r} has {ratio + 1:.3g} values; at "
                                  f"most {MAX_AXIS_VALUES:,} allowed")
            n = int(math.floor(ratio + 1e-9)) + 1
            as_int = all(isinstance(x, int) for x in (start, stop, step))
            vals = [start + k * step if as_int else float(start + k * step) for k in range(n)]
        else:
            raise ConfigError(f"{where}: a range table has keys start, stop and num or step; "
                              f"got {sorted(keys)}; allowed: {_RANGE_HELP}")
    elif isinstance(value, list):
        vals = list(value)
        if isinstance(default, list) and vals and not all(isinstance(v, list) for v in vals):
            raise ConfigError(f"{where}: the parameter is a list itself, so give a list of "
                              f"lists (e.g. [{default!r}, ...]); got {value!r}")
    else:
        raise ConfigError(f"{where}: got {value!r}; allowed: {_RANGE_HELP} "
                          f"(single values belong in [fixed])")
    if not vals:
        raise ConfigError(f"{where}: empty list; allowed: {_RANGE_HELP}")
    return vals


def _distribution(where: str, value: Any, default: Any) -> tuple[str, float, float]:
    if isinstance(default, (list, str, bool)):
        raise ConfigError(f"{where}: only number parameters can be drawn at random")
    if not isinstance(value, dict) or len(value) != 1:
        raise ConfigError(f"{where}: got {value!r}; allowed: {_RANDOM_HELP}")
    (kind, bounds), = value.items()
    if kind not in ("uniform", "log_uniform"):
        raise ConfigError(f"{where}: unknown distribution {kind!r}; allowed: {_RANDOM_HELP}")
    if (not isinstance(bounds, list) or len(bounds) != 2
            or not all(_is_number(b) and math.isfinite(b) for b in bounds)
            or not bounds[0] < bounds[1] or (kind == "log_uniform" and bounds[0] <= 0)):
        raise ConfigError(f"{where}: bad bounds {bounds!r}; allowed: {_RANDOM_HELP}")
    return kind, float(bounds[0]), float(bounds[1])


# ---------------------------------------------------------------------------- expansion


def count_runs(spec: SweepSpec) -> int:
    """Number of runs of a spec (grid x zip x random), without expanding it."""
    n = math.prod(len(v) for v in spec.grid.values())
    if spec.zip:
        n *= len(next(iter(spec.zip.values())))
    if spec.random:
        n *= spec.samples
    return n


def _random_rows(spec: SweepSpec) -> list[dict]:
    if not spec.random:
        return [{}]
    rng = np.random.default_rng(spec.seed)
    cols = {}
    for key in sorted(spec.random):  # sorted: the draws do not depend on the TOML order
        kind, lo, hi = spec.random[key]
        if kind == "uniform":
            cols[key] = rng.uniform(lo, hi, spec.samples)
        else:
            cols[key] = np.exp(rng.uniform(np.log(lo), np.log(hi), spec.samples))
    return [{k: float(cols[k][i]) for k in spec.random} for i in range(spec.samples)]


def expand(spec: SweepSpec, *, max_runs: int | None = MAX_RUNS) -> list[Run]:
    """All runs of a spec, in a deterministic order, with their resolved parameters.

    Every run's parameters go through ``flexcontact.scenarios.resolve_params`` (types,
    unknown keys); ``max_runs`` (None: no limit) guards against accidental huge grids.
    """
    n = count_runs(spec)
    if n > HARD_MAX_RUNS:
        raise ConfigError(f"the sweep has {n:,} runs; at most {HARD_MAX_RUNS:,} are allowed "
                          f"(even with --yes): split it into several sweeps")
    if max_runs is not None and n > max_runs:
        raise ConfigError(
            f"the sweep has {n:,} runs, more than the limit of {max_runs:,}; "
            f"confirm with --yes (or yes=True) to run it anyway")
    grid_rows = [dict(zip(spec.grid, combo, strict=True))
                 for combo in itertools.product(*spec.grid.values())]
    zip_rows = ([dict(zip(spec.zip, combo, strict=True)) for combo in zip(*spec.zip.values(),
                                                                            strict=True)]
                if spec.zip else [{}])
    random_rows = _random_rows(spec)
    settings = spec.settings()
    runs: list[Run] = []
    seen: dict[str, dict] = {}
    for g, z, r in itertools.product(grid_rows, zip_rows, random_rows):
        varied = {**g, **z, **r}
        try:
            params = scenarios.resolve_params(spec.scenario, {**spec.fixed, **varied})
        except ConfigError as exc:
            raise ConfigError(f"run {varied}: {exc}") from None
        rid = run_id(spec.scenario, params, settings)
        if rid in seen:
            raise ConfigError(f"the spec gives the same run twice: {seen[rid]} and {varied}; "
                              f"every parameter combination must be distinct")
        seen[rid] = varied
        runs.append(Run(rid, {k: params[k] for k in varied}, params, len(runs)))
    return runs


def structure_key(spec: SweepSpec, run: Run) -> str:
    """Runs with equal keys can share one batched call.

    The key holds the parameters that may change the compiled program or the run
    length: every non-float parameter and the stepper/length parameters. This is
    conservative; the worker checks the actual structure and splits if needed.
    """
    defaults = scenarios.spec(spec.scenario).defaults
    parts = {}
    for key, default in defaults.items():
        is_float = isinstance(default, float) or (
            isinstance(default, list) and all(isinstance(d, float) for d in default))
        if not is_float or key in _STRUCTURAL_NAMES:
            parts[key] = run.params[key]
    return _hash(parts, 12)


@dataclasses.dataclass(frozen=True)
class Chunk:
    """Runs executed as one batched call, padded to ``batch_size`` with copies of the last."""

    chunk_id: str
    """Hash of the run ids of the chunk (its file ``chunks/chunk-<id>.parquet``)."""
    structure: str
    """The ``structure_key`` its runs share."""
    runs: tuple[Run, ...]
    """The runs of the chunk."""
    batch_size: int
    """Batch size of the call (>= ``len(runs)``; the rest padded)."""


def make_chunks(spec: SweepSpec, runs: list[Run], n_workers: int = 1) -> list[Chunk]:
    """Group runs by structure, then split each group into chunks of equal batch size.

    Within a group all chunks get the same batch size (the last ones padded), so a
    worker compiles each structure once; groups are split into at least
    ``n_workers`` chunks when they have that many runs, to keep every worker busy.
    """
    groups: dict[str, list[Run]] = {}
    for run in runs:
        groups.setdefault(structure_key(spec, run), []).append(run)
    chunks = []
    for key, members in groups.items():
        n_chunks = max(math.ceil(len(members) / spec.chunk_size), min(n_workers, len(members)))
        size = math.ceil(len(members) / n_chunks)
        for i in range(n_chunks):
            part = tuple(members[i * size:(i + 1) * size])
            if not part:
                continue
            cid = _hash(sorted(r.run_id for r in part), 16)
            chunks.append(Chunk(cid, key, part, size))
    return chunks
