"""The robot: Pinocchio model in actuated coordinates, cables, statics, the paper arm."""

from __future__ import annotations

from functools import lru_cache

from tendonplan.config import from_mapping
from tendonplan.robot.arm import PaperArmParams, export_paper_arm, paper_arm_routing, paper_arm_urdf
from tendonplan.robot.cables import CableSet
from tendonplan.robot.model import KinematicState, LimitViolation, Robot
from tendonplan.robot.paper_ik import PaperSeeds
from tendonplan.robot.routing import Routing, TensionLimits, load_routing


def paper_arm_robot(params: PaperArmParams | None = None) -> Robot:
    """The paper arm as a Robot (built from its generated URDF and routing)."""
    return _paper_arm(params or PaperArmParams())


@lru_cache(maxsize=8)
def _paper_arm(params: PaperArmParams) -> Robot:
    routing = from_mapping(Routing, paper_arm_routing(params), "paper arm routing")
    robot = Robot.from_urdf_string(paper_arm_urdf(params), routing)
    # The closed form covers the probe bend and the elbow offset exactly (paper_ik's docstring).
    robot.analytic_seeds = PaperSeeds(params)
    return robot


__all__ = [
    "CableSet",
    "KinematicState",
    "LimitViolation",
    "PaperArmParams",
    "Robot",
    "Routing",
    "TensionLimits",
    "export_paper_arm",
    "load_routing",
    "paper_arm_robot",
]
