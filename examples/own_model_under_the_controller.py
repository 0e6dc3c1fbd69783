"""The report's switching controller on a model written here: a cart carrying a pendulum
(2 DOF, flexible drives on both), the cart pressing on a wall with a desired force.

The model is only M(q) and the potential energy; the task is a desired motion of the
cart's position (the constraint x <= 0.3 is the first task coordinate, the pendulum
angle the second) that runs into the wall and back. The script checks the constrained
phase (contact on >= 99 % of its steps, the force within 5 % rms of lambda_d of (27):
nu_p = 2 N plus the terms of the swinging pendulum) and prints Proposition 2's verdicts.

    python examples/own_model_under_the_controller.py
"""

import jax.numpy as jnp
import numpy as np

import flexcontact as fc
from flexcontact.analysis import closed_loop_summary
from flexcontact.control import Gains, Harmonic, Leave, Reach, SwitchingController, Task
from flexcontact.model import (
    ContactSystem,
    FlexibleJointModel,
    FunctionConstraint,
    LagrangianModel,
)

M_CART, M_BOB, L, G = 2.0, 0.5, 0.4, 9.81


def mass(q, p):
    """Cart at x = q[0], pendulum angle q[1] from the downward vertical."""
    c = jnp.cos(q[1])
    return jnp.array([[M_CART + M_BOB, M_BOB * L * c],
                      [M_BOB * L * c, M_BOB * L**2 + 0.01]])


def potential(q, p):
    return -M_BOB * G * L * jnp.cos(q[1])


rigid = LagrangianModel(mass, potential, n=2)
model = FlexibleJointModel(rigid, stiffness=[400.0, 50.0], motor_inertia=[0.05, 0.01])
# The wall: 0.3 - x >= 0 (a FunctionConstraint of the links X = (x, angle)).
wall = FunctionConstraint(lambda x, p: jnp.reshape(0.3 - x[0], (1,)), 1, name="wall")
system = ContactSystem(model, [wall], restitution=0.0)

# Task coordinates q = (0.3 - x, angle): the complementary coordinate is the angle.
period = 6.0
q_nc = Harmonic([0.2, 0.0], [0.3, 0.0], [0.0, 0.0], period=period)  # 0.5 m away to -0.1
task = Task(q_nc, [Reach([0]), Leave([0], when="reentry", duration=0.5)], period=period,
            names=["wall"])
gains = Gains(gamma1=10.0, gamma2=1.0, kf=0.5, nu=10.0, nu1=0.05, contact_force=2.0,
              cubic_time=0.4, persist_steps=50)
ctrl = SwitchingController(system, task, gains, constraints=[0],
                           complement=lambda x: x[1:], coordinate_names=["0.3 - x", "angle"])
x0 = ctrl.coords.to_links(q_nc(0.0), jnp.zeros(2))
ctrl.check_path(x0, period)
q0 = jnp.concatenate([x0, x0])
traj = fc.simulate(system, q0, jnp.zeros(4), controller=ctrl, t_final=period,
                   stepper=fc.integrate.MoreauJean(h=1e-3))
assert traj.first_failure() is None, traj.failure_message()

summary = closed_loop_summary(traj, period=period)
print("phases:", " -> ".join(ctrl.phase_labels()))
(phase,) = summary["constrained_phases"]
print(f"constrained on the wall {phase['start']:.3f}-{phase['end']:.3f} s: contact on "
      f"{100 * phase['contact_fraction']:.1f} % of the steps, force "
      f"{phase['force_mean'][0]:.3f} N (desired {phase['force_desired_mean'][0]:.3f} N), "
      f"rms relative error {phase['force_rms_relative_error']:.2%}")
assert phase["contact_fraction"] >= 0.99
assert phase["force_rms_relative_error"] <= 0.05
ws = summary["weak_stability"]
print("Proposition 2:", {k: ws[k]["holds"] for k in "abcd"})
gap = np.asarray(traj.gaps)[:, 0]
print(f"deepest penetration {max(0.0, -gap.min()):.2e} m")
print("status: ok")
