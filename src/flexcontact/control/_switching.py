"""The passivity-based switching tracking controller (19)-(20), its rigid-joint
predecessor, and the phase supervisor of a ``Task``.

The law is written in the task coordinates q = Q(X) of Section 3 (the task's
constraints are coordinates there: q_i = F_i(X)), as the report writes it:
(13) for the transformed rigid model, (16)-(18) for the springs, (19)-(20) for
the input, (21) for V, (27)/(30) for the desired contact force. All derivatives
come from JAX; see docs/theory.md for the derivation and for the one algebraic
equation the law solves (the motor acceleration, when the spring remainder P1
of (16) depends on theta).
"""

from __future__ import annotations

import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._checks import ConfigError, check_int, check_positive
from .._cprogram import CProgram
from .._linalg import largest_generalized_eigenvalue, small_solve
from .._warm import warm_jit
from ..integrate import STEP_STATUS, Controller, resolve_backend
from ._coordinates import SINGULAR_CONDITION, TaskCoordinates
from ._forces import constraint_terms, holding_contact_force, state_contact_force
from ._law import (
    closed_loop_force_26,
    desired_force_27,
    desired_force_30,
    force_terms_20,
    lyapunov_21,
    motor_law_19,
    rigid_law_20,
    stiffness_terms_16,
    tracking_errors,
)
from ._loop_rate import path_rate_terms, record_path_rates
from ._reference import (
    N_COEFFS,
    constant_coeffs,
    cubic22_coeffs,
    curve_derivatives,
    hermite_coeffs,
    segment_value,
    smoothstep5,
    time_derivatives,
    unit_clip,
)
from ._task import MODE, Task
from ._tips import tip_records

#: Laws for the depth of the target of (22) (``Gains.depth_law``).
DEPTH_LAWS = ("cbrt_V", "sqrt_V1", "error_sqrt_V1")
#: The controller's designs (``Gains.design``): the report's as written, or the one under
#: which V is continuous at every switching instant outside the impacts (docs/theory.md).
DESIGNS = ("report", "certified")


class Gains(eqx.Module):
    """Controller gains and design constants (defaults: Section 8 and the scenario notes).

    gamma1, gamma2 > 0 (19)-(21); kf > 0 force feedback (20); nu >= 0 in (22)
    (0: tangential approach); nu1 > 0 in (25); contact_force > 0: nu_p of (27) (N, or the
    unit of the constraint function times N/m); cubic_time = tau_1 - tau_0 of (22) (s);
    blend_time: joining the projected path after t_f (s); detach_acceleration > 0: a of
    (34); max_depth > 0: cap on the depth nu V^(1/3)(tau0) of the target of (22), which
    keeps q_d* inside the workspace when V(tau0) is large; persist_steps: consecutive
    steps with positive contact force that end a transition (t_f); persist_time >= 0: the
    time they must also last (s);
    smooth_start: False (the report's (22)): the transition's signal starts at rest
    from q_d(tau0), the other components frozen (24), so q_d' and q_d'' jump at tau0;
    True: a degree-7 polynomial from (q_d, q_d', q_d'', q_d''')(tau0) to the target at
    rest (zero velocity, acceleration and jerk) at tau1 on the new constraints, and to rest
    at q_d + q_d' (tau1 - tau0) / 2 on the others: q_d stays C^3, so theta_d' (which holds
    q_d''') and V do not jump at tau0 or tau1 (the authors' start);
    depth_law: "cbrt_V" (the report's (22): the target is -nu V^(1/3)(tau0)),
    "sqrt_V1" (the authors' implementation: -nu sqrt(V1(tau0)), V1 = s1^T M_q s1 / 2 the
    rigid velocity part of V) or "error_sqrt_V1" (the tracking error away from the surface
    at tau0 plus nu sqrt(V1)); each capped by max_depth;
    design: "certified" (the default: V continuous at every switch outside the impact
    windows: the C^3 start of ``smooth_start`` on the new constraints only, the other
    coordinates following q_nc instead of the freeze (24); at t_f and at a release t_d the
    law of the phase before blended into the new phase's over ``switch_time``; the set's
    q_d moved to where the time-stepping holds the links; a released coordinate held while
    its force fades, then a C^3 rise; the contact force fed back as a function of the
    state; a transition resumed when its contact opens after t_f (docs/theory.md, "The
    certified design")) or "report" (the report's (22)-(24), (34) and the switch
    U_t -> U_c at t_f as written: the specification ``flexcontact reproduce`` checks);
    switch_time > 0: the hand-over time of the certified design (s).
    """

    gamma1: jax.Array
    """gamma_1 > 0 of (19)-(21): the damping of s_1 in U_r (20) and of s_2 in U (19)
    (scalar)."""
    gamma2: jax.Array
    """gamma_2 > 0 of (19)-(21), 1/s: s_1 = q~' + gamma_2 q~, s_2 = theta~' + gamma_2 theta~
    (scalar)."""
    kf: jax.Array
    """K_f > 0 of (20): the contact-force feedback K_f (P_q - P_d) (dimensionless)."""
    nu: jax.Array
    """nu >= 0 of (22): the depth nu V^(1/3)(tau_0) of the target of q_d* beyond the
    surface (units of F per J^(1/3)); 0: a tangential approach (Section 8.3)."""
    nu1: jax.Array
    """nu_1 > 0 of (25): a transition starts when the path is within nu_1 of the new
    surfaces and approaching (units of F, m for a half-plane)."""
    contact_force: jax.Array
    """nu_p > 0 of (27)/(30): the desired contact force level (N for F in metres; the unit
    of F times N/m otherwise)."""
    cubic_time: jax.Array
    """tau_1 - tau_0 of (22)-(23), s (``Reach.duration`` overrides it per transition)."""
    blend_time: jax.Array
    """After t_f, the time over which the components off the new set join the path
    q_nc (a degree-7 polynomial in the error), s."""
    detach_acceleration: jax.Array
    """a > 0, the initial acceleration of the released coordinates on the take-off
    polynomial (34) (units of F per s^2)."""
    max_depth: jax.Array
    """Cap on the depth of the target of (22) (units of F), which keeps q_d* inside the
    workspace when V(tau_0) is large."""
    switch_time: jax.Array
    """The certified design's hand-over time at t_f and t_d, s: U_r of the phase before
    fades into the new phase's over it, and a released coordinate starts its rise after
    it."""
    persist_steps: int = eqx.field(static=True)
    """Consecutive steps of positive contact force on the whole set that end a transition
    (t_f) (static)."""
    persist_time: jax.Array
    """The time those steps must also last, s (0: the count alone): a t_f that does not
    come sooner after the impacts when h is refined."""
    smooth_start: bool = eqx.field(static=True)
    """False: (22) as the report writes it (q_d' and q_d'' jump at tau_0); True: a C^3
    degree-7 start (static; see the class docstring)."""
    depth_law: str = eqx.field(static=True)
    """``"cbrt_V"`` (the report's nu V^(1/3)(tau_0)) or ``"sqrt_V1"`` (nu sqrt(V1(tau_0)),
    the authors' implementation) (static)."""
    design: str = eqx.field(static=True)
    """``"certified"`` (the default: V continuous at every switch outside the impacts) or
    ``"report"`` (the report's signals and law switches as written) (static; see the class
    docstring)."""

    def __init__(self, gamma1=10.0, gamma2=1.0, kf=0.5, nu=10.0, nu1=0.1, contact_force=2.0,
                 cubic_time=0.2, blend_time=0.5, detach_acceleration=0.2, max_depth=0.1,
                 persist_steps=3, smooth_start=False, depth_law="cbrt_V", design="certified",
                 switch_time=0.1, persist_time=0.0):
        for name, val in [("gamma1", gamma1), ("gamma2", gamma2), ("kf", kf), ("nu1", nu1),
                          ("contact_force", contact_force), ("cubic_time", cubic_time),
                          ("blend_time", blend_time),
                          ("detach_acceleration", detach_acceleration),
                          ("max_depth", max_depth), ("switch_time", switch_time)]:
            check_positive(name, val)
        check_positive("nu", nu, strict=False)
        check_int("persist_steps", persist_steps)
        check_positive("persist_time", persist_time, strict=False)
        f64 = lambda v: jnp.asarray(v, jnp.float64)  # noqa: E731
        self.gamma1, self.gamma2, self.kf = f64(gamma1), f64(gamma2), f64(kf)
        self.nu, self.nu1, self.contact_force = f64(nu), f64(nu1), f64(contact_force)
        self.cubic_time, self.blend_time = f64(cubic_time), f64(blend_time)
        self.detach_acceleration, self.max_depth = f64(detach_acceleration), f64(max_depth)
        self.persist_steps = int(persist_steps)
        self.persist_time = f64(persist_time)
        if not isinstance(smooth_start, (bool, np.bool_)):
            raise ConfigError(f"smooth_start = {smooth_start!r}: expected true or false")
        self.smooth_start = bool(smooth_start)
        if depth_law not in DEPTH_LAWS:
            raise ConfigError(f"depth_law = {depth_law!r}: expected one of "
                              f"{', '.join(map(repr, DEPTH_LAWS))}")
        self.depth_law = depth_law
        if design not in DESIGNS:
            raise ConfigError(f"design = {design!r}: expected one of "
                              f"{', '.join(map(repr, DESIGNS))}")
        self.design = design
        self.switch_time = f64(switch_time)

    @property
    def certified(self) -> bool:
        """Whether the certified design is selected."""
        return self.design == "certified"


