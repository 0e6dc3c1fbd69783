"""Tracking per phase of a closed-loop run: the error against the desired signal q_d and
against the user's path q_nc, in task coordinates and at the tip.

For each phase of the task's program (the ``phase`` record, labelled by
``SwitchingController.phase_labels()``), over every saved point of every visit to it:
rms and max of |q_i - q_d,i| and |q_i - q_nc,i| per task coordinate (records ``q``,
``q_d``, ``q_nc``: unscaled, in the units of the constraint functions and of the
complementary coordinates), and, for a model with a tip, of |p - p_d| and |p - p_nc|
(m; records ``p_d``, ``p_nc``; p the tip along the run). In free motion q_d = q_nc; in a
transition or on a surface they differ by design (the target of (22) beyond the surface,
the freeze (24) of the report's design, the hand-over back to the path).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .._results import Result as _Result


@dataclasses.dataclass(frozen=True)
class PhaseTracking(_Result):
    """The tracking errors of one phase of the task's program, over all its visits."""

    phase: int
    """The phase's index in the task's program (the ``phase`` record)."""
    label: str | None
    """Its label (``SwitchingController.phase_labels()``), or None (not known)."""
    mode: int
    """Its ``MODE``."""
    windows: list
    """[start, end], s, of each visit (end: the next saved point's time, or the run's
    end)."""
    steps: int
    """Saved points in it (all visits)."""
    rms_error_q_d: list
    """rms of |q_i - q_d,i| per task coordinate (unscaled units)."""
    max_error_q_d: list
    """max of |q_i - q_d,i| per task coordinate."""
    rms_error_q_nc: list | None
    """rms of |q_i - q_nc,i| per task coordinate, or None (no ``q_nc`` record: a run of
    an earlier version)."""
    max_error_q_nc: list | None
    """max of |q_i - q_nc,i| per task coordinate, or None."""
    tip_rms_error_q_d: float | None
    """rms of |p - p_d| (m), or None (no tip)."""
    tip_max_error_q_d: float | None
    """max of |p - p_d| (m), or None."""
    tip_rms_error_q_nc: float | None
    """rms of |p - p_nc| (m) over the points where q_nc has a tip point (``tip_reached``),
    or None (no tip, no ``p_nc`` record, or none reached)."""
    tip_max_error_q_nc: float | None
    """max of |p - p_nc| (m) over the same points, or None."""
    tip_reached: float | None
    """The fraction of the phase's points where p_nc is defined (NaN where q_nc has no
    configuration, see ``control._tips.tip_records``), or None (no ``p_nc``)."""


def recorded_tip(traj):
    """The tip along a run from its record ``p`` (``(N+1, d)``), or None."""
    rec = traj.records or {}
    return np.asarray(rec["p"]) if "p" in rec else None


def phase_tracking(traj, tip=None, labels=None) -> list[PhaseTracking]:
    """One ``PhaseTracking`` per phase of the program visited in the run, by phase index
    (see the module docstring); empty when the run has no ``phase``, ``q`` and ``q_d``
    records.

    ``tip``: the tip along the run, ``(N+1, d)`` (``end_effector_path`` of an arm, or the
    record ``p``), or None for no tip errors. ``labels``: the program's phase labels;
    None: the run context's (``meta["task"]["phases"]``). Points where a quantity is not
    finite (after a failure) are left out of its errors.
    """
    rec = traj.records or {}
    if not all(k in rec for k in ("phase", "q", "q_d")):
        return []
    if labels is None:
        labels = ((getattr(traj, "meta", None) or {}).get("task") or {}).get("phases")
    t = np.asarray(traj.t)
    phase = np.asarray(rec["phase"])
    mode = np.asarray(rec["mode"]) if "mode" in rec else np.zeros_like(phase)
    q = np.asarray(rec["q"], float)
    q_d = np.asarray(rec["q_d"], float)
    q_nc = np.asarray(rec["q_nc"], float) if "q_nc" in rec else None
    p_d = np.asarray(rec["p_d"], float) if (tip is not None and "p_d" in rec) else None
    p_nc = np.asarray(rec["p_nc"], float) if (tip is not None and "p_nc" in rec) else None
    tip = None if tip is None else np.asarray(tip, float)
    starts = np.r_[0, np.nonzero(np.diff(phase))[0] + 1]
    ends = np.r_[starts[1:], len(t)]
    out = []
    for ph in np.unique(phase):
        visits = [(k, j) for k, j in zip(starts, ends, strict=True) if phase[k] == ph]
        sel = phase == ph
        e_d = _coordinate_errors(q[sel] - q_d[sel])
        e_nc = _coordinate_errors(q[sel] - q_nc[sel]) if q_nc is not None else (None, None)
        tip_d = _norm_errors(tip[sel] - p_d[sel]) if p_d is not None else (None, None)
        if p_nc is not None:
            reached = np.all(np.isfinite(p_nc[sel]), axis=1)
            tip_nc = _norm_errors(tip[sel][reached] - p_nc[sel][reached])
            frac = float(np.mean(reached))
        else:
            tip_nc, frac = (None, None), None
        k0 = visits[0][0]
        out.append(PhaseTracking(
            phase=int(ph),
            label=labels[int(ph)] if labels is not None and int(ph) < len(labels) else None,
            mode=int(mode[k0]),
            windows=[[float(t[k]), float(t[min(j, len(t) - 1)])] for k, j in visits],
            steps=int(sel.sum()),
            rms_error_q_d=e_d[0], max_error_q_d=e_d[1],
            rms_error_q_nc=e_nc[0], max_error_q_nc=e_nc[1],
            tip_rms_error_q_d=tip_d[0], tip_max_error_q_d=tip_d[1],
            tip_rms_error_q_nc=tip_nc[0], tip_max_error_q_nc=tip_nc[1],
            tip_reached=frac,
        ))
    return out


