"""The likely (stop, viewpoint) pairs of the stops stage: every viewpoint within the arm's reach
of every candidate stop, scored by the capability map of the stop's tilt (plan/capability.py)
without any IK; those scoring at least min_score are a candidate's likely pairs (plan/stops.py)."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from tendonplan.plan.targets import Viewpoint
from tendonplan.scene.collision import CarrierPose

Progress = Callable[[str, int, int], None]  # (stage, done, total)


@dataclass
class LikelyPairs:
    """The likely (stop, viewpoint) pairs: per candidate stop, viewpoint indices and scores."""

    vps: list[np.ndarray]
    scores: list[np.ndarray]
    within_reach: np.ndarray  # (V,) candidate stops within geometric reach of each viewpoint
    best_score: np.ndarray  # (V,) the best map score over all candidate stops
    scored: int  # pairs scored
    # viewpoints taken out of every stop's likely pairs: no stop can reach them (the reason why)
    rejected: dict[int, str] = field(default_factory=dict)

    def drop(self, rejected: Mapping[int, str]) -> int:
        """Take the rejected viewpoints out of every candidate's likely pairs; the pairs dropped."""
        self.rejected.update(rejected)
        gone = np.array(sorted(rejected), dtype=int)
        dropped = 0
        for c, vps in enumerate(self.vps):
            keep = ~np.isin(vps, gone)
            dropped += int((~keep).sum())
            self.vps[c], self.scores[c] = vps[keep], self.scores[c][keep]
        return dropped


def _rotation(pose: CarrierPose) -> np.ndarray:
    return pose.se3().rotation


def score_pairs(viewpoints: Sequence[Viewpoint], candidates: Sequence[CarrierPose], maps: Mapping[float, Any],
                reach_m: float, acceptance_deg: float, min_score: float,
                progress: Progress | None = None, max_gap_m: float = 0.0) -> LikelyPairs:
    """The capability maps' scores of every viewpoint within reach of every candidate stop
    (`max_gap_m`: CapabilityMap.score's sample-gap test)."""
    P = np.array([vp.position for vp in viewpoints]).reshape(-1, 3)
    D = np.array([vp.approach for vp in viewpoints]).reshape(-1, 3)
    tree = cKDTree(P) if len(P) else None
    within = np.zeros(len(P), dtype=int)
    best = np.zeros(len(P))
    out_v: list[np.ndarray] = []
    out_s: list[np.ndarray] = []
    scored = 0
    near_cache: dict[tuple[float, float, float], np.ndarray] = {}
    for k, pose in enumerate(candidates):
        key = (pose.x, pose.y, pose.z)
        if key not in near_cache:
            near_cache.clear()  # candidates come grouped by position
            near = np.array(tree.query_ball_point(key, reach_m), dtype=int) if tree is not None else []
            near_cache[key] = np.sort(near)
            within[near_cache[key]] += 1
        near = near_cache[key]
        R = _rotation(pose)
        base_p = (P[near] - np.array(key)) @ R  # rows: Rᵀ (p - t)
        base_d = D[near] @ R
        s = maps[pose.tilt].score(base_p, base_d, acceptance_deg, max_gap_m) if len(near) else np.zeros(0)
        scored += len(near)
        np.maximum.at(best, near, s)
        keep = s >= max(min_score, 1e-12)
        order = np.argsort(-s[keep], kind="stable")
        out_v.append(near[keep][order])
        out_s.append(s[keep][order])
        if progress is not None and (k % 200 == 0 or k + 1 == len(candidates)):
            progress("scoring candidate stops", k + 1, len(candidates))
    # `within` counted each position once; every yaw and tilt there is a candidate too.
    per_position = len(candidates) / max(1, _positions(candidates))
    return LikelyPairs(out_v, out_s, (within * per_position).astype(int), best, scored)


def _positions(candidates: Sequence[CarrierPose]) -> int:
    return len({(p.x, p.y, p.z) for p in candidates})
