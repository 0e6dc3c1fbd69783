"""paper-8.1 with its arm read from MJCF: shared by the tests that compare the two."""

import dataclasses

import equinox as eqx

from flexcontact.model import ContactSystem, FlexibleJointModel, from_mjcf, paper_arm_mjcf


def mjcf_paper_scenario(sc):
    """paper-8.1 with the MJCF arm in place of paper_arm(): the same flexible joints, the
    floor and wall as half-planes on the tip site, the same task and gains."""
    arm = from_mjcf(paper_arm_mjcf(sc.params["g"]))
    fm = sc.system.model
    wall_x = sc.params["wall_x"]
    system = ContactSystem(
        FlexibleJointModel(arm, fm.stiffness, fm.motor_inertia),
        [arm.site_half_plane("tip", [0.0, 1.0, 0.0], 0.0, name="floor y >= 0"),
         arm.site_half_plane("tip", [-1.0, 0.0, 0.0], -wall_x, name=f"wall x <= {wall_x:g}")],
        restitution=sc.system.restitution)
    # The controller with the arm and the constraints swapped (its task, gains, tables and
    # coordinate units stay those the scenario built: the task's TipPath maps the tip's
    # circle to the task coordinates with the constraints' rows, the same here).
    c = sc.controller
    coords = eqx.tree_at(lambda k: (k.rigid, k.constraints), c.coords,
                         (arm, tuple(system.constraints)))
    ctrl = eqx.tree_at(lambda k: (k.system, k.coords), c, (system, coords))
    return dataclasses.replace(sc, system=system, controller=ctrl)
