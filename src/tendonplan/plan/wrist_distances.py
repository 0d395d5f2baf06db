"""Distances of the wrist-clearance test: the shapes fixed to the tip against the cables and the structure.

Distances, exact or from above (a larger distance only weakens the test of plan/wrist_clearance.py,
never makes it wrong): cables as round capsules (centre-line segments and radius, joint sleeves
too; the collision world's 16-sided tubes contain them, so a valid pose is at least as far from
these), each segment against a shape by a golden-section search of the convex distance along the
segment; the structure with coal, the scene's own mesh (or voxel OcTree), asked only where it
could settle something (the tip's distance to it less ρ_k bounds shape k's from below). Only
cylinders, capsules and spheres (plan/wrist_body.py) are measured: the distances are exact for them.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import coal
import numpy as np
from trimesh.remesh import subdivide_to_size

from tendonplan.plan.wrist_body import TipShape
from tendonplan.scene.collision import MAX_EDGE_M, bvh_model
from tendonplan.scene.scene import Scene

_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0
VIEWPOINT_BATCH = 512  # viewpoints searched together (and their segments clipped together)


class WristObstacles:
    """What the shapes are measured against: per viewpoint and shape, the capsule segments near
    enough to matter; the structure in coal, and which shapes it can come near at all."""

    def __init__(self, scene: Scene, positions: np.ndarray, reach_m: np.ndarray) -> None:
        tubes = [(a, b, r, k) for k, c in enumerate(scene.cables) for xyz, r in c.tubes()
                 for a, b in itertools.pairwise(xyz)]
        self.cable_ids = [c.id for c in scene.cables]
        self.segments = [_segments(positions, tubes, float(r)) for r in reach_m]
        self.structure = _structure_object(scene)
        self.structure_m = self._structure_distances(positions)

    def _structure_distances(self, P: np.ndarray) -> np.ndarray:
        """(V,) each tip's distance to the structure: less a shape's reach, it bounds the shape's
        distance from below at every pose with the tip there (inf without a structure)."""
        d = np.full(len(P), np.inf)
        if self.structure is None:
            return d
        point = coal.Sphere(1e-9)
        req, res = coal.DistanceRequest(), coal.DistanceResult()
        identity = coal.Transform3s()
        for i, p in enumerate(P):
            res.clear()
            d[i] = coal.distance(point, coal.Transform3s(np.eye(3), p), self.structure, identity, req, res)
        return d


@dataclass
class _Segments:
    """Per viewpoint, capsule segments clipped to a ball about the tip, padded to one width."""

    a: np.ndarray  # (V, M, 3)
    b: np.ndarray  # (V, M, 3)
    r: np.ndarray  # (V, M) jacket radius
    cable: np.ndarray  # (V, M) index into the scene's cables
    valid: np.ndarray  # (V, M)


def _segments(P: np.ndarray, tubes: list, reach_m: float) -> _Segments:
    """Each capsule's axis clipped to the ball of radius reach + its radius about each tip:
    beyond it the jacket is farther than reach from the tip, so farther than any requirement
    from every point of the shape (reach_m includes the largest requirement)."""
    V = len(P)
    A = np.array([t[0] for t in tubes]).reshape(-1, 3)
    ab = np.array([t[1] for t in tubes]).reshape(-1, 3) - A
    r = np.array([t[2] for t in tubes], dtype=float)
    owner = np.array([t[3] for t in tubes], dtype=int)
    clipped: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # per viewpoint: index, t0, t1
    for start in range(0, V, VIEWPOINT_BATCH):  # viewpoints × segments at a time, in memory
        rel = A[None, :, :] - P[start:start + VIEWPOINT_BATCH, None, :]
        # |rel + t ab|² = (reach + r)²: where the axis enters and leaves the ball
        L2 = (ab * ab).sum(axis=1)
        bq = (rel * ab[None]).sum(axis=2) / L2
        cq = ((rel * rel).sum(axis=2) - (reach_m + r[None, :]) ** 2) / L2
        disc = bq**2 - cq
        root = np.sqrt(np.maximum(disc, 0.0))
        t0, t1 = np.maximum(-bq - root, 0.0), np.minimum(-bq + root, 1.0)
        hit = (disc > 0.0) & (t1 > t0)
        clipped += [(np.flatnonzero(h), t0[k, h], t1[k, h]) for k, h in enumerate(hit)]
    m = max((len(c[0]) for c in clipped), default=0)
    out = _Segments(np.zeros((V, m, 3)), np.zeros((V, m, 3)), np.zeros((V, m)),
                    np.zeros((V, m), dtype=int), np.zeros((V, m), dtype=bool))
    for v, (idx, t0v, t1v) in enumerate(clipped):
        n = len(idx)
        out.a[v, :n] = A[idx] + t0v[:, None] * ab[idx]
        out.b[v, :n] = A[idx] + t1v[:, None] * ab[idx]
        out.r[v, :n], out.cable[v, :n], out.valid[v, :n] = r[idx], owner[idx], True
    return out


def _structure_object(scene: Scene) -> coal.CollisionGeometry | None:
    """The scene's structure as the collision world holds it (its triangles split to short edges,
    or its voxels as an OcTree), uncropped."""
    if scene.mesh is not None:
        vertices, faces = subdivide_to_size(np.asarray(scene.mesh.vertices, dtype=float),
                                            np.asarray(scene.mesh.faces), MAX_EDGE_M)
        return bvh_model(vertices, faces)
    if scene.voxels is not None and len(scene.voxels):
        return coal.makeOctree(np.ascontiguousarray(scene.voxels, dtype=float), scene.voxel_m)
    return None


def point_segment_distance(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|x - segment a-b| row by row (all (P, 3))."""
    ab = b - a
    t = np.clip(((x - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-300), 0.0, 1.0)
    return np.linalg.norm(a + t[:, None] * ab - x, axis=-1)


def _cylinder_segment_distance(shape: TipShape, centre: np.ndarray, axis: np.ndarray, a: np.ndarray,
                               b: np.ndarray, steps: int) -> np.ndarray:
    """Distance from each segment a-b to the shape placed at centre, axis (all (..., 3)), from
    above: the convex distance along the segment is minimised by golden section and the smallest
    value met is returned (each is the distance of a point of the segment)."""
    va, vb = a - centre, b - centre
    za, zb = (va * axis).sum(-1), (vb * axis).sum(-1)
    wa, wb = va - za[..., None] * axis, vb - zb[..., None] * axis
    dw = wb - wa
    A, B, C = (wa * wa).sum(-1), (wa * dw).sum(-1), (dw * dw).sum(-1)
    dz = zb - za
    R, h = shape.radius_m, shape.half_length_m

    def f(t: np.ndarray) -> np.ndarray:
        rho = np.sqrt(np.maximum(A + t * (2.0 * B + t * C), 0.0))
        return np.hypot(np.maximum(rho - R, 0.0), np.maximum(np.abs(za + t * dz) - h, 0.0))

    lo, hi = np.zeros_like(A), np.ones_like(A)
    x1, x2 = hi - _GOLDEN, lo + _GOLDEN
    f1, f2 = f(x1), f(x2)
    best = np.minimum(np.minimum(f(lo), f(hi)), np.minimum(f1, f2))
    for _ in range(steps):
        left = f1 <= f2
        hi, lo = np.where(left, x2, hi), np.where(left, lo, x1)
        kept_x, kept_f = np.where(left, x1, x2), np.where(left, f1, f2)
        new = np.where(left, hi - _GOLDEN * (hi - lo), lo + _GOLDEN * (hi - lo))
        fn = f(new)
        best = np.minimum(best, fn)
        x1, f1 = np.where(left, new, kept_x), np.where(left, fn, kept_f)
        x2, f2 = np.where(left, kept_x, new), np.where(left, kept_f, fn)
    return best - shape.sweep_m
