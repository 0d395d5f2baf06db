"""Ellipse fit of a planar point cloud: the minimum-area enclosing ellipse (Löwner–John ellipse).

Method: the convex hull of the points (qhull), then Khachiyan's algorithm (with Todd–Yildirim away
steps) for the minimum-volume enclosing ellipsoid of the hull vertices, run to a relative optimality
gap, and finally scaled up so that every point lies inside (the iteration stops slightly short). The
ellipse is a property of the cloud's outline only: for a Monte Carlo workspace it converges to the
smallest ellipse around the reachable region as the sample count grows, and no point is discarded
as an outlier (every sample is a reachable tip position).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, QhullError

KHACHIYAN_TOL = 1e-7  # relative optimality gap at which the iteration stops
KHACHIYAN_MAX_ITER = 100_000


@dataclass(frozen=True)
class Ellipse:
    """A planar ellipse: centre, semi-axes (major ≥ minor) and the major axis's angle from +u."""

    center: tuple[float, float]
    semi_major: float
    semi_minor: float
    angle_rad: float  # of the major axis, from the first coordinate axis, in (-π/2, π/2]

    @property
    def major_axis(self) -> float:
        """Full length of the major axis (m)."""
        return 2.0 * self.semi_major

    @property
    def minor_axis(self) -> float:
        """Full length of the minor axis (m)."""
        return 2.0 * self.semi_minor

    @property
    def area(self) -> float:
        return math.pi * self.semi_major * self.semi_minor

    def boundary(self, n: int = 200) -> np.ndarray:
        """n points (n, 2) on the ellipse, for plots."""
        t = np.linspace(0.0, 2.0 * math.pi, n)
        c, s = math.cos(self.angle_rad), math.sin(self.angle_rad)
        local = np.column_stack((self.semi_major * np.cos(t), self.semi_minor * np.sin(t)))
        return local @ np.array([[c, s], [-s, c]]) + np.asarray(self.center)

    def contains(self, points: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """True for points (N, 2) inside or on the ellipse."""
        c, s = math.cos(self.angle_rad), math.sin(self.angle_rad)
        d = np.asarray(points, float) - np.asarray(self.center)
        u, v = d @ np.array([c, s]), d @ np.array([-s, c])
        return (u / self.semi_major) ** 2 + (v / self.semi_minor) ** 2 <= 1.0 + tol


def _khachiyan(P: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-volume enclosing ellipsoid of points P (m, d): centre c and shape A, (x-c)ᵀA(x-c) ≤ 1.

    Khachiyan's weights iteration with Todd–Yildirim away steps (linear convergence, where the plain
    iteration crawls once few points carry the ellipse). Stops when every lifted point's
    M_j = q_jᵀ X⁻¹ q_j is within (d+1)(1 ± tol).
    """
    m, d = P.shape
    Q = np.column_stack((P, np.ones(m)))  # lifted points, (m, d+1)
    u = np.full(m, 1.0 / m)
    n = d + 1.0
    for _ in range(KHACHIYAN_MAX_ITER):
        M = np.einsum("ij,jk,ik->i", Q, np.linalg.inv(Q.T @ (u[:, None] * Q)), Q)
        j_add = int(np.argmax(M))
        support = np.flatnonzero(u > 0.0)
        j_away = int(support[np.argmin(M[support])])
        up, down = M[j_add] - n, n - M[j_away]
        if max(up, down) <= tol * n:
            break
        if up >= down:
            step = up / (n * (M[j_add] - 1.0))
            u *= 1.0 - step
            u[j_add] += step
        else:
            # Away step: shift weight off the point that is deepest inside, at most all of it.
            step = min(down / (n * (M[j_away] - 1.0)), u[j_away] / (1.0 - u[j_away]))
            u *= 1.0 + step
            u[j_away] -= step
            u[j_away] = max(u[j_away], 0.0)
    c = u @ P
    A = np.linalg.inv(P.T @ (u[:, None] * P) - np.outer(c, c)) / d
    return c, A


def min_area_ellipse(points: np.ndarray, tol: float = KHACHIYAN_TOL) -> Ellipse:
    """Minimum-area ellipse enclosing planar points (N, 2); N ≥ 3 and not all collinear."""
    pts = np.asarray(points, float)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 3:
        raise ValueError(f"need at least 3 planar points (N, 2), got shape {pts.shape}")
    try:
        hull = pts[ConvexHull(pts).vertices]
    except QhullError:
        raise ValueError("points are collinear: no enclosing ellipse of positive area") from None
    c, A = _khachiyan(hull, tol)
    # Scale so that every hull vertex is inside (Khachiyan stops slightly short).
    d = hull - c
    A = A / max(1.0, float(np.einsum("ni,ij,nj->n", d, A, d).max()))
    evals, evecs = np.linalg.eigh(A)  # ascending: the smallest eigenvalue is the major axis
    major = evecs[:, 0]
    angle = math.atan2(major[1], major[0])
    if angle <= -math.pi / 2:
        angle += math.pi
    elif angle > math.pi / 2:
        angle -= math.pi
    return Ellipse((float(c[0]), float(c[1])), float(1.0 / math.sqrt(evals[0])),
                   float(1.0 / math.sqrt(evals[1])), angle)
