"""Cost of a Moreau–Jean step: one trajectory and vmap-batched trajectories.

The system is the uncontrolled 2-link flexible-joint arm with both constraints
(scenario ``flexible-arm-corner``: y >= 0 and x <= 0.7), h = 1e-3.

Cases (each in a fresh subprocess, so that compile caches and the peak resident
memory of one case do not leak into the next):

* ``single``: ``fc.simulate`` of one trajectory (progress bar off). The first
  call compiles and runs; the steady-state cost is the median of ``--repeats``
  further calls; compile time = first call - steady-state median.
* ``batch-B``: ``fc.integrate.simulate_batch`` over B parameter sets (K in
  [500, 5000], e in [0, 0.9], X0 perturbed by up to 0.02 rad; fixed seed),
  saving only the final state. Cost per simulation-step = wall time / (B * steps).

Usage::

    python benchmarks/step_cost.py                 # 60,000 steps; batches 256 and 1024
    python benchmarks/step_cost.py --quick         # 6,000 steps; batches 64 and 256
    python benchmarks/step_cost.py --out results.json --repeats 5
    python benchmarks/step_cost.py --pieces        # the pieces of a Newton iteration

Writes JSON (default ``benchmarks/results/step_cost.json``) atomically.
"""

from __future__ import annotations

import os

# The optimised C object (CFLAGS) for every run measured here, whatever the cache holds:
# a single run under flexcontact.integrate._cbackend.QUICK_STEPS would otherwise be
# built at QUICK_CFLAGS when no optimised object exists yet.
os.environ.setdefault("FLEXCONTACT_CFLAGS", "-O2 -march=native")

import argparse
import json
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
if HERE not in sys.path:
    sys.path.insert(0, HERE)

from _common import environment, maxrss_mib, median, timed, write_json_atomic  # noqa: E402

SCENARIO = "flexible-arm-corner"
DEFAULT_OUT = os.path.join(HERE, "results", "step_cost.json")
GOAL_SINGLE_US = 5.0
GOAL_BATCH_US = 0.5


# --------------------------------------------------------------------------- workers


def _single(steps: int, repeats: int) -> dict:
    import numpy as np

    import flexcontact as fc

    sc = fc.scenarios.load(SCENARIO, t_final=steps * 1e-3)
    rss_setup = maxrss_mib()

    def run():
        return fc.simulate(sc, progress=False)

    first, traj = timed(run)
    runs = []
    for _ in range(repeats):
        dt, traj = timed(run)
        runs.append(dt)
    steady = median(runs)
    it = np.asarray(traj.newton_iterations[1:])
    active = np.asarray(traj.active[1:])
    return {
        "steps": steps,
        "batch": 1,
        "first_call_s": first,
        "run_s": runs,
        "median_s": steady,
        "us_per_step": steady / steps * 1e6,
        "compile_s": first - steady,
        "maxrss_mib": maxrss_mib(),
        "maxrss_after_setup_mib": rss_setup,
        "newton_iterations_mean": float(it.mean()),
        "newton_iterations_max": int(it.max()),
        "steps_with_active_constraint": float(np.mean(np.any(active, axis=1))),
        "status_max": int(np.max(traj.status)),
        "final_q": np.asarray(traj.q[-1]).tolist(),
    }


def _batch_inputs(batch: int, seed: int = 0):
    import jax
    import jax.numpy as jnp
    import numpy as np

    import flexcontact as fc
    from flexcontact.integrate import stack_trees

    rng = np.random.default_rng(seed)
    base = np.asarray(fc.scenarios.spec(SCENARIO).defaults["X0"], dtype=float)
    scenarios = []
    for _ in range(batch):
        x0 = base + rng.uniform(-0.02, 0.02, size=2)
        scenarios.append(fc.scenarios.load(
            SCENARIO, K=float(rng.uniform(500.0, 5000.0)), e=float(rng.uniform(0.0, 0.9)),
            X0=[float(x0[0]), float(x0[1])]))
    systems = stack_trees([s.system for s in scenarios])
    q0 = jnp.stack([s.q0 for s in scenarios])
    v0 = jnp.stack([s.v0 for s in scenarios])
    gaps = jax.jit(jax.vmap(lambda s, q: s.gap(q)))(systems, q0)
    if not bool(jnp.all(gaps >= 0.0)):
        raise SystemExit("a perturbed initial state violates a constraint")
    return systems, q0, v0, scenarios[0].stepper


def _batch(batch: int, steps: int, repeats: int) -> dict:
    import jax
    import numpy as np

    from flexcontact.integrate import simulate_batch

    systems, q0, v0, stepper = _batch_inputs(batch)
    rss_setup = maxrss_mib()

    def run():
        out = simulate_batch(systems, q0, v0, stepper=stepper, n_steps=steps, save_every=steps)
        return jax.block_until_ready(out)

    first, out = timed(run)
    runs = []
    for _ in range(repeats):
        dt, out = timed(run)
        runs.append(dt)
    steady = median(runs)
    status = np.asarray(out.status)
    return {
        "steps": steps,
        "batch": batch,
        "first_call_s": first,
        "run_s": runs,
        "median_s": steady,
        "us_per_step": steady / steps * 1e6,
        "us_per_sim_step": steady / (batch * steps) * 1e6,
        "compile_s": first - steady,
        "maxrss_mib": maxrss_mib(),
        "maxrss_after_setup_mib": rss_setup,
        "newton_iterations_max": int(np.max(out.newton_iterations)),
        "status_max": int(status.max()),
        "n_failed": int(np.sum(status.reshape(batch, -1).max(axis=1) != 0)),
    }


