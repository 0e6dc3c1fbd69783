"""The control law of RR-6739 in task coordinates, one function per equation.

Notation of Section 4: q~ = q - q_d, s1 = q~' + gamma2 q~, q_r' = q_d' - gamma2 q~,
theta~ = theta - theta_d, s2 = theta~' + gamma2 theta~; q_bar = q - q_d*,
s1_bar = q_bar' + gamma2 q_bar.
"""

from __future__ import annotations

import jax.numpy as jnp

from .._linalg import small_solve


def damping(gamma1, s):
    """gamma1 s for a scalar gain, Gamma1 s for a (symmetric positive definite) matrix
    gain: the damping of (20) and (26)."""
    gamma1 = jnp.asarray(gamma1)
    return gamma1 @ s if gamma1.ndim == 2 else gamma1 * s


def stiffness_terms_16(q, x, theta, pi, stiffness):
    """Equations (16)-(17) of RR-6739: Z(psi) = X - q and P1 = Pi^T K (X - theta) - K (q - theta).

    With q = Q(X) the spring term of (14) is Pi^T K (X - theta) = K (q - theta) + P1 and
    the motor equation is J theta'' + K (theta - q) - K Z = U. For the report's change
    (12), Z = (xi(q2), 0) and P1 = K Z + Pi' K (X - theta) as in (16); in general P1
    depends on theta (the report's G(q) of (18) includes it).
    """
    z = x - q
    p1 = pi.T @ (stiffness @ (x - theta)) - stiffness @ (q - theta)
    return z, p1


def tracking_errors(q, qdot, qd, qd1, qd2, gamma2):
    """Section 4 of RR-6739 (the signals of (19)-(21)): (q~, q~', s1, q_r', q_r'')."""
    e, e1 = q - qd, qdot - qd1
    return e, e1, e1 + gamma2 * e, qd1 - gamma2 * e, qd2 - gamma2 * e1


def rigid_law_20(mq, cq, gq, p1, qr1, qr2, s, gamma1):
    """Equation (20) of RR-6739: U_nc = M(q) q_r'' + C(q, q') q_r' + G(q) - gamma1 s.

    ``s`` is s1 (U_nc, U_c) or s1_bar (U_t after a first impact); G(q) of (18) is the
    transformed gravity plus the spring remainder P1 of (16). ``gamma1``: a scalar (the
    report) or an (n, n) matrix Gamma1 (``SwitchingController(damping="links")``).
    """
    return mq @ qr2 + cq @ qr1 + gq + p1 - damping(gamma1, s)


def force_terms_20(lambda_d, lambda_meas, kf, n):
    """Equation (20) of RR-6739, the contact part of U_c: -P_d + Kf (P_q - P_d), P = D^T lambda."""
    m = lambda_d.shape[0]
    d_t = jnp.eye(n, m)
    return -d_t @ lambda_d + kf * (d_t @ (lambda_meas - lambda_d))


def closed_loop_force_26(mq, qr2, cq, s1, q_tilde, theta_tilde, stiffness, gamma1):
    """F of (26) in RR-6739: -M(q) q_r'' + C(q, q') s1 + gamma1 s1 + K (q~ - theta~)."""
    return -mq @ qr2 + cq @ s1 + damping(gamma1, s1) + stiffness @ (q_tilde - theta_tilde)


def desired_force_30(mq, force_26, nu, kf, mask):
    """Equations (27)/(30) of RR-6739: lambda_d = nu - M_bar_pp D_p M^-1 F / (1 + Kf) on ``mask``.

    In task coordinates D_p M^-1 D_p^T = [M^-1]_pp (the Delassus matrix); with
    (s1)_p = 0 and (q_r'')_p = 0 this is (27). Zero off the mask.
    """
    m = mask.shape[0]
    minv_f = small_solve(mq, force_26)[:m]
    minv = small_solve(mq, jnp.eye(mq.shape[0]))[:m, :m]
    both = mask[:, None] & mask[None, :]
    a = jnp.where(both, minv, jnp.eye(m))
    rhs = jnp.where(mask, minv_f, 0.0)
    return jnp.where(mask, nu - small_solve(a, rhs) / (1.0 + kf), 0.0)


