"""The result of a simulation: every step's state, contacts and diagnostics."""

from __future__ import annotations

from typing import Any

import equinox as eqx
import numpy as np

from ._stepper import STEP_STATUS


class Trajectory(eqx.Module):
    """Arrays over the saved time points k = 0..N (index 0 is the initial state).

    N + 1 points, m scalar constraints (in the order of ``ContactSystem.gap``), ndof
    coordinates (for a flexible-joint model the link angles X, then the motor angles
    theta). JAX arrays as returned by ``simulate``, NumPy after ``to_numpy()`` or
    ``flexcontact.io.load_trajectory``.
    """

    t: Any
    """Times t_k, s, ``(N+1,)``."""
    q: Any
    """Generalized positions q_k, ``(N+1, ndof)`` (rad or m)."""
    v: Any
    """Generalized velocities v_k, ``(N+1, ndof)``."""
    impulses: Any
    """Contact percussions P accumulated over the step(s) ending at t_k, N s, ``(N+1, m)``
    (zero at k = 0)."""
    gaps: Any
    """F(X(q_k)), ``(N+1, m)`` (>= 0 admissible)."""
    normal_velocity: Any
    """U_k = dF/dq(q_k) v_k, the gap velocities, ``(N+1, m)``."""
    active: Any
    """Constraint in the index set of the step ending at t_k, ``(N+1, m)``, bool."""
    kinetic_energy: Any
    """1/2 v^T M(q) v, J, ``(N+1,)``."""
    newton_iterations: Any
    """Newton iterations of the step ending at t_k (max over a saving window), ``(N+1,)``."""
    status: Any
    """``STEP_STATUS`` of the step ending at t_k (worst over a window), ``(N+1,)``."""
    u: Any
    """Input computed at t_k and held over [t_k, t_k + h], ``(N+1, n_inputs)``."""
    records: dict
    """Controller outputs computed at t_k, name -> ``(N+1, ...)`` (for the switching
    controller see ``SwitchingController``; empty without a recording controller)."""
    h: float = eqx.field(static=True)
    """The time step, s (static)."""
    save_every: int = eqx.field(static=True, default=1)
    """Steps between saved points (static)."""
    meta: dict = eqx.field(static=True, default_factory=dict)
    """The run context (``Scenario.meta``: scenario, parameters, version, model, period,
    task, figures) and what the run used (``backend``); free-form for a bare system
    (static)."""

    @property
    def lam(self):
        """Mean contact force over each step, impulse / h (N)."""
        return self.impulses / (self.h * self.save_every)

    @property
    def n_steps(self) -> int:
        """Number of steps simulated, N ``save_every``."""
        return (np.shape(self.t)[0] - 1) * self.save_every

    def to_numpy(self) -> Trajectory:
        """The same trajectory with NumPy arrays."""
        return _map_arrays(self, np.asarray)

    def first_failure(self) -> tuple[int, int] | None:
        """(saved index, status code) of the first step that did not end OK, or None."""
        status = np.asarray(self.status)
        bad = np.nonzero(status != STEP_STATUS.OK)[0]
        if bad.size == 0:
            return None
        return int(bad[0]), int(status[bad[0]])

    def failure_message(self) -> str | None:
        """The first failed step, its time and status (for NONFINITE: what is not finite)."""
        fail = self.first_failure()
        if fail is None:
            return None
        k, code = fail
        what = ""
        if code == STEP_STATUS.NONFINITE:
            bad = [name for name, values in (
                ("time", self.t), ("positions", self.q), ("velocities", self.v),
                ("kinetic energy", self.kinetic_energy), ("gaps", self.gaps),
                ("gap velocities", self.normal_velocity))
                if not np.all(np.isfinite(np.asarray(values)[k]))]
            what = f" (not finite: {', '.join(bad)})" if bad else ""
        if code == STEP_STATUS.PENETRATION:
            from ._simulate import penetration_bound

            gaps = np.asarray(self.gaps)
            if gaps.ndim == 2 and gaps.shape[1]:
                bound = penetration_bound(gaps, self.normal_velocity, self.h)[k]
                i = int(np.argmax(-gaps[k] - bound))
                names = (self.meta or {}).get("constraints")
                label = f"constraint {i + 1}" + (f" ({names[i]})" if names else "")
                what = (f" ({label}: gap {gaps[k, i]:.3g}, beyond the bound -{bound[i]:.3g} = "
                        "-(1e-6 + 10 h |v_n| of the impact that closed it): the step is too "
                        "coarse for the approach speed, or the contact law failed)")
        if code == STEP_STATUS.CONTROLLER_FAILED and "task_condition" in (self.records or {}):
            # The step ending at t_k was controlled from t_(k-1).
            cond = float(np.asarray(self.records["task_condition"])[max(k - 1, 0)])
            what = (f" (the controller's task coordinates: dQ/dX has condition bound {cond:.3g};"
                    " singular or nearly so, or a non-finite torque)")
        return (f"step {k * self.save_every} (t = {float(np.asarray(self.t)[k]):.6g} s): "
                f"{STEP_STATUS(code).name}{what}")

    def energy(self, model) -> dict:
        """Kinetic, potential and total energy at the saved points, ``(N+1,)`` each (J).

        ``model``: the run's ``ContactSystem`` or its mechanical model (a trajectory does
        not carry its model). For a flexible-joint model the potential holds the joint
        springs and gravity. Work done by the input u is not subtracted.
        """
        import jax

        model = getattr(model, "model", model)
        f = jax.jit(jax.vmap(lambda q, v: (model.kinetic_energy(q, v),
                                           model.potential_energy(q))))
        ke, pe = (np.asarray(a) for a in f(np.asarray(self.q), np.asarray(self.v)))
        return {"kinetic": ke, "potential": pe, "total": ke + pe}

    def save(self, path, attrs: dict | None = None) -> None:
        """Write to an HDF5 file (atomically: a temporary file renamed at the end)."""
        from ..io import save_trajectory

        save_trajectory(self, path, attrs=attrs)


def _map_arrays(traj: Trajectory, fn) -> Trajectory:
    fields = {}
    for name in ("t", "q", "v", "impulses", "gaps", "normal_velocity", "active", "kinetic_energy",
                 "newton_iterations", "status", "u"):
        fields[name] = fn(getattr(traj, name))
    fields["records"] = {k: fn(v) for k, v in traj.records.items()}
    return Trajectory(**fields, h=traj.h, save_every=traj.save_every, meta=dict(traj.meta))
