"""The report's arm read from MJCF (``from_mjcf``) against the hand-written ``paper_arm()``.

Both models are the same arm (tests/test_mjcf.py: M, G and the tip agree to 1e-15); the
MJCF one evaluates MuJoCo's general kinematic tree (3-D rotations, joint anchors) in JAX,
the PlanarArm its planar closed form. Measured, side by side:

* ``M(q)``: one jitted call (median latency, dispatch included) and a vmapped batch of
  10,000 configurations (time per evaluation);
* the size of the scalar program the simulation emits for M, G, C(q, v) v and
  C(q, v) (operations after the re-emitter's folding);
* ``simulate`` of the uncontrolled flexible arm with the floor and the wall
  (flexible-arm-corner's system), ``--steps`` steps: first call (compilation included)
  and the median of ``--repeats`` further calls;
* the closed loop of paper-8.1 (the controller's Taylor-mode time derivatives of the
  model), ``--closed-steps`` steps, the same two numbers.

Compile caches (JAX's and the C backend's) point to a fresh temporary folder, so first
calls compile. Usage::

    python benchmarks/mjcf_model.py                  # C backend (the default on a CPU)
    python benchmarks/mjcf_model.py --backends c xla
    python benchmarks/mjcf_model.py --quick

Writes JSON (default ``benchmarks/results/mjcf_model.json``) atomically.
"""

from __future__ import annotations

import os

# The optimised C object (CFLAGS) for every run measured here, whatever the cache holds:
# a single run under flexcontact.integrate._cbackend.QUICK_STEPS would otherwise be
# built at QUICK_CFLAGS when no optimised object exists yet.
os.environ.setdefault("FLEXCONTACT_CFLAGS", "-O2 -march=native")

import argparse
import dataclasses
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
if HERE not in sys.path:
    sys.path.insert(0, HERE)
_CACHE = tempfile.mkdtemp(prefix="fc-bench-mjcf-")
os.environ["FLEXCONTACT_C_CACHE"] = os.path.join(_CACHE, "c")
os.environ["FLEXCONTACT_JAX_CACHE"] = "none"

from _common import environment, median, timed, write_json_atomic  # noqa: E402

DEFAULT_OUT = os.path.join(HERE, "results", "mjcf_model.json")



def models():
    import flexcontact as fc

    g = fc.model.PAPER_ARM["gravity"]
    return {"paper_arm": fc.model.paper_arm(),
            "mjcf": fc.model.from_mjcf(fc.model.paper_arm_mjcf(g))}


def mass_matrix_cost(arm, repeats: int) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    one = jax.jit(lambda x: arm.mass_matrix(x))
    q = jnp.array([0.3, -0.7])
    one(q).block_until_ready()
    lat = []
    for _ in range(repeats):
        t, _ = timed(lambda: [one(q).block_until_ready() for _ in range(200)])
        lat.append(t / 200)
    qs = jnp.asarray(np.random.default_rng(0).uniform(-3, 3, (10_000, 2)))
    batch = jax.jit(jax.vmap(lambda x: arm.mass_matrix(x)))
    batch(qs).block_until_ready()
    bt = [timed(lambda: batch(qs).block_until_ready())[0] for _ in range(repeats)]
    return {"jit_call_us": median(lat) * 1e6, "batched_ns_per_eval": median(bt) / 1e4 * 1e9}


def scalar_ops(arm) -> dict:
    import jax
    import jax.numpy as jnp

    from flexcontact._scalarize import scalarized_call

    q, v = jnp.array([0.3, -0.7]), jnp.array([0.4, 0.9])

    def count(fn, *args):
        jaxpr = jax.make_jaxpr(lambda *a: scalarized_call(fn, *a))(*args).jaxpr
        return len(jaxpr.eqns)

    return {"M": count(arm.mass_matrix, q), "G": count(arm.gravity_force, q),
            "Cv": count(arm.coriolis_force, q, v), "C": count(arm.coriolis_matrix, q, v)}


def uncontrolled_system(arm):
    import flexcontact as fc
    from flexcontact.model import ContactSystem, FlexibleJointModel, floor, wall

    model = FlexibleJointModel(arm, [2000.0, 2000.0], [0.1, 0.1])
    if isinstance(arm, fc.model.PlanarArm):
        cons = [floor(arm), wall(arm, 0.7)]
    else:
        cons = [arm.site_half_plane("tip", [0, 1, 0], 0.0, name="floor y >= 0"),
                arm.site_half_plane("tip", [-1, 0, 0], -0.7, name="wall x <= 0.7")]
    return ContactSystem(model, cons, restitution=0.0)


