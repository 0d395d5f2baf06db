"""The cylinder that bounds a collision shape: the one primitive the broad phases reason with."""

from __future__ import annotations

import math
from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin

from tendonplan.robot.joints import joint_kind


@dataclass(frozen=True)
class BoundingCylinder:
    """A cylinder (radius r, half-length h) about an axis through a centre, swept by a sphere ρ.

    Exact for cylinders (ρ = 0), capsules (r = 0) and spheres (r = h = 0); a box gets the cylinder
    about its longest axis, any other shape (meshes, hulls) that of its local bounding box.
    Coordinates are in the shape's own frame. Its capsule hull is the segment centre ± h·axis with
    radius r + ρ.
    """

    centre: np.ndarray
    axis: np.ndarray
    radius: float
    half_length: float
    sweep: float

    def segment(self) -> tuple[np.ndarray, np.ndarray]:
        return self.centre - self.half_length * self.axis, self.centre + self.half_length * self.axis


def bounding_cylinder(shape: coal.CollisionGeometry) -> BoundingCylinder:
    """The bounding cylinder of a coal shape (class docstring)."""
    z = np.array([0.0, 0.0, 1.0])
    if isinstance(shape, coal.Cylinder):
        return BoundingCylinder(np.zeros(3), z, shape.radius, shape.halfLength, 0.0)
    if isinstance(shape, coal.Capsule):
        return BoundingCylinder(np.zeros(3), z, 0.0, shape.halfLength, shape.radius)
    if isinstance(shape, coal.Sphere):
        return BoundingCylinder(np.zeros(3), z, 0.0, 0.0, shape.radius)
    if isinstance(shape, coal.Box):
        lo, hi = -np.asarray(shape.halfSide, float), np.asarray(shape.halfSide, float)
    else:
        shape.computeLocalAABB()
        lo, hi = np.asarray(shape.aabb_local.min_), np.asarray(shape.aabb_local.max_)
    half = (hi - lo) / 2.0
    k = int(np.argmax(half))
    return BoundingCylinder((lo + hi) / 2.0, np.eye(3)[k], float(np.hypot(*np.delete(half, k))),
                            float(half[k]), 0.0)


def link_extents(model: pin.Model, geom: pin.GeometryModel) -> np.ndarray:
    """Per joint: the farthest any of its geometry (bounding cylinders) or frame origins lies
    from the joint's origin (m)."""
    extent = np.zeros(model.njoints)
    for g in geom.geometryObjects:
        cyl = bounding_cylinder(g.geometry)
        reach = (np.linalg.norm(g.placement.translation + g.placement.rotation @ cyl.centre)
                 + float(np.hypot(cyl.radius, cyl.half_length)) + cyl.sweep)
        extent[g.parentJoint] = max(extent[g.parentJoint], reach)
    for f in model.frames:  # the tip and other frames are points too
        extent[f.parentJoint] = max(extent[f.parentJoint], float(np.linalg.norm(f.placement.translation)))
    return extent


def chain_distance_bound(model: pin.Model, j: int, k: int) -> float:
    """An upper bound on |o_k − o_j| over all q, for joint k at or beyond joint j (0: the base):
    the link offsets between them, plus the strokes of the prismatic joints in between."""
    total, i = 0.0, k
    while i != j:
        total += float(np.linalg.norm(model.jointPlacements[i].translation))
        if joint_kind(model.joints[i])[0] == "prismatic":
            q = model.joints[i].idx_q
            total += float(max(abs(model.lowerPositionLimit[q]), abs(model.upperPositionLimit[q])))
        i = model.parents[i]
    return total


def reach_bound(model: pin.Model, geom: pin.GeometryModel) -> float:
    """An upper bound on the distance from the base origin to any point of the robot, any q."""
    extent = link_extents(model, geom)
    return max(chain_distance_bound(model, 0, k) + extent[k] for k in range(model.njoints))


def points_in(shape: coal.CollisionGeometry, spacing_m: float) -> np.ndarray:
    """Points (M, 3) of a coal shape, in its frame, no farther apart than about `spacing_m` over
    its surface: circles of a cylinder, a capsule's or a sphere's surface at axial steps, a box's
    faces on a grid, a mesh's vertices. A point of the shape is within ~spacing_m of one of
    them, so a point's distance to an obstacle bounds the shape's from above. Other shapes
    (convex hulls without vertices, octrees) give none."""
    if isinstance(shape, coal.Cylinder | coal.Capsule):
        r, h = shape.radius, shape.halfLength
        z = np.linspace(-h, h, max(2, math.ceil(2.0 * h / spacing_m) + 1))
        rims = _circles(r, z, spacing_m)
        if isinstance(shape, coal.Cylinder):  # the caps' discs too
            discs = [_circles(rho, np.array([-h, h]), spacing_m)
                     for rho in np.arange(spacing_m, r, spacing_m)]
            return np.vstack([rims, np.c_[np.zeros((len(z), 2)), z], *discs])
        ball, end = _sphere_points(r, spacing_m), np.array([0.0, 0.0, h])
        return np.vstack([rims, ball + end, ball - end])  # the balls' inner halves lie inside
    if isinstance(shape, coal.Sphere):
        return _sphere_points(shape.radius, spacing_m)
    if isinstance(shape, coal.Box):
        half = np.asarray(shape.halfSide, float)
        axes = [np.linspace(-a, a, max(2, math.ceil(2.0 * a / spacing_m) + 1)) for a in half]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        return grid[np.isclose(np.abs(grid), half).any(axis=1)]  # on a face
    if isinstance(shape, coal.BVHModelBase):
        return np.asarray(shape.vertices(), float).reshape(-1, 3)
    return np.zeros((0, 3))


def _circles(r: float, z: np.ndarray, spacing_m: float) -> np.ndarray:
    """Points on the circles of radius r about the z axis at heights z, about spacing_m apart."""
    k = max(4, math.ceil(2.0 * math.pi * r / spacing_m))
    a = 2.0 * math.pi * np.arange(k) / k
    ring = np.c_[r * np.cos(a), r * np.sin(a)]
    return np.hstack([np.tile(ring, (len(z), 1)), np.repeat(z, k)[:, None]])


def _sphere_points(r: float, spacing_m: float) -> np.ndarray:
    """Points on a sphere of radius r about the origin, about spacing_m apart (circles of
    latitude, and the poles)."""
    n = max(2, math.ceil(math.pi * r / spacing_m))
    polar = np.pi * np.arange(1, n) / n
    rings = [_circles(r * math.sin(t), np.array([r * math.cos(t)]), spacing_m) for t in polar]
    return np.vstack([*rings, [[0.0, 0.0, r], [0.0, 0.0, -r]]])