def _coordinate_errors(diff):
    """(rms, max) of |diff| per column over its finite rows (None where there is none)."""
    err = np.abs(diff)
    rms, mx = [], []
    for col in err.T:
        col = col[np.isfinite(col)]
        rms.append(float(np.sqrt(np.mean(col ** 2))) if col.size else None)
        mx.append(float(np.max(col)) if col.size else None)
    return rms, mx


def _norm_errors(diff):
    """(rms, max) of the row norms of diff over its finite rows, or (None, None)."""
    err = np.linalg.norm(diff, axis=1) if diff.size else np.zeros(0)
    err = err[np.isfinite(err)]
    if not err.size:
        return None, None
    return float(np.sqrt(np.mean(err ** 2))), float(np.max(err))


def tracking_lines(phases: list, coordinates=None) -> list[str]:
    """Printed lines of ``phase_tracking`` (``summary.json``'s ``phase_tracking``): a header
    naming the task coordinates, then one line per phase with the rms/max errors against
    q_d and q_nc per coordinate and at the tip."""
    if not phases:
        return []
    n = len(phases[0]["rms_error_q_d"])
    names = list(coordinates) if coordinates and len(coordinates) == n else [
        f"q{i + 1}" for i in range(n)]
    tip = any(ph.get("tip_rms_error_q_d") is not None for ph in phases)
    lines = ["tracking per phase, rms/max of |q - q_d| and |q - q_nc| per task coordinate ("
             + ", ".join(names) + ")" + (", and of |p - p_d|, |p - p_nc| at the tip (m)"
                                         if tip else "") + ":"]
    for ph in phases:
        span = sum(b - a for a, b in ph["windows"])
        visits = len(ph["windows"])
        line = (f"  phase {ph['phase']} {ph.get('label') or ''} ({visits} visit"
                f"{'s' if visits != 1 else ''}, {span:.2f} s): q_d "
                + _pairs(ph["rms_error_q_d"], ph["max_error_q_d"])
                + "; q_nc " + _pairs(ph.get("rms_error_q_nc"), ph.get("max_error_q_nc")))
        if tip:
            line += (f"; tip q_d {_pair(ph.get('tip_rms_error_q_d'), ph.get('tip_max_error_q_d'))}"
                     f", q_nc {_pair(ph.get('tip_rms_error_q_nc'), ph.get('tip_max_error_q_nc'))}")
            reached = ph.get("tip_reached")
            if reached is not None and reached < 1.0:
                line += f" (q_nc out of reach at {100 * (1 - reached):.0f} % of points)"
        lines.append(line)
    return lines


def _pair(rms, mx) -> str:
    if rms is None or mx is None:
        return "-"
    return f"{rms:.2e}/{mx:.2e}"


def _pairs(rms, mx) -> str:
    if rms is None or mx is None:
        return "-"
    return ", ".join(_pair(r, m) for r, m in zip(rms, mx, strict=True))
