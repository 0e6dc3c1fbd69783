"""The tip points of the switching controller's records: the model's tip at the links X
and at the configurations of q_d, q_d* and the user's path q_nc.

A model's *tip* is its ``end_effector`` (a ``PlanarArm``), else the site that the task's
half-planes constrain (an MJCF model's ``site_half_plane``, all on one site); a model
with neither (a ``LagrangianModel`` on a joint stop, constraints on several sites) has
no tip and no tip records.
"""

from __future__ import annotations

import jax.numpy as jnp

from ..model import HalfPlane
from ..model._mjcf import SitePoint
from ._reference import TipPath

#: |Q(psi(q_nc)) - q_nc|_inf (scaled task units) above which q_nc has no configuration
#: near x_d (the user's path out of reach): its tip point is recorded as NaN.
UNREACHED = 1e-8


def tip_function(coords):
    """The tip of the coordinates' rigid model, X -> point (``end_effector``, or the one
    site the task's half-planes constrain), or None (see the module docstring)."""
    rigid = coords.rigid
    if hasattr(rigid, "end_effector"):
        return rigid.end_effector
    sites = [c.point for c in coords.constraints
             if isinstance(c, HalfPlane) and isinstance(c.point, SitePoint)]
    if sites and len({s.site for s in sites}) == 1:
        return sites[0]
    return None


def tip_records(coords, path, t, x, q_d, q_star, q_nc) -> dict:
    """The tip records of one step at time t (s): ``p`` (the tip at the links x), ``p_d``,
    ``p_star``, ``p_nc`` (the tip points of q_d, q_d*, q_nc: scaled task coordinates, as
    the controller holds them) and ``x_d`` = psi(q_d); empty without a tip.

    X_d = psi(q_d) by Newton from x, psi(q_d*) and psi(q_nc) from X_d. ``p_nc`` is the
    user's point path p(t) itself where q_nc is a ``TipPath`` of an end effector (defined
    where the arm cannot reach it too), else the tip at psi(q_nc), NaN where Newton finds
    no configuration (residual above ``UNREACHED``).
    """
    tip = tip_function(coords)
    if tip is None:
        return {}
    xd = coords.to_links(q_d, x)
    xs = coords.to_links(q_star, xd)
    if isinstance(path, TipPath) and hasattr(coords.rigid, "end_effector"):
        p_nc = jnp.asarray(path.point(t), jnp.float64)
    else:
        xn = coords.to_links(q_nc, xd)
        p_nc = jnp.where(coords.inverse_residual(q_nc, xn) <= UNREACHED, tip(xn), jnp.nan)
    return dict(p=tip(x), p_d=tip(xd), p_star=tip(xs), p_nc=p_nc, x_d=xd)