def _pieces(repeats: int) -> dict:
    """Cost of the pieces of one Newton iteration, array code vs the alternatives.

    Each piece runs 20,000 times in a jitted ``fori_loop`` whose carry depends on its
    output (so nothing is hoisted); per-evaluation microseconds, min and median.
    """
    import time

    import equinox as eqx
    import jax
    import jax.numpy as jnp
    import numpy as np

    import flexcontact as fc
    from flexcontact._linalg import unrolled_solve
    from flexcontact.integrate._stepper import _scalarized, _step, moreau_jean_step
    from flexcontact.lcp._enumeration import _supports
    from flexcontact.lcp._principal import principal_solve, principal_solves_unrolled

    sc = fc.scenarios.load(SCENARIO)
    system, stepper = sc.system, sc.stepper
    model = system.model
    q0 = sc.q0
    v0 = sc.v0 + jnp.array([0.3, -0.2, 0.1, 0.05])
    h, th = stepper.h, stepper.theta
    n = q0.shape[0]

    def residual(v1):
        q1 = q0 + h * ((1 - th) * v0 + th * v1)
        mass = model.mass_matrix(q0 + th * (q1 - q0))
        return mass @ (v1 - v0) - h * th * model.free_force(q1, v1)

    def jac_linearize(v):
        r, tangent = jax.linearize(residual, v)
        return r, jnp.stack([tangent(e) for e in jnp.eye(n)], axis=1)

    w = jax.jacfwd(residual)(v0)
    rhs = jnp.stack([jnp.ones(n), jnp.arange(n) * 0.1, jnp.cos(jnp.arange(n))], axis=1)
    a2 = jnp.array([[2.0, 0.5], [0.5, 1.0]])
    sup = _supports(2)

    def lapack(v):
        lu = jax.scipy.linalg.lu_factor(w + v[0] * 1e-9)
        return jax.scipy.linalg.lu_solve(lu, rhs[:, 0]), jax.scipy.linalg.lu_solve(lu, rhs[:, 1:])

    pieces = {
        "residual R (array code)": residual,
        "R + jacfwd W (array code; original)": lambda v: (residual(v), jax.jacfwd(residual)(v)),
        "R + W, one linearize, 4 tangents (array code)": jac_linearize,
        "R + jacfwd W, scalarized": lambda v: _scalarized(
            lambda x: (residual(x), jax.jacfwd(residual)(x)), v),
        "R + W, linearize, scalarized": lambda v: _scalarized(jac_linearize, v),
        "W solve, LAPACK lu_factor + 2 lu_solve (original)": lapack,
        "W solve, unrolled elimination": lambda v: unrolled_solve(w + v[0] * 1e-9, rhs),
        "LCP m=2: 4 principal solves, vmapped LAPACK (original)": lambda v: jax.vmap(
            principal_solve, in_axes=(None, None, 0))(a2, v[:2] - 1.0, jnp.asarray(sup)),
        "LCP m=2: 4 principal solves, unrolled": lambda v: principal_solves_unrolled(
            a2, v[:2] - 1.0, sup),
        "LCP m=2: fc.lcp.solve enumeration (now)": lambda v: fc.lcp.solve(
            a2, v[:2] - 1.0, method="enumeration").z,
    }
    n_eval = 20_000
    out = {}
    for name, fn in pieces.items():
        @jax.jit
        def loop(v, fn=fn):
            def body(i, v):
                y = jax.tree_util.tree_leaves(fn(v))
                return v + 1e-30 * sum(jnp.sum(x) for x in y)
            return jax.lax.fori_loop(0, n_eval, body, v)

        jax.block_until_ready(loop(v0))
        ts = []
        for _ in range(max(repeats, 3)):
            t = time.perf_counter()
            jax.block_until_ready(loop(v0))
            ts.append((time.perf_counter() - t) / n_eval * 1e6)
        out[name] = {"min_us": float(np.min(ts)), "median_us": float(np.median(ts))}

    # Whole steps in a scan (no simulate() bookkeeping): array code vs scalarized.
    n_steps = 3000
    steps = {
        "step, array code (unrolled solves, linearize)": lambda s, st, q, v: _step(
            s, st, q, v, jnp.zeros(2), staged=False),
        "step, scalarized (default)": lambda s, st, q, v: moreau_jean_step(
            s, st, q, v, jnp.zeros(2)),
    }
    for name, step in steps.items():
        @eqx.filter_jit
        def run(s, st, q, v, step=step):
            def one(c, _):
                r = step(s, st, *c)
                return (r.q, r.v), None
            return jax.lax.scan(one, (q, v), None, length=n_steps)[0]

        jax.block_until_ready(run(system, stepper, q0, sc.v0))
        ts = []
        for _ in range(max(repeats, 3)):
            t = time.perf_counter()
            jax.block_until_ready(run(system, stepper, q0, sc.v0))
            ts.append((time.perf_counter() - t) / n_steps * 1e6)
        out[name] = {"min_us": float(np.min(ts)), "median_us": float(np.median(ts))}
    return {"pieces": out, "maxrss_mib": maxrss_mib()}