def closed_loop_scenario(arm):
    import equinox as eqx

    import flexcontact as fc

    sc = fc.scenarios.load("paper-8.1", rounds=1)
    if isinstance(arm, fc.model.PlanarArm):
        return sc
    fm = sc.system.model
    system = fc.model.ContactSystem(
        fc.model.FlexibleJointModel(arm, fm.stiffness, fm.motor_inertia),
        [arm.site_half_plane("tip", [0, 1, 0], 0.0, name="floor y >= 0"),
         arm.site_half_plane("tip", [-1, 0, 0], -sc.params["wall_x"], name="wall")],
        restitution=sc.system.restitution)
    c = sc.controller
    coords = eqx.tree_at(lambda k: (k.rigid, k.constraints), c.coords,
                         (arm, tuple(system.constraints)))
    ctrl = eqx.tree_at(lambda k: (k.system, k.coords), c, (system, coords))
    return dataclasses.replace(sc, system=system, controller=ctrl)


def simulate_cost(run, repeats: int, n_steps: int) -> dict:
    first, traj = timed(run)
    assert traj.first_failure() is None, traj.failure_message()
    steady = median([timed(run)[0] for _ in range(repeats)])
    return {"first_call_s": first, "steady_s": steady, "us_per_step": steady / n_steps * 1e6,
            "backend": traj.meta.get("backend")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--closed-steps", type=int, default=10_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--backends", nargs="+", default=["c"], choices=["c", "xla"])
    ap.add_argument("--quick", action="store_true", help="5,000 / 3,000 steps")
    ap.add_argument("--out", default=DEFAULT_OUT)
    args = ap.parse_args()
    if args.quick:
        args.steps, args.closed_steps = 5_000, 3_000

    import jax.numpy as jnp

    import flexcontact as fc

    arms = models()
    res = {"environment": environment(), "steps": args.steps,
           "closed_steps": args.closed_steps, "models": {}}
    q0 = jnp.array([1.29, -1.56, 1.29, -1.56])  # flexible-arm-corner: links = motors, at rest
    for name, arm in arms.items():
        out = {"mass_matrix": mass_matrix_cost(arm, args.repeats),
               "scalar_ops": scalar_ops(arm)}
        system = uncontrolled_system(arm)
        sc = closed_loop_scenario(arm)
        for backend in args.backends:
            out[f"simulate_{backend}"] = simulate_cost(
                lambda s=system, b=backend: fc.simulate(s, q0, jnp.zeros(4),
                                                        n_steps=args.steps, progress=False,
                                                        backend=b),
                args.repeats, args.steps)
            out[f"closed_loop_{backend}"] = simulate_cost(
                lambda s=sc, b=backend: fc.simulate(s, n_steps=args.closed_steps,
                                                    progress=False, backend=b),
                args.repeats, args.closed_steps)
        res["models"][name] = out
        print(f"{name}: done", flush=True)

    rows = [("M(q), one jitted call, us", ("mass_matrix", "jit_call_us")),
            ("M(q), vmapped batch, ns per q", ("mass_matrix", "batched_ns_per_eval"))]
    rows += [(f"scalar ops of {k}", ("scalar_ops", k)) for k in ("M", "G", "Cv", "C")]
    for b in args.backends:
        rows += [(f"simulate ({b}, {args.steps} steps): first call, s", (f"simulate_{b}",
                                                                      "first_call_s")),
                 (f"simulate ({b}): us per step", (f"simulate_{b}", "us_per_step")),
                 (f"paper-8.1 ({b}, {args.closed_steps} steps): first call, s",
                  (f"closed_loop_{b}", "first_call_s")),
                 (f"paper-8.1 ({b}): us per step", (f"closed_loop_{b}", "us_per_step"))]
    m = res["models"]
    print(f"\n{'':52s} {'paper_arm':>12s} {'from_mjcf':>12s} {'ratio':>7s}")
    for label, (a, b) in rows:
        x, y = m["paper_arm"][a][b], m["mjcf"][a][b]
        print(f"{label:52s} {x:12.4g} {y:12.4g} {y / x:7.2f}")
    write_json_atomic(args.out, res)
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