class Segment(eqx.Module):
    """q_i(t) = P_i(s_i) + W_i(s_i) q_nc,i(t), s_i = clip((t - t0_i) / duration_i, 0, 1).

    Every desired signal of the scheme (the free path, the cubic (22), frozen components,
    blends into the path, the (34) polynomials) has this form with degree-7 P, W; a phase
    change rewrites the coefficients of some components, so the function that AD
    differentiates in time has no branch.
    """

    t0: jax.Array
    """Start time t0_i of each component's segment, s, shape ``(n,)``."""
    duration: jax.Array
    """Length of each component's segment, s, shape ``(n,)`` (> 0)."""
    p: jax.Array
    """Coefficients of P_i in ascending powers of s_i, shape ``(n, 8)`` (degree 7), in the
    task coordinates' units."""
    w: jax.Array
    """Coefficients of W_i, the weight of the path q_nc,i, shape ``(n, 8)``
    (dimensionless)."""

    def __call__(self, t, path_value):
        """q(t), shape ``(n,)``, at time t (s), with ``path_value`` = q_nc(t), shape
        ``(n,)``."""
        return segment_value(t, self.t0, self.duration, self.p, self.w, path_value)

    def replace(self, mask, t0, duration, p, w) -> Segment:
        """Components ``mask`` rewritten; the others kept."""
        n = mask.shape[0]
        t0 = jnp.broadcast_to(t0, (n,))
        duration = jnp.broadcast_to(duration, (n,))
        p = jnp.broadcast_to(p, (n, N_COEFFS))
        w = jnp.broadcast_to(w, (n, N_COEFFS))
        return Segment(jnp.where(mask, t0, self.t0), jnp.where(mask, duration, self.duration),
                       jnp.where(mask[:, None], p, self.p), jnp.where(mask[:, None], w, self.w))


def _follow_path(n):
    return Segment(jnp.zeros(n), jnp.ones(n), jnp.zeros((n, N_COEFFS)),
                   constant_coeffs(jnp.ones(n)))


def _on_path(seg: Segment, mask, t):
    return seg.replace(mask, t, 1.0, 0.0, constant_coeffs(jnp.ones(mask.shape[0])))


class SupervisorState(eqx.Module):
    """The controller's memory (all arrays, carried through the scan)."""

    phase: jax.Array
    """Index of the current phase in the task's program (``phase_labels()``), int32."""
    phase_start: jax.Array
    """When the current phase began, s."""
    transitions: jax.Array
    """Number of transitions I_k started so far, int32."""
    cycle_start: jax.Array
    """Start of the current cycle, s (the tau_0 of a transition from free motion)."""
    cycle_end: jax.Array
    """End of the current cycle, s: the next multiple of ``Task.period`` (1e9 s after its
    start for a task without a period)."""
    tau0: jax.Array
    """tau_0^k, the start of the last transition, s."""
    tau1: jax.Array
    """tau_1^k = tau_0^k + the transition time of (22), s."""
    v_tau0: jax.Array
    """V(tau_0^k) of (21) (from the step before the switch)."""
    target: jax.Array
    """The target of (22) on the new constraints, -nu V^(1/3)(tau_0^k) (or -nu
    sqrt(V1(tau_0^k))) capped at ``Gains.max_depth``, in the units of F."""
    t_impact: jax.Array
    """t_0^k, the first impact of the last transition, s."""
    t_f: jax.Array
    """t_f^k, the end of the last transition (persistent contact reached), s."""
    t_d: jax.Array
    """t_d^k, the start of the last release (detachment, Section 6), s."""
    t_end: jax.Array
    """t_d^k + epsilon, the end of the current take-off polynomial (34), s."""
    persist: jax.Array
    """Consecutive steps of positive contact force on the whole set so far (POST), int32."""
    v_prev: jax.Array
    """V of (21) at the previous step (V(tau_0) is taken from it)."""
    v1_prev: jax.Array
    """Its rigid velocity part V1 = s_1^T M(q) s_1 / 2 at the previous step (for
    ``depth_law="sqrt_V1"``)."""
    q_d: Segment
    """The desired signal q_d(t) in task coordinates, the one entering V (21)."""
    q_star: Segment
    """q_d*(t) of (22)-(24), the signal entering the control input (s_1 bar of U_t in
    (20)); equal to q_d outside the transitions."""
    handover_t0: jax.Array
    """Certified design: the last switch at which U_r handed over (t_f or t_d), s."""
    handover_d0: jax.Array
    """Certified design: (U_r, lambda_d) of the phase before minus the new phase's at
    ``handover_t0``, shape ``(n + m,)``; the offset (1 - w) (d0 + d1 (t - t0)) fades it."""
    handover_d1: jax.Array
    """Certified design: the same difference of their time derivatives, shape ``(n + m,)``."""
    t_last: jax.Array
    """The time of the previous call, s (t0 - 1 before the first)."""
    e_prev: jax.Array
    """The tracking error q - q_d (scaled task coordinates) at the previous step (for
    ``depth_law="error_sqrt_V1"``)."""
    blend_t0: jax.Array
    """Certified design: when the blend of the transition's law into the constrained
    phase's began (t_f), s (long past when none)."""
    blend_into: jax.Array
    """The phase the blend leads into (it stops if another phase begins), int32."""
    blend_phase: jax.Array
    """The transition's phase whose law is blended out, int32."""
    blend_phase_start: jax.Array
    """Its ``phase_start``, s."""
    blend_cycle_end: jax.Array
    """Its ``cycle_end``, s."""
    blend_q_d: Segment
    """Its q_d."""
    blend_q_star: Segment
    """Its q_d*."""


_NO_PERIOD_END = 1e9
#: Normal velocity (units of F per s) above which the certified design counts a touching
#: contact as separating (no contact force in the law's X'').
_SEPARATING = 1e-8


def _left_limit_time(prev: SupervisorState, t_):
    """The time at which the law of the phase ``prev`` is read at a switch at t_: just
    before its t_end when it ended on time during the last step (its segments are held
    past their end), else t_."""
    ended = (prev.t_last < prev.t_end) & (prev.t_end <= t_)
    return jnp.where(ended, prev.t_end - 1e-9 * (1.0 + jnp.abs(prev.t_end)), t_)


