"""The passivity-based switching tracking controller (19)-(20), its rigid-joint
predecessor, and the phase supervisor for tasks of the form (5).

The controller is written in the link coordinates X of the model, where the
joint springs K (theta - X) are linear; the report's (18) is then the identity
change of coordinates (Pi = I, Z = 0). The desired signals are designed in the
coordinates q of Section 3 (the constraints are coordinates there) and mapped
to the links by X_d = psi(q_d), with every time derivative by forward AD. See
docs/theory.md for the derivation.

Phases of one round of the two-constraint task of Section 8 (task sets
B = {}, {1}, {1, 2}, {2}):

    FREE -> T1_PRE -> T1_POST -> FLOOR -> T2_PRE -> T2_POST -> WALL -> TAKEOFF -> FREE

T*_PRE is the impacting transition I_k before its first impact (U_c, q_d = q_d*),
T*_POST after it (U_t with s1-bar, q_d on the surface), FLOOR/WALL the
constrained phases (U_c with force feedback), TAKEOFF the polynomial that joins
the free-motion path after the wall.
"""

from __future__ import annotations

import enum

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._checks import ConfigError, check_int, check_positive
from ..integrate import Controller
from ..lcp._principal import small_solve
from ._coordinates import TaskCoordinates
from ._forces import (
    closed_loop_force_term,
    constraint_terms,
    desired_contact_force,
    state_contact_force,
)
from ._reference import (
    SMOOTHSTEP,
    Circle,
    constant_coeffs,
    cubic22_coeffs,
    curve_derivatives,
    quintic_coeffs,
    segment_value,
    time_derivatives,
)


class PHASE(enum.IntEnum):
    FREE = 0
    T1_PRE = 1
    T1_POST = 2
    FLOOR = 3
    T2_PRE = 4
    T2_POST = 5
    WALL = 6
    TAKEOFF = 7


PHASE_LABELS = {
    PHASE.FREE: "free motion",
    PHASE.T1_PRE: "transition 1, before first impact",
    PHASE.T1_POST: "transition 1, after first impact",
    PHASE.FLOOR: "constrained (first set)",
    PHASE.T2_PRE: "transition 2, before first impact",
    PHASE.T2_POST: "transition 2, after first impact",
    PHASE.WALL: "constrained (second set), first set detached",
    PHASE.TAKEOFF: "take-off",
}


