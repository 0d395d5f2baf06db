"""Clearance rows of the IK: the robot's collision shapes against planes from coal distance queries.

Every collision geometry of the robot (any URDF: cylinders, capsules, spheres, boxes; meshes by
their bounding box) becomes one or more *sections*: a cylinder of radius r and half-length h about
an axis, swept by a sphere of radius ρ (a capsule is r = 0, a sphere r = h = 0, a box the cylinder
around its longest axis). Against a plane nᵀx = b the lowest point of a section is exact and
smooth in q but for one kink:

    min over the section of nᵀx = nᵀc ∓ h nᵀa - r |n × a| - ρ      (both end discs are rows)

where a flat end faces the plane squarely (n ∥ a); |n × a| is written sqrt(|n × a|² + ε²), which
stays above it by at most r ε. Each plane is the tangent plane of an obstacle at its nearest point
to the section, from one coal distance query per section and obstacle (the cropped structure, the
cables) at a configuration, with the collision world's own margin for that pair: the probe link
may come to the standoff from the jackets, the rest keeps the clearance. For a convex obstacle the
plane separates it from everything that satisfies the row, so the row is conservative there.

The planes are NLP parameters (a fixed number of slots per section), so the solver is still built
once. They are taken at the seed for the links the IK moves, and at the target for the sections
rigidly attached to the tip (their pose is the target's, up to the roll, which the seed gives);
after an answer that the exact coal check still finds colliding, the next slot gets the planes at
that answer. The exact check (`CollisionWorld.collides` / `check`) stays the verdict.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import casadi as ca
import coal
import numpy as np
import pinocchio as pin

from tendonplan.robot.shapes import bounding_cylinder
from tendonplan.robot.symbolic import SymbolicModel

if TYPE_CHECKING:
    from tendonplan.robot.model import Robot
    from tendonplan.scene.collision import CollisionWorld

FLAT_EPS = 0.02  # smoothing of |n × a|: a disc of radius r facing a plane is held r·ε too far
PLANE_PARAMS = 4  # n (3) and offset b per section and slot
OBSTACLES = 2  # planes per section and round: the structure and the cables
_INACTIVE = np.array([0.0, 0.0, 0.0, -1.0])  # 0ᵀx - (-1) = 1 > 0: the row always holds


@dataclass(frozen=True)
class Section:
    """A piece of one robot collision geometry: a cylinder (r, h) about an axis, swept by ρ."""

    geometry: int  # index in the robot's collision model (= in the collision world's geometry)
    joint: int
    centre: np.ndarray  # in the joint frame
    axis: np.ndarray  # unit, in the joint frame
    radius: float
    half_length: float
    sweep: float

    def shape(self) -> coal.ShapeBase:
        """The coal shape the distance queries use: the section itself."""
        if self.radius > 0.0:  # (no sweep: sections from cylinders and boxes have none)
            return coal.Cylinder(self.radius, max(2.0 * self.half_length, 1e-9))
        if self.half_length > 0.0:
            return coal.Capsule(self.sweep, 2.0 * self.half_length)
        return coal.Sphere(self.sweep)

    def ends(self) -> tuple[float, ...]:
        return (0.0,) if self.half_length == 0.0 else (-1.0, 1.0)


def robot_sections(robot: Robot, max_length_m: float) -> list[Section]:
    """Sections of every collision geometry that moves with q (those on the base cannot)."""
    out = []
    for i, g in enumerate(robot.collision_model.geometryObjects):
        if g.parentJoint == 0:
            continue
        cyl = bounding_cylinder(g.geometry)
        c, a, r, h, rho = cyl.centre, cyl.axis, cyl.radius, cyl.half_length, cyl.sweep
        R, p = g.placement.rotation, g.placement.translation
        centre, axis = p + R @ c, R @ a
        pieces = max(1, math.ceil(2.0 * h / max_length_m))
        hp = h / pieces
        for k in range(pieces):
            offset = -h + (2 * k + 1) * hp
            out.append(Section(i, int(g.parentJoint), centre + offset * axis, axis, r, hp, rho))
    return out


class ClearanceRows:
    """The clearance constraints of the IK for one robot: expressions, parameters, planes."""

    def __init__(self, robot: Robot, sym: SymbolicModel, max_length_m: float, slots: int) -> None:
        self.robot = robot
        self.sections = robot_sections(robot, max_length_m)
        self.slots = slots
        self.params = ca.SX.sym("planes", len(self.sections) * slots * PLANE_PARAMS)
        self._tip_joint = int(robot.model.frames[robot.tip_frame_id].parentJoint)
        self._tip_in_joint = robot.model.frames[robot.tip_frame_id].placement
        self._data = robot.model.createData()
        self.rows = self._rows(sym)
        self._shapes = [sec.shape() for sec in self.sections]
        # Sections on the tip's joint, centred on the probe axis and along it: the roll about
        # the axis, the one freedom the target leaves them, does not move them.
        tip = self._tip_in_joint
        self._round = {
            s for s, sec in enumerate(self.sections)
            if sec.joint == self._tip_joint
            and np.linalg.norm(np.cross(sec.axis, tip.rotation[:, 2])) < 1e-9
            and np.linalg.norm(np.cross(sec.centre - tip.translation, tip.rotation[:, 2])) < 1e-9
        }

    @property
    def size(self) -> int:
        return len(self.sections) * self.slots * PLANE_PARAMS

    def _rows(self, sym: SymbolicModel) -> ca.SX:
        """g ≥ 0 per section, slot and end: the section's lowest point above the plane (m)."""
        P = ca.reshape(self.params, PLANE_PARAMS, -1)  # column per (section, slot)
        rows = []
        for s, sec in enumerate(self.sections):
            R, p = sym.joint_pose(sec.joint)
            c = p + ca.mtimes(R, ca.DM(sec.centre))
            a = ca.mtimes(R, ca.DM(sec.axis))
            for k in range(self.slots):
                col = P[:, s * self.slots + k]
                n, b = col[:3], col[3]
                side = sec.radius * ca.sqrt(ca.sumsqr(ca.cross(n, a)) + FLAT_EPS**2) if sec.radius else 0
                rows += [ca.dot(n, c + e * sec.half_length * a) - side - b for e in sec.ends()]
        return ca.vertcat(*rows) if rows else ca.SX(0, 1)

    def inactive(self) -> np.ndarray:
        """Plane slots (sections, slots, 4), every one empty; `.ravel()` gives the parameters."""
        return np.tile(_INACTIVE, (len(self.sections), self.slots, 1))

    def section_poses(self, q: np.ndarray) -> list[pin.SE3]:
        """Base-frame pose of each section's joint at q."""
        pin.forwardKinematics(self.robot.model, self._data, self.robot.E @ q)
        return [self._data.oMi[sec.joint] for sec in self.sections]

    def tip_joint_at(self, mounted: Robot, target: np.ndarray, approach: np.ndarray,
                     q_roll: np.ndarray) -> pin.SE3:
        """Base-frame pose of the tip's joint with the tip on the target (world), the roll of
        `q_roll`; `mounted` is the robot at the carrier pose the target is seen from (the rows
        themselves are in the base frame and know no mount)."""
        R_seed = mounted.tip_pose(q_roll).rotation  # world
        # The smallest rotation taking the seed's probe axis onto the approach keeps its roll.
        turn = pin.Quaternion.FromTwoVectors(R_seed[:, 2], np.asarray(approach, float)).matrix()
        world_T_tip = pin.SE3(turn @ R_seed, np.asarray(target, float))
        return mounted.mount.actInv(world_T_tip) * self._tip_in_joint.inverse()

    def planes(self, world: CollisionWorld, q: np.ndarray, buffer_m: float,
               tip_joint: pin.SE3 | None = None) -> tuple[np.ndarray, float]:
        """Planes (sections, OBSTACLES, 4) from coal at q, the tip's sections at `tip_joint`, and
        the worst distance less margin of a section that turns about the probe axis only: when
        that is negative at the target, no q can give the clearance."""
        poses = self.section_poses(q)
        obstacles = _obstacles(world)
        out = np.tile(_INACTIVE, (len(self.sections), OBSTACLES, 1))
        blocked = math.inf
        req = coal.DistanceRequest()
        for s, sec in enumerate(self.sections):
            pose = tip_joint if tip_joint is not None and sec.joint == self._tip_joint else poses[s]
            tf = coal.Transform3s(pose.rotation @ _align_z(sec.axis), pose.act(sec.centre))
            for k, (geometry, placement, margins) in enumerate(obstacles):
                margin = margins.get(sec.geometry)
                if margin is None:
                    continue
                res = coal.DistanceResult()
                dist = coal.distance(self._shapes[s], tf, geometry, placement, req, res)
                if s in self._round:
                    blocked = min(blocked, dist - margin)
                foot, normal = _obstacle_witness(res, geometry, pose.act(sec.centre),
                                                 pose.rotation @ sec.axis, sec.half_length)
                if not np.all(np.isfinite(normal)) or np.linalg.norm(normal) < 0.5:
                    continue
                normal /= np.linalg.norm(normal)
                out[s, k, :3] = normal
                out[s, k, 3] = normal @ foot + sec.sweep + margin + buffer_m
        return out, blocked