class SwitchingController(Controller):
    """The report's controller for a flexible-joint model, any task constraints, any task.

    Args:
        system: the ``ContactSystem``; its model a ``FlexibleJointModel``.
        task: the ``Task`` (q_nc(t) in task coordinates and its Reach/Leave events).
        gains: ``Gains``.
        constraints: 0-based indices of the system's constraints that are the task's
            constraints, in order (q_i = F_{constraints[i]}(X)); each of size 1.
        complement: the complementary coordinates c(X) (see ``TaskCoordinates``).
        flexible: True for (19)-(20); False for the rigid-joint controller (U = the
            joint torque of U_r, no flexibility compensation).
        rigid_feedback: what the rigid-joint controller measures: "motors" (theta,
            theta': collocated, the default) or "links" (X, X'). Ignored when flexible.
        coordinate_names: names of the task coordinates (records, plots).
        force_law: "27" (the report's (27), default) or "30" ((30) with the whole F of (26),
            including the terms that vanish on the constraint; measured in docs/theory.md).
        coordinate_scale: the unit of each task coordinate (``scale`` of
            ``TaskCoordinates``; the task's q_nc must be given in the same scaled
            coordinates: ``controller.coords.tip_path`` or ``TaskCoordinates`` built with
            the same scale). Records keep the unscaled units (q, q_d, q_star, q_tilde,
            lambda_d); V is that of the scaled coordinates.
        scale_reference: the configuration X for ``coordinate_scale="links"``.
        damping: the damping of the rigid part (20): ``"task"`` (the report: gamma1 s1,
            the same gain on every task coordinate) or ``"links"`` (Gamma1 s1 with
            Gamma1 = gamma1 Pi^T Pi: gamma1 on the link velocity error Pi s1, whatever the
            units of the task coordinates; V's q~ term becomes gamma2 q~^T Gamma1 q~).
            See docs/theory.md, "Damping in the metric of the links".
    """

    system: object
    """The ``ContactSystem`` (its model a ``FlexibleJointModel``)."""
    coords: TaskCoordinates
    """The task coordinates q = Q(X) of Section 3 ((12) generalised) on the model's rigid
    links, with the task's constraints first."""
    task: Task
    """The ``Task``: q_nc(t) and its Reach/Leave events."""
    gains: Gains
    """The ``Gains``."""
    sys_index: tuple[int, ...] = eqx.field(static=True)
    """For each task constraint, its row in the system's stacked constraint vector (the
    order of ``ContactSystem.gap``) (static)."""
    flexible: bool = eqx.field(static=True)
    """True: the flexible-joint law (19)-(20); False: the rigid-joint controller of Section
    8.4 (static)."""
    rigid_feedback: str = eqx.field(static=True)
    """What the rigid-joint controller reads: ``"motors"`` (theta, theta') or ``"links"``
    (X, X') (static)."""
    damping: str = eqx.field(static=True)
    """The damping of (20): ``"task"`` (gamma1 s1) or ``"links"`` (gamma1 Pi^T Pi s1)
    (static)."""
    force_law: str = eqx.field(static=True)
    """The desired contact force: ``"27"`` ((27)) or ``"30"`` ((30) with F of (26))
    (static)."""
    tables: tuple = eqx.field(static=True)
    """The task's phase program (``Task.program``) as ``(field, per-phase values)`` pairs
    of the ``Phase`` fields, indexed by the ``phase`` record (static)."""
    labels: tuple[str, ...] = eqx.field(static=True)
    """The label of each phase of the program (static; see ``phase_labels``)."""

    def __init__(self, system, task: Task, gains: Gains, constraints, complement=None,
                 flexible: bool = True, rigid_feedback: str = "motors",
                 coordinate_names=None, force_law: str = "27", coordinate_scale=None,
                 scale_reference=None, damping: str = "task"):
        model = system.model
        if force_law not in ("27", "30"):
            raise ConfigError(f"force_law = {force_law!r}: expected '27' or '30'")
        if damping not in ("task", "links"):
            raise ConfigError(f"damping = {damping!r}: expected 'task' (gamma1 s1, the "
                              "report) or 'links' (gamma1 Pi^T Pi s1)")
        if not hasattr(model, "rigid"):
            raise ConfigError("the switching controller needs a FlexibleJointModel "
                              f"(links + motors); got {type(model).__name__}")
        if not isinstance(task, Task):
            raise ConfigError(f"task must be a flexcontact.control.Task; got {task!r}")
        if not isinstance(gains, Gains):
            raise ConfigError(f"gains must be flexcontact.control.Gains; got {gains!r}")
        if rigid_feedback not in ("motors", "links"):
            raise ConfigError(f"rigid_feedback = {rigid_feedback!r}: expected 'motors' or "
                              "'links'")
        constraints = [int(i) for i in constraints]
        n_obj = len(system.constraints)
        if len(set(constraints)) != len(constraints):
            raise ConfigError(f"constraints = {constraints}: each constraint at most once")
        offsets = np.cumsum([0] + [c.size for c in system.constraints])
        for i in constraints:
            if not 0 <= i < n_obj:
                raise ConfigError(f"constraints: {i} is not a constraint of the system "
                                  f"(0 <= index < {n_obj})")
            if system.constraints[i].size != 1:
                raise ConfigError(f"constraints: system constraint {i} has size "
                                  f"{system.constraints[i].size}; task constraints are scalar")
        self.system = system
        self.coords = TaskCoordinates(model.rigid, [system.constraints[i] for i in constraints],
                                      complement, coordinate_names, scale=coordinate_scale,
                                      reference=scale_reference)
        self.task = task
        self.gains = gains
        self.sys_index = tuple(int(offsets[i]) for i in constraints)
        self.flexible = bool(flexible)
        self.rigid_feedback = rigid_feedback
        self.force_law = force_law
        self.damping = damping
        names = task.names or tuple(system.constraint_names()[offsets[i]] for i in constraints)
        program = task.program(self.coords.n, self.coords.m, names)
        self.labels = tuple(ph.label for ph in program)
        self.tables = tuple({
            "mode": tuple(int(ph.mode) for ph in program),
            "active": tuple(ph.active for ph in program),
            "new": tuple(ph.new for ph in program),
            "released": tuple(ph.released for ph in program),
            "exit": tuple(int(ph.exit) for ph in program),
            "exit_arg": tuple(ph.exit_arg for ph in program),
            "exit_set": tuple(ph.exit_set for ph in program),
            "next": tuple(ph.next for ph in program),
            "release_duration": tuple(ph.release_duration for ph in program),
            "ramp": tuple(ph.ramp for ph in program),
            "transition_time": tuple(ph.transition_time for ph in program),
            # The transition (POST phase) that a constrained phase follows, -1 if none:
            # where the certified design resumes when the contact of the set is lost.
            "resume": tuple(next((q for q, pq in enumerate(program)
                                  if pq.next == k and pq.mode == MODE.POST), -1)
                            if ph.mode == MODE.CONSTRAINED else -1
                            for k, ph in enumerate(program)),
        }.items())

    # ----- helpers ---------------------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of links n (= task coordinates, = motor torques)."""
        return self.system.model.n

    @property
    def m(self) -> int:
        """Number of task constraints m (the first m task coordinates)."""
        return self.coords.m

    @property
    def period(self):
        """Length of one cycle of the task (s), or None."""
        return self.task.period

    def loop_rate(self, q):
        """The fastest decay rate of the loops the input closes at the state ``q`` (its
        first n entries the links), 1/s, jittable: the largest of gamma1 / lambda_min(J)
        on the motors (J s2' = -gamma1 s2 + ..., (19); flexible law only) and the largest
        eigenvalue of M(q)^-1 Gamma1 (the damping of s1 in (20), Gamma1 = gamma1 or
        gamma1 Pi^T Pi). The input is held over a step, so ``simulate`` warns when h times
        this rate exceeds 1 at the initial state or at a configuration of ``check_path``
        that the run reaches (``_loop_rate``). Measured in 200 random runs:
        flexible-joint-stop finite up to h gamma1 / J = 1.2 and diverging from 1.5;
        three-link-floor (lambda_min(M(q)) = 0.0127) finite up to h gamma1 /
        lambda_min(M(q)) = 1.54, failing from 1.65."""
        rates = [largest_generalized_eigenvalue(a, b) for a, b in self.loop_rate_terms(q)]
        return functools.reduce(jnp.maximum, rates)

    def loop_rate_terms(self, q):
        """The pairs (A, B) whose largest eigenvalue of A^-1 B ``loop_rate`` takes the
        largest of: (M(q), Gamma1) of the links and, for the flexible law, (J,
        gamma1 I) of the motors (its largest eigenvalue gamma1 / lambda_min(J)).
        Jittable, and without a LAPACK call: ``simulate`` computes the eigenvalues with
        NumPy (``control_rate``), so that its compiled program of the initial quantities
        needs no LAPACK kernels."""
        n = self.n
        x = jnp.asarray(q, jnp.float64)[:n]
        _, _, mq, _, _, pi = self.coords.transformed(x, jnp.zeros(n))
        g1 = jnp.asarray(self._gamma1(pi))
        g1 = g1 * jnp.eye(n) if g1.ndim == 0 else g1
        pairs = [(mq, g1)]
        if self.flexible:
            motors = jnp.asarray(self.system.model.motor_inertia)
            pairs.append((motors, self.gains.gamma1 * jnp.eye(motors.shape[0])))
        return tuple(pairs)

    def sampling_rate(self, q) -> float:
        """``loop_rate(q)`` as a number (compiled once per controller structure)."""
        return float(_loop_rate_jit(self, jnp.asarray(q, jnp.float64)))

    def _tab(self, name, phase):
        return jnp.asarray(np.asarray(dict(self.tables)[name]))[phase]

    def _task_values(self, values):
        return jnp.stack([values[i] for i in self.sys_index])

    def _to_system(self, task_values):
        """A per-task-constraint vector (values or a mask) as a vector over the system's
        constraints, zero (False) off the task."""
        task_values = jnp.asarray(task_values)
        out = jnp.zeros((self.system.n_constraints,), task_values.dtype)
        return out.at[jnp.asarray(self.sys_index)].set(task_values)

    def q_nc(self, t):
        """The task's unconstrained desired motion q_nc(t) at time t (s), in task
        coordinates, shape ``(n,)``, float64."""
        return jnp.asarray(self.task.q_nc(t), jnp.float64)

    def desired(self, t, cs: SupervisorState):
        """(q_d(t), q_d*(t)) in task coordinates."""
        path = self.q_nc(t)
        return cs.q_d(t, path), cs.q_star(t, path)

    def phase_labels(self) -> list[str]:
        """The labels of the task's phases, indexed by the ``phase`` record ("free motion",
        "transition to {floor}, before its first impact", ...)."""
        return list(self.labels)

    # ----- the law ---------------------------------------------------------------------
    def _law_parts(self, t, cs, lam_state):
        """The pieces of U_r that do not vary along the motion: masks, the force fed back
        (P_q of (20)) and the desired force level."""
        g = self.gains
        mode = self._tab("mode", cs.phase)
        active = self._tab("active", cs.phase)[: self.m]
        # The desired force acts on the phase's whole set, touching or not: a contact that
        # opened in a transient is pressed back (with the touching constraints only, a
        # tip that lifted off hovered at the rate gamma2 above the surface).
        # During a transition the constraints being reached get no force feedback (U_t after
        # the first impact, (20)); those already active before it (a corner) keep U_c.
        force_mask = active & ~self._tab("new", cs.phase)[: self.m]
        ramp = self._tab("ramp", cs.phase)[: self.m]
        span = cs.cycle_end - cs.phase_start
        # Forces in the units of the task coordinates: lambda_q = scale * lambda for
        # q_i = F_i / scale_i (the generalized force of F_i on q_i).
        sp = self.coords.scale[: self.m]
        lam_meas = jnp.where(force_mask, sp * self._task_values(lam_state), 0.0)

        def nu_level(tt):
            # A ramp over a phase of (nearly) zero length is already at zero.
            frac = jnp.where(span > 1e-6, unit_clip((cs.cycle_end - tt) / jnp.maximum(span, 1e-6)),
                             0.0)
            return sp * g.contact_force * jnp.where(ramp, frac, 1.0)

        return mode, force_mask, lam_meas, nu_level

    def _rigid_law(self, phase, mode, force_mask, lam_meas, nu_level, spring: bool,
                   lam_fn=None):
        """U_r of (20) (and lambda_d of (30)) as a function of the state and the desired
        signals: (X, X', theta, q_d, q_d', q_d'', q_d*, q_d*', t) -> [U_r, lambda_d].
        ``lam_fn``: the contact force fed back (P_q) as a function of (X, X', theta), so
        that U_r's derivatives along the motion (theta_d', theta_d'') hold its rate; None:
        ``lam_meas``, held."""
        g = self.gains
        coords = self.coords
        kmat = self.system.model.stiffness if spring else jnp.zeros((self.n, self.n))
        post = mode == MODE.POST
        new_set = self._tab("new", phase)

        def fn(x, xdot, theta, qd0, qd1, qd2, qs0, qs1, tt):
            q, qdot, mq, cq, gq, pi = coords.transformed(x, xdot)
            if spring:
                _, p1 = stiffness_terms_16(q, x, theta, pi, kmat)
            else:
                p1 = jnp.zeros(self.n)
            e, _, s1, qr1, qr2 = tracking_errors(q, qdot, qd0, qd1, qd2, g.gamma2)
            sbar = (qdot - qs1) + g.gamma2 * (q - qs0)
            g1 = self._gamma1(pi)
            u_nc = rigid_law_20(mq, cq, gq, p1, qr1, qr2, jnp.where(post, sbar, s1), g1)
            # (27), the algebraic loop through theta~ broken with theta~ = 0 (docs/theory.md);
            # a unilateral contact can only push. force_law = "30": (30) with the full F.
            if self.force_law == "27":
                # (27)'s (s1)_n-p are the free coordinates': a coordinate being reached in a
                # corner transition is mid-impact, not free (its s1 jumps at every impact).
                s1_free = jnp.where(new_set, 0.0, s1)
                lam_d = desired_force_27(mq, cq, s1_free, jnp.zeros(self.n), kmat,
                                         nu_level(tt), g.kf, force_mask, g1)
            else:
                f26 = closed_loop_force_26(mq, qr2, cq, s1, e, jnp.zeros(self.n), kmat, g1)
                lam_d = desired_force_30(mq, f26, nu_level(tt), g.kf, force_mask)
            lam_d = jnp.maximum(lam_d, 0.0)
            # No force feedback while impacts go on ((20)): after a first impact the
            # constraints already active keep -P_d only.
            meas = lam_meas
            if lam_fn is not None:
                sp = coords.scale[: self.m]
                meas = jnp.where(force_mask, sp * self._task_values(lam_fn(x, xdot, theta)),
                                 0.0)
            lam_fb = jnp.where(post, lam_d, meas)
            u_r = u_nc + force_terms_20(lam_d, lam_fb, g.kf, self.n)
            return jnp.concatenate([u_r, lam_d / coords.scale[: self.m]])

        return fn

    def _gamma1(self, pi):
        """The damping gain of (20): gamma1 (``damping="task"``) or gamma1 Pi^T Pi
        (``damping="links"``)."""
        if self.damping == "links":
            return self.gains.gamma1 * (pi.T @ pi)
        return self.gains.gamma1

    def _rigid_controller_terms(self, q, v, cs, parts, ref, star, t_):
        """The rigid-joint controller of Section 8.4: U = Pi^T U_r of (20) on the motors,
        V = s1' M s1 / 2 + gamma2 q~' Gamma1 q~ (u, V, record pieces)."""
        g, n = self.gains, self.n
        x, xdot, th, thdot = q[:n], v[:n], q[n:], v[n:]
        xh, xhd = (th, thdot) if self.rigid_feedback == "motors" else (x, xdot)
        fn = self._rigid_law(cs.phase, *parts, spring=False)
        out = fn(xh, xhd, th, ref[0], ref[1], ref[2], star[0], star[1], t_)
        ur, lam_d = out[:n], out[n:]
        qq, qqd, mq, _, _, pi = self.coords.transformed(xh, xhd)
        e, e1, s1, _, _ = tracking_errors(qq, qqd, ref[0], ref[1], ref[2], g.gamma2)
        u = self.coords.jacobian(xh).T @ ur  # joint torques: Pi^T tau = U_r
        g1 = self._gamma1(pi)
        v_val = 0.5 * s1 @ mq @ s1 + (g.gamma2 * (e @ g1 @ e) if self.damping != "task"
                                      else g.gamma1 * g.gamma2 * e @ e)
        nan = jnp.full(n, jnp.nan)
        rec = dict(theta_d=nan, theta_d_dot=nan, theta_d_ddot=nan, lambda_d=lam_d,
                   V1=0.5 * s1 @ mq @ s1,
                   q=qq, q_tilde=e, q_tilde_dot=e1, theta_tilde=nan, theta_tilde_dot=nan)
        return u, v_val, rec

    def _link_dynamics(self, x, xdot, theta):
        """What the contact force and the link acceleration are made of: (W, the
        constraints' velocity term, M, the force on the links K (theta - X) + F(X, X'));
        ``_terms`` traces it once, and differentiates it along the motion once."""
        rigid = self.system.model.rigid
        w, fdot = constraint_terms(self.system, x, xdot)
        force = self.system.model.stiffness @ (theta - x) + rigid.free_force(x, xdot)
        return w, fdot, rigid.mass_matrix(x), force

    def _references(self, t, cs: SupervisorState, order: int):
        """(q_d, q_d', ..., q_d^(order)) and (q_d*, ..., q_d*^(order - 1)) at t: q_d and q_d*
        share one Taylor pass (their q_nc(t) and clipped times)."""
        both = time_derivatives(lambda tt: self.desired(tt, cs), t, order)
        return tuple(d[0] for d in both), tuple(d[1] for d in both[:order])

    def _law_series(self, t, cs: SupervisorState, lam_now, curve, order: int):
        """U_r of (20) with lambda_d (one vector), and its first two time derivatives
        along the state's curve ``curve`` = ((X, X', theta), their first and second
        derivatives), for the phase and signals of ``cs``. theta'' is not known yet (it
        depends on U): its coefficient is zero here, and B theta'' (B = dU_r/dtheta) is
        added once it is solved for. Returns (fn, primals, (out0, out1, out2), q_d and its
        derivatives). ``lam_now``: the contact force (held along the motion), or a function
        (X, X', theta) -> it (differentiated along the motion with the law: certified)."""
        (x, xdot, th), (_, acc, thdot), (_, jerk, _) = curve
        lam_fn = lam_now if callable(lam_now) else None
        lam_state = lam_fn(x, xdot, th) if lam_fn is not None else lam_now
        mode, force_mask, lam_meas, nu_level = self._law_parts(t, cs, lam_state)
        fn = self._rigid_law(cs.phase, mode, force_mask, lam_meas, nu_level, spring=True,
                             lam_fn=lam_fn)
        ref, star = self._references(t, cs, order)
        t_ = jnp.asarray(t, jnp.float64)
        primals = (x, xdot, th, ref[0], ref[1], ref[2], star[0], star[1], t_)
        d1 = (xdot, acc, thdot, ref[1], ref[2], ref[3], star[1], star[2], jnp.ones(()))
        d2 = (acc, jerk, jnp.zeros_like(th), ref[2], ref[3], ref[4], star[2], star[3],
              jnp.zeros(()))
        return fn, primals, curve_derivatives(fn, primals, d1, d2), ref

    def _handover(self, t, cs: SupervisorState, prev, lam_now, curve, new_out):
        """The certified design's hand-over of U_r at t_f and t_d: at the switch, the
        difference (d0, d1) between the law of the phase before (with its own hand-over
        offset) and the new phase's, in value and rate; afterwards the offset
        c(t) = (1 - w) (d0 + d1 (t - t0)), w = smoothstep((t - t0) / switch_time), added
        to U_r, so that U_r and U_r' (hence theta_d, theta_d' and V) are continuous.
        Returns (the offset and its two time derivatives, (t0, d0, d1))."""
        g = self.gains
        t_ = jnp.asarray(t, jnp.float64)

        def offset(cs_, tt):
            tau = tt - cs_.handover_t0
            w = smoothstep5(tau / g.switch_time)
            return (1.0 - w) * (cs_.handover_d0 + cs_.handover_d1 * tau)

        fields = (cs.handover_t0, cs.handover_d0, cs.handover_d1)
        if prev is not None:
            old_mode = self._tab("mode", prev.phase)
            new_mode = self._tab("mode", cs.phase)
            # t_f and the start of a release are blended (``_blend``); the others hand
            # over by this offset.
            hands = (cs.phase != prev.phase) & (new_mode != MODE.RELEASE) & (
                ((old_mode == MODE.POST) & (new_mode != MODE.CONSTRAINED))
                | ((new_mode == MODE.POST) & (old_mode == MODE.CONSTRAINED)))

            # A phase that ends on time (t_end, passed during the last step) is handed
            # over from its law's left limit: its segments end there, and past their end
            # they are held (q_d'' of a segment ending on a moving path drops to 0 there).
            # Its references are read just before t_end (the state stays at t): the law
            # applied over the last step, continued, up to O(h).
            t_old = _left_limit_time(prev, t_)

            def difference():
                _, _, (o0, o1, _), _ = self._law_series(t_old, prev, lam_now, curve, 4)
                p0, p1 = time_derivatives(lambda tt: offset(prev, tt), t_, 1)
                return t_, o0 + p0 - new_out[0], o1 + p1 - new_out[1]

            fields = jax.lax.cond(hands, difference, lambda: fields)
        cs_new = eqx.tree_at(lambda s_: (s_.handover_t0, s_.handover_d0, s_.handover_d1),
                             cs, fields)
        return time_derivatives(lambda tt: offset(cs_new, tt), t_, 2), fields

    def _start_blend(self, t_, prev: SupervisorState, cs: SupervisorState):
        """At t_f (POST -> CONSTRAINED) and at the start of a release: keep the phase
        before's law for the blend (``_blend``). Its desired signals are kept as their
        degree-7 Taylor continuation from just before the switch (a phase that ends on time
        holds its segments past its end: their continuation is the law it applied)."""
        old_mode = self._tab("mode", prev.phase)
        new_mode = self._tab("mode", cs.phase)
        start = (cs.phase != prev.phase) & (((old_mode == MODE.POST)
                                             & (new_mode == MODE.CONSTRAINED))
                                            | (new_mode == MODE.RELEASE))
        t_old = _left_limit_time(prev, t_)

        def snapshot():
            both = time_derivatives(lambda tt: self.desired(tt, prev), t_old, N_COEFFS - 1)
            fact = [float(math.factorial(k)) for k in range(N_COEFFS)]
            n = self.n
            zeros = jnp.zeros((n, N_COEFFS))

            def taylor(j):
                coeffs = jnp.stack([both[k][j] / fact[k] for k in range(N_COEFFS)], axis=-1)
                return Segment(jnp.full(n, t_old), jnp.ones(n), coeffs, zeros)

            return eqx.tree_at(
                lambda s: (s.blend_t0, s.blend_into, s.blend_phase, s.blend_phase_start,
                           s.blend_cycle_end, s.blend_q_d, s.blend_q_star), cs,
                (t_, cs.phase, prev.phase, prev.phase_start, prev.cycle_end, taylor(0),
                 taylor(1)))

        return jax.lax.cond(start, snapshot, lambda: cs)

    def _blend(self, t_, cs: SupervisorState, lam_now, curve, outs, b_th):
        """The certified design's t_f: over ``switch_time`` after it, U_r (with lambda_d)
        is w U_new + (1 - w) U_old, both laws evaluated along the motion (U_old: the
        transition's, from the state it had at t_f), w = smoothstep5: U_r and its first
        two derivatives are continuous at t_f, with no extrapolated offset. Returns the
        blended (U_r series, dU_r/dtheta)."""
        g = self.gains
        n = self.n
        blending = (t_ - cs.blend_t0 < g.switch_time) & (cs.phase == cs.blend_into)

        def blended():
            old = eqx.tree_at(lambda s_: (s_.phase, s_.phase_start, s_.cycle_end, s_.q_d,
                                          s_.q_star), cs,
                              (cs.blend_phase, cs.blend_phase_start, cs.blend_cycle_end,
                               cs.blend_q_d, cs.blend_q_star))
            fo, po, oo, _ = self._law_series(t_, old, lam_now, curve, 4)
            bo = jax.jacfwd(fo, argnums=2)(*po)[:n]
            w0, w1, w2 = time_derivatives(
                lambda tt: smoothstep5((tt - cs.blend_t0) / g.switch_time), t_, 2)
            d0, d1, d2 = (outs[k] - oo[k] for k in range(3))
            mixed = (oo[0] + w0 * d0, oo[1] + w0 * d1 + w1 * d0,
                     oo[2] + w0 * d2 + 2.0 * w1 * d1 + w2 * d0)
            return mixed, bo + w0 * (b_th - bo)

        return jax.lax.cond(blending, blended, lambda: (tuple(outs), b_th))

    def _terms(self, t, q, v, cs: SupervisorState, contact, prev=None):
        """Everything of (19)-(21) at one instant: returns (u, V, record pieces). ``prev``:
        the supervisor's state before this step's switch (the certified design's hand-over
        of U_r is computed from it when a phase ends)."""
        g = self.gains
        model = self.system.model
        n = self.n
        x, xdot, th, thdot = q[:n], v[:n], q[n:], v[n:]
        kmat, jmat = model.stiffness, model.motor_inertia
        # The contact force of the touching constraints from the state (the acceleration-
        # level LCP): P_q of (20) and the force in the link acceleration. The measured
        # percussion over a step, P / h, is an impulse spike at an impact step.
        touching = contact.active | (contact.gap <= 0.0)
        dyn = self._link_dynamics(x, xdot, th)
        if g.certified:
            # A contact that separates (its normal velocity positive: a release lifting
            # off a surface the time-stepping left a few micrometres inside) carries no
            # force: counting it one would put a force in X'' that the links do not feel.
            touching = touching & (dyn[0].T @ xdot <= _SEPARATING)

        def contact_force(w, fdot, mass, force):
            return state_contact_force(mass, w, fdot, force, touching)

        lam_now = contact_force(*dyn)
        t_ = jnp.asarray(t, jnp.float64)

        if not self.flexible:
            parts = self._law_parts(t, cs, lam_now)
            ref, star = self._references(t, cs, 2)
            return self._rigid_controller_terms(q, v, cs, parts, ref, star, t_)

        def link_acc(w, mass, force, lam):
            return small_solve(mass, force + w @ lam)

        # X'' from the state, the touching constraints' force from the acceleration-level
        # LCP. The jerk: on a persistent contact (constrained phases) with that force
        # differentiated along the motion too (the jerk is then tangent to the closed
        # constraint); while impacts go on, with the force held (its rate is meaningless
        # for a contact that is still approaching).
        mode = self._tab("mode", cs.phase)
        w, _, mass, force = dyn
        acc = link_acc(w, mass, force, lam_now)
        _, d_dyn = jax.jvp(self._link_dynamics, (x, xdot, th), (xdot, acc, thdot))
        _, lam_rate = jax.jvp(contact_force, dyn, d_dyn)
        persistent = (mode == MODE.CONSTRAINED) | (mode == MODE.RELEASE)
        _, jerk = jax.jvp(link_acc, (w, mass, force, lam_now),
                          (d_dyn[0], d_dyn[2], d_dyn[3], jnp.where(persistent, lam_rate, 0.0)))
        curve = ((x, xdot, th), (xdot, acc, thdot), (acc, jerk, jnp.zeros(n)))
        # Certified: the force fed back is the state's contact force as a function of the
        # state, so that theta_d' and theta_d'' hold its rate (held, they miss K_f P_q' and
        # V's theta~ is driven while the force changes).
        def holding(xx, vv, tt):
            ww, fd, ms, fo = self._link_dynamics(xx, vv, tt)
            return holding_contact_force(ms, ww, fd, fo, touching)

        lam_arg = holding if g.certified else lam_now
        fn, primals, outs, ref = self._law_series(t, cs, lam_arg, curve, 4)
        b_th = jax.jacfwd(fn, argnums=2)(*primals)[:n]
        handover = None
        if g.certified:
            outs, b_th = self._blend(t_, cs, lam_arg, curve, outs, b_th)
            (c0, c1, c2), handover = self._handover(t, cs, prev, lam_arg, curve, outs)
            outs = (outs[0] + c0, outs[1] + c1, outs[2] + c2)
        out0, out1, out2 = outs
        ur, lam_d = out0[:n], out0[n:]
        ur1, ur2_rest = out1[:n], out2[:n]
        qq, qqd, mq, _, _, pi = self.coords.transformed(x, xdot)
        z = x - qq
        qd0, qd1, qd2 = ref[0], ref[1], ref[2]
        e, e1, s1, _, _ = tracking_errors(qq, qqd, qd0, qd1, qd2, g.gamma2)
        kinv = lambda r: small_solve(kmat, r)  # noqa: E731
        th_d = qd0 + kinv(ur)
        th_d1 = qd1 + kinv(ur1)
        tt_, tt1 = th - th_d, thdot - th_d1
        s2 = tt1 + g.gamma2 * tt_
        # The motor acceleration theta'' solves J theta'' = U - K (theta - X) with U of
        # (19), whose theta_d'' = q_d'' + K^-1 (U_r''|theta''=0 + B theta''): linear in theta''.
        c0 = (jmat @ (qd2 + kinv(ur2_rest) - g.gamma2 * tt1) + kmat @ (th_d - qd0)
              - g.gamma1 * s2 - kmat @ z - kmat @ (th - x))
        th_acc = small_solve(jmat - jmat @ kinv(b_th), c0)
        th_d2 = qd2 + kinv(ur2_rest + b_th @ th_acc)
        u = motor_law_19(jmat, kmat, qd0, th_d, th_d2, tt1, s2, z, g.gamma1, g.gamma2)
        v_val = lyapunov_21(mq, jmat, kmat, s1, s2, e, tt_, g.gamma1, g.gamma2,
                            self._gamma1(pi) if self.damping != "task" else None)
        rec = dict(theta_d=th_d, theta_d_dot=th_d1, theta_d_ddot=th_d2, lambda_d=lam_d,
                   V1=0.5 * s1 @ mq @ s1, q=qq,
                   q_tilde=e, q_tilde_dot=e1, theta_tilde=tt_, theta_tilde_dot=tt1)
        if handover is not None:
            rec["_handover"] = handover
        return u, v_val, rec

    def task_set(self, phase):
        """B_k of the phase as a mask over the system's constraints (the set under force
        control: empty in free motion, the previous set before a first impact)."""
        return self._to_system(self._tab("active", phase)[: self.m])

    def lyapunov_value(self, t, q, v, cs, contact):
        """V of (21) at the current instant and phase."""
        return self._terms(t, q, v, cs, contact)[1]

    # ----- supervisor ------------------------------------------------------------------
    def init(self, t0, q0, v0, system):
        """The initial ``SupervisorState`` at t0 (s): phase 0 (free motion), every
        switching instant at t0, q_d = q_d* = q_nc, the cycle ending at the next multiple
        of the period. ``q0``, ``v0`` and ``system`` are not used."""
        n = self.n
        z = jnp.asarray(t0, jnp.float64)
        end = (jnp.floor(z / self.period) + 1.0) * self.period if self.task.periodic else (
            z + _NO_PERIOD_END)
        follow = _follow_path(n)
        i0 = jnp.asarray(0, jnp.int32)
        return SupervisorState(
            phase=i0, phase_start=z, transitions=i0, cycle_start=z, cycle_end=end, tau0=z,
            tau1=z, v_tau0=jnp.zeros(()), target=jnp.zeros(()), t_impact=z, t_f=z, t_d=z,
            t_end=z, persist=i0, v_prev=jnp.zeros(()), v1_prev=jnp.zeros(()), q_d=follow,
            q_star=follow, handover_t0=z, handover_d0=jnp.zeros(n + self.m),
            handover_d1=jnp.zeros(n + self.m), t_last=z - 1.0,
            e_prev=jnp.zeros(n), blend_t0=z - 1e6, blend_into=i0, blend_phase=i0,
            blend_phase_start=z, blend_cycle_end=end, blend_q_d=follow, blend_q_star=follow)

    def _exit_fires(self, t, cs, contact, qnc, qnc1):
        """Whether the current phase ends at t, and the updated persistence counter."""
        g = self.gains
        m = self.m
        ph = cs.phase
        mode = self._tab("mode", ph)
        ex = self._tab("exit", ph)
        arg = self._tab("exit_arg", ph)
        es = self._tab("exit_set", ph)[:m]
        dwell = t - cs.phase_start
        imp = self._task_values(contact.impulse)
        force = self._task_values(contact.force)
        qp, qp1 = qnc[:m] * self.coords.scale[:m], qnc1[:m]
        approach = jnp.all(jnp.where(es, (qp <= g.nu1) & (qp1 < 0), True)) & (dwell >= arg)
        reentry = jnp.all(jnp.where(es, (qp >= 0) & (qp1 > 0), True)) & (dwell >= arg)
        if self.task.periodic:
            k_start = jnp.floor(cs.phase_start / self.period) * self.period
            timed = t >= k_start + arg
        else:
            timed = t >= arg
        new = self._tab("new", ph)[:m]
        both = self._tab("active", ph)[:m]
        first_impact = jnp.any(new & (imp > 0))
        on_all = jnp.all(jnp.where(both, force > 0, True))
        persist = jnp.where(mode == MODE.POST, jnp.where(on_all, cs.persist + 1, 0),
                            cs.persist).astype(jnp.int32)
        # t_f: persist_steps consecutive steps, lasting persist_time (the step is
        # t - t_last; 1e-9 s absorbs the rounding of a sum of steps).
        persisted = ((persist >= g.persist_steps)
                     & (persist * (t - cs.t_last) >= g.persist_time - 1e-9))
        # A transition past its stall time (micro-impacts that never give persist_steps
        # of contact in a row) takes any step with contact on its whole set as t_f; the
        # run is flagged TRANSITION_STALLED where the time passed (``__call__``).
        persisted = persisted | ((mode == MODE.POST) & on_all & (persist > 0)
                                 & (t - cs.tau0 >= self.task.stall_time))
        fires = jnp.stack([
            jnp.asarray(False), approach, timed, reentry, dwell >= arg, t >= cs.cycle_end,
            first_impact, persisted, t >= cs.t_end])
        return fires[ex], persist

    def _pre_state(self, t_, cs, base, nxt, mode, qd, zeros_p):
        """The supervisor's state on entering a transition (PRE) at t_: q_d* of (22)-(24)
        from q_d = ``qd`` (value and three derivatives) towards the target depth; and the
        end of the cycle a transition from free motion opens."""
        g = self.gains
        qd0, qd1, qd2, qd3 = qd
        everything = jnp.ones(self.n, bool)
        new = self._tab("new", nxt)
        tab_time = self._tab("transition_time", nxt)
        ttime = jnp.where(tab_time > 0, tab_time, g.cubic_time)
        if g.depth_law == "cbrt_V":
            depth = g.nu * jnp.cbrt(jnp.maximum(cs.v_prev, 0.0))
        else:
            depth = g.nu * jnp.sqrt(jnp.maximum(cs.v1_prev, 0.0))
        # The target depth is a distance in units of F; "error_sqrt_V1" adds how far the
        # links are from q_d on the far side of the surface at tau_0 (e_i > 0), so that
        # the tracking error, which decays at gamma2, does not keep the links off the
        # surface (|e| <= sqrt(V / (gamma1 gamma2)): the depth still vanishes with V).
        depth = jnp.minimum(depth, g.max_depth)
        depth_q = depth / self.coords.scale
        if g.depth_law == "error_sqrt_V1":
            depth_q = jnp.minimum(depth_q + jnp.maximum(cs.e_prev, 0.0),
                                  g.max_depth / self.coords.scale)
            depth = jnp.max(jnp.where(new, depth_q * self.coords.scale, 0.0))
        if g.certified:
            # Only the new constraints leave q_d, on a C^3 start; the other coordinates
            # keep their signal (the path, or the surface for constraints already active).
            star_p = hermite_coeffs(ttime, (qd0, qd1, qd2, qd3), (-depth_q,))
            star = cs.q_d.replace(new, t_, ttime, star_p, zeros_p)
        else:
            if g.smooth_start:
                end = jnp.where(new, -depth_q, qd0 + 0.5 * ttime * qd1)
                star_p = hermite_coeffs(ttime, (qd0, qd1, qd2, qd3), (end,))
            else:
                star_p = jnp.where(new[:, None], cubic22_coeffs(qd0, -depth_q),
                                   constant_coeffs(qd0))
            star = cs.q_star.replace(everything, t_, ttime, star_p, zeros_p)
        from_free = mode == MODE.FREE
        if self.task.periodic:
            c_end = (jnp.floor(t_ / self.period) + 1.0) * self.period
        else:
            c_end = t_ + _NO_PERIOD_END
        pre = eqx.tree_at(
            lambda s: (s.transitions, s.tau0, s.tau1, s.v_tau0, s.target, s.q_d, s.q_star,
                       s.cycle_start, s.cycle_end),
            base, (cs.transitions + 1, t_, t_ + ttime, cs.v_prev, -depth, star, star,
                   jnp.where(from_free, t_, cs.cycle_start),
                   jnp.where(from_free, c_end, cs.cycle_end)))
        return pre, c_end

    def _switch(self, t, cs: SupervisorState, contact) -> SupervisorState:
        """Apply the phase change that is due at time t (at most one per step).

        Whether the phase ends needs q_nc and its rate only; the state of the next phase
        (its segments, their derivatives, the cubic (22)) is computed in the branch of a
        ``lax.cond`` taken when it does (the C backend skips it at the other steps; the
        XLA target of the scalarizer and ``vmap`` compute both branches and select)."""
        t_ = jnp.asarray(t, jnp.float64)
        qnc, qnc1 = time_derivatives(self.q_nc, t_, 1)
        fire, persist = self._exit_fires(t_, cs, contact, qnc, qnc1)
        stay = eqx.tree_at(lambda s: s.persist, cs, persist)
        if self.gains.certified:
            # No switch while a blend into this phase goes on: the law applied is the
            # blend, and the next hand-over starts from a single law (a phase entered late,
            # after its cycle's end, would otherwise be left at the next step; measured:
            # V 1.5e-6 -> 1.3e-2 at flexible-joint-stop's release at h/4).
            blending = (t_ - cs.blend_t0 < self.gains.switch_time) & (cs.phase == cs.blend_into)
            fire = fire & ~blending
            # A constrained phase whose contact opened (a constraint of its set off the
            # surface, no percussion: a rebound after t_f) was entered too early: the
            # transition resumes (its POST phase, the same q_d), and t_f is reached again
            # once the contact persists. Impacts after it belong to the transition.
            back = self._tab("resume", cs.phase)
            on_set = self._tab("active", cs.phase)[: self.m]
            opened = jnp.any(on_set & (self._task_values(contact.gap) > 0.0)
                             & ~self._task_values(contact.active))
            lost = ~fire & ~blending & (back >= 0) & opened
            # The input's q_d* on the set aims at the transition's target beyond the
            # surface again (on the surface, the links would only approach it at gamma2).
            set_n = self._tab("active", cs.phase)
            star = cs.q_star.replace(set_n, t_, 1.0, constant_coeffs(cs.target / self.coords.scale),
                                     0.0)
            resumed = eqx.tree_at(lambda s: (s.phase, s.persist, s.q_star), cs,
                                  (jnp.maximum(back, 0).astype(jnp.int32),
                                   jnp.asarray(0, jnp.int32), star))
            stay = jax.tree_util.tree_map(lambda a, b: jnp.where(lost, a, b), resumed, stay)
        return jax.lax.cond(fire, lambda: self._enter_next(t_, cs), lambda: stay)

    def _enter_next(self, t_, cs: SupervisorState) -> SupervisorState:
        """The supervisor's state on entering the next phase of the program at t_."""
        g = self.gains
        n = self.n
        qnc, qnc1, qnc2, qnc3 = time_derivatives(self.q_nc, t_, 3)
        qd0, qd1, qd2, qd3 = time_derivatives(lambda tt: self.desired(tt, cs)[0], t_, 3)
        ph = cs.phase
        mode = self._tab("mode", ph)
        nxt = self._tab("next", ph)
        nmode = self._tab("mode", nxt)
        active_n = self._tab("active", nxt)
        zeros_p = jnp.zeros((n, N_COEFFS))
        base = eqx.tree_at(lambda s: (s.phase, s.phase_start, s.persist), cs,
                           (nxt.astype(jnp.int32), t_, jnp.asarray(0, jnp.int32)))

        # PRE: (22)-(24) on the new constraints, the other components frozen; a transition
        # from free motion opens a new cycle.
        pre, c_end = self._pre_state(t_, cs, base, nxt, mode, (qd0, qd1, qd2, qd3), zeros_p)

        # Leaving a phase: after a transition (t_f) the components off the new set join
        # the path (a degree-7 polynomial in the error q_d - q_nc, with its first three
        # derivatives, to zero over blend_time); after a
        # release the released components follow the path (their polynomial ended on it).
        released_now = self._tab("released", ph) & (mode == MODE.RELEASE)
        rel = self._tab("released", nxt)
        err = hermite_coeffs(g.blend_time, (qd0 - qnc, qd1 - qnc1, qd2 - qnc2, qd3 - qnc3),
                             (jnp.zeros(n),))
        seg = cs.q_d.replace(~active_n & ~rel & (mode == MODE.POST), t_, g.blend_time, err,
                             constant_coeffs(jnp.ones(n)))
        seg = _on_path(seg, released_now, t_)
        t_f = jnp.where(mode == MODE.POST, t_, cs.t_f)

        # POST: q_d set on the surfaces at the first impact; its other components are those
        # of q_d* ("(q_d)_n-p = (q_d*)_n-p during the transition phases", Section 4.3).
        post = eqx.tree_at(lambda s: (s.t_impact, s.q_d), base,
                           (t_, cs.q_star.replace(active_n, t_, 1.0, 0.0, 0.0)))

        # CONSTRAINED: on the set, q_d = 0. The certified design holds it where the
        # time-stepping holds the links at t_f: a contact closed by an impact stays
        # O(h v_n) inside the surface (Moreau-Jean has no position correction), and with
        # q_d = 0 that drift is a tracking error of the set's coordinates, which the
        # motors take up when the force fades at a release (V grows by it).
        if g.certified:
            # reached over switch_time on a degree-7 polynomial (q_d stays C^3 at t_f)
            held = qd0 + jnp.where(mode == MODE.POST, jnp.minimum(cs.e_prev, 0.0), 0.0)
            on_set = seg.replace(active_n, t_, g.switch_time,
                                 hermite_coeffs(g.switch_time, (qd0,), (held,)), 0.0)
        else:
            on_set = seg.replace(active_n, t_, 1.0, 0.0, 0.0)
        constrained = eqx.tree_at(lambda s: (s.t_f, s.q_d, s.q_star), base,
                                  (t_f, on_set, on_set))

        # RELEASE: (34) on the released components, from (0, 0, a, 0) at t_d to the path's
        # (value, rate, acceleration, jerk) at t_d + epsilon (a superset of (34)'s
        # conditions); the rest of the set stays at 0.
        dur = self._tab("release_duration", nxt)
        # A cycle whose end has already passed (a transition that took longer than the
        # period) ends at the next multiple of the period.
        cycle_end = jnp.where(cs.cycle_end > t_ + 1e-9, cs.cycle_end, c_end)
        eps = jnp.maximum(jnp.where(dur > 0, dur, cycle_end - t_), 1e-3)
        p1, v1, a1, j1 = time_derivatives(self.q_nc, t_ + eps, 3)
        zero = jnp.zeros(n)
        if g.certified:
            # Held on the surface while U_r hands over (the force on it fades), then a
            # C^3 rise from rest: q_d stays C^3 at t_d.
            hold = jnp.minimum(g.switch_time, 0.5 * eps)
            rise = hermite_coeffs(eps - hold, (qd0,), (p1, v1, a1, j1))
            leave = on_set.replace(rel, t_ + hold, eps - hold, rise, zeros_p)
        else:
            rise = hermite_coeffs(eps, (zero, zero, g.detach_acceleration / self.coords.scale),
                                  (p1, v1, a1, j1))
            leave = on_set.replace(rel, t_, eps, rise, zeros_p)
        release = eqx.tree_at(lambda s: (s.t_f, s.t_d, s.t_end, s.cycle_end, s.q_d, s.q_star),
                              base, (t_f, t_, t_ + eps, cycle_end, leave, leave))

        # FREE: after a take-off the released components follow the path.
        free = eqx.tree_at(lambda s: (s.q_d, s.q_star), base, (seg, seg))

        def pick(cond, a, b):
            return jax.tree_util.tree_map(lambda u, w: jnp.where(cond, u, w), a, b)

        entered = free
        for kind, state in ((MODE.PRE, pre), (MODE.POST, post), (MODE.CONSTRAINED, constrained),
                            (MODE.RELEASE, release)):
            entered = pick(nmode == kind, state, entered)
        return entered

    def __call__(self, t, q, v, cs, contact):
        """One step of the supervisor and of the law at time t (s).

        The phase change due at t is applied (at most one per step), then U of (19)
        (the rigid-joint law when ``flexible`` is False) and V of (21) are evaluated.

        Args:
            t: the time, s.
            q: (X, theta), shape ``(2n,)``.
            v: (X', theta'), shape ``(2n,)``.
            cs: the ``SupervisorState``.
            contact: the ``ContactInfo`` of the step that just ended.

        Returns:
            ``(u, state, record)``: the motor torques U, shape ``(n,)`` (N m on hinge
            joints); the new ``SupervisorState``; the record, saved in
            ``Trajectory.records``: ``phase``, ``mode`` (``MODE``), ``B`` and ``B_target``
            (the set under force control and the set being reached, masks over the
            system's constraints), ``V`` (21), ``V1``, ``q``, ``q_d``, ``q_star``,
            ``q_tilde``, ``q_tilde_dot`` (task coordinates, unscaled), ``theta_d``,
            ``theta_d_dot``, ``theta_d_ddot``, ``theta_tilde``, ``theta_tilde_dot`` (NaN
            for the rigid law), ``lambda_d`` (the desired force, over the system's
            constraints, N), the instants ``tau0``, ``t_impact``, ``t_f``, ``t_d``,
            ``t_end``, ``cycle_end``, ``transitions``, ``v_tau0``, ``task_condition``
            (the condition bound of dQ/dX), ``controller_status`` (``STEP_STATUS``) and,
            ``q_nc`` (the user's path q_nc(t), task coordinates, unscaled) and, for a
            model with a tip (``_tips.tip_function``), ``x_d`` = psi(q_d), ``p``, ``p_d``,
            ``p_star``, ``p_nc`` (the tip points of X, q_d, q_d*, q_nc; ``tip_records``).
        """
        prev = cs
        cs = self._switch(t, cs, contact)
        if self.gains.certified:
            cs = self._start_blend(jnp.asarray(t, jnp.float64), prev, cs)
        u, v_val, rec = self._terms(t, q, v, cs, contact, prev=prev)
        cs = eqx.tree_at(lambda s: (s.v_prev, s.v1_prev, s.t_last, s.e_prev), cs,
                         (v_val, rec["V1"], jnp.asarray(t, jnp.float64), rec["q_tilde"]))
        if "_handover" in rec:
            cs = eqx.tree_at(lambda s: (s.handover_t0, s.handover_d0, s.handover_d1), cs,
                             rec.pop("_handover"))
        # Where the law cannot be evaluated (dQ/dX singular at the links the law reads,
        # or a non-finite torque), the step is recorded as failed, with the bound.
        motors = not self.flexible and self.rigid_feedback == "motors"
        x_read = q[self.n:] if motors else q[: self.n]
        cond = self.coords.condition(x_read)
        failed = ~(cond <= SINGULAR_CONDITION) | ~jnp.all(jnp.isfinite(u))
        # A transition still short of its constrained phase stall_time after tau_0: flagged
        # once, at the step where that time passed.
        in_transition = ((self._tab("mode", prev.phase) == MODE.PRE)
                         | (self._tab("mode", prev.phase) == MODE.POST))
        limit = prev.tau0 + self.task.stall_time
        stalled = in_transition & (t >= limit) & (prev.t_last < limit)
        rec["task_condition"] = cond
        rec["controller_status"] = jnp.where(
            failed, STEP_STATUS.CONTROLLER_FAILED,
            jnp.where(stalled, STEP_STATUS.TRANSITION_STALLED, STEP_STATUS.OK)).astype(jnp.int32)
        rec["lambda_d"] = self._to_system(rec["lambda_d"])
        q_d, q_star = self.desired(t, cs)
        q_nc = self.q_nc(t)
        scale = self.coords.scale
        for key in ("q", "q_tilde", "q_tilde_dot"):
            rec[key] = rec[key] * scale
        target_set = self._tab("active", cs.phase)[: self.m] | self._tab("new", cs.phase)[: self.m]
        record = dict(phase=cs.phase, mode=self._tab("mode", cs.phase), B=self.task_set(cs.phase),
                      B_target=self._to_system(target_set),
                      V=v_val, q_d=q_d * scale, q_star=q_star * scale, q_nc=q_nc * scale,
                      t_impact=cs.t_impact,
                      t_f=cs.t_f,
                      t_d=cs.t_d, t_end=cs.t_end, cycle_end=cs.cycle_end,
                      transitions=cs.transitions, tau0=cs.tau0, v_tau0=cs.v_tau0,
                      **rec, **tip_records(self.coords, self.task.q_nc, t, q[: self.n], q_d,
                                           q_star, q_nc))
        return u, cs, record

    # ----- checks before a run ---------------------------------------------------------
    def check_path(self, x0, t_end: float, samples: int = 400) -> None:
        """Refuse a task whose desired motion, projected on the admissible domain, has no
        configuration (psi has no solution) or meets a singular point of Q.

        Newton's method follows the path from ``x0`` (the initial link angles) sample by
        sample; ``ConfigError`` names the time and the point. The loop rate at each of its
        configurations is kept for ``simulate``'s warning (``_loop_rate``).
        """
        t = np.linspace(0.0, float(t_end), samples)
        coords = self.coords
        # one compiled program for the whole check (eager calls would compile each of
        # their operations on its own)
        x_init = jnp.asarray(x0, jnp.float64)
        *arrays, rate_terms = _run_path_check(self, x_init, jnp.asarray(t))
        q0, qs, xs, res, jac = (np.asarray(a) for a in arrays)
        if not np.all(np.isfinite(qs)):
            k = int(np.argmax(~np.all(np.isfinite(qs), axis=1)))
            raise ConfigError(f"the desired motion q_nc is not finite at t = {t[k]:.4g} s")
        bad = ~(res <= 1e-8)
        if np.any(bad):
            k = int(np.argmax(bad))
            raise ConfigError(
                f"the desired motion (projected on the constraints) is unreachable at "
                f"t = {t[k]:.4g} s: no configuration X with Q(X) = "
                f"{np.array2string(qs[k], precision=4)} near the previous one (residual "
                f"{res[k]:.2g}); the task starts from q = {np.array2string(q0, precision=4)}")
        coords.check_invertible(xs, t, "the desired motion", jac=jac)
        record_path_rates(self, t, xs, rate_terms)


