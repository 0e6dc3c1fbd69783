"""Desired contact forces: (27)/(30) on constrained phases, (33) before a detachment.

Written in the link coordinates X, where the constraint gradients W = grad F(X)
are not unit vectors: the Delassus matrix is A = W^T M^-1 W (the same matrix as
D_p M(q)^-1 D_p^T of the report, which is invariant under the change of
coordinates), and the constraint acceleration carries the curvature term
fdot = X'^T (d^2 F / dX^2) X' that the coordinates q of Section 3 absorb into C(q, q').
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .._linalg import small_solve
from ..lcp import solve


def masked_solve(a, b, mask):
    """Solve the rows/columns selected by ``mask``; zeros elsewhere."""
    both = mask[:, None] & mask[None, :]
    am = jnp.where(both, a, jnp.eye(a.shape[0]))
    bm = jnp.where(mask, b, 0.0)
    return jnp.where(mask, small_solve(am, bm), 0.0)


def constraint_terms(system, x, xdot):
    """(W, fdot): W = dF/dX (n, m) and fdot_i = X'^T d^2F_i/dX^2 X' (m,)."""

    def grad_rows(xx):
        return jax.jacfwd(lambda z: _gap_links(system, z))(xx)

    jac, jdot = jax.jvp(grad_rows, (x,), (xdot,))
    return jac.T, jdot @ xdot


def _gap_links(system, x):
    return jnp.concatenate([c(x) for c in system.constraints])


def closed_loop_force_term(mass, x_r_ddot, c_mat, s1, theta_tilde, x_tilde, stiffness, gamma1):
    """F of (26) in link coordinates: -M X_r'' + C s1 + gamma1 s1 + K (X~ - theta~)."""
    return -mass @ x_r_ddot + c_mat @ s1 + gamma1 * s1 + stiffness @ (x_tilde - theta_tilde)


def desired_contact_force(mass, w, fdot, force_term, nu, kf, mask):
    """Equation (30) (= (27) once (s1)_p = 0 and (q_r'')_p = 0): lambda_d on the set ``mask``.

    With this lambda_d the LCP (29),
        0 <= W^T M^-1 [-F + (1 + Kf) W (lambda - lambda_d)] + fdot  _|_  lambda >= 0,
    has the unique solution lambda = nu on ``mask`` (equation (31)).
    """
    minv_w = small_solve(mass, w)
    delassus = w.T @ minv_w
    rhs = w.T @ small_solve(mass, force_term) - fdot
    return jnp.where(mask, nu - masked_solve(delassus, rhs, mask) / (1.0 + kf), 0.0)


def lcp_29(mass, w, fdot, force_term, lambda_d, kf):
    """The matrix and vector of the LCP (29) in lambda (all m constraints)."""
    minv_w = small_solve(mass, w)
    mat = (1.0 + kf) * (w.T @ minv_w)
    vec = w.T @ small_solve(mass, -force_term - (1.0 + kf) * (w @ lambda_d)) + fdot
    return mat, vec


def detachment_contact_force(mass, w, fdot, force_term, kf, detach, keep, c1, c2, t, t_d):
    """Equation (33): lambda_d for a detachment of the constraints ``detach`` at t_d,
    the constraints ``keep`` staying active with force C2 (> 0); C1 >= 0.

    At t = t_d the LCP (35) has the solution lambda = (0 on ``detach``, C2 on ``keep``).
    Both masks select rows of the m constraints; A = (1 + Kf) W^T M^-1 W as in (32),
    b = -W^T M^-1 F + fdot.
    """
    minv_w = small_solve(mass, w)
    a = (1.0 + kf) * (w.T @ minv_w)
    b = -(w.T @ small_solve(mass, force_term)) + fdot
    m = a.shape[0]
    eye = jnp.eye(m)
    keep2 = keep[:, None] & keep[None, :]
    a3 = jnp.where(keep2, a, eye)  # A3, padded with identity
    a3_inv_b = jnp.where(keep, small_solve(a3, jnp.where(keep, b, 0.0)), 0.0)
    a3_inv_a2t = jnp.where(keep[:, None] & detach[None, :],
                           small_solve(a3, jnp.where(keep[:, None], a, 0.0)), 0.0)
    schur = a - a @ a3_inv_a2t  # rows/cols of ``detach``: A1 - A2 A3^-1 A2^T
    rhs_h = b - a @ a3_inv_b  # rows of ``detach``: b_h - A2 A3^-1 b_{p-h}
    lam_h = masked_solve(schur, rhs_h, detach) - jnp.where(detach, c1 * (t - t_d), 0.0)
    lam_keep = c2 + small_solve(a3, jnp.where(keep, b - a @ lam_h, 0.0))
    return jnp.where(detach, lam_h, jnp.where(keep, lam_keep, 0.0))


def state_contact_force(mass, w, fdot, force, mask):
    """Contact force that keeps the touching constraints ``mask`` from accelerating inwards:
    0 <= W^T M^-1 (force + W lambda) + fdot  _|_  lambda >= 0 on ``mask`` (an LCP)."""
    minv_w = small_solve(mass, w)
    delassus = w.T @ minv_w
    vec = w.T @ small_solve(mass, force) + fdot
    m = delassus.shape[0]
    both = mask[:, None] & mask[None, :]
    sol = solve(jnp.where(both, delassus, jnp.eye(m)), jnp.where(mask, vec, 1.0),
                method="enumeration")
    return jnp.where(mask, jnp.nan_to_num(sol.z), 0.0)


def holding_contact_force(mass, w, fdot, force, mask):
    """The force that keeps every constraint of ``mask`` from accelerating (an equality,
    W^T M^-1 (force + W lambda) + fdot = 0 on ``mask``), clipped at 0: the LCP's solution of
    ``state_contact_force`` while every contact of ``mask`` presses, and smooth in the
    state, so that a law feeding it back can be differentiated along the motion."""
    minv_w = small_solve(mass, w)
    delassus = w.T @ minv_w
    vec = w.T @ small_solve(mass, force) + fdot
    return jnp.maximum(masked_solve(delassus, -vec, mask), 0.0)

