"""The result of a simulation, one run or a batch of runs: every saved point's state,
contacts and diagnostics, its assembly from the saved windows, and its HDF5 file."""

from __future__ import annotations

import functools
import json
from typing import Any, ClassVar

import equinox as eqx
import h5py
import jax
import jax.numpy as jnp
import numpy as np

from .. import __version__
from .._files import atomic_path, jsonable
from ._stepper import STEP_STATUS, _tracing

#: The array fields of a ``Trajectory`` (each one dataset of its file).
ARRAY_FIELDS = ("t", "q", "v", "impulses", "gaps", "normal_velocity", "active",
                "kinetic_energy", "newton_iterations", "status", "u")

#: HDF5 filters of every dataset: byte shuffle then gzip level 1 (standard filters; on
#: paper-8.1's 6 rounds 14.0 MB in 0.29 s CPU, against 16.9 MB in 0.48 s with gzip 4).
_FILTERS = {"compression": "gzip", "compression_opts": 1, "shuffle": True}


class Trajectory(eqx.Module):
    """Arrays over the saved time points k = 0..N (index 0 is the initial state).

    N + 1 points, m scalar constraints (in the order of ``ContactSystem.gap``), ndof
    coordinates (for a flexible-joint model the link angles X, then the motor angles
    theta). NumPy arrays as returned by ``simulate``, ``simulate_batch`` and
    ``flexcontact.io.load_trajectory`` (JAX arrays where ``simulate_batch`` runs inside
    a caller's ``jax.jit``).

    A batched trajectory (``simulate_batch``) has a leading batch axis B on every array:
    ``t`` is ``(B, N+1)``, ``q`` is ``(B, N+1, ndof)``, each record ``(B, N+1, ...)``, and
    so on; ``batch_size`` is B, ``traj[i]`` is member i as a single-run trajectory.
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
    """Input computed at t_k and held over [t_k, t_k + h], ``(N+1, n_inputs)`` (at the
    final point t_N: the controller's output there, held over no step)."""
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
    (static). A batched trajectory given one context per member holds them as the list
    ``meta["members"]``; ``traj[i].meta`` is member i's context with the shared entries."""

    FILE_FORMAT: ClassVar[str] = "flexcontact-trajectory"
    """Value of the ``format`` attribute of every trajectory file (checked on reading)."""
    FILE_FORMAT_VERSION: ClassVar[int] = 1
    """Version of the trajectory file layout, the ``format_version`` attribute."""

    @property
    def lam(self):
        """Mean contact force over each step, impulse / h (N)."""
        return self.impulses / (self.h * self.save_every)

    @property
    def n_steps(self) -> int:
        """Number of steps simulated, N ``save_every``."""
        return (np.shape(self.t)[-1] - 1) * self.save_every

    @property
    def batch_size(self) -> int | None:
        """The number of runs B of a batched trajectory, None for a single run."""
        shape = np.shape(self.t)
        return int(shape[0]) if len(shape) == 2 else None

    def __getitem__(self, index) -> Trajectory:
        """Member ``index`` of a batched trajectory, as a single-run ``Trajectory`` with
        that member's run context; a slice or an index array gives a smaller batch.

        Raises:
            TypeError: for a single-run trajectory.
            IndexError: for an index outside the batch.
        """
        n = self.batch_size
        if n is None:
            raise TypeError("a single-run Trajectory has no members; only a batched one "
                            "(from simulate_batch) can be indexed")
        picked = np.arange(n)[index]
        rest = {k: v for k, v in self.meta.items() if k != "members"}
        members = self.meta.get("members")
        if members is None:
            meta = rest
        elif np.ndim(picked) == 0:
            meta = {**members[int(picked)], **rest}
        else:
            meta = {**rest, "members": [members[int(i)] for i in picked]}
        return _map_arrays(self, lambda x: x[picked], meta)

    def to_numpy(self) -> Trajectory:
        """The same trajectory with NumPy arrays."""
        return _map_arrays(self, np.asarray, dict(self.meta))

    def first_failure(self) -> tuple[int, int] | None | list:
        """(saved index, status code) of the first step that did not end OK, or None; for
        a batched trajectory a list of those, one per member."""
        if self.batch_size is not None:
            return [self[b].first_failure() for b in range(self.batch_size)]
        status = np.asarray(self.status)
        bad = np.nonzero(status != STEP_STATUS.OK)[0]
        if bad.size == 0:
            return None
        return int(bad[0]), int(status[bad[0]])

    def failure_message(self) -> str | None | list:
        """The first failed step, its time and status (for NONFINITE: what is not finite),
        or None; for a batched trajectory a list of those, one per member."""
        if self.batch_size is not None:
            return [self[b].failure_message() for b in range(self.batch_size)]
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
            what = self._penetration_note(k)
        if code == STEP_STATUS.CONTROLLER_FAILED and "task_condition" in (self.records or {}):
            # The step ending at t_k was controlled from t_(k-1).
            cond = float(np.asarray(self.records["task_condition"])[max(k - 1, 0)])
            what = (f" (the controller's task coordinates: dQ/dX has condition bound {cond:.3g};"
                    " singular or nearly so, or a non-finite torque)")
        return (f"step {k * self.save_every} (t = {float(np.asarray(self.t)[k]):.6g} s): "
                f"{STEP_STATUS(code).name}{what}")

    def _penetration_note(self, k: int) -> str:
        gaps = np.asarray(self.gaps)
        if gaps.ndim != 2 or not gaps.shape[1]:
            return ""
        bound = penetration_bound(gaps, self.normal_velocity, self.h)[k]
        i = int(np.argmax(-gaps[k] - bound))
        names = (self.meta or {}).get("constraints")
        label = f"constraint {i + 1}" + (f" ({names[i]})" if names else "")
        return (f" ({label}: gap {gaps[k, i]:.3g}, beyond the bound -{bound[i]:.3g} = "
                "-(1e-6 + 10 h |v_n| of the impact that closed it): the step is too "
                "coarse for the approach speed, or the contact law failed)")

    def energy(self, model) -> dict:
        """Kinetic, potential and total energy at the saved points, ``(N+1,)`` each (J);
        ``(B, N+1)`` for a batched trajectory.

        ``model``: the run's ``ContactSystem`` or its mechanical model (a trajectory does
        not carry its model); for a batched trajectory the batched system it ran
        (``stack_trees`` of the members'). For a flexible-joint model the potential holds
        the joint springs and gravity. Work done by the input u is not subtracted.
        """
        model = getattr(model, "model", model)
        q, v = np.asarray(self.q), np.asarray(self.v)
        if self.batch_size is None:
            f = jax.jit(jax.vmap(lambda q, v: (model.kinetic_energy(q, v),
                                               model.potential_energy(q))))
            ke, pe = (np.asarray(a) for a in f(q, v))
        else:
            ke, pe = (np.asarray(a) for a in _batch_energy(model, q, v))
        return {"kinetic": ke, "potential": pe, "total": ke + pe}

    def save(self, path, attrs: dict | None = None) -> None:
        """Write to an HDF5 file, atomically (a temporary file renamed at the end).

        One dataset (shuffle + gzip) per array field (``t``, ``q``, ``v``, ``impulses``,
        ``gaps``, ``normal_velocity``, ``active``, ``kinetic_energy``,
        ``newton_iterations``, ``status``, ``u``; shapes as in ``Trajectory``), the
        controller records in the group ``records/``, and the attributes ``format``,
        ``format_version``, ``flexcontact_version``, ``h``, ``save_every`` and ``meta``
        (JSON). A batched trajectory is written the same way, its arrays with their batch
        axis, and reads back batched.

        Args:
            path: the ``.h5`` file.
            attrs: further file attributes, each written as JSON (read back by
                ``flexcontact.io.read_attrs``).
        """
        traj = self.to_numpy()
        with atomic_path(path, ".h5") as tmp:
            with h5py.File(tmp, "w") as f:
                f.attrs["format"] = self.FILE_FORMAT
                f.attrs["format_version"] = self.FILE_FORMAT_VERSION
                f.attrs["flexcontact_version"] = __version__
                f.attrs["h"] = traj.h
                f.attrs["save_every"] = traj.save_every
                f.attrs["meta"] = json.dumps(jsonable(traj.meta))
                for key, value in (attrs or {}).items():
                    f.attrs[key] = json.dumps(jsonable(value))
                for name in ARRAY_FIELDS:
                    f.create_dataset(name, data=np.asarray(getattr(traj, name)), **_FILTERS)
                grp = f.create_group("records")
                for name, value in traj.records.items():
                    grp.create_dataset(name, data=np.asarray(value), **_FILTERS)

    @classmethod
    def load(cls, path) -> Trajectory:
        """Read a trajectory file written by ``save`` (NumPy arrays; batched if it was).

        Args:
            path: the ``.h5`` file.

        Raises:
            ValueError: where the file is not a flexcontact trajectory file.
        """
        with h5py.File(path, "r") as f:
            if f.attrs.get("format") != cls.FILE_FORMAT:
                raise ValueError(f"{path} is not a flexcontact trajectory file")
            fields = {name: f[name][()] for name in ARRAY_FIELDS}
            records = {name: f["records"][name][()] for name in f["records"]}
            meta = json.loads(f.attrs["meta"])
            h = float(f.attrs["h"])
            save_every = int(f.attrs["save_every"])
        return cls(**fields, records=records, h=h, save_every=save_every, meta=meta)


def _map_arrays(traj: Trajectory, fn, meta: dict) -> Trajectory:
    fields = {name: fn(getattr(traj, name)) for name in ARRAY_FIELDS}
    fields["records"] = {k: fn(v) for k, v in traj.records.items()}
    return Trajectory(**fields, h=traj.h, save_every=traj.save_every, meta=meta)


@eqx.filter_jit
def _batch_energy(model, q, v):
    def member(m, qb, vb):
        return jax.vmap(lambda qk, vk: (m.kinetic_energy(qk, vk), m.potential_energy(qk)))(
            qb, vb)

    return eqx.filter_vmap(member)(model, q, v)


def assemble_trajectory(t0, h, save_every, q0, v0, gap0, normal_velocity0, ke0, saved, u,
                        records, meta) -> Trajectory:
    """The ``Trajectory`` of a run, or of a batch of runs, from its initial state and its
    saved windows: the one assembly of ``simulate``, ``simulate_batch`` and the sweeps.

    For a batch every array argument carries a leading batch axis B (``q0`` ``(B, ndof)``,
    ``saved["q"]`` ``(B, n_saved, ndof)``, ...). NumPy arrays give NumPy arrays; traced
    ones (inside a caller's ``jax.jit``) give a traced trajectory.

    Args:
        t0: start time, s.
        h: the step, s.
        save_every: steps per saved point.
        q0: the initial positions.
        v0: the initial velocities.
        gap0: the gaps at the initial state.
        normal_velocity0: the normal (gap) velocities there.
        ke0: the kinetic energy there.
        saved: the window arrays ``q``, ``v``, ``impulse``, ``gap``, ``normal_velocity``,
            ``active``, ``ke``, ``iterations``, ``status`` (n_saved rows each: the state at
            each window's end).
        u: the input at each saved point, n_saved + 1 rows (at each window's start, then
            at the end of the run).
        records: the controller's records, as ``u``.
        meta: the run context (``Scenario.meta``) and what the run used.

    With every step saved, points whose penetration exceeds ``penetration_bound`` get
    ``STEP_STATUS.PENETRATION``.
    """
    points = prepended_points(q0, v0, gap0, normal_velocity0, ke0, saved)
    return trajectory_of_points(t0, h, save_every, points, u, records, meta)


def prepended_points(q0, v0, gap0, normal_velocity0, ke0, saved) -> dict:
    """The points of ``trajectory_of_points``: the initial point (impulses, flags,
    iterations and status 0 there), then the windows' ends ``saved`` (see
    ``assemble_trajectory``)."""
    xp = jnp if _tracing((q0, v0, gap0, normal_velocity0, ke0, saved)) else np
    lead = np.shape(q0)[:-1]  # () for one run, (B,) for a batch
    axis = len(lead)
    saved = {k: xp.asarray(v) for k, v in saved.items()}
    m = np.shape(gap0)[-1]

    def prepend(first, rest):
        return xp.concatenate([xp.expand_dims(xp.asarray(first), axis), rest], axis=axis)

    firsts = dict(q=q0, v=v0, impulse=xp.zeros((*lead, m)), gap=gap0,
                  normal_velocity=normal_velocity0, active=xp.zeros((*lead, m), bool),
                  ke=xp.asarray(ke0, np.float64), iterations=xp.zeros(lead, np.int32),
                  status=xp.zeros(lead, np.int32))
    return {k: prepend(first, saved[k]) for k, first in firsts.items()}


def trajectory_of_points(t0, h, save_every, points: dict, u, records, meta) -> Trajectory:
    """The ``Trajectory`` of a run (or a batch: a leading axis) from its saved points, the
    initial point first: ``points`` holds ``q``, ``v``, ``impulse``, ``gap``,
    ``normal_velocity``, ``active``, ``ke``, ``iterations`` and ``status`` with n_saved + 1
    rows each (``assemble_trajectory`` prepends the initial point to the windows' ends;
    the C backend writes the points in place). Arguments as ``assemble_trajectory``'s."""
    xp = jnp if _tracing((points, u, records)) else np
    lead = np.shape(points["q"])[:-2]
    n_points = np.shape(points["q"])[len(lead)]
    t = float(t0) + h * save_every * np.arange(n_points)
    if lead:
        t = np.broadcast_to(t, (*lead, n_points)).copy()
    gaps, normal_velocity = points["gap"], points["normal_velocity"]
    status = xp.asarray(points["status"]).astype(np.int32)
    return Trajectory(
        t=t,
        q=points["q"],
        v=points["v"],
        impulses=points["impulse"],
        gaps=gaps,
        normal_velocity=normal_velocity,
        active=xp.asarray(points["active"]).astype(bool),
        kinetic_energy=points["ke"],
        newton_iterations=xp.asarray(points["iterations"]).astype(np.int32),
        status=_penetration_status(status, gaps, normal_velocity, h, save_every),
        u=xp.asarray(u),
        records=records,
        h=h,
        save_every=save_every,
        meta=meta,
    )


#: Penetration allowed beyond 10 h |v_n| (m, or the constraint function's unit).
PENETRATION_TOLERANCE = 1e-6


def penetration_bound(gaps, normal_velocity, h: float):
    """The penetration a Moreau–Jean run may show, per saved point and constraint:
    ``PENETRATION_TOLERANCE`` + 10 h |v_n| with |v_n| the largest normal speed since the
    constraint was last open (gap > 0), i.e. the approach speed of the impact that
    closed it. The scheme is velocity-level: the penetration an impact leaves, of the
    order of h |v_n^-|, stays while the contact persists."""
    gaps = np.asarray(gaps, dtype=float)
    vn = np.abs(np.asarray(normal_velocity, dtype=float))
    speed = vn.copy()  # open points: their own speed
    for i in range(vn.shape[1]):
        closed = np.concatenate([[False], gaps[:, i] <= 0, [False]])
        starts = np.flatnonzero(~closed[:-1] & closed[1:])
        ends = np.flatnonzero(closed[:-1] & ~closed[1:])
        for a, b in zip(starts, ends, strict=True):  # each contact episode
            run = vn[a:b, i].copy()
            if a > 0:
                run[0] = max(run[0], vn[a - 1, i])  # the approach before it closed
            speed[a:b, i] = np.maximum.accumulate(run)
    return PENETRATION_TOLERANCE + 10.0 * h * speed


def _penetration_status(status, gaps, normal_velocity, h, save_every=1):
    """``status`` (int32) with PENETRATION where a constraint is beyond its bound (OK
    points only: a worse status stays), per member for a batch (a leading axis), through
    a host callback when traced. Only with every step saved (``save_every == 1``): the
    bound needs the approach speed of the impact that closed the contact, and an impact
    between two saved points leaves no trace of it in the saved normal velocities (an
    e = 0 ball at rest on the floor would be flagged for the h |v_n| it sank at impact)."""
    if np.ndim(gaps) < 2 or np.shape(gaps)[-1] == 0 or save_every != 1:
        return status
    if _tracing((status, gaps, normal_velocity)):
        return jax.pure_callback(functools.partial(_penetration_status, h=h),
                                 jax.ShapeDtypeStruct(np.shape(status), np.int32),
                                 status, gaps, normal_velocity, vmap_method="sequential")
    status = np.asarray(status, np.int32)
    gaps = np.asarray(gaps, dtype=float)
    if gaps.ndim == 3:  # a batch: each member's own contact episodes
        out = status.copy()
        for b in range(gaps.shape[0]):
            out[b] = _penetration_status(status[b], gaps[b], normal_velocity[b], h)
        return out
    bound = penetration_bound(gaps, normal_velocity, h)
    deep = np.any(-gaps > bound, axis=1)
    return np.where((status == STEP_STATUS.OK) & deep, int(STEP_STATUS.PENETRATION),
                    status).astype(np.int32)
