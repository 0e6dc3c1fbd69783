"""Time to the first result: the first ``fc.simulate`` of paper-8.1 in a fresh process.

    python benchmarks/compile_time.py               # 3 fresh processes per backend
    python benchmarks/compile_time.py --repeats 1 --backends c

Each repeat starts a new Python process with JAX's persistent compilation cache off and
an empty C object cache, loads ``paper-8.1`` (1 round, 10,000 steps) and times: the
first ``simulate`` (tracing, compiling and running), a second one in the same process
(compiled programs reused), a first ``simulate`` in another new process that finds the
C object on disk ("warm", C backend only), and from JAX's own monitoring events the
number of XLA programs compiled and the time spent in tracing/lowering and in XLA's
backend compile; for the C backend also the step's trace, emission and C compile times.
Printed side by side and written as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

from _common import environment, median, write_json_atomic

_CHILD = r"""
import json, time
import jax
from jax import monitoring

events = {}
def listen(name, secs, **kw):
    e = events.setdefault(name, [0, 0.0])
    e[0] += 1
    e[1] += secs
monitoring.register_event_duration_secs_listener(listen)

import sys
backend = sys.argv[1]
t0 = time.perf_counter()
import flexcontact as fc
sc = fc.scenarios.load("paper-8.1", rounds=1)
t1 = time.perf_counter()
fc.simulate(sc, progress=False, backend=backend)
t2 = time.perf_counter()
first = {k: list(v) for k, v in events.items()}
fc.simulate(sc, progress=False, backend=backend)
t3 = time.perf_counter()
from flexcontact.integrate import _cbackend
c = {k: v for r in _cbackend._CHUNKS.values() for k, v in r.timings.items()}
print(json.dumps({"import_and_load_s": t1 - t0, "first_simulate_s": t2 - t1,
                  "second_simulate_s": t3 - t2, "events": first, "c": c}))
"""


def _pick(events: dict, key: str):
    """(count, seconds) summed over the monitoring events whose name ends with ``key``."""
    hits = [v for k, v in events.items() if k.endswith(key)]
    return sum(h[0] for h in hits), sum(h[1] for h in hits)


def _child(backend: str, c_cache: str) -> dict:
    env = dict(os.environ, FLEXCONTACT_JAX_CACHE="none", JAX_ENABLE_COMPILATION_CACHE="false",
               FLEXCONTACT_C_CACHE=c_cache)
    out = subprocess.run([sys.executable, "-c", _CHILD, backend], capture_output=True,
                         text=True, env=env, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def one_run(backend: str) -> dict:
    with tempfile.TemporaryDirectory() as c_cache:
        data = _child(backend, c_cache)
        if backend == "c":
            data["warm_first_simulate_s"] = _child(backend, c_cache)["first_simulate_s"]
    for k, v in data.pop("c").items():
        data[f"c_{k}"] = v
    ev = data.pop("events")
    n_compiles, backend_s = _pick(ev, "backend_compile_duration")
    _, trace_s = _pick(ev, "jaxpr_trace_duration")
    _, lower_s = _pick(ev, "jaxpr_to_mlir_module_duration")
    data.update(programs_compiled=n_compiles, backend_compile_s=backend_s,
                tracing_s=trace_s, lowering_s=lower_s)
    return data


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--backends", nargs="+", default=["xla", "c"], choices=["xla", "c"])
    ap.add_argument("--out", default="benchmarks/results/compile_time.json")
    args = ap.parse_args()
    result = {"environment": environment(), "scenario": "paper-8.1, 1 round, 10,000 steps"}
    med = {}
    for backend in args.backends:
        runs = [one_run(backend) for _ in range(args.repeats)]
        med[backend] = {k: median([r[k] for r in runs]) for k in runs[0]}
        result[backend] = {"repeats": runs, "median": med[backend]}
    keys = sorted({k for m in med.values() for k in m}, key=lambda k: (k.startswith("c_"), k))
    print(f"{'median of ' + str(args.repeats):>24}" + "".join(f"{b:>12}" for b in med))
    for k in keys:
        print(f"{k:>24}" + "".join(f"{m[k]:12.3g}" if k in m else f"{'-':>12}"
                                   for m in med.values()))
    if "xla" in med and "c" in med:
        ratio = med["xla"]["first_simulate_s"] / med["c"]["first_simulate_s"]
        print(f"{'first simulate, xla / c':>24}{ratio:12.3g}")
    write_json_atomic(args.out, result)
    print(f"written {args.out}")


if __name__ == "__main__":
    main()
