"""Closed-loop cost of paper-8.1: microseconds per step after compilation, compile time apart.

    python benchmarks/closed_loop.py            # 3 rounds (30 s, 30,000 steps), 3 repeats
    python benchmarks/closed_loop.py --quick    # 1 round

Also times the same system without the controller (the time-stepper alone), so the
difference is the controller's share, and counts the operations of one controller call.
"""

from __future__ import annotations

import os

# The optimised C object (CFLAGS) for every run measured here, whatever the cache holds:
# a single run under flexcontact.integrate._cbackend.QUICK_STEPS would otherwise be
# built at QUICK_CFLAGS when no optimised object exists yet.
os.environ.setdefault("FLEXCONTACT_CFLAGS", "-O2 -march=native")

import argparse
import platform
import statistics
import time

import jax
import jax.numpy as jnp

import flexcontact as fc
from flexcontact.integrate import ContactInfo, ZeroInput
from flexcontact.io import write_json


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--backends", nargs="+", default=["xla", "c"], choices=["xla", "c"])
    ap.add_argument("--out", default="benchmarks/results/closed_loop.json")
    args = ap.parse_args()
    rounds = 1 if args.quick else 3
    sc = fc.scenarios.load("paper-8.1", rounds=rounds)
    n_steps = int(round(sc.t_final / float(sc.stepper.h)))

    ctrl = sc.controller
    cs = ctrl.init(0.0, sc.q0, sc.v0, sc.system)
    ci = ContactInfo(jnp.zeros(2), jnp.zeros(2), jnp.zeros(2, bool), sc.system.gap(sc.q0))
    n_ops = len(jax.make_jaxpr(lambda t, q, v: ctrl(t, q, v, cs, ci))(0.1, sc.q0, sc.v0)
                .jaxpr.eqns)
    res = {
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                    "jax": jax.__version__, "device": str(jax.devices()[0])},
        "scenario": "paper-8.1", "rounds": rounds, "steps": n_steps,
        "controller_jaxpr_equations": n_ops,
        "reference_cpp_us_per_step": 34.0,
    }
    # Both backends in one sitting, the closed loop and the stepper alone.
    for backend in args.backends:
        def run_closed(b=backend):
            return fc.simulate(sc, progress=False, backend=b)

        def run_open(b=backend):
            return fc.simulate(sc, controller=ZeroInput(), progress=False, backend=b)

        first_closed, traj = timed(run_closed)
        closed = [timed(run_closed)[0] for _ in range(args.repeats)]
        first_open, _ = timed(run_open)
        open_ = [timed(run_open)[0] for _ in range(args.repeats)]
        med_c, med_o = statistics.median(closed), statistics.median(open_)
        res[backend] = {
            "backend_used": traj.meta.get("backend"),
            "status": "ok" if traj.first_failure() is None else traj.failure_message(),
            "closed_loop_us_per_step": 1e6 * med_c / n_steps,
            "closed_loop_runs_s": closed,
            "closed_loop_first_call_s": first_closed,
            "stepper_only_us_per_step": 1e6 * med_o / n_steps,
            "stepper_only_first_call_s": first_open,
            "controller_us_per_step": 1e6 * (med_c - med_o) / n_steps,
            "speedup_over_reference_cpp": 34.0 / (1e6 * med_c / n_steps),
        }
    write_json(args.out, res)
    print(f"{'':>28}" + "".join(f"{b:>14}" for b in args.backends))
    for key in ("backend_used", "status", "closed_loop_us_per_step", "closed_loop_first_call_s",
                "stepper_only_us_per_step", "controller_us_per_step",
                "speedup_over_reference_cpp"):
        vals = [res[b][key] for b in args.backends]
        print(f"{key:>28}" + "".join(f"{v:14.3f}" if isinstance(v, float) else f"{str(v):>14}"
                                     for v in vals))
    if "xla" in args.backends and "c" in args.backends:
        ratio = res["xla"]["closed_loop_us_per_step"] / res["c"]["closed_loop_us_per_step"]
        print(f"{'closed loop, xla / c':>28}{ratio:14.3f}")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
