"""Near-uniform direction bins on the unit sphere, and the base-frame voxel grid of a capability map.

Directions: D centres on a Fibonacci sphere (golden-angle spiral, z_i = 1 - (2i + 1)/D), each
direction binned to its nearest centre (a k-d tree on the unit vectors: the nearest by chord is
the nearest by angle). The bin radius r is the covering radius: the largest angle from any
direction to its centre, attained at a vertex of the spherical Voronoi diagram of the centres, so
it is computed exactly from that diagram. Every direction within θ of a query d then lies in a bin
whose centre is within θ + r of d, which is what lets a map be conservative in the direction.

Voxels: a cube of side voxel_m, the grid centred on the base origin with n = 2 ⌈reach / voxel⌉
voxels per axis, so every point the arm reaches has a voxel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import SphericalVoronoi, cKDTree

GOLDEN_ANGLE_RAD = math.pi * (3.0 - math.sqrt(5.0))


def fibonacci_sphere(n: int) -> np.ndarray:
    """n near-uniform unit vectors (n, 3): the golden-angle spiral, equal-area bands in z."""
    i = np.arange(n, dtype=float)
    z = 1.0 - (2.0 * i + 1.0) / n
    rho = np.sqrt(np.clip(1.0 - z * z, 0.0, None))
    phi = GOLDEN_ANGLE_RAD * i
    return np.column_stack((rho * np.cos(phi), rho * np.sin(phi), z))


class DirectionBins:
    """D direction bins: centres (D, 3), nearest-centre binning and the covering radius (rad)."""

    def __init__(self, count: int) -> None:
        self.centres = fibonacci_sphere(count)
        self._tree = cKDTree(self.centres)
        self.radius_rad = _covering_radius(self.centres)

    def __len__(self) -> int:
        return len(self.centres)

    def of(self, directions: np.ndarray) -> np.ndarray:
        """Bin index (N,) of unit directions (N, 3)."""
        _, idx = self._tree.query(directions, k=1, workers=-1)
        return idx.astype(np.int64)


def _covering_radius(centres: np.ndarray) -> float:
    """max over directions of the angle to the nearest centre: at the Voronoi vertices."""
    if len(centres) < 4:  # no proper diagram: the whole sphere is one bin's worth of doubt
        return math.pi
    sv = SphericalVoronoi(centres, radius=1.0, center=np.zeros(3))
    worst = 0.0
    for i, region in enumerate(sv.regions):
        cos = np.clip(sv.vertices[region] @ centres[i], -1.0, 1.0)
        worst = max(worst, float(np.arccos(cos.min())))
    return worst * (1.0 + 1e-9)


@dataclass(frozen=True)
class VoxelGrid:
    """A cube of n³ voxels of side voxel_m centred on the base origin (base frame, m)."""

    voxel_m: float
    n: int

    @classmethod
    def around(cls, reach_m: float, voxel_m: float) -> VoxelGrid:
        return cls(voxel_m, 2 * max(1, math.ceil(reach_m / voxel_m)))

    @property
    def origin_m(self) -> float:
        """Coordinate of the grid's lower corner on every axis."""
        return -0.5 * self.n * self.voxel_m

    def indices(self, base_p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Integer voxel coordinates (N, 3) of points (N, 3) and whether each is inside the grid."""
        ijk = np.floor((base_p - self.origin_m) / self.voxel_m)
        inside = np.all((ijk >= 0) & (ijk < self.n), axis=1)
        return np.where(inside[:, None], ijk, 0).astype(np.int64), inside

    def flat(self, ijk: np.ndarray) -> np.ndarray:
        """Flat voxel index (N,) of integer coordinates (N, 3)."""
        return (ijk[:, 0] * self.n + ijk[:, 1]) * self.n + ijk[:, 2]

    def unflat(self, flat: np.ndarray) -> np.ndarray:
        n = self.n
        return np.column_stack((flat // (n * n), (flat // n) % n, flat % n))

    def centres(self, flat: np.ndarray) -> np.ndarray:
        """Base-frame centres (N, 3) of voxels given by flat index."""
        return self.origin_m + (self.unflat(flat) + 0.5) * self.voxel_m
