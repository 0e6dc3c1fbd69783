"""Rigid models read from MJCF/URDF by MuJoCo (``flexcontact.model.from_mjcf``): the same
M(q), gravity and tip as the report's arm written by hand, the same as MuJoCo's own
``mj_fullM`` / ``qfrc_bias``, the same closed loop of paper-8.1, a 3-link arm dropped on
a floor, and the elements that are refused."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

import flexcontact as fc  # noqa: E402
from _mjcf_paper import mjcf_paper_scenario  # noqa: E402
from flexcontact import ConfigError  # noqa: E402
from flexcontact.analysis import impact_events  # noqa: E402
from flexcontact.model import (  # noqa: E402
    ContactSystem,
    FlexibleJointModel,
    from_mjcf,
    from_urdf,
    paper_arm,
    paper_arm_mjcf,
)

#: A spatial 3-link arm with a slide joint: a yaw hinge with an offset anchor and a
#: reference angle, a tilted slide with armature and a spring, a pitch hinge; rotated
#: body frames, full inertia tensors, inertia from geoms.
THREE_LINK_SLIDE = """
<mujoco model="three-link-slide">
  <option gravity="0.3 -0.5 -9.81"/>
  <worldbody>
    <body name="b1" pos="0.1 0.2 0.3" quat="0.9 0.1 0.3 0.2">
      <joint name="yaw" type="hinge" axis="0.2 1 0.3" pos="0.05 0 0.1" ref="0.3"/>
      <geom type="capsule" fromto="0 0 0 0.4 0 0" size="0.03"/>
      <body name="b2" pos="0.4 0 0" euler="10 20 30">
        <joint name="slide" type="slide" axis="1 0.2 0" ref="0.1" armature="0.05"
               stiffness="3" springref="0.2"/>
        <inertial pos="0.1 0.02 -0.03" mass="0.7"
                  fullinertia="0.02 0.03 0.04 0.001 -0.002 0.003"/>
        <body name="b3" pos="0.2 0 0">
          <joint name="pitch" type="hinge" axis="0 1 0" pos="0 0.05 0"/>
          <geom type="box" size="0.1 0.02 0.03" pos="0.1 0 0"/>
          <site name="tip" pos="0.2 0.01 0"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>"""

#: A 3-link arm for the drop (the file of examples/arm_from_mjcf.py): base yaw about z,
#: shoulder and elbow pitch about y, gravity along -z, tip site at the end of the last link.
THREE_LINK_DROP = (Path(__file__).parent.parent / "examples"
                   / "three_link_arm.xml").read_text()


def full_m(m, d) -> np.ndarray:
    """MuJoCo's dense inertia matrix (``mj_fullM`` changed signature in MuJoCo 4)."""
    out = np.zeros((m.nv, m.nv))
    try:
        mujoco.mj_fullM(m, d, out)
    except TypeError:
        mujoco.mj_fullM(m, out, d.qM)
    return out


def mujoco_terms(xml, q, v):
    """(M, bias at zero velocity, spring force, bias at v, site positions) from MuJoCo."""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_forward(m, d)
    out = (full_m(m, d), d.qfrc_bias.copy(), d.qfrc_spring.copy(), d.site_xpos.copy())
    d.qvel[:] = v
    mujoco.mj_forward(m, d)
    return (*out, d.qfrc_bias.copy())


# ----- (a) the report's arm -------------------------------------------------------------
def test_paper_arm_from_mjcf_equals_paper_arm():
    arm = from_mjcf(paper_arm_mjcf())
    ref = paper_arm()
    assert arm.ndof == 2 and arm.joint_names == ("q1", "q2") and arm.site_names == ("tip",)
    qs = jnp.asarray(np.random.default_rng(1).uniform(-np.pi, np.pi, (50, 2)))
    terms = jax.jit(jax.vmap(lambda q: (arm.mass_matrix(q), arm.gravity_force(q),
                                        arm.site_position("tip", q))))
    mass, grav, tip = (np.asarray(a) for a in terms(qs))
    np.testing.assert_allclose(mass, jax.vmap(ref.mass_matrix)(qs), rtol=0, atol=1e-10)
    np.testing.assert_allclose(grav, jax.vmap(ref.gravity_force)(qs), rtol=0, atol=1e-10)
    np.testing.assert_allclose(tip[:, :2], jax.vmap(ref.end_effector)(qs), rtol=0, atol=1e-10)
    np.testing.assert_allclose(tip[:, 2], 0.0, atol=1e-15)
    # the Coriolis terms (both by AD of M) agree as well
    v = jnp.array([0.7, -1.3])
    np.testing.assert_allclose(arm.coriolis_matrix(qs[0], v), ref.coriolis_matrix(qs[0], v),
                               rtol=0, atol=1e-10)