class Gains(eqx.Module):
    """Controller gains and design constants (defaults: Section 8 and the scenario notes).

    gamma1, gamma2 > 0 (19)-(21); kf > 0 force feedback (20); nu >= 0 in (22)
    (0: tangential approach); nu1 > 0 in (25); contact_force > 0: nu_p of (27);
    cubic_time = tau_1 - tau_0 (s); blend_time: joining the projected path after t_f (s);
    takeoff_time: the take-off polynomial (s); detach_acceleration > 0: a in (34) (m/s^2);
    takeoff_acceleration > 0: initial acceleration away from the wall (m/s^2);
    max_depth > 0: cap on the depth nu V^(1/3)(tau0) of the target of (22) (m), which keeps
    q_d* inside the workspace when V(tau0) is large;
    persist_steps: consecutive steps with positive contact force that end a transition;
    smooth_start: False (the report's (22)): the transition's signal starts at rest from
    q_d(tau0), tangential components frozen, so q_d' and q_d'' jump at tau0; True: a
    quintic from (q_d, q_d', q_d'')(tau0) to (target, 0, 0) at tau1 on the new constraint
    and to rest at q_d + q_d' (tau1 - tau0) / 2 on the other components (q_d stays C^2).
    """

    gamma1: jax.Array
    gamma2: jax.Array
    kf: jax.Array
    nu: jax.Array
    nu1: jax.Array
    contact_force: jax.Array
    cubic_time: jax.Array
    blend_time: jax.Array
    takeoff_time: jax.Array
    detach_acceleration: jax.Array
    takeoff_acceleration: jax.Array
    max_depth: jax.Array
    persist_steps: int = eqx.field(static=True)
    smooth_start: bool = eqx.field(static=True)

    def __init__(self, gamma1=10.0, gamma2=1.0, kf=0.5, nu=10.0, nu1=0.1, contact_force=2.0,
                 cubic_time=0.2, blend_time=0.5, takeoff_time=0.5, detach_acceleration=0.2,
                 takeoff_acceleration=0.2, max_depth=0.1, persist_steps=3, smooth_start=False):
        for name, val in [("gamma1", gamma1), ("gamma2", gamma2), ("kf", kf), ("nu1", nu1),
                          ("contact_force", contact_force), ("cubic_time", cubic_time),
                          ("blend_time", blend_time), ("takeoff_time", takeoff_time),
                          ("detach_acceleration", detach_acceleration),
                          ("takeoff_acceleration", takeoff_acceleration),
                          ("max_depth", max_depth)]:
            check_positive(name, val)
        check_positive("nu", nu, strict=False)
        check_int("persist_steps", persist_steps)
        self.gamma1 = jnp.asarray(gamma1, jnp.float64)
        self.gamma2 = jnp.asarray(gamma2, jnp.float64)
        self.kf = jnp.asarray(kf, jnp.float64)
        self.nu = jnp.asarray(nu, jnp.float64)
        self.nu1 = jnp.asarray(nu1, jnp.float64)
        self.contact_force = jnp.asarray(contact_force, jnp.float64)
        self.cubic_time = jnp.asarray(cubic_time, jnp.float64)
        self.blend_time = jnp.asarray(blend_time, jnp.float64)
        self.takeoff_time = jnp.asarray(takeoff_time, jnp.float64)
        self.detach_acceleration = jnp.asarray(detach_acceleration, jnp.float64)
        self.takeoff_acceleration = jnp.asarray(takeoff_acceleration, jnp.float64)
        self.max_depth = jnp.asarray(max_depth, jnp.float64)
        self.persist_steps = int(persist_steps)
        if not isinstance(smooth_start, (bool, np.bool_)):
            raise ConfigError(f"smooth_start = {smooth_start!r}: expected true or false")
        self.smooth_start = bool(smooth_start)


class Segment(eqx.Module):
    """q(t) = P(s) + W(s) q_nc(t), s = clip((t - t0) / duration, 0, 1); P, W: (n, 6)."""

    t0: jax.Array
    duration: jax.Array
    p: jax.Array
    w: jax.Array

    def __call__(self, t, path_value):
        return segment_value(t, self.t0, self.duration, self.p, self.w, path_value)


def _follow_path(n):
    return Segment(jnp.asarray(0.0), jnp.asarray(1.0), jnp.zeros((n, 6)),
                   constant_coeffs(jnp.ones(n)))


class SupervisorState(eqx.Module):
    """The controller's memory (all arrays, carried through the scan)."""

    phase: jax.Array
    transitions: jax.Array  # number of transition phases started (I_1, I_2, ...)
    tau0: jax.Array
    tau1: jax.Array
    v_tau0: jax.Array
    target: jax.Array  # -nu V^(1/3)(tau0), capped at max_depth
    q_frozen: jax.Array  # q_d(tau0): start of the cubic, frozen tangential components
    t_impact: jax.Array
    t_f: jax.Array
    persist: jax.Array
    t_d: jax.Array
    t_end: jax.Array  # period boundary k P closing the constrained phases of the round
    v_prev: jax.Array  # V at the previous step (V(tau0) is taken from it)
    q_d: Segment  # the signal entering V
    q_star: Segment  # the signal entering the control input


