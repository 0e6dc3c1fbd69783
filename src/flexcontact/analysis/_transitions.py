"""Metrics of a closed-loop run: transitions I_k, V(tau_0^k), jumps of V, rounds."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .._checks import ConfigError
from .._warm import warm_jit
from ..control import MODE
from ._basic import IMPACT_SPEED, basic_summary, impact_events, run_period, transition_end
from ._phases import constrained_phases
from ._results import Round, Transition
from ._stability import weak_stability
from ._tracking import phase_tracking, recorded_tip, tracking_lines

_PRE, _POST, _CONSTRAINED = MODE.PRE, MODE.POST, MODE.CONSTRAINED


def _tips(arm, x):
    return jax.vmap(arm.end_effector)(x)


_tips_jit = warm_jit(_tips)


def end_effector_path(traj, arm) -> np.ndarray:
    """Tip positions (x, y) of the arm along a run (a ``Trajectory``, or its positions q
    as an ``(N+1, ndof)`` array), ``(N+1, 2)``.

    One compiled program per arm structure and number of points, reused by every call in
    the process (the summary and each figure of a run ask for the same path)."""
    q = np.asarray(getattr(traj, "q", traj))
    return np.asarray(_tips_jit(arm, jnp.asarray(q[:, :arm.ndof])))


def transitions(traj, period: float | None = None) -> list[Transition]:
    """One entry per transition phase I_k = [tau_0, t_f], in order (see ``closed_loop_summary``).

    Read from the records ``mode`` (0 free, 1 before the first impact, 2 after it, ...) and
    ``B`` / ``B_target`` (the task set, the set being reached): ``constraints`` are the
    constraints the transition adds (1-based
    indices of the system's constraints), ``from_free`` whether it starts from free motion.
    ``period`` (s) numbers the rounds; None: the run context's period (``run_period``).
    """
    period = run_period(traj, period)
    rec = traj.records
    mode = np.asarray(rec["mode"])
    b = np.asarray(rec["B"], dtype=bool)
    t = np.asarray(traj.t)
    v = np.asarray(rec["V"])
    events = impact_events(traj)
    out = []
    prev = np.r_[-1, mode[:-1]]
    # A transition starts where the mode enters PRE, or POST directly from outside a
    # transition, or where the controller's transition counter rises (with save_every > 1
    # a short PRE or POST phase can fall between saved points).
    prev_in = (prev == _PRE) | (prev == _POST)
    counter = np.asarray(rec["transitions"]) if "transitions" in rec else np.zeros(len(mode))
    rises = np.r_[False, np.diff(counter) > 0]
    # A POST phase right after a constrained one continues the transition before it
    # (resumed when the contact opened: certified design).
    resumed = (mode == _POST) & (prev == _CONSTRAINED)
    starts = np.nonzero((((mode == _PRE) & (prev != _PRE)) | ((mode == _POST) & ~prev_in)
                         | rises) & ~resumed)[0]
    for k0 in starts:
        pre_left = np.nonzero(mode[k0:] != _PRE)[0]
        k_next = k0 + int(pre_left[0]) if pre_left.size else None
        k_imp = k_next if (k_next is not None and mode[k_next] == _POST) else None
        k_end = None
        if k_imp is not None:
            k_end = transition_end(mode, k_imp)
        elif k_next is not None and mode[k_next] >= _CONSTRAINED:
            # PRE, then constrained at the next saved point: the impacts and t_f fell
            # between two saved points; the transition ended there.
            k_end = k_next
            hits = [ev for ev in events if float(t[k0]) <= ev.t <= float(t[k_next])]
            k_imp = int(np.searchsorted(t, hits[0].t)) if hits else None
        if k_end is None and k_imp is None and k_next is not None:
            # Left before any impact: the window ends with the PRE phase.
            t_end_idx = k_next - 1
        else:
            t_end_idx = k_end if k_end is not None else len(t) - 1
        seg = slice(k0, t_end_idx + 1)
        jumps = np.diff(v[seg])
        pos = jumps[jumps > 0]
        first_jump = None
        if k_imp is not None and k_imp > 0:
            first_jump = float(max(0.0, v[k_imp] - v[k_imp - 1]))
        added = np.asarray(rec["B_target"], dtype=bool)[k0] & ~b[k0]
        t0 = float(t[k0])
        n_imp = sum(1 for ev in events if t0 <= ev.t <= float(t[t_end_idx]))
        out.append(Transition(
            round=int(np.floor(t0 / period)) + 1 if period else 1,
            index=int(rec["transitions"][k0]),
            constraints=[int(i) + 1 for i in np.nonzero(added)[0]],
            from_free=bool(not b[k0].any()),
            tau0=t0,
            V_tau0=float(rec["v_tau0"][k0]),
            first_impact=None if k_imp is None else float(t[k_imp]),
            end=None if k_end is None else float(t[k_end]),
            duration=None if k_end is None else float(t[k_end] - t0),
            stabilization=None if (k_end is None or k_imp is None)
            else float(t[k_end] - t[k_imp]),
            impacts=int(n_imp),
            H=float(pos.max()) if pos.size else 0.0,
            first_jump=first_jump,
            completed=k_end is not None,
        ))
    return out


def rounds(traj, tip: np.ndarray | None, period: float) -> list[Round]:
    """Per round: max |u| per motor and the rms tracking error: of the tip (the end
    effector, or an MJCF model's site: the record ``p``) against p_d when ``tip`` is given,
    else of the task coordinates q against q_d."""
    t = np.asarray(traj.t)
    u = np.asarray(traj.u)
    if tip is None:
        tip, p_d = np.asarray(traj.records["q"]), np.asarray(traj.records["q_d"])
    else:
        p_d = np.asarray(traj.records["p_d"])
    n_rounds = int(np.ceil((t[-1] - 1e-9) / period))
    out = []
    for r in range(n_rounds):
        sel = (t >= r * period) & (t < (r + 1) * period)
        err = np.linalg.norm(tip[sel] - p_d[sel], axis=1)
        out.append(Round(round=r + 1, max_abs_u=np.max(np.abs(u[sel]), axis=0).tolist(),
                         rms_tracking_error=float(np.sqrt(np.mean(err**2))),
                         max_tracking_error=float(np.max(err))))
    return out


def closed_loop_summary(traj, arm=None, period=None, units=None, refined=None) -> dict:
    """``summary.json`` of a closed-loop run: basic metrics, transitions, rounds, the
    constrained phases (contact and force tracking), the tracking per phase against q_d
    and the user's path q_nc (``phase_tracking``, labelled from the run context's
    ``task.phases``) and the Proposition 2 verdicts
    (``arm``: the rigid model, for tip errors: its end effector when it has one, else the
    record ``p`` of a model with a tip, an MJCF site;
    ``period``: the task's cycle; None: the run context's, else the whole run is one
    round; ``units``: the unit of each gap, ``ContactSystem.constraint_units()``, for the
    forces' units; None: the run context's, else metres, see ``constrained_phases``;
    ``refined``: the same run at a smaller step, for the discretization floor of (b),
    ``weak_stability``)."""
    period = run_period(traj, period)
    summary = basic_summary(traj)
    tip = (end_effector_path(traj, arm) if hasattr(arm, "end_effector")
           else recorded_tip(traj))
    summary["transitions"] = [tr.to_dict() for tr in transitions(traj, period)]
    summary["rounds"] = [r.to_dict() for r in rounds(traj, tip, period or float(traj.t[-1])
                                                      + 1e-9)]
    summary["constrained_phases"] = [ph.to_dict() for ph in constrained_phases(
        traj, period, units=units)]
    summary["phase_tracking"] = [ph.to_dict() for ph in phase_tracking(traj, tip)]
    try:
        summary["weak_stability"] = weak_stability(traj, impact_speed=IMPACT_SPEED,
                                                   refined=refined).to_dict()
    except ConfigError as exc:  # V not finite from the first steps: nothing to check
        summary["weak_stability"] = {"error": str(exc)}
    summary["V_tau0"] = [tr["V_tau0"] for tr in summary["transitions"] if tr["from_free"]]
    summary.pop("impacts")
    return summary


def summary_lines(summary: dict) -> list[str]:
    """Human-readable lines of a closed-loop ``summary.json``: the transitions, the
    constrained phases, the tracking per phase (against q_d and q_nc) and the
    Proposition 2 verdicts (for ``flexcontact run``)."""
    lines = []
    if summary.get("backend"):
        wall = summary.get("wall_time_s")
        lines.append(f"simulated through the {summary['backend'].upper()} backend"
                     + (f" in {wall:.2f} s" if isinstance(wall, (int, float)) else "")
                     + (f" ({summary['backend_note']})" if summary.get("backend_note") else ""))
    for tr in summary.get("transitions", []):
        lines.append(
            f"transition {tr['index']} (round {tr['round']}) to {tr['constraints']}: tau0 = "
            f"{tr['tau0']:.3f} s, V(tau0) = {tr['V_tau0']:.3g}, first impact "
            f"{_fmt(tr['first_impact'], '.3f')} s, t_f {_fmt(tr['end'], '.3f')} s, "
            f"{tr['impacts']} impact(s)")
    for ph in summary.get("constrained_phases", []):
        lines.append(_phase_line(ph))
    lines += tracking_lines(summary.get("phase_tracking", []), summary.get("task_coordinates"))
    ws = summary.get("weak_stability")
    if ws and "error" in ws:
        lines.append(f"Proposition 2: not checked ({ws['error']})")
    elif ws:
        def mark(x):
            return "holds" if x.get("holds") else "fails"
        lines.append(
            f"Proposition 2: (a) {mark(ws['a'])}, (b) {mark(ws['b'])} (gamma = "
            f"{_fmt(ws['b'].get('gamma_hat'), '.3g')} 1/s), (c) {mark(ws['c'])} (V(tau0^0) = "
            f"{_fmt(ws['c'].get('V_tau0'), '.3g')}), (d) {mark(ws['d'])} (rho* = 1, xi = "
            f"{_fmt(ws['d'].get('xi_theorem'), '.3g')}), delta "
            + ("not applicable" if ws.get("delta") is None else f"{ws['delta']:.3g}")
            + f": {ws.get('verdict', '')}")
        fl = ws["b"].get("floor")
        if fl:
            lines.append(
                f"  floor of V for (b), measured at h = {fl['h']:g} s and {fl['h_refined']:g} s: "
                f"{_fmt(fl.get('level'), '.3g')} and {_fmt(fl.get('level_refined'), '.3g')} ("
                + ("accepted, " if fl["accepted"] else "refused, ") + f"{fl['reason']})")
    return lines


def _phase_line(ph: dict) -> str:
    """A constrained phase: its contact over the whole phase, its force over its window
    (flagged when the phase is shorter than the settling time), each value in its unit."""
    units = ph.get("force_unit") or ["N"] * len(ph["force_mean"])  # (an older summary)

    def forces(values):
        return ", ".join(f"{v:.3g} {u}" for v, u in zip(values, units, strict=True))

    window = ph.get("force_window")
    over = "" if window is None else f" over {window[0]:.3f}-{window[1]:.3f} s" + (
        " (short phase: all of it, settling included)" if ph.get("short_phase") else "")
    return (f"constrained on {ph['constraints']} (round {ph['round']}) {ph['start']:.3f}-"
            f"{ph['end']:.3f} s: contact {100 * ph['contact_fraction']:.1f} % of steps; "
            f"force{over}: rms error {_fmt(ph['force_rms_relative_error'], '.2%')}, mean "
            f"{forces(ph['force_mean'])} (desired {forces(ph['force_desired_mean'])})")


def _fmt(x, spec):
    return "-" if x is None else format(x, spec)
