"""Rigid models read from MJCF or URDF by MuJoCo, evaluated in JAX.

MuJoCo (the optional extra ``flexcontact[mujoco]``) parses and compiles the file: the
kinematic tree (body positions and orientations relative to their parents, joint axes
and anchors), the masses, centres of mass and principal inertias it computed (from
``<inertial>`` or from the geoms), gravity from ``<option gravity>``, joint armature
and stiffness. ``MjcfModel`` evaluates that tree in JAX, following MuJoCo's own
forward kinematics (``mj_kinematics``):

    x_b = x_parent + R_parent p_b,   R_b = R_parent R(quat_b),  then per joint of b:
    hinge: R_b <- R_b Rot(axis_j, q_j - q0_j) about the anchor x_b + R_b pos_j;
    slide: x_b <- x_b + (R_b axis_j) (q_j - q0_j),

so the coordinates q are MuJoCo's ``qpos`` (q0 the joint's ``ref``). The inertia is

    M(q) = sum_b m_b Jc_b^T Jc_b + Jw_b^T I_b Jw_b + diag(armature),

with Jc_b = d(centre of mass)/dq by ``jax.jacfwd`` and Jw_b the body-frame angular
velocity Jacobian, the axial vector of R_b^T dR_b/dq (also by ``jax.jacfwd``); I_b the
body's inertia about its centre of mass in its own frame. The potential is
V(q) = -sum_b m_b g . c_b(q) + 1/2 sum_j k_j (q_j - q_spring,j)^2. The Coriolis terms
and G = dV/dq come from ``RigidModel`` (automatic differentiation), as for every
model. M(q) agrees with MuJoCo's ``mj_fullM`` and G(q) with ``qfrc_bias`` at zero
velocity (plus the joint springs, MuJoCo's ``qfrc_spring``, with the sign of a
potential force) to round-off.

The numbers MuJoCo read are constants of the traced program (static fields): the C
and scalar re-emitters fold the zeros of axes and offsets, and a model with other
numbers compiles anew.

Supported: hinge and slide joints (any number per body, any axis and anchor), fixed
bodies, sites, gravity, joint armature (added to M as MuJoCo does) and joint
stiffness (a potential). Refused with ``ConfigError``: free and ball joints, tendons,
equality constraints, flexes, gravity compensation, fluid forces (density or
viscosity), actuators other than plain motors on a joint (dynamics, bias: position
or velocity servos, other transmissions), nonlinear springs or dampers. Ignored (with
a warning): joint damping and friction loss. Ignored without a warning: MuJoCo's
contacts between geoms and its joint limits (flexcontact's unilateral constraints
are given explicitly: ``site_half_plane``, ``joint_limit_constraints``), actuator gears
and control ranges (the model's input is the generalized force on every joint).
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._checks import ConfigError, as_array
from ._constraints import FunctionConstraint, HalfPlane
from ._lagrangian import RigidModel


@dataclasses.dataclass(frozen=True)
class _Joint:
    name: str
    kind: str  # "hinge" or "slide"
    dof: int
    axis: tuple[float, float, float]
    pos: tuple[float, float, float]
    q0: float


@dataclasses.dataclass(frozen=True)
class _Body:
    name: str
    parent: int  # index into the body list, 0 = world
    pos: tuple[float, float, float]
    rot: tuple[tuple[float, float, float], ...]  # R(quat) relative to the parent
    mass: float
    ipos: tuple[float, float, float]
    inertia: tuple[tuple[float, float, float], ...]  # about the CoM, body frame
    joints: tuple[_Joint, ...]
    moves: bool  # some joint on the path to the world


@dataclasses.dataclass(frozen=True)
class _Site:
    name: str
    body: int
    pos: tuple[float, float, float]


def _quat_to_mat(quat) -> np.ndarray:
    w, x, y, z = np.asarray(quat, dtype=float) / np.linalg.norm(quat)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def _tup(a) -> tuple:
    a = np.asarray(a, dtype=float)
    return tuple(_tup(r) for r in a) if a.ndim > 1 else tuple(float(v) for v in a)


def _xp(*args):
    """NumPy while every operand is a constant, JAX otherwise (keeps the fixed parts of
    the tree out of the traced program)."""
    return jnp if any(isinstance(a, jax.Array) for a in args) else np


def _matmul(a, b):
    """a @ b, in NumPy while both are constants. (Traced, ``matmul`` keeps the array
    program small: written as broadcast products and sums, the controller of paper-8.1
    on this model had 223,000 array elements instead of 122,000, past the scalar
    re-emitter's ``SCALARIZE_MAX_ELEMENTS``, and ran 80 times slower on XLA.)"""
    return _xp(a, b).matmul(a, b)


def _add(a, b):
    return _xp(a, b).add(a, b)


def _sub(a, b):
    return _xp(a, b).subtract(a, b)


def _inertia_factor(inertia) -> np.ndarray:
    """L^T with L L^T = I (symmetric positive semi-definite, 3 x 3): w^T I w = |L^T w|^2."""
    lam, vec = np.linalg.eigh(np.asarray(inertia, dtype=float))
    if np.allclose(vec, np.diag(np.diag(vec)), rtol=0, atol=0):  # diagonal: keep exact zeros
        return np.diag(np.sqrt(np.maximum(np.diag(inertia), 0.0)))
    return np.sqrt(np.maximum(lam, 0.0))[:, None] * vec.T


def _skew(v) -> np.ndarray:
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


class MjcfModel(RigidModel):
    """A rigid model from MuJoCo's kinematic tree (built by ``from_mjcf``/``from_urdf``).

    Coordinates: MuJoCo's ``qpos`` of the hinge (rad) and slide (m) joints, in the
    file's joint order (``joint_names``). All numbers are SI as MuJoCo reads them.
    """

    bodies: tuple[_Body, ...] = eqx.field(static=True)
    """The bodies (world excluded), parents first: name, parent index (0 = world),
    position and rotation relative to the parent, mass (kg), centre of mass (m, body
    frame), inertia about it (kg m^2, body frame), joints (static)."""
    sites: tuple[_Site, ...] = eqx.field(static=True)
    """The sites: name, body index, position in the body frame (m) (static)."""
    joint_names: tuple[str, ...] = eqx.field(static=True)
    """Names of the coordinates q_1 .. q_n (MuJoCo's joint order; static)."""
    joint_kinds: tuple[str, ...] = eqx.field(static=True)
    """"hinge" (q in rad) or "slide" (q in m) for each coordinate (static)."""
    gravity_vector: tuple[float, float, float] = eqx.field(static=True)
    """Gravitational acceleration in the world frame, m/s^2 (zero where MuJoCo's gravity
    flag is disabled; static)."""
    armature: tuple[float, ...] = eqx.field(static=True)
    """Joint armature per coordinate, added to the diagonal of M (kg m^2 or kg; static)."""
    joint_stiffness: tuple[float, ...] = eqx.field(static=True)
    """Joint spring stiffness k_j per coordinate (N m/rad or N/m; static)."""
    spring_reference: tuple[float, ...] = eqx.field(static=True)
    """The springs' rest coordinates q_spring,j (MuJoCo's ``springref``; static)."""
    limits: tuple[tuple[int, float, float], ...] = eqx.field(static=True)
    """(coordinate index, lower, upper) of each limited joint (static)."""
    name: str = eqx.field(static=True, default="mjcf")
    """Where the model came from: the file name, "xml" or "MjModel" (static)."""

    @property
    def ndof(self) -> int:
        """Number of coordinates n (hinge and slide joints)."""
        return len(self.joint_names)

    @property
    def site_names(self) -> tuple[str, ...]:
        """Names of the sites, in MuJoCo's order."""
        return tuple(s.name for s in self.sites)

    @property
    def body_names(self) -> tuple[str, ...]:
        """Names of the bodies (world excluded)."""
        return tuple(b.name for b in self.bodies)

    # ----- forward kinematics ----------------------------------------------------------
    def frames(self, q: jax.Array):
        """World positions (shape (3,)) and rotation matrices (shape (3, 3)) of the body
        frames, world first: two lists of ``len(bodies) + 1`` entries (NumPy constants
        for the bodies fixed to the world)."""
        q = jnp.asarray(q, dtype=jnp.float64)
        pos: list = [np.zeros(3)]
        rot: list = [np.eye(3)]
        for b in self.bodies:
            p_par, r_par = pos[b.parent], rot[b.parent]
            x = _add(p_par, _matmul(r_par, np.asarray(b.pos)))
            r = _matmul(r_par, np.asarray(b.rot))
            for j in b.joints:
                axis = np.asarray(j.axis)
                angle = q[j.dof] - j.q0 if j.q0 != 0.0 else q[j.dof]
                if j.kind == "slide":
                    x = jnp.add(x, jnp.multiply(_matmul(r, axis), angle))
                    continue
                # Rot(a, t) = a a^T + (I - a a^T) cos t + [a]x sin t: entries with constant
                # coefficients 0 or 1 fold (an axis along z gives [[c, -s, 0], [s, c, 0],
                # [0, 0, 1]] exactly, with a zero derivative where the entry is constant).
                aat = np.outer(axis, axis)
                rj = jnp.add(jnp.add(aat, jnp.cos(angle) * jnp.asarray(np.eye(3) - aat)),
                             jnp.sin(angle) * jnp.asarray(_skew(axis)))
                jpos = np.asarray(j.pos)
                if np.any(jpos):
                    anchor = _add(x, _matmul(r, jpos))
                    r = _matmul(r, rj)
                    x = _sub(anchor, _matmul(r, jpos))
                else:
                    r = _matmul(r, rj)
            pos.append(x)
            rot.append(r)
        return pos, rot

    def _site(self, name: str) -> _Site:
        for s in self.sites:
            if s.name == name:
                return s
        raise ConfigError(f"site {name!r} is not in the model; its sites: "
                          f"{', '.join(map(repr, self.site_names)) or 'none'}")

    def site_position(self, name: str, q: jax.Array) -> jax.Array:
        """World position of site ``name`` at q, m, shape ``(3,)``."""
        s = self._site(name)
        pos, rot = self.frames(q)
        return jnp.asarray(_add(pos[s.body], _matmul(rot[s.body], np.asarray(s.pos))),
                           dtype=jnp.float64)

    def site_jacobian(self, name: str, q: jax.Array) -> jax.Array:
        """d(site position)/dq, shape ``(3, ndof)`` (by ``jax.jacfwd``)."""
        return jax.jacfwd(lambda x: self.site_position(name, x))(q)

    def _massive(self) -> list[int]:
        """Indices (into ``bodies``) of the moving bodies with mass or inertia."""
        return [i for i, b in enumerate(self.bodies)
                if b.moves and (b.mass > 0 or np.any(np.asarray(b.inertia)))]

    def com_positions(self, q: jax.Array) -> jax.Array:
        """Centres of mass of the moving bodies with mass (``_massive``), shape (k, 3)."""
        com, _ = self._com_and_rot(q)
        return com

    def _com_and_rot(self, q):
        idx = self._massive()
        pos, rot = self.frames(q)
        coms = [jnp.asarray(_add(pos[i + 1], _matmul(rot[i + 1],
                                                     np.asarray(self.bodies[i].ipos))))
                for i in idx]
        rots = [jnp.asarray(rot[i + 1]) for i in idx]
        if not idx:
            return jnp.zeros((0, 3)), jnp.zeros((0, 3, 3))
        return jnp.stack(coms), jnp.stack(rots)

    # ----- the rigid model --------------------------------------------------------------
    def mass_matrix(self, q: jax.Array) -> jax.Array:
        """M(q) = sum_b m_b Jc^T Jc + Jw^T I_b Jw + diag(armature), shape (n, n).

        Assembled as A^T A + diag(armature), A the rows sqrt(m_b) Jc_b and L_b^T Jw_b
        (I_b = L_b L_b^T, constant): one product per entry, exactly symmetric.
        """
        q = jnp.asarray(q, dtype=jnp.float64)
        idx = self._massive()
        n = self.ndof
        out = jnp.diag(jnp.asarray(self.armature, dtype=jnp.float64))
        if not idx:
            return out
        root_m = np.sqrt([self.bodies[i].mass for i in idx])
        factors = np.stack([_inertia_factor(self.bodies[i].inertia) for i in idx])

        def fk(x):
            val = self._com_and_rot(x)
            return val, val

        (jc, jr), (_, rot) = jax.jacfwd(fk, has_aux=True)(q)  # (k,3,n), (k,3,3,n)
        # body-frame angular velocity: the axial vector of R^T dR/dq_n (skew-symmetric),
        # only the three entries it needs: (R^T dR)_21, _02, _10
        jw = jnp.stack([jnp.einsum("bk,bkn->bn", rot[:, :, a], jr[:, :, b])
                        for a, b in ((2, 1), (0, 2), (1, 0))], axis=1)  # (k, 3, n)
        rows = jnp.concatenate([
            jnp.reshape(jnp.asarray(root_m)[:, None, None] * jc, (-1, n)),
            jnp.reshape(jnp.einsum("bij,bjn->bin", factors, jw), (-1, n))])
        return rows.T @ rows + out

    def potential_energy(self, q: jax.Array) -> jax.Array:
        """-sum_b m_b g . c_b(q) + 1/2 sum_j k_j (q_j - q_spring,j)^2, J."""
        q = jnp.asarray(q, dtype=jnp.float64)
        v = jnp.zeros(())
        idx = self._massive()
        g = np.asarray(self.gravity_vector)
        if idx and np.any(g):
            masses = np.array([self.bodies[i].mass for i in idx])
            v = v - jnp.sum(jnp.asarray(masses) * (self.com_positions(q) @ g))
        k = np.asarray(self.joint_stiffness)
        if np.any(k):
            d = q - np.asarray(self.spring_reference)
            v = v + 0.5 * jnp.sum(jnp.asarray(k) * d * d)
        return v

    # ----- constraints on the model ------------------------------------------------------
    def site_half_plane(self, site: str, normal, offset=0.0, name: str | None = None
                        ) -> HalfPlane:
        """The unilateral constraint normal . p(X) - offset >= 0 on the world position
        p(X) of ``site`` (``normal``: shape (3,), world frame; ``offset``: m). A
        ``HalfPlane`` for ``ContactSystem`` (on the link coordinates of a flexible-joint
        model as on a rigid one)."""
        self._site(site)
        nrm = as_array(f"site_half_plane({site!r}) normal", normal)
        if nrm.shape != (3,):
            raise ConfigError(f"site_half_plane({site!r}): normal must have shape (3,) (a "
                              f"world direction); got shape {nrm.shape}")
        if name is None:
            name = f"{site}: {np.array2string(nrm, precision=3, separator=', ')} . p >= " \
                   f"{float(np.asarray(offset)):g}"
        return HalfPlane(nrm, offset, SitePoint(self, site), name=name)

    def joint_limit_constraints(self, name: str = "joint limits") -> FunctionConstraint:
        """The limited joints' ranges as unilateral constraints q_j - lo_j >= 0,
        hi_j - q_j >= 0 (two per limited joint, in joint order)."""
        if not self.limits:
            raise ConfigError("joint_limit_constraints: the model has no limited joint")
        data = np.array([(d, lo, hi) for d, lo, hi in self.limits])
        dofs = tuple(int(d) for d in data[:, 0])
        lo = jnp.asarray(data[:, 1])
        hi = jnp.asarray(data[:, 2])

        def fn(x, p):
            xs = x[jnp.asarray(dofs)]
            return jnp.stack([xs - p[0], p[1] - xs], axis=1).reshape(-1)

        return FunctionConstraint(fn, 2 * len(dofs), (lo, hi), name=name)


class SitePoint(eqx.Module):
    """X -> world position of a site (shape (3,)): the point of a site's half-plane."""

    model: MjcfModel
    site: str = eqx.field(static=True)

    def __call__(self, x):
        return self.model.site_position(self.site, x)


# ----- reading ----------------------------------------------------------------------------
def _mujoco():
    try:
        import mujoco
    except ImportError as exc:  # pragma: no cover  (depends on the installation)
        raise ImportError("from_mjcf/from_urdf need MuJoCo: pip install 'flexcontact[mujoco]'"
                          ) from exc
    return mujoco


def _load(source, what: str):
    mujoco = _mujoco()
    if isinstance(source, mujoco.MjModel):
        return source, "MjModel"
    if isinstance(source, os.PathLike) or (isinstance(source, str)
                                           and not source.lstrip().startswith("<")):
        path = Path(source)
        if not path.is_file():
            raise ConfigError(f"{what}: no file {str(path)!r} (give a path or the XML text)")
        try:
            return mujoco.MjModel.from_xml_path(str(path)), path.name
        except ValueError as exc:
            raise ConfigError(f"{what}: MuJoCo could not read {str(path)!r}: {exc}") from exc
    if not isinstance(source, str):
        raise ConfigError(f"{what}: expected a path, the XML text or a mujoco.MjModel; got "
                          f"{type(source).__name__}")
    try:
        return mujoco.MjModel.from_xml_string(source), "xml"
    except ValueError as exc:
        raise ConfigError(f"{what}: MuJoCo could not read the XML: {exc}") from exc


def _name(mujoco, m, obj, i: int, kind: str) -> str:
    nm = mujoco.mj_id2name(m, obj, i)
    return repr(nm) if nm else f"#{i} (unnamed {kind})"


def _nonzero(m, attr: str, rows) -> bool:
    arr = getattr(m, attr, None)
    return arr is not None and np.size(arr) > 0 and bool(np.any(np.asarray(arr)[rows]))


def _refuse(mujoco, m, what: str) -> None:
    """ConfigError for every element the model does not represent."""
    obj = mujoco.mjtObj
    supported = ("from_mjcf supports hinge and slide joints, fixed bodies, sites, gravity, "
                 "joint armature and stiffness, and plain motors on joints")
    jt = mujoco.mjtJoint
    for j in range(m.njnt):
        kind = int(m.jnt_type[j])
        if kind in (int(jt.mjJNT_FREE), int(jt.mjJNT_BALL)):
            label = "free" if kind == int(jt.mjJNT_FREE) else "ball"
            body = _name(mujoco, m, obj.mjOBJ_BODY, int(m.jnt_bodyid[j]), "body")
            raise ConfigError(f"{what}: joint {_name(mujoco, m, obj.mjOBJ_JOINT, j, 'joint')} "
                              f"of body {body} is a {label} joint; {supported} (a free "
                              "base or a ball joint is not modelled)")
    if m.ntendon:
        names = ", ".join(_name(mujoco, m, obj.mjOBJ_TENDON, i, "tendon")
                          for i in range(m.ntendon))
        raise ConfigError(f"{what}: tendons are not supported ({names}); {supported}")
    if m.neq:
        names = ", ".join(_name(mujoco, m, obj.mjOBJ_EQUALITY, i, "equality")
                          for i in range(m.neq))
        raise ConfigError(f"{what}: equality constraints are not supported ({names}); "
                          f"{supported}")
    if getattr(m, "nflex", 0):
        raise ConfigError(f"{what}: flexes (deformable bodies) are not supported; {supported}")
    if _nonzero(m, "body_gravcomp", slice(None)):
        bodies = [_name(mujoco, m, obj.mjOBJ_BODY, i, "body")
                  for i in np.flatnonzero(np.asarray(m.body_gravcomp))]
        raise ConfigError(f"{what}: gravity compensation (gravcomp) of body "
                          f"{', '.join(bodies)} is not supported; {supported}")
    if m.opt.density > 0 or m.opt.viscosity > 0:
        raise ConfigError(f"{what}: fluid forces (option density = {m.opt.density:g}, "
                          f"viscosity = {m.opt.viscosity:g}) are not supported; {supported}")
    for attr, label in (("jnt_stiffnesspoly", "nonlinear joint stiffness"),
                        ("dof_dampingpoly", "nonlinear joint damping")):
        if _nonzero(m, attr, slice(None)):
            raise ConfigError(f"{what}: {label} ({attr}) is not supported; {supported}")
    for a in range(m.nu):
        name = _name(mujoco, m, obj.mjOBJ_ACTUATOR, a, "actuator")
        why = None
        if int(m.actuator_dyntype[a]) != int(mujoco.mjtDyn.mjDYN_NONE):
            why = f"has activation dynamics ({mujoco.mjtDyn(int(m.actuator_dyntype[a])).name})"
        elif int(m.actuator_biastype[a]) != int(mujoco.mjtBias.mjBIAS_NONE):
            why = ("has a bias (a position or velocity servo: "
                   f"{mujoco.mjtBias(int(m.actuator_biastype[a])).name})")
        elif int(m.actuator_trntype[a]) != int(mujoco.mjtTrn.mjTRN_JOINT):
            why = f"acts through a {mujoco.mjtTrn(int(m.actuator_trntype[a])).name} transmission"
        elif int(m.actuator_gaintype[a]) != int(mujoco.mjtGain.mjGAIN_FIXED):
            why = f"has a {mujoco.mjtGain(int(m.actuator_gaintype[a])).name} gain"
        elif _nonzero(m, "actuator_armature", a) or _nonzero(m, "actuator_damping", a):
            why = "has armature or damping of its own"
        if why:
            raise ConfigError(f"{what}: actuator {name} {why}; only plain motors on a joint "
                              "are accepted (the model's input is the generalized force on "
                              "every joint: give the torques through the controller)")


def _build(mujoco, m, what: str, label: str) -> MjcfModel:
    _refuse(mujoco, m, what)
    if m.nv == 0:
        raise ConfigError(f"{what}: the model has no hinge or slide joint (nothing moves)")
    obj = mujoco.mjtObj
    jt = mujoco.mjtJoint
    bodies = []
    moves = [False]
    for i in range(1, m.nbody):
        joints = []
        for j in range(int(m.body_jntadr[i]), int(m.body_jntadr[i]) + int(m.body_jntnum[i])):
            kind = "hinge" if int(m.jnt_type[j]) == int(jt.mjJNT_HINGE) else "slide"
            qadr = int(m.jnt_qposadr[j])
            joints.append(_Joint(mujoco.mj_id2name(m, obj.mjOBJ_JOINT, j) or f"joint{j}",
                                 kind, int(m.jnt_dofadr[j]), _tup(m.jnt_axis[j]),
                                 _tup(m.jnt_pos[j]), float(m.qpos0[qadr])))
        parent = int(m.body_parentid[i])
        mv = moves[parent] or bool(joints)
        moves.append(mv)
        ri = _quat_to_mat(m.body_iquat[i])
        inertia = ri @ np.diag(m.body_inertia[i]) @ ri.T
        bodies.append(_Body(mujoco.mj_id2name(m, obj.mjOBJ_BODY, i) or f"body{i}", parent,
                            _tup(m.body_pos[i]), _tup(_quat_to_mat(m.body_quat[i])),
                            float(m.body_mass[i]), _tup(m.body_ipos[i]), _tup(inertia),
                            tuple(joints), mv))
    sites = tuple(_Site(mujoco.mj_id2name(m, obj.mjOBJ_SITE, s) or f"site{s}",
                        int(m.site_bodyid[s]), _tup(m.site_pos[s])) for s in range(m.nsite))
    dis = int(m.opt.disableflags)
    gravity = (0.0, 0.0, 0.0) if dis & int(mujoco.mjtDisableBit.mjDSBL_GRAVITY) \
        else _tup(m.opt.gravity)
    stiffness = np.zeros(m.nv)
    spring_ref = np.zeros(m.nv)
    limits = []
    for j in range(m.njnt):
        d, qadr = int(m.jnt_dofadr[j]), int(m.jnt_qposadr[j])
        if not dis & int(mujoco.mjtDisableBit.mjDSBL_SPRING):
            stiffness[d] = float(m.jnt_stiffness[j])
        spring_ref[d] = float(m.qpos_spring[qadr])
        if bool(m.jnt_limited[j]):
            limits.append((d, float(m.jnt_range[j, 0]), float(m.jnt_range[j, 1])))
    order = sorted((int(m.jnt_dofadr[j]), j) for j in range(m.njnt))
    joint_names = tuple(mujoco.mj_id2name(m, obj.mjOBJ_JOINT, j) or f"joint{j}" for _, j in order)
    kinds = tuple("hinge" if int(m.jnt_type[j]) == int(jt.mjJNT_HINGE) else "slide"
                  for _, j in order)
    ignored = [f"{joint_names[d]} (damping {m.dof_damping[d]:g}, friction loss "
               f"{m.dof_frictionloss[d]:g})" for d in range(m.nv)
               if m.dof_damping[d] > 0 or m.dof_frictionloss[d] > 0]
    if ignored:
        warnings.warn(f"{what}: joint damping and friction loss are not modelled (the model is "
                      f"conservative); ignored on {', '.join(ignored)}", UserWarning,
                      stacklevel=3)
    return MjcfModel(bodies=tuple(bodies), sites=sites, joint_names=joint_names,
                     joint_kinds=kinds, gravity_vector=gravity,
                     armature=_tup(m.dof_armature), joint_stiffness=_tup(stiffness),
                     spring_reference=_tup(spring_ref), limits=tuple(limits),
                     name=label)


def from_mjcf(path_or_xml: Any) -> MjcfModel:
    """A rigid model from an MJCF file, MJCF text or a ``mujoco.MjModel``.

    MuJoCo reads and compiles the model; ``MjcfModel`` evaluates its kinematic tree in
    JAX (M(q), the potential, site positions: differentiable and jittable). The
    coordinates are MuJoCo's ``qpos`` of the hinge and slide joints. Unsupported
    elements (free/ball joints, tendons, equality constraints, actuators with dynamics
    or bias, ...) raise ``ConfigError`` naming them; see the module's docstring.
    Needs the ``mujoco`` package (``pip install 'flexcontact[mujoco]'``).
    """
    mujoco = _mujoco()
    m, label = _load(path_or_xml, "from_mjcf")
    return _build(mujoco, m, "from_mjcf", label)


def from_urdf(path_or_xml: Any) -> MjcfModel:
    """A rigid model from a URDF file (or URDF text) through MuJoCo's URDF import.

    URDF revolute and continuous joints become hinges, prismatic joints slides, fixed
    joints merge bodies (MuJoCo's defaults); floating and planar joints are refused.
    Meshes the file names must be found by MuJoCo (relative to the file).
    """
    mujoco = _mujoco()
    m, label = _load(path_or_xml, "from_urdf")
    return _build(mujoco, m, "from_urdf", label)
