"""Lagrangian models, flexible joints, unilateral constraints and planar arms."""

from ._arm import (
    PAPER_ARM,
    PlanarArm,
    PointMass,
    paper_arm,
    paper_arm_mjcf,
    paper_flexible_arm,
)
from ._constraints import (
    Constraint,
    ContactSystem,
    FunctionConstraint,
    HalfPlane,
    floor,
    wall,
)
from ._flexible import FlexibleJointModel
from ._lagrangian import LagrangianModel, MechanicalModel, RigidModel
from ._mjcf import MjcfModel, from_mjcf, from_urdf

__all__ = [
    "PAPER_ARM",
    "Constraint",
    "ContactSystem",
    "FlexibleJointModel",
    "FunctionConstraint",
    "HalfPlane",
    "LagrangianModel",
    "MechanicalModel",
    "MjcfModel",
    "PlanarArm",
    "PointMass",
    "RigidModel",
    "floor",
    "from_mjcf",
    "from_urdf",
    "paper_arm",
    "paper_arm_mjcf",
    "paper_flexible_arm",
    "wall",
]
