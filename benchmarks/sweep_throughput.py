"""Sweep throughput on closed-loop paper-8.1: runs/s and us per simulation step vs batch size,
compile time, and a Dask LocalCluster of 2 workers against a single process.

    python benchmarks/sweep_throughput.py                  # B = 1, 64, 256; 3 repeats
    python benchmarks/sweep_throughput.py --batches 1 64 256 1024 --repeats 3

What is timed (medians of ``--repeats`` after one untimed first call):

* ``batch``: one ``simulate_batch`` call of B closed-loop runs of paper-8.1 on each
  backend (the C backend at each ``--lanes`` width: members per vector statement),
  ``rounds=1`` (10 s, 10,000 steps), ``save_every=10``; compile = first call minus
  the median. The B members are built from ``--distinct`` scenarios (K spread over
  500..3000 N m/rad) repeated, because building one paper-8.1 scenario costs about a
  second (``scenario_build_s``, reported apart: in a real sweep every run is built).
* ``dask`` vs ``single``: the same work, ``2 x --dask-batch`` runs, as two chunks on a
  LocalCluster of 2 worker processes (1 thread each, warmed up first) and as two
  calls in this process one after the other.

Writes ``--out`` (JSON) and prints a table.

``--device``: the accelerator study instead (the XLA backend on JAX's default device,
a GPU where there is one). ``--device-runs`` closed-loop runs of paper-8.1 (default
10^4 and 10^5) of ``--seconds`` each (default 30 s: 30,000 steps), in batched calls of
``--device-chunk`` members (default 10^4; every N a multiple of it, so that one
program serves every call). save_every is 1,000 where that divides the steps (31 saved
points per run of 30 s, so that 10^5 runs fit in the device's memory). The members are
built from ``--distinct`` scenarios. The first chunk is timed apart (it compiles);
printed and written: runs/s and us per run-step of each study. It refuses a machine
without an accelerator before anything is compiled, unless ``--allow-cpu`` (a small
dry run of the script: ``--device --allow-cpu --device-runs 8 --device-chunk 4
--seconds 0.5``). From a source tree, on a machine with JAX installed:
``PYTHONPATH=src python benchmarks/sweep_throughput.py --device``.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from _common import environment, median, write_json_atomic  # noqa: E402

ROUNDS = 1
SAVE_EVERY = 10


def _members(distinct: int):
    import numpy as np

    import flexcontact as fc

    t0 = time.perf_counter()
    scs = [fc.scenarios.load("paper-8.1", rounds=ROUNDS, K=float(k))
           for k in np.linspace(500.0, 3000.0, distinct)]
    return scs, (time.perf_counter() - t0) / distinct


def _batch_call(scs, batch: int, backend: str | None = None, n_steps: int | None = None,
                save_every: int = SAVE_EVERY):
    """A function running one batched call of ``batch`` members (tiled from ``scs``, stacked
    here once), and its steps (default: the scenarios' own)."""
    import jax
    import numpy as np

    import flexcontact as fc

    members = [scs[i % len(scs)] for i in range(batch)]
    systems = fc.integrate.stack_trees([s.system for s in members])
    ctrls = fc.integrate.stack_trees([s.controller for s in members])
    q0 = np.stack([np.asarray(s.q0) for s in members])
    v0 = np.stack([np.asarray(s.v0) for s in members])
    if n_steps is None:
        n_steps = int(round(members[0].t_final / float(members[0].stepper.h)))

    def call():
        traj = fc.integrate.simulate_batch(systems, q0, v0, stepper=members[0].stepper,
                                           n_steps=n_steps, controllers=ctrls,
                                           batched_controller=True, save_every=save_every,
                                           backend=backend)
        jax.block_until_ready(traj)
        return int(np.max(np.asarray(traj.status)))

    return call, n_steps


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def bench_batch(scs, batch: int, repeats: int, backend: str | None = None) -> dict:
    call, n_steps = _batch_call(scs, batch, backend)
    first, bad = _timed(call)
    times = [_timed(call)[0] for _ in range(repeats)]
    med = median(times)
    return {"batch": batch, "backend": backend or "auto", "steps": n_steps,
            "first_call_s": first,
            "compile_s": first - med, "median_s": med, "times_s": times,
            "runs_per_s": batch / med, "us_per_step": 1e6 * med / (batch * n_steps),
            "worst_step_status": bad, "peak_rss_mib_after": _peak_rss_mib()}


def _peak_rss_mib() -> float:
    """This process's peak resident memory so far (batches run in increasing size, so
    the value after batch B is the peak of the largest batch so far), MiB."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _worker_chunk(batch: int, distinct: int, cache_dir: str | None) -> dict:
    """Run in a Dask worker: build, one batched call (timed), return the timings."""
    if cache_dir:
        from flexcontact import compilation_cache

        compilation_cache.enable(cache_dir)
    scs, _ = _members(distinct)
    call, _ = _batch_call(scs, batch)
    t, bad = _timed(call)
    return {"s": t, "pid": os.getpid(), "bad": bad}


def bench_dask(batch: int, distinct: int, repeats: int, cache_dir: str | None) -> dict:
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as lc, Client(lc) as client:
        workers = list(client.scheduler_info()["workers"])
        # warm-up: one chunk per worker (compiles the program in each process)
        t0 = time.perf_counter()
        warm = client.gather([client.submit(_worker_chunk, batch, distinct, cache_dir,
                                            pure=False, workers=[w]) for w in workers])
        warm_s = time.perf_counter() - t0
        walls = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            client.gather([client.submit(_worker_chunk, batch, distinct, cache_dir, pure=False,
                                         workers=[w]) for w in workers])
            walls.append(time.perf_counter() - t0)
    return {"workers": 2, "runs": 2 * batch, "warmup_s": warm_s,
            "warmup_pids": [w["pid"] for w in warm], "wall_s": walls,
            "median_wall_s": median(walls), "runs_per_s": 2 * batch / median(walls),
            "note": "wall time includes building the distinct scenarios in each worker"}


def bench_single(scs, batch: int, distinct: int, repeats: int) -> dict:
    call, _ = _batch_call(scs, batch)
    call()  # compiled already by bench_batch for this batch size, or here
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _chunk in range(2):
            _members(distinct)  # the same builds as a Dask chunk does
            call()
        walls.append(time.perf_counter() - t0)
    return {"workers": 0, "runs": 2 * batch, "wall_s": walls, "median_wall_s": median(walls),
            "runs_per_s": 2 * batch / median(walls)}


_CACHE_PROBE = """
import json, sys, time
import jax
jax.config.update("jax_compilation_cache_dir", sys.argv[1])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
import flexcontact as fc
sc = fc.scenarios.load("paper-8.1", rounds=1)
t0 = time.perf_counter(); fc.simulate(sc, progress=False); first = time.perf_counter() - t0
t0 = time.perf_counter(); fc.simulate(sc, progress=False); second = time.perf_counter() - t0
print(json.dumps({"first_s": first, "second_s": second}))
"""


def bench_compile_cache() -> dict:
    """Compile time of paper-8.1 (batch 1) in a fresh process with an empty persistent
    cache (cold), then in a second fresh process that finds the first one's entries."""
    import json
    import subprocess
    import tempfile

    out = {}
    with tempfile.TemporaryDirectory() as cache:
        for name in ("cold", "cached"):
            proc = subprocess.run([sys.executable, "-c", _CACHE_PROBE, cache], check=True,
                                  capture_output=True, text=True)
            r = json.loads(proc.stdout.strip().splitlines()[-1])
            out[f"compile_{name}_s"] = r["first_s"] - r["second_s"]
    return out


DEVICE_SAVE_EVERY = 1000


def bench_device(runs_list, chunk: int, seconds: float, distinct: int) -> dict:
    """The accelerator study (``--device``): for each N of ``runs_list``, N closed-loop
    runs of ``seconds`` in calls of ``chunk`` members on JAX's default device."""
    import jax
    import numpy as np

    import flexcontact as fc

    dev = jax.devices()[0]
    period = 10.0  # paper-8.1's round
    rounds = max(1, int(np.ceil(seconds / period)))
    scs = [fc.scenarios.load("paper-8.1", rounds=rounds, K=float(k))
           for k in np.linspace(500.0, 3000.0, distinct)]
    h = float(scs[0].stepper.h)
    n_steps = int(round(seconds / h))
    save_every = math.gcd(n_steps, DEVICE_SAVE_EVERY)  # a divisor of n_steps

    # one chunk's members, stacked once: every call of a study runs the same chunk
    call, _ = _batch_call(scs, chunk, "xla", n_steps=n_steps, save_every=save_every)

    out = {"device": str(dev), "platform": dev.platform,
           "device_kind": getattr(dev, "device_kind", ""), "seconds": seconds,
           "steps": n_steps, "chunk": chunk, "save_every": save_every,
           "distinct_members": distinct, "studies": []}
    first_s, _ = _timed(call)  # compiles
    out["first_chunk_s"] = first_s
    for n_runs in runs_list:
        calls = n_runs // chunk  # n_runs is a multiple of chunk (checked)
        t0 = time.perf_counter()
        worst = max(call() for _ in range(calls))
        wall = time.perf_counter() - t0
        study = {"runs": n_runs, "calls": calls, "wall_s": wall,
                 "runs_per_s": n_runs / wall, "us_per_run_step": 1e6 * wall / (n_runs * n_steps),
                 "worst_step_status": worst}
        out["studies"].append(study)
        print(f"{n_runs:>7} runs of {seconds:g} s on {dev.platform} ({calls} calls of "
              f"{chunk}): {wall:8.1f} s  {study['runs_per_s']:9.1f} runs/s  "
              f"{study['us_per_run_step']:.4f} us per run-step", flush=True)
    return out


def _device_main(args) -> None:
    import jax

    platform = jax.default_backend()
    if platform == "cpu" and not args.allow_cpu:
        raise SystemExit("--device: JAX's default device is the CPU (no accelerator found: "
                         f"jax.devices() = {jax.devices()}); run it where a GPU is, or add "
                         "--allow-cpu for a small dry run of the script")
    bad = [n for n in args.device_runs if n <= 0 or n % max(args.device_chunk, 1)]
    if bad or args.device_chunk <= 0 or args.seconds <= 0:
        raise SystemExit(f"--device-runs must be multiples of --device-chunk (one compiled "
                         f"program for every call) and --seconds > 0; got --device-runs "
                         f"{args.device_runs}, --device-chunk {args.device_chunk}, --seconds "
                         f"{args.seconds}")
    import flexcontact  # noqa: F401  (float64)

    res = {"machine": environment(), "scenario": "paper-8.1",
           **bench_device(args.device_runs, args.device_chunk, args.seconds, args.distinct)}
    out = args.out if args.out != _DEFAULT_OUT else "benchmarks/results/sweep_device.json"
    write_json_atomic(out, res)
    print(f"first chunk (compile and run): {res['first_chunk_s']:.1f} s; wrote {out}")


_DEFAULT_OUT = "benchmarks/results/sweep_throughput.json"


def _label(r: dict) -> str:
    return r["backend"] if r.get("lanes") is None else f"c lanes={r['lanes']}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 64, 256])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--backends", nargs="+", default=["xla", "c"], choices=["xla", "c"],
                    help="backends of the batched runs (Dask workers use the default)")
    ap.add_argument("--lanes", type=int, nargs="+", default=[4], choices=[0, 2, 4, 8],
                    help="members per vector statement of the C batches, each measured "
                         "(FLEXCONTACT_C_LANES; 0: one member at a time)")
    ap.add_argument("--distinct", type=int, default=4,
                    help="distinct scenarios built per batch (tiled to the batch size)")
    ap.add_argument("--dask-batch", type=int, default=64, help="runs per Dask chunk")
    ap.add_argument("--no-dask", action="store_true")
    ap.add_argument("--jax-cache", default=None,
                    help="persistent compilation cache for the Dask workers (default: none)")
    ap.add_argument("--no-cache-probe", action="store_true",
                    help="skip the cold / persistent-cache compile measurement")
    ap.add_argument("--out", default=_DEFAULT_OUT,
                    help="JSON results (--device: default benchmarks/results/sweep_device.json)")
    ap.add_argument("--device", action="store_true",
                    help="the accelerator study instead (see above)")
    ap.add_argument("--device-runs", type=int, nargs="+", default=[10_000, 100_000])
    ap.add_argument("--device-chunk", type=int, default=10_000,
                    help="members per batched call on the device")
    ap.add_argument("--seconds", type=float, default=30.0, help="simulated time per run")
    ap.add_argument("--allow-cpu", action="store_true",
                    help="--device without an accelerator (a dry run of the script)")
    args = ap.parse_args()
    if args.device:
        _device_main(args)
        return

    import flexcontact  # noqa: F401  (float64)

    scs, build_s = _members(args.distinct)
    res = {"machine": environment(), "scenario": "paper-8.1", "rounds": ROUNDS,
           "save_every": SAVE_EVERY, "distinct_members": args.distinct,
           "scenario_build_s": build_s, "repeats": args.repeats, "batch": []}
    for b in args.batches:
        for backend, width in [(bk, w) for bk in args.backends  # side by side, in one sitting
                               for w in (args.lanes if bk == "c" else [None])]:
            if width is not None:  # read by each C batch call
                os.environ["FLEXCONTACT_C_LANES"] = str(width)
            r = bench_batch(scs, b, args.repeats, backend)
            r["lanes"] = width
            res["batch"].append(r)
            print(f"B={b:5d} {_label(r):>9}: {r['runs_per_s']:8.2f} runs/s  "
                  f"{r['us_per_step']:8.3f} us per run-step  compile {r['compile_s']:6.1f} s  "
                  f"(median {r['median_s']:.3f} s)", flush=True)
    if not args.no_dask:
        res["single"] = bench_single(scs, args.dask_batch, args.distinct, args.repeats)
        res["dask"] = bench_dask(args.dask_batch, args.distinct, args.repeats, args.jax_cache)
        res["dask_speedup"] = res["single"]["median_wall_s"] / res["dask"]["median_wall_s"]
    if not args.no_cache_probe:
        res["compile_cache"] = bench_compile_cache()
    write_json_atomic(args.out, res)

    print(f"\npaper-8.1 closed loop, rounds={ROUNDS} ({res['batch'][0]['steps']} steps), "
          f"save_every={SAVE_EVERY}, {res['machine']['nproc']} CPUs, "
          f"medians of {args.repeats}")
    print(f"scenario build: {build_s:.2f} s per run (not in the batch numbers)")
    print(f"{'batch':>6} {'backend':>9} {'runs/s':>9} {'us/step':>9} {'compile s':>10} "
          f"{'call s':>8} {'peak MiB':>9}")
    for r in res["batch"]:
        print(f"{r['batch']:>6} {_label(r):>9} {r['runs_per_s']:>9.2f} {r['us_per_step']:>9.3f} "
              f"{r['compile_s']:>10.1f} {r['median_s']:>8.3f} {r['peak_rss_mib_after']:>9.0f}")
    if not args.no_dask:
        s, d = res["single"], res["dask"]
        print(f"\n{s['runs']} runs as 2 chunks of {args.dask_batch} (builds included):")
        print(f"  single process : {s['median_wall_s']:7.2f} s  {s['runs_per_s']:6.2f} runs/s")
        print(f"  Dask, 2 workers: {d['median_wall_s']:7.2f} s  {d['runs_per_s']:6.2f} runs/s "
              f"(speed-up {res['dask_speedup']:.2f}; warm-up {d['warmup_s']:.1f} s)")
    if not args.no_cache_probe:
        c = res["compile_cache"]
        print(f"\ncompile, batch 1, fresh process: cold {c['compile_cold_s']:.1f} s, with the "
              f"persistent cache {c['compile_cached_s']:.1f} s")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