# ----- (b) MuJoCo's own M and bias --------------------------------------------------------
def test_three_link_arm_with_slide_equals_mujoco():
    arm = from_mjcf(THREE_LINK_SLIDE)
    assert arm.joint_kinds == ("hinge", "slide", "hinge")
    mass = jax.jit(arm.mass_matrix)
    grav = jax.jit(arm.gravity_force)
    bias = jax.jit(lambda q, v: arm.coriolis_force(q, v) + arm.gravity_force(q))
    site = jax.jit(lambda q: arm.site_position("tip", q))
    rng = np.random.default_rng(2)
    worst = np.zeros(4)
    for _ in range(20):
        q, v = rng.uniform(-2, 2, 3), rng.uniform(-3, 3, 3)
        m_ref, g_ref, spring, sites, b_ref = mujoco_terms(THREE_LINK_SLIDE, q, v)
        # qfrc_bias at zero velocity is gravity; the joint spring is MuJoCo's passive
        # force qfrc_spring = -dV_spring/dq, here part of the potential.
        errs = [np.max(np.abs(mass(q) - m_ref)), np.max(np.abs(grav(q) - (g_ref - spring))),
                np.max(np.abs(bias(q, v) - (b_ref - spring))), np.max(np.abs(site(q) - sites[0]))]
        worst = np.maximum(worst, errs)
    assert np.all(worst < 1e-10), worst


def test_urdf_through_mujoco():
    urdf = """<robot name="two">
      <link name="base"/>
      <link name="l1"><inertial><origin xyz="0 0 0.2"/><mass value="1.2"/>
        <inertia ixx="0.02" iyy="0.02" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial></link>
      <link name="l2"><inertial><origin xyz="0.1 0 0"/><mass value="0.5"/>
        <inertia ixx="0.001" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
      <joint name="shoulder" type="revolute"><parent link="base"/><child link="l1"/>
        <origin xyz="0 0 0.1"/><axis xyz="0 1 0"/>
        <limit lower="-2" upper="2" effort="10" velocity="5"/></joint>
      <joint name="slider" type="prismatic"><parent link="l1"/><child link="l2"/>
        <origin xyz="0 0 0.4" rpy="0.3 0 0"/><axis xyz="1 0 0"/>
        <limit lower="-0.1" upper="0.3" effort="10" velocity="1"/></joint>
    </robot>"""
    arm = from_urdf(urdf)
    assert arm.joint_names == ("shoulder", "slider")
    q = np.array([0.4, 0.12])
    m_ref, g_ref, _, _, _ = mujoco_terms(urdf, q, np.zeros(2))
    np.testing.assert_allclose(arm.mass_matrix(q), m_ref, rtol=0, atol=1e-10)
    np.testing.assert_allclose(arm.gravity_force(q), g_ref, rtol=0, atol=1e-10)
    lim = arm.joint_limit_constraints()
    np.testing.assert_allclose(lim(jnp.asarray(q)), [2.4, 1.6, 0.22, 0.18], atol=1e-15)


def test_model_is_jittable_and_differentiable():
    arm = from_mjcf(THREE_LINK_SLIDE)
    q = jnp.array([0.1, 0.2, -0.3])
    # the inertia's derivative by AD equals a central difference
    eps = 1e-6
    fd = (arm.mass_matrix(q.at[1].add(eps)) - arm.mass_matrix(q.at[1].add(-eps))) / (2 * eps)
    np.testing.assert_allclose(jax.jacfwd(arm.mass_matrix)(q)[:, :, 1], fd, atol=1e-8)
    # the jitted site Jacobian equals the eager one
    np.testing.assert_allclose(jax.jit(lambda x: arm.site_jacobian("tip", x))(q),
                               arm.site_jacobian("tip", q), atol=1e-14)


# ----- (c) the closed loop of paper-8.1 ----------------------------------------------------

def test_paper_8_1_closed_loop_same_with_mjcf_arm():
    sc = fc.scenarios.load("paper-8.1", rounds=1)
    sc_mj = mjcf_paper_scenario(sc)
    n = 4000  # 4 s: the free motion, the floor's transition and impact, the constrained phase
    ref = fc.simulate(sc, n_steps=n, progress=False)
    got = fc.simulate(sc_mj, n_steps=n, progress=False)
    assert ref.first_failure() is None and got.first_failure() is None
    assert np.any(ref.impulses[:, 0] > 0), "the run must reach the floor"
    np.testing.assert_allclose(got.q, ref.q, rtol=0, atol=1e-8)
    np.testing.assert_allclose(got.v, ref.v, rtol=0, atol=1e-8)
    np.testing.assert_allclose(got.gaps, ref.gaps, rtol=0, atol=1e-8)
    np.testing.assert_array_equal(got.records["phase"], ref.records["phase"])