class SwitchingController(Controller):
    """Passivity-based switching controller for the two-constraint task of Section 8.

    Args:
        system: the ``ContactSystem`` (a ``FlexibleJointModel`` on a 2-link ``PlanarArm``).
        path: the unconstrained desired end-effector path q_nc (a ``Circle``).
        gains: ``Gains``.
        first: 0-based index of the constraint reached first (the floor).
        second: 0-based index of the constraint added at the second transition (the wall),
            or None for a single-constraint task (Section 8.3).
        flexible: True for (19)-(20); False for the rigid-joint controller (U = U_r).
        rigid_feedback: what the rigid-joint controller measures: "motors" (U_r evaluated
            on theta, theta': collocated, the default) or "links" (on X, X': across the
            springs; it leaves the spring mode undamped and diverges at every stiffness
            tried, docs/reproduction.md "8.4"). Ignored when ``flexible``.
    """

    system: object
    coords: TaskCoordinates
    path: Circle
    gains: Gains
    first: int = eqx.field(static=True)
    second: int | None = eqx.field(static=True)
    flexible: bool = eqx.field(static=True)
    rigid_feedback: str = eqx.field(static=True)

    def __init__(self, system, path: Circle, gains: Gains, first: int = 0,
                 second: int | None = 1, flexible: bool = True, rigid_feedback: str = "motors"):
        model = system.model
        if not hasattr(model, "rigid"):
            raise ConfigError("the switching controller needs a FlexibleJointModel "
                              f"(links + motors); got {type(model).__name__}")
        m = system.n_constraints
        for name, idx in [("first", first), ("second", second)]:
            if idx is not None and not (0 <= idx < m):
                raise ConfigError(f"task constraint {name} = {idx + 1} (1-based) does not exist: "
                                  f"the model has {m} constraint(s)")
        if rigid_feedback not in ("motors", "links"):
            raise ConfigError(f"rigid_feedback = {rigid_feedback!r}: expected 'motors' or "
                              "'links'")
        if second is not None and second == first:
            raise ConfigError("the task's first and second constraints must differ")
        task = [system.constraints[first]] + (
            [system.constraints[second]] if second is not None else [])
        self.system = system
        self.coords = TaskCoordinates(model.rigid, task)
        self.path = path
        self.gains = gains
        self.first = first
        self.second = second
        self.flexible = flexible
        self.rigid_feedback = rigid_feedback

    # ----- task-coordinate helpers -------------------------------------------------------
    @property
    def n(self) -> int:
        return self.system.model.n

    def _mask(self, *indices):
        """Mask over the task coordinates q (q_0 <- first, q_1 <- second)."""
        mask = [False] * self.n
        for i in indices:
            mask[i] = True
        return jnp.array(mask)

    def _system_mask(self, *task_indices):
        """Mask over the system's m constraints for task coordinates ``task_indices``."""
        idx = [self.first, self.second]
        mask = [False] * self.system.n_constraints
        for i in task_indices:
            mask[idx[i]] = True
        return jnp.array(mask)

    def q_nc(self, t):
        return self.coords.from_point(self.path(t))

    # ----- desired signals ---------------------------------------------------------------
    def desired(self, t, cs: SupervisorState):
        """(q_d(t), q_d*(t)) in task coordinates."""
        path = self.q_nc(t)
        return cs.q_d(t, path), cs.q_star(t, path)

    # ----- control law -------------------------------------------------------------------
    def _terms(self, t, q, v, cs: SupervisorState, contact):
        """Everything of (19)-(21) at one instant: returns (u, V, record pieces).

        U_r depends on time only through X_d, dX_d/dt, d2X_d/dt2 (and X_d* and its rate
        after a first impact). Their derivatives up to order 4 come from nested forward AD
        of the small map t -> psi(q_d(t)); the first and second time derivatives of U_r are
        then one and two forward derivatives along the link velocity, acceleration and jerk,
        with the acceleration M^-1 (K (theta - X) - C v - G + W lambda) and its derivative
        computed from the state: no acceleration is measured.
        """
        g = self.gains
        model = self.system.model
        rigid = model.rigid
        n = self.n
        x, xdot, th, thdot = q[:n], v[:n], q[n:], v[n:]
        kmat, jmat = model.stiffness, model.motor_inertia
        phase = cs.phase
        post = (phase == PHASE.T1_POST) | (phase == PHASE.T2_POST)
        constrained = (phase == PHASE.FLOOR) | (phase == PHASE.T2_PRE) | (phase == PHASE.WALL)

        def x_ref(tt):
            return self.coords.to_links(self.desired(tt, cs)[0])

        def x_star(tt):
            return self.coords.to_links(self.desired(tt, cs)[1])

        w, fdot = constraint_terms(self.system, x, xdot)
        force_meas = contact.force

        def phi(xx, xxd, r0, r1, r2, s0, s1_):
            """U_nc (or U_t after a first impact) from the state and the desired signals."""
            e, e1 = xx - r0, xxd - r1
            s1 = e1 + g.gamma2 * e
            xr1, xr2 = r1 - g.gamma2 * e, r2 - g.gamma2 * e1
            base = (rigid.mass_matrix(xx) @ xr2 + rigid.coriolis_product(xx, xxd, xr1)
                    + rigid.gravity_force(xx))
            sbar = (xxd - s1_) + g.gamma2 * (xx - s0)
            return base - g.gamma1 * jnp.where(post, sbar, s1)

        order = 4 if self.flexible else 2
        ref = time_derivatives(x_ref, t, order)
        star = time_derivatives(x_star, t, order - 1)
        xd, xd1, xd2 = ref[:3]
        e, e1 = x - xd, xdot - xd1
        s1 = e1 + g.gamma2 * e
        mass = rigid.mass_matrix(x)

        # Desired contact force (27)/(30) on the constrained set of the phase. On the wall
        # phase (t > t_d) the first surface is released: only the second one is in the set.
        touching = contact.active | (contact.gap <= 0.0)
        none = jnp.zeros_like(self._system_mask(0))
        first_set = self._system_mask(0)
        wall_set = self._system_mask(1) if self.second is not None else first_set
        # Force control acts on constraints that touch: a unilateral contact that has opened
        # is brought back by the position loop (its desired coordinate is on the surface).
        force_mask = jnp.where(phase == PHASE.WALL, wall_set,
                               jnp.where(constrained, first_set, none)) & touching
        wall_nu = 1.0
        ramp = jnp.clip((cs.t_end - t) / (cs.t_end - cs.t_d), 0.0, 1.0)
        nu_level = g.contact_force * jnp.where(phase == PHASE.WALL, ramp * wall_nu, 1.0)
        # The algebraic loop of (27) (theta~ depends on lambda_d through theta_d) is broken
        # by evaluating F with theta~ = 0: the force the contact would carry with the motors
        # on their desired angles (docs/theory.md).
        f_term = closed_loop_force_term(mass, xd2 - g.gamma2 * e1, rigid.coriolis_matrix(x, xdot),
                                        s1, jnp.zeros(n), e, kmat, g.gamma1)
        # A unilateral contact can only push: lambda_d >= 0.
        lam_d = jnp.maximum(
            desired_contact_force(mass, w, fdot, f_term, nu_level, g.kf, force_mask), 0.0)
        lam_fb = jnp.where(force_mask & (nu_level > 0), force_meas, 0.0)
        u_force = jnp.where(constrained, -w @ lam_d + g.kf * (w @ (lam_fb - lam_d)), 0.0)

        primals = (x, xdot, ref[0], ref[1], ref[2], star[0], star[1])
        ur = phi(*primals) + u_force
        if not self.flexible:
            v_val = 0.5 * s1 @ mass @ s1 + g.gamma1 * g.gamma2 * e @ e
            nan = jnp.full(n, jnp.nan)
            rec = dict(theta_d=nan, theta_d_dot=nan, theta_d_ddot=nan, lambda_d=lam_d,
                       x_tilde=e, x_tilde_dot=e1, theta_tilde=nan, theta_tilde_dot=nan)
            return ur, v_val, rec

        # The link acceleration from the state: the contact force of the touching
        # constraints is the solution of the acceleration-level LCP at this state (the
        # measured impulse / h is an impact spike, not an acceleration).
        free_acc_force = kmat @ (th - x) + rigid.free_force(x, xdot)
        lam_acc = state_contact_force(mass, w, fdot, free_acc_force, touching)

        def link_acc(xx, xxd, tth):
            return small_solve(
                rigid.mass_matrix(xx),
                kmat @ (tth - xx) + rigid.free_force(xx, xxd) + w @ lam_acc)

        acc, jerk = jax.jvp(link_acc, (x, xdot, th), (xdot, link_acc(x, xdot, th), thdot))
        d1 = (xdot, acc, ref[1], ref[2], ref[3], star[1], star[2])
        d2 = (acc, jerk, ref[2], ref[3], ref[4], star[2], star[3])

        ur_smooth, ur1, ur2 = curve_derivatives(phi, primals, d1, d2)
        del ur_smooth

        th_d = xd + small_solve(kmat, ur)
        th_d1 = xd1 + small_solve(kmat, ur1)
        th_d2 = xd2 + small_solve(kmat, ur2)
        tt_, tt1 = th - th_d, thdot - th_d1
        s2 = tt1 + g.gamma2 * tt_
        th_r2 = th_d2 - g.gamma2 * tt1
        u = jmat @ th_r2 + kmat @ (th_d - xd) - g.gamma1 * s2
        d = e - tt_
        v_val = (0.5 * s1 @ mass @ s1 + 0.5 * s2 @ jmat @ s2
                 + g.gamma1 * g.gamma2 * (e @ e + tt_ @ tt_) + 0.5 * d @ kmat @ d)
        rec = dict(theta_d=th_d, theta_d_dot=th_d1, theta_d_ddot=th_d2, lambda_d=lam_d,
                   x_tilde=e, x_tilde_dot=e1, theta_tilde=tt_, theta_tilde_dot=tt1)
        return u, v_val, rec

    def task_set(self, phase):
        """B_k of the phase as a mask over the system's constraints (the set the
        controller treats as active: empty in free motion and before a first impact)."""
        none = jnp.zeros_like(self._system_mask(0))
        first = self._system_mask(0)
        if self.second is None:
            both = second = first
        else:
            second = self._system_mask(1)
            both = first | second
        table = jnp.stack([none, none, first, first, first, both, second, none])
        return table[phase]

    def lyapunov_value(self, t, q, v, cs, contact):
        """V of (21) (link coordinates) at the current instant and phase."""
        return self._terms(t, q, v, cs, contact)[1]

    # ----- supervisor --------------------------------------------------------------------
    def init(self, t0, q0, v0, system):
        n = self.n
        z = jnp.asarray(0.0)
        follow = _follow_path(n)
        return SupervisorState(
            phase=jnp.asarray(PHASE.FREE, jnp.int32), transitions=jnp.asarray(0, jnp.int32),
            tau0=z, tau1=z, v_tau0=z, target=z, q_frozen=jnp.zeros(n), t_impact=z, t_f=z,
            persist=jnp.asarray(0, jnp.int32), t_d=z, t_end=z, v_prev=z, q_d=follow,
            q_star=follow)

    def _switch(self, t, cs: SupervisorState, contact) -> SupervisorState:
        """Apply the phase transitions that are due at time t (at most one per step)."""
        g = self.gains
        n = self.n
        two = self.second is not None
        qnc, qnc1 = time_derivatives(self.q_nc, t, 1)
        t_ = jnp.asarray(t, jnp.float64)
        # q_d and (where a new segment must join it smoothly) its first two derivatives now.
        if g.smooth_start or two:
            q_d_now, q_d_rate, q_d_acc = time_derivatives(
                lambda tt: self.desired(tt, cs)[0], t_, 2)
        else:
            q_d_now = self.desired(t, cs)[0]
        ph = cs.phase
        imp, force = contact.impulse, contact.force
        i1 = self.first
        i2 = self.second if two else self.first
        m1 = self._mask(0)
        m2 = self._mask(1) if two else m1
        m12 = m1 | m2
        zeros6 = jnp.zeros((n, 6))

        def pick(cond, a, b):
            return jax.tree_util.tree_map(lambda x, y: jnp.where(cond, x, y), a, b)

        # FREE -> T1_PRE (25), FLOOR -> T2_PRE: the path comes within nu1 of the next surface.
        go_t1 = (ph == PHASE.FREE) & (qnc[0] <= g.nu1) & (qnc1[0] < 0)
        go_t2 = two & (ph == PHASE.FLOOR) & (qnc[1] <= g.nu1) & (qnc1[1] < 0) & (
            t >= cs.t_f + g.blend_time)
        new_set = jnp.where(go_t1, m1, m2)
        depth = jnp.minimum(g.nu * jnp.cbrt(jnp.maximum(cs.v_prev, 0.0)), g.max_depth)
        target = -depth
        # (22)-(24): cubic on the new constraint coordinates, everything else frozen.
        if g.smooth_start:
            end = jnp.where(new_set, target, q_d_now + 0.5 * g.cubic_time * q_d_rate)
            zero = jnp.zeros(n)
            star_p = quintic_coeffs(g.cubic_time, q_d_now, q_d_rate, q_d_acc, end, zero, zero)
        else:
            star_p = jnp.where(new_set[:, None], cubic22_coeffs(q_d_now, jnp.full(n, target)),
                               constant_coeffs(q_d_now))
        star = Segment(t_, g.cubic_time, star_p, zeros6)
        trans = eqx.tree_at(
            lambda s: (s.phase, s.transitions, s.tau0, s.tau1, s.v_tau0, s.target, s.q_frozen,
                       s.persist, s.q_d, s.q_star),
            cs, (cs.phase + 1, cs.transitions + 1, t_, t_ + g.cubic_time, cs.v_prev, target,
                 q_d_now, jnp.asarray(0, jnp.int32), star, star))
        new = pick(go_t1 | go_t2, trans, cs)

        # T*_PRE -> T*_POST: first impact; q_d is reset onto the surface(s).
        go_post1 = (ph == PHASE.T1_PRE) & (imp[i1] > 0)
        go_post2 = (ph == PHASE.T2_PRE) & (imp[i2] > 0)
        on_set = jnp.where(go_post1, m1, m12)
        # The other components keep their value at the impact (frozen since tau0 with
        # (22); still moving with smooth_start): q_d is continuous there.
        held = jnp.where(on_set, 0.0, q_d_now)
        reset = Segment(t_, jnp.asarray(1.0), constant_coeffs(held), zeros6)
        post = eqx.tree_at(lambda s: (s.phase, s.t_impact, s.persist, s.q_d, s.q_frozen), cs,
                           (cs.phase + 1, t_, jnp.asarray(0, jnp.int32), reset, held))
        new = pick(go_post1 | go_post2, post, new)

        # Persistent contact ends a transition (t_f).
        on1 = force[i1] > 0
        on12 = on1 & (force[i2] > 0)
        persist = jnp.where(ph == PHASE.T1_POST, jnp.where(on1, cs.persist + 1, 0),
                            jnp.where(ph == PHASE.T2_POST, jnp.where(on12, cs.persist + 1, 0),
                                      cs.persist)).astype(jnp.int32)
        new = eqx.tree_at(lambda s: s.persist, new, jnp.where(go_post1 | go_post2, new.persist,
                                                              persist))
        end1 = (ph == PHASE.T1_POST) & (persist >= g.persist_steps)
        end2 = two & (ph == PHASE.T2_POST) & (persist >= g.persist_steps)
        # Constrained on the first surface: the tangential components blend from their
        # frozen values into the projection of q_nc (smoothstep over blend_time).
        frozen = jnp.where(m1, 0.0, cs.q_frozen)
        blend_p = jnp.where(m1[:, None], 0.0, frozen[:, None] * (
            constant_coeffs(jnp.ones(n)) - jnp.asarray(SMOOTHSTEP)))
        blend_w = jnp.where(m1[:, None], 0.0, jnp.broadcast_to(jnp.asarray(SMOOTHSTEP), (n, 6)))
        blend = Segment(t_, g.blend_time, blend_p, blend_w)
        floor_state = eqx.tree_at(lambda s: (s.phase, s.t_f, s.q_frozen, s.q_d, s.q_star), cs,
                                  (jnp.asarray(PHASE.FLOOR, jnp.int32), t_, frozen, blend, blend))
        new = pick(end1, floor_state, new)
        if two:
            # End of the corner transition: detach the first surface at once (t_d = t_f) and
            # rise along the second one, (34), to the path's value at the period boundary,
            # where the desired force on the second surface reaches zero.
            k_end = (jnp.floor(t_ / self.path.period) + 1.0) * self.path.period
            top = jnp.where(m2, 0.0, self.q_nc(k_end))
            zero = jnp.zeros(n)
            rise_p = quintic_coeffs(k_end - t_, zero, zero,
                                    jnp.where(m1, g.detach_acceleration, 0.0), top, zero, zero)
            rise = Segment(t_, k_end - t_, jnp.where(m2[:, None], 0.0, rise_p), zeros6)
            wall_state = eqx.tree_at(lambda s: (s.phase, s.t_f, s.t_d, s.t_end, s.q_d, s.q_star),
                                     cs, (jnp.asarray(PHASE.WALL, jnp.int32), t_, t_, k_end,
                                          rise, rise))
            new = pick(end2, wall_state, new)
            # Take-off at k P: a quintic from the wall to q_nc(k P + takeoff_time).
            go_takeoff = (ph == PHASE.WALL) & (t >= cs.t_end)
            p0, v0 = q_d_now, q_d_rate
            a0 = jnp.where(m2, g.takeoff_acceleration, q_d_acc)
            t1 = t_ + g.takeoff_time
            p1, v1, a1 = time_derivatives(self.q_nc, t1, 2)
            away = Segment(t_, g.takeoff_time, quintic_coeffs(g.takeoff_time, p0, v0, a0, p1, v1,
                                                              a1), zeros6)
            takeoff_state = eqx.tree_at(lambda s: (s.phase, s.t_end, s.q_d, s.q_star), cs,
                                        (jnp.asarray(PHASE.TAKEOFF, jnp.int32), t_, away, away))
            new = pick(go_takeoff, takeoff_state, new)
            go_free = (ph == PHASE.TAKEOFF) & (t >= cs.t_end + g.takeoff_time)
            follow = _follow_path(n)
            free_state = eqx.tree_at(lambda s: (s.phase, s.q_d, s.q_star), cs,
                                     (jnp.asarray(PHASE.FREE, jnp.int32), follow, follow))
            new = pick(go_free, free_state, new)
        return new

    def __call__(self, t, q, v, cs, contact):
        cs = self._switch(t, cs, contact)
        if not self.flexible and self.rigid_feedback == "motors":
            # The rigid model has one set of angles: read them on the motors.
            n = self.n
            q = jnp.concatenate([q[n:], q[n:]])
            v = jnp.concatenate([v[n:], v[n:]])
        u, v_val, rec = self._terms(t, q, v, cs, contact)
        cs = eqx.tree_at(lambda s: s.v_prev, cs, v_val)
        q_d, q_star = self.desired(t, cs)
        record = dict(phase=cs.phase, B=self.task_set(cs.phase), V=v_val, q_d=q_d, q_star=q_star,
                      t_impact=cs.t_impact, t_f=cs.t_f, t_d=cs.t_d,
                      p_d=self.coords.to_point(q_d), p_star=self.coords.to_point(q_star),
                      transitions=cs.transitions, tau0=cs.tau0, v_tau0=cs.v_tau0,
                      **rec)
        return u, cs, record