def desired_force_27(mq, cq, s1, theta_tilde, stiffness, nu, kf, mask, gamma1):
    """Equation (27) of RR-6739: lambda_d,p = nu_p + K_p theta~_p / (1 + Kf) - M_bar_pp
    ([M^-1]_pp C_p,n-p + [M^-1]_p,n-p C_n-p,n-p + gamma1 [M^-1]_p,n-p) (s1)_n-p / (1 + Kf).

    (30) with the premises of a constrained phase, (s1)_p = 0 and (q_r'')_p = 0, and the
    spring term kept on the constrained rows only, as the report writes it. ``mask``
    selects p among the task constraints (the first entries of q).
    """
    n, m = mq.shape[0], mask.shape[0]
    on = jnp.concatenate([mask, jnp.zeros(n - m, bool)])
    s1_free = jnp.where(on, 0.0, s1)
    spring = jnp.where(on, stiffness @ jnp.where(on, theta_tilde, 0.0), 0.0)
    return desired_force_30(mq, cq @ s1_free + damping(gamma1, s1_free) - spring, nu, kf, mask)


def motor_law_19(jmat, stiffness, qd, theta_d, theta_d2, theta_tilde1, s2, z, gamma1, gamma2):
    """Equation (19) of RR-6739: U = J theta_r'' + K (theta_d - q_d) - gamma1 s2 - K Z(psi),
    theta_r'' = theta_d'' - gamma2 theta~'."""
    return (jmat @ (theta_d2 - gamma2 * theta_tilde1) + stiffness @ (theta_d - qd)
            - gamma1 * s2 - stiffness @ z)


def lyapunov_21(mq, jmat, stiffness, s1, s2, q_tilde, theta_tilde, gamma1, gamma2,
                damping_matrix=None):
    """Equation (21) of RR-6739: V = s1' M s1 / 2 + s2' J s2 / 2 + gamma1 gamma2 (|q~|^2 +
    |theta~|^2) + (q~ - theta~)' K (q~ - theta~) / 2.

    With a matrix damping Gamma1 in (20) (``damping_matrix``), the q~ term is
    gamma2 q~' Gamma1 q~ (the term whose rate cancels the cross term of s1' Gamma1 s1).
    """
    d = q_tilde - theta_tilde
    if damping_matrix is None:
        errors = gamma1 * gamma2 * (q_tilde @ q_tilde + theta_tilde @ theta_tilde)
    else:
        errors = gamma2 * (q_tilde @ damping_matrix @ q_tilde
                           + gamma1 * (theta_tilde @ theta_tilde))
    return 0.5 * s1 @ mq @ s1 + 0.5 * s2 @ jmat @ s2 + errors + 0.5 * d @ stiffness @ d


def lyapunov_rate_theorem_2b(q_tilde, q_tilde1, theta_tilde, theta_tilde1, stiffness, gamma1,
                             gamma2):
    """Theorem 2 (b) of RR-6739, the dV/dt of its proof (free motion, constrained phases):
    -gamma1 |q~'|^2 - gamma1 gamma2^2 |q~|^2 - gamma1 |theta~'|^2 - gamma1 gamma2^2 |theta~|^2
    - gamma2 (q~ - theta~)' K (q~ - theta~). Works on stacked samples (last axis)."""
    d = q_tilde - theta_tilde
    sq = lambda a: jnp.sum(a * a, axis=-1)  # noqa: E731
    return (-gamma1 * sq(q_tilde1) - gamma1 * gamma2**2 * sq(q_tilde) - gamma1 * sq(theta_tilde1)
            - gamma1 * gamma2**2 * sq(theta_tilde)
            - gamma2 * jnp.einsum("...i,ij,...j->...", d, stiffness, d))