# ----- (d) a 3-link arm from MJCF dropped on a floor --------------------------------------
def test_three_link_mjcf_arm_falls_on_a_floor():
    arm = from_mjcf(THREE_LINK_DROP)
    model = FlexibleJointModel(arm, stiffness=[300.0, 800.0, 500.0],
                               motor_inertia=[0.02, 0.05, 0.05])
    floor_z = -0.35
    system = ContactSystem(model, [arm.site_half_plane("tip", [0, 0, 1], floor_z)],
                           restitution=0.3)
    x0 = jnp.array([0.3, -0.2, 0.1])  # tip above the floor: z = 0.1 + ... > -0.35
    assert float(arm.site_position("tip", x0)[2]) > floor_z + 0.2
    h = 1e-3
    traj = fc.simulate(system, jnp.concatenate([x0, x0]), jnp.zeros(6),
                       stepper=fc.MoreauJean(h=h), t_final=1.5, progress=False)
    assert traj.first_failure() is None
    events = impact_events(traj)
    assert len(events) >= 2, "the arm must reach the floor (and bounce, e = 0.3)"
    speed = max(abs(ev["approach_velocity"]) for ev in events)
    assert speed > 2.0
    # The scheme is velocity-level (Moreau-Jean): an impact leaves a penetration of the
    # order of h |v_n^-| (here 0.2 h |v_n^-|), which no smaller tolerance can ask for.
    assert np.min(traj.gaps) >= -h * speed
    energy = traj.energy(system)["total"]
    first = events[0]["step"]
    # free flight: the total energy (gravity, joint springs, links, motors) is kept
    assert np.max(np.abs(energy[:first] - energy[0])) <= 1e-5 * energy[0]
    # it never rises above its initial value, and the impacts dissipate (e = 0.3)
    assert np.max(energy) <= energy[0] * (1 + 1e-6)
    assert energy[-1] < 0.2 * energy[0]


# ----- (e) what is refused -----------------------------------------------------------------
def _body(inner: str, extra: str = "") -> str:
    return (f"<mujoco><worldbody><body name='b'>{inner}<geom size='0.1'/>"
            f"<body name='c' pos='0.2 0 0'><joint name='h' axis='0 0 1'/><geom size='0.1'/>"
            f"<site name='s'/></body></body></worldbody>{extra}</mujoco>")


@pytest.mark.parametrize("xml, words", [
    (_body("<freejoint name='float'/>"), ["'float'", "free joint", "hinge and slide"]),
    (_body("<joint name='shoulder' type='ball'/>"), ["'shoulder'", "ball joint"]),
    (_body("<joint name='j' axis='0 1 0'/>",
           "<tendon><fixed name='couple'><joint joint='j' coef='1'/><joint joint='h' coef='-1'/>"
           "</fixed></tendon>"), ["'couple'", "tendons"]),
    (_body("<joint name='j' axis='0 1 0'/>",
           "<equality><joint name='lock' joint1='j' joint2='h'/></equality>"),
     ["'lock'", "equality"]),
    (_body("<joint name='j' axis='0 1 0'/>",
           "<actuator><position name='servo' joint='j' kp='10'/></actuator>"),
     ["'servo'", "bias", "plain motors"]),
    (_body("<joint name='j' axis='0 1 0'/>",
           "<actuator><general name='muscle' joint='j' dyntype='filter'/></actuator>"),
     ["'muscle'", "dynamics"]),
    ("<mujoco><worldbody><body name='b' gravcomp='1'><joint axis='0 1 0'/><geom size='0.1'/>"
     "</body></worldbody></mujoco>", ["'b'", "gravity compensation"]),
    ("<mujoco><option density='1.2'/><worldbody><body><joint axis='0 1 0'/>"
     "<geom size='0.1'/></body></worldbody></mujoco>", ["fluid"]),
    ("<mujoco><worldbody><body><geom size='0.1'/></body></worldbody></mujoco>",
     ["no hinge or slide joint"]),
    ("<mujoco><worldbody><body><joint type='bogus'/></body></worldbody></mujoco>",
     ["MuJoCo could not read"]),
    ("no/such/file.xml", ["no file"]),
])
def test_unsupported_elements_refused(xml, words):
    with pytest.raises(ConfigError) as err:
        from_mjcf(xml)
    for w in words:
        assert w in str(err.value), str(err.value)


def test_plain_motor_accepted_damping_warned_and_bad_site_refused():
    xml = _body("<joint name='j' axis='0 1 0' damping='0.5'/>",
                "<actuator><motor name='m' joint='j' gear='2'/></actuator>")
    with pytest.warns(UserWarning, match="damping"):
        arm = from_mjcf(xml)
    assert arm.ndof == 2
    with pytest.raises(ConfigError, match="site 'nope' is not in the model"):
        arm.site_position("nope", jnp.zeros(2))
    with pytest.raises(ConfigError, match=r"shape \(3,\)"):
        arm.site_half_plane("s", [0.0, 1.0], 0.0)
    with pytest.raises(ConfigError, match="no limited joint"):
        arm.joint_limit_constraints()
