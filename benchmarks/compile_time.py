"""Time to the first result: the first ``fc.simulate`` of paper-8.1 in a fresh process.

    python benchmarks/compile_time.py               # 3 fresh processes, medians
    python benchmarks/compile_time.py --repeats 1

Each repeat starts a new Python process with JAX's persistent compilation cache off,
loads ``paper-8.1`` (1 round, 10,000 steps) and times: the first ``simulate`` (tracing,
compiling and running), a second one in the same process (compiled programs reused),
and from JAX's own monitoring events the number of XLA programs compiled and the time
spent in tracing/lowering and in the backend compile. Printed and written as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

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

t0 = time.perf_counter()
import flexcontact as fc
sc = fc.scenarios.load("paper-8.1", rounds=1)
t1 = time.perf_counter()
fc.simulate(sc, progress=False)
t2 = time.perf_counter()
first = {k: list(v) for k, v in events.items()}
fc.simulate(sc, progress=False)
t3 = time.perf_counter()
print(json.dumps({"import_and_load_s": t1 - t0, "first_simulate_s": t2 - t1,
                  "second_simulate_s": t3 - t2, "events": first}))
"""


def _pick(events: dict, key: str):
    """(count, seconds) summed over the monitoring events whose name ends with ``key``."""
    hits = [v for k, v in events.items() if k.endswith(key)]
    return sum(h[0] for h in hits), sum(h[1] for h in hits)


def one_run() -> dict:
    env = dict(os.environ, FLEXCONTACT_JAX_CACHE="none", JAX_ENABLE_COMPILATION_CACHE="false")
    out = subprocess.run([sys.executable, "-c", _CHILD], capture_output=True, text=True,
                         env=env, check=True)
    data = json.loads(out.stdout.strip().splitlines()[-1])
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
    ap.add_argument("--out", default="benchmarks/results/compile_time.json")
    args = ap.parse_args()
    runs = [one_run() for _ in range(args.repeats)]
    keys = list(runs[0])
    med = {k: median([r[k] for r in runs]) for k in keys}
    for k in keys:
        vals = ", ".join(f"{r[k]:.3g}" for r in runs)
        print(f"{k:>22}: median {med[k]:.3g}   ({vals})")
    write_json_atomic(args.out, {"environment": environment(), "repeats": runs, "median": med})
    print(f"written {args.out}")


if __name__ == "__main__":
    main()
