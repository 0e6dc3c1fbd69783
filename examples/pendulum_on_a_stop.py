"""A rigid pendulum released from the horizontal falls onto a stop at 45 degrees below it.

The angular speed at the stop follows from energy conservation, omega^2 = 3 g sin(45 deg) / l
for a uniform rod about its pivot, and the impact law gives omega+ = -e omega-. The
script compares both with the simulation and prints the energy lost at the impact,
(1 - e^2) times the kinetic energy before it.

    python examples/pendulum_on_a_stop.py
"""

import math

import jax.numpy as jnp
import numpy as np

import flexcontact as fc
from flexcontact.model import ContactSystem, FunctionConstraint, PlanarArm

length, mass, g, e = 1.0, 2.0, 9.81, 0.5
rod = PlanarArm([length], [mass], com=[length / 2], inertias=[mass * length**2 / 12], gravity=g)
stop = FunctionConstraint(lambda q, p: q[:1] + math.pi / 4, 1, name="angle >= -45 deg")
system = ContactSystem(rod, [stop], restitution=e)
traj = fc.simulate(system, jnp.zeros(1), jnp.zeros(1), t_final=1.0,
                   stepper=fc.integrate.MoreauJean(h=1e-4))
print("status:", traj.failure_message() or "ok")

k = int(np.argmax(traj.impulses[:, 0] > 0))            # the first impact step
omega_before, omega_after = traj.v[k - 1, 0], traj.v[k, 0]
expected = -math.sqrt(3 * g * math.sin(math.pi / 4) / length)
energy = traj.energy(system)
print(f"impact at t = {traj.t[k]:.4f} s")
print(f"omega before the stop: {omega_before:.4f} rad/s (energy conservation: {expected:.4f})")
print(f"omega after the stop:  {omega_after:.4f} rad/s (-e omega-: {-e * omega_before:.4f})")
lost = energy["total"][k - 1] - energy["total"][k]
print(f"energy lost at the impact: {lost:.4f} J "
      f"((1 - e^2) KE-: {(1 - e**2) * energy['kinetic'][k - 1]:.4f} J)")
assert abs(omega_before / expected - 1) < 5e-3
assert abs(omega_after + e * omega_before) < 1e-6 * abs(omega_before)
