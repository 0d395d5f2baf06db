"""Spheres whose union holds every robot geometry: the collision screens' robot
(plan/fast_collision.py, plan/fast_collision_scene.py).

Every robot geometry is replaced by spheres whose union contains it, built from its
`robot.shapes.bounding_cylinder` (radius r, half-length h about an axis, swept by ρ). Across the
axis, the disc of radius r is covered by its centre alone (planar radius t = r), or, when r
exceeds `cell_m`, by the centres c_j of the k × k squares of side 2r/k tiling [−r, r]² that meet
the disc (t = √2 r/k, half a square's diagonal; k ≤ 3). Along it, n = ⌈h / (t + ρ)⌉ slabs of
half-thickness s = h/n are centred at u_i = −h + (2i + 1) s, so every u ∈ [−h, h] lies within s of
some u_i. A point of the cylinder is then within √(s² + t²) of a centre (u_i, c_j), and a point
of the swept shape within R = √(s² + t²) + ρ: the balls of radius R about those centres cover it.
Centres are fixed to the geometry's joint and placed by `BatchKinematics` for a whole batch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from tendonplan.robot.shapes import BoundingCylinder, bounding_cylinder

CELL_M = 0.03  # planar cover radius aimed at; thin links (radius below it) use their axis
MAX_SQUARES = 3  # across a fat link's bounding cylinder, itself loose: finer buys little


@dataclass(frozen=True)
class SphereModel:
    """Spheres covering every robot geometry (module docstring), fixed to the geometry's joint."""

    geometry: np.ndarray  # (S,) robot geometry index
    joint: np.ndarray  # (S,) joint index
    centre: np.ndarray  # (S, 3) in the joint frame
    radius: np.ndarray  # (S,)


def cover_cylinder(cyl: BoundingCylinder, cell_m: float) -> tuple[np.ndarray, float]:
    """Centres (M, 3) in the shape frame and the common radius of spheres covering `cyl`: a
    k × k square cover across (k ≤ MAX_SQUARES; k = 1 is the axis alone) and axial slabs no
    thicker than t + ρ, so that R ≤ √2 (t + ρ)."""
    r = cyl.radius
    k = 1 if r <= cell_m else min(math.ceil(math.sqrt(2.0) * r / cell_m), MAX_SQUARES)
    t = r if k == 1 else math.sqrt(2.0) * r / k
    if k == 1:
        planar = np.zeros((1, 2))
    else:
        c = -r + (np.arange(k) + 0.5) * (2.0 * r / k)
        planar = np.stack(np.meshgrid(c, c, indexing="ij"), -1).reshape(-1, 2)
        # Keep the squares that meet the disc: their nearest point to the axis is within r.
        nearest = np.maximum(np.abs(planar) - r / k, 0.0)
        planar = planar[np.hypot(nearest[:, 0], nearest[:, 1]) <= r]
    across = t + cyl.sweep  # a capsule (r = 0) is as thick as its sweep
    n = max(1, math.ceil(cyl.half_length / (across if across > 0.0 else cell_m)))
    s = cyl.half_length / n
    u = -cyl.half_length + (2.0 * np.arange(n) + 1.0) * s
    e1, e2 = _normal_pair(cyl.axis)
    centres = (cyl.centre + u[:, None, None] * cyl.axis + planar[None, :, :1] * e1
               + planar[None, :, 1:] * e2).reshape(-1, 3)
    return centres, math.hypot(s, t) + cyl.sweep


def _normal_pair(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors completing `axis` to an orthonormal frame."""
    e1 = np.cross(axis, np.eye(3)[int(np.argmin(np.abs(axis)))])
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(axis, e1)


def sphere_model(collision_model: pin.GeometryModel, cell_m: float = CELL_M) -> SphereModel:
    """Cover each geometry's bounding cylinder with spheres, placed in its joint's frame."""
    parts = []
    for g, obj in enumerate(collision_model.geometryObjects):
        local, radius = cover_cylinder(bounding_cylinder(obj.geometry), cell_m)
        M = obj.placement
        parts.append((g, obj.parentJoint, local @ M.rotation.T + M.translation, radius))
    return SphereModel(np.concatenate([np.full(len(c), g) for g, _, c, _ in parts]),
                       np.concatenate([np.full(len(c), j) for _, j, c, _ in parts]),
                       np.concatenate([c for _, _, c, _ in parts]),
                       np.concatenate([np.full(len(c), r) for _, _, c, r in parts]))
