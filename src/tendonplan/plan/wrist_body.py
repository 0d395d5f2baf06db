"""The collision shapes fixed to a robot's tip frame, which the wrist-clearance test places.

Everything rigidly fixed to the tip frame (for the paper arm: the probe rod, the wrist's moving
platform and its shaft, all on the joint that carries the tip) is placed by the tip pose alone,
so the test (plan/wrist_clearance.py) needs nothing else of the robot. Only cylinders, capsules
and spheres are read (the test's distances are exact for them, plan/wrist_distances.py); each
keeps the reaches that bound how far a turn of the tip moves it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin

from tendonplan.robot.model import Robot
from tendonplan.robot.selfcollision import geometry_link, tip_link
from tendonplan.robot.shapes import bounding_cylinder

_EXACT = (coal.Cylinder, coal.Capsule, coal.Sphere)


@dataclass(frozen=True)
class TipShape:
    """One collision shape fixed to the tip frame, in the tip frame (m)."""

    name: str  # the geometry object's name
    link: str
    probe: bool  # the probe link: only it may come to the standoff of a cable
    centre: np.ndarray  # (3,)
    axis: np.ndarray  # (3,) unit
    radius_m: float
    half_length_m: float
    sweep_m: float  # a capsule's or sphere's radius about its core segment
    reach_m: float  # ρ: its farthest point from the tip origin
    axis_reach_m: float  # its farthest point from the tip's +Z axis (bounds what a roll moves)
    circumradius_m: float  # its farthest point from its own centre
    geometry: coal.CollisionGeometry
    tip_T_shape: pin.SE3

    def describe(self) -> str:
        if isinstance(self.geometry, coal.Cylinder):
            size = f"cylinder r {self.radius_m * 1e3:.3g} mm × {2e3 * self.half_length_m:.3g} mm"
        elif isinstance(self.geometry, coal.Capsule):
            size = f"capsule r {self.sweep_m * 1e3:.3g} mm × {2e3 * self.half_length_m:.3g} mm"
        else:
            size = f"sphere r {self.sweep_m * 1e3:.3g} mm"
        tilt = math.degrees(math.acos(float(np.clip(abs(self.axis[2]), 0.0, 1.0))))
        return (f"{self.name} ({self.link}: {size}, centre {-self.centre[2] * 1e3:.3g} mm behind the "
                f"tip, axis {tilt:.3g}° off the tip axis)")


@dataclass(frozen=True)
class TipBody:
    """The collision shapes fixed to a robot's tip frame, read from its model."""

    shapes: tuple[TipShape, ...]
    symmetric: bool  # every shape is round about the tip's +Z: the roll changes nothing

    @classmethod
    def of_robot(cls, robot: Robot) -> TipBody:
        """The cylinders, capsules and spheres on the joint that carries the tip frame, placed by
        the model's fixed placements (for the paper arm: the `probe_mount` joint, bend included)."""
        model = robot.model
        tip = model.frames[robot.tip_frame_id]
        links = {geometry_link(model, g) for g in robot.collision_model.geometryObjects}
        probe_link = tip_link(model, links, robot.tip_frame_id)  # as the collision world names it
        shapes = []
        for g in robot.collision_model.geometryObjects:
            if g.parentJoint != tip.parentJoint or not isinstance(g.geometry, _EXACT):
                continue
            tip_T_shape = tip.placement.inverse() * g.placement
            cyl = bounding_cylinder(g.geometry)  # exact for these three kinds
            centre = tip_T_shape.act(np.asarray(cyl.centre, dtype=float))
            axis = tip_T_shape.rotation @ np.asarray(cyl.axis, dtype=float)
            link = geometry_link(model, g)
            # off the tip axis: the centre's offset, plus half the length along the axis's own
            # offset, plus the radius (every direction across the axis has a horizontal one)
            across = (math.hypot(centre[0], centre[1]) + cyl.half_length * math.hypot(axis[0], axis[1])
                      + cyl.radius + cyl.sweep)
            shapes.append(TipShape(g.name, link, link == probe_link, centre, axis, float(cyl.radius),
                                   float(cyl.half_length), float(cyl.sweep),
                                   _farthest(centre, axis, cyl.radius, cyl.half_length) + cyl.sweep,
                                   across, math.hypot(cyl.radius, cyl.half_length) + cyl.sweep,
                                   g.geometry, tip_T_shape))
        symmetric = all(_round_about_z(s) for s in shapes)
        return cls(tuple(shapes), symmetric)

    def describe(self) -> str:
        if not self.shapes:
            return "no cylinder, capsule or sphere fixed to the tip frame: nothing to test"
        roll = "round about the tip axis" if self.symmetric else "rolls searched"
        return "; ".join(s.describe() for s in self.shapes) + f"; {roll}"


def _farthest(centre: np.ndarray, axis: np.ndarray, radius: float, half: float) -> float:
    """The largest |x| over a solid cylinder: on a rim, at one end, on the side away from 0."""
    along = float(centre @ axis)
    across = float(np.linalg.norm(centre - along * axis))
    return max(math.hypot(along + s * half, across + radius) for s in (-1.0, 1.0))


def _round_about_z(s: TipShape) -> bool:
    on_axis = math.hypot(s.centre[0], s.centre[1]) < 1e-12
    along = s.axis[0] ** 2 + s.axis[1] ** 2 < 1e-24 or (s.radius_m == 0.0 and s.half_length_m == 0.0)
    return on_axis and along
