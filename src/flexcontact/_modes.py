"""The modes of a switching controller's task (the ``mode`` record), with their labels.

Without dependencies, so that the figures can be drawn in a process without JAX;
``flexcontact.control`` exports them.
"""

from __future__ import annotations

import enum

__all__ = ["MODE", "MODE_LABELS", "MODE_SHORT_LABELS"]


class MODE(enum.IntEnum):
    """The kind of a phase of the task's program (the ``mode`` record of the switching
    controller, one code per saved point): the phases of the task representation (5),
    Omega_{2k} (free motion), the impacting transition I_k = [tau_0^k, t_f^k] split at
    its first impact t_0^k, and Omega_{2k+1} (constrained), plus the detachment of
    Section 6."""

    FREE = 0
    """Free motion (Omega_{2k} with B = {}: no task constraint under force control); U_r
    is U_nc of (20)."""
    PRE = 1
    """A transition I_k before its first impact, [tau_0^k, t_0^k): q_d = q_d* of (22)-(24)
    (started by (25) or another ``Reach.when``); U_r is U_c of the set before the
    transition (20)."""
    POST = 2
    """A transition after its first impact, [t_0^k, t_f^k]: (q_d)_p = 0 on the new
    constraints, U_r is U_t of (20) (s_1 bar from q_d*, no contact-force feedback; the
    constraints active before the transition keep -P_d); ends at t_f^k after
    ``Gains.persist_steps`` steps of positive contact force on the whole set."""
    CONSTRAINED = 3
    """Constrained motion on the set B_k (Omega_{2k+1}): (q_d)_p = 0, U_r is U_c of (20)
    with the desired contact force of (27) (or (30))."""
    RELEASE = 4
    """Detachment (Section 6): the released coordinates on their take-off polynomial
    (34), the rest of the set still constrained (or free when none is left)."""


MODE_LABELS = {
    MODE.FREE: "free motion",
    MODE.PRE: "transition, before its first impact",
    MODE.POST: "transition, after its first impact",
    MODE.CONSTRAINED: "constrained",
    MODE.RELEASE: "release (detached coordinates on their take-off polynomial)",
}
"""``MODE`` -> a short description of the mode (for plots and summaries); the labels of
the individual phases of a task are ``SwitchingController.phase_labels()``."""

MODE_SHORT_LABELS = {
    MODE.FREE: "free",
    MODE.PRE: "transition, before impact",
    MODE.POST: "transition, after impact",
    MODE.CONSTRAINED: "constrained",
    MODE.RELEASE: "release",
}
"""``MODE`` -> a label of a few words (figure legends)."""
