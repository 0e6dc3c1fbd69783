"""Per-run metrics from the batched ``Trajectory`` of one ``simulate_batch`` call.

Each batch member (``traj[b]``, a single-run ``Trajectory`` with its own run context)
is measured with the library's own analysis functions (``basic_summary``,
``transitions``, ``rounds``), i.e. the quantities of ``closed_loop_summary``,
flattened into one table row. (``flexcontact.run_scenario`` writes the full summary
of one run, Proposition 2 and the constrained phases included; a sweep keeps the
quantities above, which cost a fraction of a run's simulation per member.)
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..analysis import basic_summary, rounds, transitions


def _tip(system, q):
    arm = system.model.rigid
    return jax.vmap(arm.end_effector)(q[:, :arm.ndof])


_tip_batch = eqx.filter_jit(eqx.filter_vmap(_tip))


def is_closed_loop(sc) -> bool:
    """Whether the scenario runs the switching controller (its run context has a task)."""
    return sc.meta()["task"] is not None


def _float(x) -> float:
    return float("nan") if x is None else float(x)


def batch_rows(scs, systems, traj) -> list[dict]:
    """One metrics dict for each of the first ``len(scs)`` members of the batched
    trajectory ``traj`` (``scs[b]`` built member ``b`` of the batched system ``systems``;
    members beyond are padding)."""
    closed = is_closed_loop(scs[0])
    tips = np.asarray(_tip_batch(systems, jnp.asarray(traj.q))) if closed else None
    return [_row(traj[b], sc, tips[b] if closed else None, rounds, transitions,
                 basic_summary) for b, sc in enumerate(scs)]


def _row(traj, sc, tip, rounds_fn, transitions_fn, basic_fn) -> dict:
    basic = basic_fn(traj)
    status = "ok" if basic["status"] == "ok" else "failed"
    row = {
        "status": status,
        "message": "" if status == "ok" else basic["status"],
        "steps": int(basic["steps"]),
        "t_end": float(basic["t_final"]),
        "max_penetration": float(basic["max_penetration"]),
        "n_impacts": int(basic["n_impacts"]),
        "kinetic_energy_final": _float(basic["kinetic_energy_final"]),
        "newton_iterations_max": int(basic["newton_iterations"]["max"]),
    }
    if tip is None:
        return row
    period = sc.period
    trs = transitions_fn(traj, period)
    rds = rounds_fn(traj, tip, period or float(traj.t[-1]) + 1e-9)
    u = np.asarray(traj.u)
    err = np.linalg.norm(tip - np.asarray(traj.records["p_d"]), axis=1)
    h_all = [tr["H"] for tr in trs]
    row.update({
        "n_transitions": len(trs),
        # as closed_loop_summary: V(tau_0) of the transitions that start from free motion
        "V_tau0": [tr["V_tau0"] for tr in trs if tr["from_free"]],
        "H": float(max(h_all)) if h_all else 0.0,
        "transition_duration_max": float(max((_float(tr["duration"]) for tr in trs),
                                             default=math.nan)),
        "rms_tracking_error": float(np.sqrt(np.mean(err**2))),
        "max_torque": float(np.max(np.abs(u))) if u.size else 0.0,
        "tr_round": [tr["round"] for tr in trs],
        "tr_constraint": [tr["constraints"][0] if tr["constraints"] else 0 for tr in trs],
        "tr_tau0": [tr["tau0"] for tr in trs],
        "tr_V_tau0": [tr["V_tau0"] for tr in trs],
        "tr_first_impact": [_float(tr["first_impact"]) for tr in trs],
        "tr_duration": [_float(tr["duration"]) for tr in trs],
        "tr_stabilization": [_float(tr["stabilization"]) for tr in trs],
        "tr_impacts": [tr["impacts"] for tr in trs],
        "tr_H": [tr["H"] for tr in trs],
        "tr_first_jump": [_float(tr["first_jump"]) for tr in trs],
        "tr_completed": [bool(tr["completed"]) for tr in trs],
        "round_rms_tracking_error": [r["rms_tracking_error"] for r in rds],
        "round_max_torque": [float(max(r["max_abs_u"])) for r in rds],
    })
    return row
