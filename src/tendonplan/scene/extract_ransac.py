"""A RANSAC cylinder fit: the baseline the slice-and-circle extraction is measured against.

The classic two-point hypothesis (Schnabel et al. 2007): two points with their surface normals
fix a cylinder's axis direction (n1 × n2), its axis (where the normal lines meet, seen along
the axis) and its radius; the hypothesis with the most points within `inlier_m` of its surface
wins. Normals come from a PCA of each point's 12 nearest neighbours. It needs no tunnel frame and
no slicing, but it sees one straight cylinder per window: bends, drops and a bracket under a
half-seen jacket are what it is tested on in benchmarks/cable_extraction.py.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class Cylinder:
    """A fitted cylinder: a point on its axis, the unit axis direction, radius (m), inlier count."""

    point_m: np.ndarray
    axis: np.ndarray
    radius_m: float
    inliers: int

    def axis_distance(self, p: np.ndarray) -> np.ndarray:
        """Distance of points (n, 3) from the axis line (m)."""
        d = np.atleast_2d(p) - self.point_m
        return np.linalg.norm(d - np.outer(d @ self.axis, self.axis), axis=1)


def normals(points: np.ndarray, k: int = 12) -> np.ndarray:
    """Unit surface normals (n, 3): the least-variance direction of each point's neighbourhood."""
    _, idx = cKDTree(points).query(points, k=min(k, len(points)))
    nb = points[idx] - points[idx].mean(axis=1, keepdims=True)
    _, vecs = np.linalg.eigh(np.einsum("nki,nkj->nij", nb, nb))
    return vecs[:, :, 0]


def ransac_cylinder(points: np.ndarray, radius_min_m: float, radius_max_m: float, inlier_m: float,
                    iterations: int = 2000, seed: int = 0) -> Cylinder | None:
    """The cylinder with the most points within inlier_m of its surface, or None if no
    hypothesis has a radius in [radius_min_m, radius_max_m]."""
    if len(points) < 8:
        return None
    rng = np.random.default_rng(seed)
    n = normals(points)
    best: Cylinder | None = None
    pairs = rng.integers(0, len(points), (iterations, 2))
    for i, j in pairs:
        axis = np.cross(n[i], n[j])
        norm = np.linalg.norm(axis)
        if norm < 0.2:  # nearly parallel normals: the axis is ill-defined
            continue
        axis /= norm
        centre = _normal_lines_meet(points[i], n[i], points[j], n[j], axis)
        if centre is None:
            continue
        radius = float(np.mean([_off_axis(points[m], centre, axis) for m in (i, j)]))
        if not radius_min_m <= radius <= radius_max_m:
            continue
        d = points - centre
        rho = np.linalg.norm(d - np.outer(d @ axis, axis), axis=1)
        count = int((np.abs(rho - radius) <= inlier_m).sum())
        if best is None or count > best.inliers:
            best = Cylinder(centre, axis, radius, count)
    return best


def _off_axis(p: np.ndarray, c: np.ndarray, axis: np.ndarray) -> float:
    d = p - c
    return float(np.linalg.norm(d - (d @ axis) * axis))


def _normal_lines_meet(p1: np.ndarray, n1: np.ndarray, p2: np.ndarray, n2: np.ndarray,
                       axis: np.ndarray) -> np.ndarray | None:
    """Where the two normal lines meet, seen along the axis (least squares in its plane)."""
    def flat(v: np.ndarray) -> np.ndarray:
        return v - (v @ axis) * axis

    a = np.column_stack([flat(n1), -flat(n2)])
    t, *_ = np.linalg.lstsq(a, flat(p2) - flat(p1), rcond=None)
    if not np.isfinite(t).all():
        return None
    return p1 + t[0] * n1