def _obstacle_witness(res: coal.DistanceResult, obstacle: coal.CollisionGeometry, centre: np.ndarray,
                      axis: np.ndarray, half_length: float) -> tuple[np.ndarray, np.ndarray]:
    """The obstacle's nearest point and the unit normal from it towards the section.

    coal gives the witness points in the order of its arguments (section, obstacle) and the
    normal from the first to the second, except against an OcTree: there the first point is
    always on the octree and the normal points the other way (fcl issue #504, still so in coal
    3). Taken as they come, every plane of a scan scene's structure lay on the wrong side, and
    the IK failed from seeds the exact check accepts: 3 of 26 of a mesh scene's answers solved
    on its own scan. Apart, the section's witness is the one nearer the section's axis segment
    (on its surface it lies within r + ρ of it, the obstacle's a distance d beyond that
    surface), whatever coal's order; in contact or overlap (d ≤ 0) nothing tells them apart
    by position, and the octree's known order decides.
    """
    p1, p2 = (np.asarray(p, float) for p in (res.getNearestPoint1(), res.getNearestPoint2()))
    normal = -np.asarray(res.normal, float)
    if res.min_distance > 0.0:
        swapped = _to_segment(p2, centre, axis, half_length) < _to_segment(p1, centre, axis, half_length)
    else:
        swapped = isinstance(obstacle, coal.OcTree)
    return (p1, -normal) if swapped else (p2, normal)


def _to_segment(p: np.ndarray, centre: np.ndarray, axis: np.ndarray, half_length: float) -> float:
    t = float(np.clip((p - centre) @ axis, -half_length, half_length))
    return float(np.linalg.norm(p - centre - t * axis))


def _align_z(axis: np.ndarray) -> np.ndarray:
    """A rotation taking +Z onto `axis` (coal's cylinders and capsules lie along their Z)."""
    return pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), axis).matrix()


_Obstacle = tuple[coal.CollisionGeometry, coal.Transform3s, dict[int, float]]


def _obstacles(world: CollisionWorld) -> list[_Obstacle]:
    """The world's structure and cables at its carrier pose, each with the margin per robot
    geometry of its active pairs (none where that part of the scene is out of reach)."""
    out = []
    for obj in (world.structure_id, world.cables_id):
        margins = {
            i: margin
            for k, ((i, j), margin) in enumerate(zip(world.pairs, world.margins, strict=True))
            if j == obj and world.geom_data.activeCollisionPairs[k]
        }
        g = world.geom.geometryObjects[obj]
        out.append((g.geometry, coal.Transform3s(g.placement.rotation, g.placement.translation),
                    margins))
    return out