def _worker(spec: dict) -> None:
    if spec["case"] == "pieces":
        result = _pieces(spec["repeats"])
    elif spec["case"] == "single":
        result = _single(spec["steps"], spec["repeats"])
    else:
        result = _batch(spec["batch"], spec["steps"], spec["repeats"])
    result["case"] = spec["case"]
    print("RESULT " + json.dumps(result), flush=True)


# --------------------------------------------------------------------------- driver


def _run_case(spec: dict) -> dict:
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", json.dumps(spec)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    for line in proc.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[len("RESULT "):])
    raise RuntimeError(f"case {spec['case']} failed (exit {proc.returncode}):\n"
                       f"{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}")


def _table(results: list[dict]) -> str:
    head = (f"{'case':<12}{'steps':>8}{'batch':>7}{'us/step':>11}{'us/sim-step':>13}"
            f"{'goal x':>9}{'compile s':>11}{'peak MiB':>10}{'status':>8}")
    lines = [head, "-" * len(head)]
    for r in results:
        if r["batch"] == 1:
            per, goal = r["us_per_step"], GOAL_SINGLE_US
        else:
            per, goal = r["us_per_sim_step"], GOAL_BATCH_US
        lines.append(
            f"{r['case']:<12}{r['steps']:>8}{r['batch']:>7}{r['us_per_step']:>11.2f}"
            f"{per:>13.3f}{per / goal:>9.2f}{r['compile_s']:>11.2f}{r['maxrss_mib']:>10.0f}"
            f"{r['status_max']:>8}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help="6,000 steps and batches 64 and 256 (a smoke run)")
    ap.add_argument("--steps", type=int, default=None,
                    help="steps per trajectory (default 60,000; 6,000 with --quick)")
    ap.add_argument("--batch-steps", type=int, default=None,
                    help="steps per batched trajectory (default: --steps)")
    ap.add_argument("--batches", type=str, default=None,
                    help="comma-separated batch sizes (default 256,1024; 64,256 with --quick)")
    ap.add_argument("--repeats", type=int, default=3, help="timed calls per case (median)")
    ap.add_argument("--no-single", action="store_true", help="skip the single-trajectory case")
    ap.add_argument("--pieces", action="store_true",
                    help="only time the pieces of a Newton iteration (array vs scalarized)")
    ap.add_argument("--out", default=DEFAULT_OUT, help="JSON output path")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    if args.worker is not None:
        _worker(json.loads(args.worker))
        return 0

    if args.pieces:
        print("running pieces ...", file=sys.stderr, flush=True)
        result = _run_case({"case": "pieces", "repeats": args.repeats})
        width = max(map(len, result["pieces"]))
        print(f"{'piece':<{width}}  {'min us':>8}  {'median us':>9}")
        for name, r in result["pieces"].items():
            print(f"{name:<{width}}  {r['min_us']:>8.3f}  {r['median_us']:>9.3f}")
        out = args.out if args.out != DEFAULT_OUT else os.path.join(HERE, "results",
                                                                     "step_pieces.json")
        write_json_atomic(out, {"benchmark": "step_pieces", "scenario": SCENARIO,
                                "command": " ".join(["python", "benchmarks/step_cost.py",
                                                     *(argv or sys.argv[1:])]),
                                "environment": environment(), **result})
        print(f"wrote {out}", file=sys.stderr)
        return 0

    steps = args.steps or (6_000 if args.quick else 60_000)
    batch_steps = args.batch_steps or steps
    if args.batches is None:
        batches = [64, 256] if args.quick else [256, 1024]
    else:
        batches = [int(b) for b in args.batches.split(",") if b]
    specs = [] if args.no_single else [{"case": "single", "steps": steps,
                                        "repeats": args.repeats}]
    specs += [{"case": f"batch-{b}", "batch": b, "steps": batch_steps, "repeats": args.repeats}
              for b in batches]

    results = []
    for spec in specs:
        print(f"running {spec['case']} ...", file=sys.stderr, flush=True)
        results.append(_run_case(spec))
    print(_table(results))
    data = {
        "benchmark": "step_cost",
        "scenario": SCENARIO,
        "h": 1e-3,
        "command": " ".join(["python", "benchmarks/step_cost.py", *(argv or sys.argv[1:])]),
        "repeats": args.repeats,
        "goals_us": {"single_per_step": GOAL_SINGLE_US, "batched_per_sim_step": GOAL_BATCH_US},
        "environment": environment(),
        "results": results,
    }
    write_json_atomic(args.out, data)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