def _loop_rate(ctrl, q):
    return ctrl.loop_rate(q)


def _path_samples(ctrl, x_start, ts, jacobians: bool):
    """(q_nc(ts) projected on the admissible domain, Newton's X along it from
    ``x_start``, the residuals[, dQ/dX at each X]) by one scan."""
    m, coords = ctrl.m, ctrl.coords

    def body(xp, tt):
        qq = ctrl.q_nc(tt)
        qq = jnp.concatenate([jnp.maximum(qq[:m], 0.0), qq[m:]])  # (no windowed scatter)
        xn = coords.to_links(qq, xp)
        out = (qq, xn, coords.inverse_residual(qq, xn))
        return xn, (*out, coords.jacobian(xn)) if jacobians else out

    return jax.lax.scan(body, x_start, ts)[1]


def _path_check(ctrl, x_start, ts):
    """The path check of ``SwitchingController.check_path`` as one program: Newton's
    method from ``x_start`` along q_nc(ts) projected on the admissible domain."""
    qs, xs, res = _path_samples(ctrl, x_start, ts, jacobians=False)
    return (ctrl.coords(x_start), qs, xs, res, jax.vmap(ctrl.coords.jacobian)(xs),
            path_rate_terms(ctrl, xs))


def _path_check_c(ctrl, x_start, ts):
    """``_path_check`` with the Jacobians computed in the scan, one point at a time (the C
    program then has one Jacobian in its loop, not one per sample)."""
    qs, xs, res, jac = _path_samples(ctrl, x_start, ts, jacobians=True)
    return ctrl.coords(x_start), qs, xs, res, jac, path_rate_terms(ctrl, xs)


_loop_rate_jit = warm_jit(_loop_rate)
_path_check_jit = warm_jit(_path_check, check=True)  # outputs decide a check only
_path_check_program = CProgram(_path_check_c, xla=_path_check_jit)


def _run_path_check(ctrl, x_start, ts):
    """The path check's arrays: by a C program where a run would go to the C backend by
    default (``resolve_backend(None)``: ``FLEXCONTACT_BACKEND``, else C on a CPU with a C
    compiler; the check is made when the scenario is built, before a run's ``backend``
    is known) and the C emitter can express it, else by XLA. Its outputs decide the
    check only."""
    try:
        use_c = resolve_backend(None) == "c"
    except ConfigError:  # a bad FLEXCONTACT_BACKEND: the run reports it
        use_c = False
    return _path_check_program.start_or_xla(ctrl, x_start, ts, c=use_c)[0].result()
