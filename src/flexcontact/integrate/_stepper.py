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


def _step(system, stepper: MoreauJean, q0, v0, u, staged: bool) -> StepResult:
    """The step itself. ``staged``: materialize the intermediate results of each stage
    (prologue; R, W and the gap Jacobian; the solves with W; the impulse) once, for the
    scalarized program (without it XLA recomputes shared scalars in many fusions)."""
    stage = jax.lax.optimization_barrier if staged else (lambda x: x)
    model = system.model
    h, th = stepper.h, stepper.theta
    fu = model.input_matrix() @ u
    f0 = model.free_force(q0, v0) + fu
    m = system.n_constraints

    if m:
        g0 = system.gap(q0)
        u_normal0 = system.gap_jacobian(q0) @ v0
        f0, g0, u_normal0 = stage((f0, g0, u_normal0))
        active = g0 + stepper.gamma * h * u_normal0 <= 0.0
        e = system.restitution
    else:
        active = jnp.zeros((0,), dtype=bool)

    def positions(v1):
        return q0 + h * ((1.0 - th) * v0 + th * v1)

    def residual(v1):
        q1 = positions(v1)
        mass = model.mass_matrix(q0 + th * (q1 - q0))
        f1 = model.free_force(q1, v1) + fu
        return mass @ (v1 - v0) - h * (th * f1 + (1.0 - th) * f0)

    n = v0.shape[0]
    small = n <= UNROLL_MAX_ORDER

    def newton_matrix(v):
        """(R(v), W = dR/dv(v))."""
        if not small:
            return residual(v), jax.jacfwd(residual)(v)
        # One linearization shares the primal work; separate tangent evaluations
        # (rather than vmapped ones) compile to fusable code without batched dots.
        r, tangent = jax.linearize(residual, v)
        eye = jnp.eye(n, dtype=v.dtype)
        return r, jnp.stack([tangent(eye[j]) for j in range(n)], axis=1)

    def solve_w(w, r, jac_t):
        """(W^-1 r, W^-1 jac_t) with one factorization."""
        if small:
            sol = unrolled_solve(w, jnp.concatenate([r[:, None], jac_t], axis=1))
            return sol[:, 0], sol[:, 1:]
        lu = jax.scipy.linalg.lu_factor(w)
        return (jax.scipy.linalg.lu_solve(lu, r),
                jax.scipy.linalg.lu_solve(lu, jac_t) if jac_t.shape[1] else jac_t)

    def newton_update(v):
        r, w = newton_matrix(v)
        jac = system.gap_jacobian(positions(v)) if m else jnp.zeros((0, n))
        r, w, jac = stage((r, w, jac))
        w_inv_r, w_inv_ht = stage(solve_w(w, r, jac.T))
        v_free = v - w_inv_r
        if not m:
            return v_free, jnp.zeros((0,)), jnp.asarray(0, jnp.int32)
        delassus = jac @ w_inv_ht
        u_free = jac @ v_free
        # Newton's law on U_k (textbook) or on the larger of U_k and U_free: for one
        # contact the impulse then removes energy (T+ - T- = P (U_free - e U_ref) / 2 <= 0)
        u_ref = u_normal0 if stepper.impact_law == "newton" else jnp.maximum(u_normal0, u_free)
        rhs = u_free + e * u_ref
        both = active[:, None] & active[None, :]
        a = jnp.where(both, delassus, jnp.eye(m))
        b = jnp.where(active, rhs, 1.0)
        sol = _lcp.solve(a, b, method=stepper.lcp_method)
        impulse, lcp_status = stage((jnp.where(active, sol.z, 0.0), sol.status))
        return v_free + w_inv_ht @ impulse, impulse, lcp_status

    # Newton's iterations; where ``newton_max_iter`` full steps have not converged (the
    # active set of the LCP may cycle between iterates), as many again with the step
    # halved (damped Newton), before the failure is recorded.
    def cond(carry):
        _, _, _, it, converged = carry
        return (it < 2 * stepper.newton_max_iter) & ~converged

    def body(carry):
        v, _, _, it, _ = carry
        v_new, impulse, lcp_status = newton_update(v)
        dv = jnp.max(jnp.abs(v_new - v))
        scale = 1.0 + jnp.max(jnp.abs(v_new))
        converged = (dv <= stepper.newton_tol * scale) | ~jnp.isfinite(dv)
        damping = jnp.where(it < stepper.newton_max_iter, 1.0, 0.5)
        v_next = jnp.where(converged, v_new, v + damping * (v_new - v))
        return v_next, impulse, lcp_status, it + 1, converged

    init = (v0, jnp.zeros((m,)), jnp.asarray(0, jnp.int32), jnp.asarray(0, jnp.int32),
            jnp.asarray(False))
    v1, impulse, lcp_status, iters, converged = jax.lax.while_loop(cond, body, init)
    q1 = positions(v1)

    finite = jnp.all(jnp.isfinite(q1)) & jnp.all(jnp.isfinite(v1))
    status = jnp.where(
        ~finite,
        STEP_STATUS.NONFINITE,
        jnp.where(lcp_status != 0, STEP_STATUS.LCP_FAILED,
                  jnp.where(converged, STEP_STATUS.OK, STEP_STATUS.NEWTON_NOT_CONVERGED)),
    ).astype(jnp.int32)
    return StepResult(q1, v1, impulse, active, iters, status)
