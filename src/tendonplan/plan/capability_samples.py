"""A capability map's valid samples, one by one: their probe poses and, on demand, configurations.

The map (plan/capability.py) bins its samples into cells; it also keeps every valid sample's tip
and probe axis in the base frame (float32) and its index in the draw, so that its configuration
can be drawn again from the map's seed. Two queries use them:

Sample gap. The map's score is the best share over a 15 cm cube and a cone widened by the bins'
radius, and on the demo job two thirds of the stops stage's IK calls (pairs scored ≥ 0.4) ended
with the pose missed, at ~0.1 s each. `near_any(p, d, θ, g)` therefore asks for a valid sample near
the pose itself: some valid sample's (tip, λ·axis) within √2 g of (p, λ·d) with λ = g / chord(θ),
which holds for every valid sample whose tip is within g of p and whose axis is within θ of d
(|Δp|² + λ²|Δz|² ≤ g² + g²). Like the score, the test is only as conservative as the samples are
dense; `StopsParams.max_sample_gap_m` holds what was measured.

Nearby configurations. `near(p, d, θ, g)` lists those samples exactly (tip within g, axis within
θ), nearest tip first, and `configurations(rows)` gives their joint values: valid configurations
of the bare arm within g of a probe pose, which the stops stage checks against the scene at a
stop before it spends an IK call there (plan/stops_screen.py).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable

import numpy as np
from scipy.spatial import cKDTree

Draw = Callable[[np.ndarray], np.ndarray]  # sample indices -> configurations (k, n)


def cone_scale(acceptance_deg: float, gap_m: float, min_angle_rad: float) -> float:
    """λ = gap / chord(θ), θ at least min_angle_rad (so a 0° cone keeps a finite λ)."""
    theta = max(math.radians(acceptance_deg), min_angle_rad)
    return gap_m / (2.0 * math.sin(min(theta, math.pi) / 2.0))


class ValidSamples:
    """Every valid sample's base-frame tip and axis (V, 6) float32 and index in the draw (V,)."""

    def __init__(self, poses: np.ndarray, index: np.ndarray, draw: Draw, min_angle_rad: float) -> None:
        if len(poses) != len(index):
            raise ValueError(f"{len(poses)} sample poses for {len(index)} sample indices")
        self.poses = poses
        self.index = index
        self._draw = draw
        self._min_angle_rad = min_angle_rad  # the bins' radius: the cone below it is the bins'
        self._trees: dict[float, cKDTree] = {}  # per λ, over (tip, λ·axis)
        self._q: np.ndarray | None = None  # (V, n) float32, drawn on first use

    def __len__(self) -> int:
        return len(self.poses)

    def _tree(self, lam: float) -> cKDTree:
        tree = self._trees.get(lam)
        if tree is None:
            poses = self.poses.astype(float)
            tree = self._trees[lam] = cKDTree(np.hstack([poses[:, :3], lam * poses[:, 3:]]))
        return tree

    def near_any(self, p: np.ndarray, d: np.ndarray, acceptance_deg: float, gap_m: float) -> np.ndarray:
        """(N,) whether some valid sample's (tip, λ·axis) lies within √2 gap of (p, λ·d) (module
        docstring): true for every pose with a valid sample within gap and the cone."""
        if not len(p) or not len(self.poses):
            return np.zeros(len(p), bool)
        lam = cone_scale(acceptance_deg, gap_m, self._min_angle_rad)
        # float32 storage moves a sample by ~1e-7 m: the bound is widened by far more than that.
        bound = math.sqrt(2.0) * gap_m * (1.0 + 1e-6) + 1e-6
        dist, _ = self._tree(lam).query(np.hstack([p, lam * d]), distance_upper_bound=bound)
        return np.isfinite(dist)

    def near(self, p: np.ndarray, d: np.ndarray, acceptance_deg: float, gap_m: float) -> np.ndarray:
        """Rows of the valid samples whose tip is within gap_m of p (3,) and whose axis is within
        acceptance_deg of the unit d (3,), nearest tip first."""
        return self.near_many(np.reshape(p, (1, 3)), np.reshape(d, (1, 3)), acceptance_deg, gap_m)[0]

    def near_many(self, P: np.ndarray, D: np.ndarray, acceptance_deg: float, gap_m: float,
                  limit: int | None = None) -> list[np.ndarray]:
        """`near` for each row of P and D (N, 3), at most `limit` rows each: one query of the
        tree for all, one pass of numpy over every sample found."""
        P, D = np.asarray(P, float).reshape(-1, 3), np.asarray(D, float).reshape(-1, 3)
        if not len(self.poses) or not len(P):
            return [np.zeros(0, dtype=np.int64) for _ in range(len(P))]
        lam = cone_scale(acceptance_deg, gap_m, self._min_angle_rad)
        balls = self._tree(lam).query_ball_point(np.hstack([P, lam * D]), math.sqrt(2.0) * gap_m,
                                                 return_sorted=False)
        counts = np.fromiter(map(len, balls), np.int64, len(balls))
        rows = np.fromiter(itertools.chain.from_iterable(balls), np.int64, int(counts.sum()))
        owner = np.repeat(np.arange(len(P)), counts)
        poses = self.poses[rows].astype(float)
        dist = np.linalg.norm(poses[:, :3] - P[owner], axis=1)
        cone = np.einsum("ij,ij->i", poses[:, 3:], D[owner]) >= math.cos(math.radians(acceptance_deg))
        keep = (dist <= gap_m) & cone
        rows, dist, owner = rows[keep], dist[keep], owner[keep]
        order = np.lexsort((dist, owner))  # by query, then nearest tip first; stable
        parts = np.split(rows[order], np.cumsum(np.bincount(owner, minlength=len(P)))[:-1])
        return parts if limit is None else [r[:limit] for r in parts]

    def configurations(self, rows: np.ndarray) -> np.ndarray:
        """The configurations (k, n) of these rows; all of them are drawn again once, on first use
        (one pass over the map's draw: ~0.1 s and 28 bytes a valid sample for 7 joints)."""
        if self._q is None:
            self._q = self._draw(self.index).astype(np.float32)
        return self._q[np.asarray(rows, dtype=np.int64)].astype(float)
