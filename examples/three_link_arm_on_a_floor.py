"""A three-link arm with flexible joints falls onto a floor under its own weight.

No input: the motors are free, the joint springs carry the links. The script prints
the impacts (time, the tip's approach speed) and the energy along the run, which the
impacts and nothing else dissipate (e = 0.3); in free flight the total energy stays
constant up to the scheme's error.

    python examples/three_link_arm_on_a_floor.py
"""

import jax.numpy as jnp
import numpy as np

import flexcontact as fc
from flexcontact.analysis import impact_events
from flexcontact.model import ContactSystem, FlexibleJointModel, PlanarArm, floor

arm = PlanarArm([0.4, 0.35, 0.3], [1.0, 0.8, 0.5])
model = FlexibleJointModel(arm, stiffness=[800.0, 600.0, 400.0],
                           motor_inertia=[0.05, 0.05, 0.05])
system = ContactSystem(model, [floor(arm, height=-0.6)], restitution=0.3)
x0 = jnp.array([-0.2, -0.3, -0.2])                   # links, rad (relative angles)
q0 = jnp.concatenate([x0, x0])                       # motors at the links: springs relaxed
traj = fc.simulate(system, q0, jnp.zeros(6), t_final=1.5)
print("status:", traj.failure_message() or "ok")

events = impact_events(traj)
print(f"{len(events)} impact(s); the first ones:")
for ev in events[:5]:
    print(f"  t = {ev.t:.4f} s, approach velocity {ev.approach_velocity:+.4f} m/s")
energy = traj.energy(system)["total"]
first = int(np.argmax(np.any(traj.impulses > 0, axis=1))) if events else len(traj.t)
drift = np.max(np.abs(energy[:first] - energy[0])) / abs(energy[0])
print(f"total energy: {energy[0]:.4f} J at the start, {energy[-1]:.4f} J at the end; "
      f"relative drift before the first impact {drift:.2e}")
assert traj.first_failure() is None and events and drift < 1e-3
