"""Closed-loop cost of paper-8.1: microseconds per step after compilation, compile time apart.

    python benchmarks/closed_loop.py            # 3 rounds (30 s, 30,000 steps), 3 repeats
    python benchmarks/closed_loop.py --quick    # 1 round

Also times the same system without the controller (the time-stepper alone), so the
difference is the controller's share, and counts the operations of one controller call.
"""

from __future__ import annotations

import argparse
import os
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
    ap.add_argument("--out", default="benchmarks/results/closed_loop.json")
    args = ap.parse_args()
    rounds = 1 if args.quick else 3
    sc = fc.scenarios.load("paper-8.1", rounds=rounds)
    n_steps = int(round(sc.t_final / float(sc.stepper.h)))

    def run_closed():
        return fc.simulate(sc, progress=False)

    def run_open():
        return fc.simulate(sc, controller=ZeroInput(), progress=False)

    first_closed, traj = timed(run_closed)
    closed = [timed(run_closed)[0] for _ in range(args.repeats)]
    first_open, _ = timed(run_open)
    open_ = [timed(run_open)[0] for _ in range(args.repeats)]
    ctrl = sc.controller
    cs = ctrl.init(0.0, sc.q0, sc.v0, sc.system)
    ci = ContactInfo(jnp.zeros(2), jnp.zeros(2), jnp.zeros(2, bool), sc.system.gap(sc.q0))
    n_ops = len(jax.make_jaxpr(lambda t, q, v: ctrl(t, q, v, cs, ci))(0.1, sc.q0, sc.v0)
                .jaxpr.eqns)
    med_c, med_o = statistics.median(closed), statistics.median(open_)
    res = {
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                    "jax": jax.__version__, "device": str(jax.devices()[0])},
        "scenario": "paper-8.1", "rounds": rounds, "steps": n_steps,
        "status": "ok" if traj.first_failure() is None else traj.failure_message(),
        "closed_loop_us_per_step": 1e6 * med_c / n_steps,
        "closed_loop_runs_s": closed,
        "closed_loop_compile_s": first_closed - med_c,
        "stepper_only_us_per_step": 1e6 * med_o / n_steps,
        "stepper_only_compile_s": first_open - med_o,
        "controller_us_per_step": 1e6 * (med_c - med_o) / n_steps,
        "controller_jaxpr_equations": n_ops,
        "reference_cpp_us_per_step": 33.0,
        "goal_us_per_step": 10.0,
    }
    res["ratio_to_goal"] = res["closed_loop_us_per_step"] / res["goal_us_per_step"]
    write_json(args.out, res)
    for key in ("steps", "status", "closed_loop_us_per_step", "closed_loop_compile_s",
                "stepper_only_us_per_step", "controller_us_per_step",
                "controller_jaxpr_equations", "ratio_to_goal"):
        val = res[key]
        print(f"{key:>28}: {val:.3f}" if isinstance(val, float) else f"{key:>28}: {val}")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
