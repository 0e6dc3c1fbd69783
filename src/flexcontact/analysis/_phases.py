"""Constrained phases of a closed-loop run: does the motion press on its surfaces?

A constrained phase is a run of steps with one phase index of the task's program
whose task set B is not empty (mode 3, constrained, or mode 4, a release that keeps
other constraints). On it, a constraint i of B is *active* at a step when its gap is
at most max(1e-6 m, 10 h |v_n|) (v_n: the approach speed of the last impact on i
before the phase: the Moreau-Jean scheme keeps a position penetration of the order
of h |v_n| after an impact) and its contact force lambda_i = P_i / h is positive.

The force of a phase (its means and its error against lambda_d) is measured over one
window, ``force_window``: from ``FORCE_SETTLE`` s after the phase's start to its end, or
the whole phase when it is shorter than that (``short_phase``). Its unit follows the
constraint's gap (``Constraint.gap_units``): N for a distance, N m for an angle.
"""

from __future__ import annotations

import numpy as np

from .._checks import ConfigError
from ..control import MODE
from ._basic import impact_events, run_period
from ._results import ConstrainedPhase

FORCE_SETTLE = 0.2
"""How long after the start of a constrained phase its force (``force_mean``,
``force_desired_mean``, ``force_rms_relative_error`` of ``constrained_phases``) is
measured from, s (a phase shorter than this: from its start, flagged ``short_phase``)."""
_CONSTRAINED, _RELEASE = MODE.CONSTRAINED, MODE.RELEASE


def force_unit(gap_unit: str) -> str:
    """The unit of the contact force conjugate to a gap in ``gap_unit``: N for "m", N m
    for "rad", N m/``gap_unit`` otherwise (lambda F' is a power)."""
    return {"m": "N", "rad": "N m"}.get(gap_unit, f"N m/{gap_unit}")


def constrained_phases(traj, period: float | None = None, gap_tol: float = 1e-6,
                       units=None) -> list[ConstrainedPhase]:
    """One entry per constrained phase, in order (see the module docstring).

    Each entry: ``round``, ``constraints`` (1-based), ``start``, ``end`` (s), ``steps``,
    ``contact_fraction`` (steps with every constraint of B active / steps, over the
    whole phase), and over ``force_window`` = [from, to] s (from ``FORCE_SETTLE`` s after
    the start to the end; the whole phase, with ``short_phase`` True, when no saved
    point is that late): ``force_rms_relative_error`` = rms(lambda - lambda_d) /
    rms(lambda_d) (None where lambda_d = 0 over the window), ``force_mean`` and
    ``force_desired_mean`` (per constraint of B), in ``force_unit`` (per constraint of
    B: N, or N m for an angular constraint).

    ``units``: the unit of each of the system's gaps (``ContactSystem.constraint_units``);
    None: the run context's ``constraint_units`` (a scenario's run carries it), else "m".
    """
    period = run_period(traj, period)
    rec = traj.records
    mode = np.asarray(rec["mode"])
    phase = np.asarray(rec["phase"])
    b = np.asarray(rec["B"], dtype=bool)
    lam_d = np.asarray(rec["lambda_d"])
    t = np.asarray(traj.t)
    h = float(traj.h) * int(getattr(traj, "save_every", 1))
    gaps = np.asarray(traj.gaps)
    force = np.asarray(traj.impulses) / h
    # The record at step k is the controller's at the start of step k -> k+1; the contact
    # of that step is reported with the state k+1.
    force_next = np.vstack([force[1:], np.zeros((1, force.shape[1]))])
    gap_next = np.vstack([gaps[1:], gaps[-1:]])
    events = impact_events(traj)
    gap_units = _gap_units(traj, units, gaps.shape[1])
    out = []
    n = len(t) - 1  # the last record has no step after it
    k = 0
    while k < n:
        j = k
        while j + 1 < n and phase[j + 1] == phase[k]:
            j += 1
        if mode[k] in (_CONSTRAINED, _RELEASE) and b[k].any():
            cons = np.nonzero(b[k])[0]
            sel = slice(k, j + 1)
            tol = np.array([max(gap_tol, 10 * h * _last_impact_speed(events, i, t[k]))
                            for i in cons])
            active = (gap_next[sel][:, cons] <= tol) & (force_next[sel][:, cons] > 0)
            # One window for the means and the error: the records from FORCE_SETTLE s
            # after the start (each record's force is that of its step), or all of them.
            win = t[sel] >= t[k] + FORCE_SETTLE
            short = not win.any()
            if short:
                win[:] = True
            f = force_next[sel][:, cons][win]
            fd = lam_d[sel][:, cons][win]
            den = float(np.sqrt(np.mean(fd ** 2)))
            err = float(np.sqrt(np.mean((f - fd) ** 2)) / den) if den > 0 else None
            out.append(ConstrainedPhase(
                round=int(np.floor(t[k] / period)) + 1 if period else 1,
                constraints=[int(i) + 1 for i in cons],
                start=float(t[k]),
                end=float(t[j + 1]),
                steps=int(j + 1 - k),
                contact_fraction=float(np.mean(np.all(active, axis=1))),
                force_window=[float(t[sel][win][0]), float(t[j + 1])],
                short_phase=bool(short),
                force_rms_relative_error=err,
                force_mean=[float(v) for v in f.mean(axis=0)],
                force_desired_mean=[float(v) for v in fd.mean(axis=0)],
                force_unit=[force_unit(gap_units[i]) for i in cons],
            ))
        k = j + 1
    return out


def _last_impact_speed(events, i: int, t0: float) -> float:
    speeds = [abs(ev.approach_velocity) for ev in events if ev.constraint == i
              and ev.t <= t0 + 1e-12]
    return speeds[-1] if speeds else 0.0


def _gap_units(traj, units, m: int) -> list[str]:
    if units is None:
        units = (getattr(traj, "meta", None) or {}).get("constraint_units")
    if units is None:
        return ["m"] * m
    units = [str(u) for u in units]
    if len(units) != m:
        raise ConfigError(f"units: one per constraint of the run ({m}); got {units!r}")
    return units
