"""A robot arm from MJCF: MuJoCo reads the file, flexcontact simulates it with flexible
joints and a floor under its tip.

The arm (a yaw joint, then shoulder and elbow pitch joints, gravity along -z) is given
as MJCF text below; ``from_mjcf`` turns it into a rigid model whose M(q) and gravity are
evaluated in JAX from the kinematic tree MuJoCo compiled. The script checks them against
MuJoCo's own ``mj_fullM`` and ``qfrc_bias``, puts the floor z >= -0.35 under the site
"tip", lets the arm fall (motors free, joint springs relaxed at the start) and prints
the impacts and the energy.

    pip install 'flexcontact[mujoco]'
    python examples/arm_from_mjcf.py
"""

from pathlib import Path

import jax.numpy as jnp
import mujoco
import numpy as np

import flexcontact as fc
from flexcontact.analysis import impact_events
from flexcontact.model import ContactSystem, FlexibleJointModel, from_mjcf

#: The arm, in MJCF (a file beside this script; tests/test_mjcf.py drops the same arm).
ARM = Path(__file__).with_name("three_link_arm.xml")

arm = from_mjcf(ARM)  # a path, an XML string or a mujoco.MjModel
print(f"joints {arm.joint_names}, sites {arm.site_names}")

# M(q) and the gravity torques against MuJoCo at the initial configuration
x0 = jnp.array([0.3, -0.2, 0.1])                     # yaw, shoulder, elbow, rad
mj = mujoco.MjModel.from_xml_path(str(ARM))
data = mujoco.MjData(mj)
data.qpos[:] = np.asarray(x0)
mujoco.mj_forward(mj, data)
m_ref = np.zeros((mj.nv, mj.nv))
try:
    mujoco.mj_fullM(mj, data, m_ref)                 # MuJoCo >= 4
except TypeError:
    mujoco.mj_fullM(mj, m_ref, data.qM)              # MuJoCo 3
err_m = np.max(np.abs(np.asarray(arm.mass_matrix(x0)) - m_ref))
err_g = np.max(np.abs(np.asarray(arm.gravity_force(x0)) - data.qfrc_bias))
print(f"against MuJoCo: |M - mj_fullM| = {err_m:.1e}, |G - qfrc_bias| = {err_g:.1e}")

# flexible joints, a floor under the tip, a drop
model = FlexibleJointModel(arm, stiffness=[300.0, 800.0, 500.0],
                           motor_inertia=[0.02, 0.05, 0.05])
floor = arm.site_half_plane("tip", normal=[0.0, 0.0, 1.0], offset=-0.35, name="floor z >= -0.35")
system = ContactSystem(model, [floor], restitution=0.3)
print(f"tip at the start: {np.asarray(arm.site_position('tip', x0)).round(4)} m")
traj = fc.simulate(system, jnp.concatenate([x0, x0]), jnp.zeros(6), t_final=1.5)
print("status:", traj.failure_message() or "ok")

events = impact_events(traj)
print(f"{len(events)} impact(s); the first ones:")
for ev in events[:4]:
    print(f"  t = {ev.t:.4f} s, approach velocity {ev.approach_velocity:+.4f} m/s")
energy = traj.energy(system)["total"]
print(f"total energy {energy[0]:.4f} J at the start, {energy[-1]:.4f} J at the end; "
      f"lowest gap {np.min(traj.gaps):+.2e} m")
assert err_m < 1e-10 and err_g < 1e-10
assert traj.first_failure() is None and events and energy[-1] < energy[0]
