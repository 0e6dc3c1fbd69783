"""The Moreau–Jean event-capturing time-stepper (theta-method, Newton impact law).

One step from (t_k, q_k, v_k) to (t_{k+1}, q_{k+1}, v_{k+1}), h = t_{k+1} - t_k:

    q_{k+1} = q_k + h [(1 - theta) v_k + theta v_{k+1}]
    M(q_theta) (v_{k+1} - v_k) = h [(1 - theta) f_k + theta f_{k+1}] + H(q_{k+1})^T P
    0 <= U_{k+1} + e U_k  _|_  P >= 0   on the index set I_k,  P = 0 off it,

with q_theta = (1 - theta) q_k + theta q_{k+1}, f = free force + E u, U = H v the
normal velocities and the index set I_k = {i : F_i(q_k) + h/2 U_k,i <= 0}
(the gaps predicted half a step ahead). Evaluating M at q_theta keeps the scheme
second order for theta = 1/2 in free motion.

The nonlinear equations in v_{k+1} are solved by Newton's method; its matrix
W = dR/dv (the residual R includes q_{k+1}(v_{k+1})) comes from forward-mode AD.
At every Newton iterate the contact problem is the LCP

    w = (H W^-1 H^T) P + (H v_free + e U_k),  0 <= w _|_ P >= 0

on the index set (inactive rows are decoupled and give P_i = 0).

Cost (see docs/performance.md): for a few degrees of freedom the step is a few
hundred tiny array operations, so what matters is that XLA can compile the whole
time loop into one function. For n <= ``UNROLL_MAX_ORDER`` the stepper therefore
(i) takes W column by column from one ``jax.linearize`` (which also returns R),
instead of a vmapped ``jacfwd`` and a separate evaluation of R, and (ii) solves
with W by unrolled Gaussian elimination with partial pivoting instead of LAPACK
calls; the LCP solvers do the same for small m. Inside a trace (jit, vmap), a
step with n <= ``UNROLL_MAX_ORDER`` and m <= ``UNROLL_MAX_SIZE`` is moreover
evaluated as a scalarized program (``flexcontact._scalarize``), which
removes nearly all of the remaining per-operation cost. Results agree with the
plain formulation up to round-off.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from .. import lcp as _lcp
from .._checks import ConfigError, check_int, check_interval, check_positive, check_scalar
from .._linalg import UNROLL_MAX_ORDER, unrolled_solve
from .._scalarize import _scalarized, _tracing, scalarized_call  # noqa: F401
from ..lcp import UNROLL_MAX_SIZE


class STEP_STATUS(enum.IntEnum):
    """Per-step outcome recorded in ``Trajectory.status``."""

    OK = 0
    """The step ended well."""
    LCP_FAILED = 1
    """The LCP of a Newton iterate was not solved (its ``lcp.STATUS`` was not SOLVED)."""
    NEWTON_NOT_CONVERGED = 2
    """Newton's method did not converge in ``newton_max_iter`` full and as many damped
    iterations."""
    NONFINITE = 3
    """The state, the energy or the gaps became NaN or inf."""
    CONTROLLER_FAILED = 4
    """The controller could not evaluate its law at this step (reported by a controller
    through its ``controller_status`` record: for the switching controller, task
    coordinates whose Jacobian dQ/dX is singular, or a non-finite input)."""
    PENETRATION = 5
    """A constraint penetrated beyond ``penetration_bound`` (``PENETRATION_TOLERANCE`` =
    1e-6 plus 10 h |v_n| of the impact that closed the contact): the step is too coarse
    for the approach speed, or the contact law failed."""
    TRANSITION_STALLED = 6
    """A transition of the switching controller had not reached its constrained phase
    ``Task.stall_time`` after its start tau_0 (flagged at the step where that time passed;
    the run goes on, see ``SwitchingController``)."""


#: Cap on ``MoreauJean.newton_max_iter`` (the default is 20).
MAX_NEWTON_ITER = 10_000


#: The impact laws of ``MoreauJean`` (``impact_law``).
IMPACT_LAWS = ("dissipative", "newton")


class MoreauJean(eqx.Module):
    """Parameters of the Moreau–Jean theta-method.

    Args:
        h: time step, s, > 0.
        theta: theta-method parameter in (0, 1] (0.5 + tiny is the report's 0.500001).
        newton_tol: relative tolerance on the velocity update of Newton's method.
        newton_max_iter: full Newton iterations per step; where they do not converge (an
            active set cycling between iterates), as many again with the step halved
            (damped Newton) before the step is recorded NEWTON_NOT_CONVERGED.
        gamma: index-set prediction, active when F + gamma h U <= 0 (in [0, 1]).
        lcp_method: solver of ``flexcontact.lcp`` used at every Newton iterate.
        impact_law: the normal velocity Newton's restitution acts on:
            ``"dissipative"`` (default) 0 <= U_{k+1} + e max(U_k, U_free), U_free the
            normal velocity the step reaches without impulse; ``"newton"`` the textbook
            Moreau–Jean law 0 <= U_{k+1} + e U_k. They differ only where the smooth forces
            slow the approach within the step (springs); there the textbook law can give
            the impact more energy than it had (docs/theory.md, "Energy at impacts").
    """

    h: jax.Array
    """Time step h, scalar, s."""
    theta: jax.Array
    """theta of the theta-method, scalar in (0, 1]."""
    newton_tol: jax.Array
    """Relative tolerance on Newton's velocity update, scalar."""
    gamma: jax.Array
    """Index-set prediction: constraint i enters the LCP when F_i + gamma h U_i <= 0,
    scalar in [0, 1].
    """
    newton_max_iter: int = eqx.field(static=True)
    """Full Newton iterations per step (as many damped ones follow; static)."""
    lcp_method: str = eqx.field(static=True)
    """Name of the ``flexcontact.lcp`` method solved at every Newton iterate (static)."""
    impact_law: str = eqx.field(static=True)
    """``"dissipative"`` or ``"newton"``: the velocity Newton's restitution acts on
    (static)."""

    def __init__(self, h=1e-3, theta=0.500001, newton_tol=1e-8, newton_max_iter=20,
                 gamma=0.5, lcp_method="enumeration", impact_law="dissipative"):
        for name, value in (("h", h), ("theta", theta), ("newton_tol", newton_tol),
                            ("gamma", gamma)):
            check_scalar(name, value)
        check_positive("h", h)
        check_interval("theta", theta, 0.0, 1.0, lo_open=True)
        check_positive("newton_tol", newton_tol)
        check_interval("gamma", gamma, 0.0, 1.0)
        check_int("newton_max_iter", newton_max_iter, minimum=1, maximum=MAX_NEWTON_ITER)
        if not isinstance(lcp_method, str) or lcp_method not in _lcp.METHODS:
            raise ConfigError(f"lcp_method must be one of {_lcp.METHODS}; got {lcp_method!r}")
        if impact_law not in IMPACT_LAWS:
            raise ConfigError(f"impact_law must be one of {IMPACT_LAWS}; got {impact_law!r}")
        self.h = jnp.asarray(h, dtype=jnp.float64)
        self.theta = jnp.asarray(theta, dtype=jnp.float64)
        self.newton_tol = jnp.asarray(newton_tol, dtype=jnp.float64)
        self.gamma = jnp.asarray(gamma, dtype=jnp.float64)
        self.newton_max_iter = int(newton_max_iter)
        self.lcp_method = lcp_method
        self.impact_law = impact_law


class StepResult(eqx.Module):
    """The state after one ``moreau_jean_step`` and how the step went."""
    q: jax.Array
    """Positions q_{k+1}, shape ``(ndof,)``."""
    v: jax.Array
    """Velocities v_{k+1}, shape ``(ndof,)``."""
    impulse: jax.Array
    """Contact percussions P of the step, shape ``(m,)``, N s (zero off the index set)."""
    active: jax.Array
    """Constraints in the step's index set, shape ``(m,)``, bool."""
    newton_iterations: jax.Array
    """Newton iterations used, int scalar."""
    status: jax.Array
    """A ``STEP_STATUS`` code, int scalar."""


def moreau_jean_step(system, stepper: MoreauJean, q0, v0, u) -> StepResult:
    """Advance one Moreau–Jean step of length ``stepper.h``; ``u`` is held constant over it.

    Args:
        system: the ``ContactSystem``.
        stepper: the scheme's parameters.
        q0: positions q_k, shape ``(ndof,)``.
        v0: velocities v_k, shape ``(ndof,)``.
        u: input, shape ``(n_inputs,)``, entering through ``input_matrix()``.

    Returns:
        a ``StepResult`` with q_{k+1}, v_{k+1}, the impulses and the step's status.
    """
    if (_tracing((system, stepper, q0, v0, u)) and v0.shape[0] <= UNROLL_MAX_ORDER
            and system.n_constraints <= UNROLL_MAX_SIZE):
        out = _scalarized(lambda q, v, w: _step(system, stepper, q, v, w, staged=True), q0, v0, u)
        if out is not None:
            return out
    return _step(system, stepper, q0, v0, u, staged=False)


class _StepData(NamedTuple):
    """What every stage of one step reads: the system and scheme, the start of the step
    and what the prologue computed there (closed over by the Newton loop, not carried)."""

    system: object
    stepper: MoreauJean
    q0: jax.Array
    v0: jax.Array
    fu: jax.Array
    """The input's generalized force B u, held over the step."""
    f0: jax.Array
    """The free force at the start, F(q_k, v_k) + B u."""
    u_normal0: jax.Array | None
    """The gap velocities at the start, U_k (None without constraints)."""
    active: jax.Array
    """The step's index set: g_k + gamma h U_k <= 0."""
    stage: Callable
    """``optimization_barrier`` for the scalarized program, else the identity."""


class _NewtonState(eqx.Module):
    """The carry of the step's Newton iterations."""

    v: jax.Array
    """The iterate v_{k+1}."""
    impulse: jax.Array
    """The impulse of the last update, shape ``(m,)``."""
    lcp_status: jax.Array
    """The status of its LCP (0: solved)."""
    iterations: jax.Array
    """Iterations done."""
    converged: jax.Array
    """Whether the last update moved v by at most the tolerance."""


def _prologue(system, stepper: MoreauJean, q0, v0, u, stage) -> _StepData:
    """The quantities at the start of the step and its index set."""
    model = system.model
    fu = model.input_matrix() @ u
    f0 = model.free_force(q0, v0) + fu
    if not system.n_constraints:
        return _StepData(system, stepper, q0, v0, fu, f0, None, jnp.zeros((0,), dtype=bool),
                         stage)
    g0 = system.gap(q0)
    u_normal0 = system.gap_jacobian(q0) @ v0
    f0, g0, u_normal0 = stage((f0, g0, u_normal0))
    active = g0 + stepper.gamma * stepper.h * u_normal0 <= 0.0
    return _StepData(system, stepper, q0, v0, fu, f0, u_normal0, active, stage)


def _positions(d: _StepData, v1):
    """q_{k+1} = q_k + h ((1 - theta) v_k + theta v_{k+1})."""
    th = d.stepper.theta
    return d.q0 + d.stepper.h * ((1.0 - th) * d.v0 + th * v1)


def _residual(d: _StepData, v1):
    """The theta-method's residual R(v_{k+1}) without the impulse."""
    model, th, h = d.system.model, d.stepper.theta, d.stepper.h
    q1 = _positions(d, v1)
    mass = model.mass_matrix(d.q0 + th * (q1 - d.q0))
    f1 = model.free_force(q1, v1) + d.fu
    return mass @ (v1 - d.v0) - h * (th * f1 + (1.0 - th) * d.f0)


def _newton_matrix(d: _StepData, v):
    """(R(v), W = dR/dv(v))."""
    n = v.shape[0]
    if n > UNROLL_MAX_ORDER:
        return _residual(d, v), jax.jacfwd(lambda w: _residual(d, w))(v)
    # One linearization shares the primal work; separate tangent evaluations (rather than
    # vmapped ones) compile to fusable code without batched dots.
    r, tangent = jax.linearize(lambda w: _residual(d, w), v)
    eye = jnp.eye(n, dtype=v.dtype)
    return r, jnp.stack([tangent(eye[j]) for j in range(n)], axis=1)


def _solve_w(w, r, jac_t):
    """(W^-1 r, W^-1 jac_t) with one factorization."""
    if w.shape[0] <= UNROLL_MAX_ORDER:
        sol = unrolled_solve(w, jnp.concatenate([r[:, None], jac_t], axis=1))
        return sol[:, 0], sol[:, 1:]
    lu = jax.scipy.linalg.lu_factor(w)
    return (jax.scipy.linalg.lu_solve(lu, r),
            jax.scipy.linalg.lu_solve(lu, jac_t) if jac_t.shape[1] else jac_t)


def _impulse(d: _StepData, jac, v_free, w_inv_ht):
    """The impulse of the step's LCP on its index set, and the LCP's status."""
    m = jac.shape[0]
    delassus = jac @ w_inv_ht
    u_free = jac @ v_free
    # Newton's law on U_k (textbook) or on the larger of U_k and U_free: for one contact
    # the impulse then removes energy (T+ - T- = P (U_free - e U_ref) / 2 <= 0)
    u_ref = (d.u_normal0 if d.stepper.impact_law == "newton"
             else jnp.maximum(d.u_normal0, u_free))
    rhs = u_free + d.system.restitution * u_ref
    both = d.active[:, None] & d.active[None, :]
    a = jnp.where(both, delassus, jnp.eye(m))
    b = jnp.where(d.active, rhs, 1.0)
    sol = _lcp.solve(a, b, method=d.stepper.lcp_method)
    return d.stage((jnp.where(d.active, sol.z, 0.0), sol.status))


def _newton_update(d: _StepData, v):
    """One Newton update of v_{k+1}: (new v, impulse, LCP status)."""
    m, n = d.system.n_constraints, v.shape[0]
    r, w = _newton_matrix(d, v)
    jac = d.system.gap_jacobian(_positions(d, v)) if m else jnp.zeros((0, n))
    r, w, jac = d.stage((r, w, jac))
    w_inv_r, w_inv_ht = d.stage(_solve_w(w, r, jac.T))
    v_free = v - w_inv_r
    if not m:
        return v_free, jnp.zeros((0,)), jnp.asarray(0, jnp.int32)
    impulse, lcp_status = _impulse(d, jac, v_free, w_inv_ht)
    return v_free + w_inv_ht @ impulse, impulse, lcp_status


def _newton(d: _StepData) -> _NewtonState:
    """Newton's iterations; where ``newton_max_iter`` full steps have not converged (the
    active set of the LCP may cycle between iterates), as many again with the step halved
    (damped Newton), before the failure is recorded."""
    stepper = d.stepper

    def cond(s: _NewtonState):
        return (s.iterations < 2 * stepper.newton_max_iter) & ~s.converged

    def body(s: _NewtonState):
        v_new, impulse, lcp_status = _newton_update(d, s.v)
        dv = jnp.max(jnp.abs(v_new - s.v))
        scale = 1.0 + jnp.max(jnp.abs(v_new))
        converged = (dv <= stepper.newton_tol * scale) | ~jnp.isfinite(dv)
        damping = jnp.where(s.iterations < stepper.newton_max_iter, 1.0, 0.5)
        v_next = jnp.where(converged, v_new, s.v + damping * (v_new - s.v))
        return _NewtonState(v_next, impulse, lcp_status, s.iterations + 1, converged)

    m = d.system.n_constraints
    init = _NewtonState(d.v0, jnp.zeros((m,)), jnp.asarray(0, jnp.int32),
                        jnp.asarray(0, jnp.int32), jnp.asarray(False))
    return jax.lax.while_loop(cond, body, init)


def _step_status(q1, v1, s: _NewtonState):
    """NONFINITE, LCP_FAILED, NEWTON_NOT_CONVERGED or OK, in that order of precedence."""
    finite = jnp.all(jnp.isfinite(q1)) & jnp.all(jnp.isfinite(v1))
    return jnp.where(
        ~finite,
        STEP_STATUS.NONFINITE,
        jnp.where(s.lcp_status != 0, STEP_STATUS.LCP_FAILED,
                  jnp.where(s.converged, STEP_STATUS.OK, STEP_STATUS.NEWTON_NOT_CONVERGED)),
    ).astype(jnp.int32)


def _step(system, stepper: MoreauJean, q0, v0, u, staged: bool) -> StepResult:
    """The step itself: the prologue, Newton's iterations (each an LCP on the index set),
    the status. ``staged``: materialize the intermediate results of each stage (prologue;
    R, W and the gap Jacobian; the solves with W; the impulse) once, for the scalarized
    program (without it XLA recomputes shared scalars in many fusions)."""
    stage = jax.lax.optimization_barrier if staged else (lambda x: x)
    d = _prologue(system, stepper, q0, v0, u, stage)
    s = _newton(d)
    q1 = _positions(d, s.v)
    return StepResult(q1, s.v, s.impulse, d.active, s.iterations, _step_status(q1, s.v, s))
