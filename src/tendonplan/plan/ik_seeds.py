"""Seeds of the IK: valid configurations sampled once, indexed by the probe pose in the base frame.

The library lives in the arm's base frame, so one library serves every carrier pose with the same
gravity in that frame: gravity decides the tension test, and for world_T_base = T·Rz(yaw)·Rx(tilt)
it depends on the tilt only. `SeedLibraries` keeps one per gravity direction, built on first use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from tendonplan.plan.ik_params import IKParams
from tendonplan.robot.batch import BatchKinematics, singular_values
from tendonplan.robot.model import Robot


@dataclass(frozen=True)
class _BatchVerdict:
    """σmin, tension margin (inf without cables, gravity only), tips and probe axes of N poses,
    tips and axes in the world (through the robot's mount)."""

    sigma_min: np.ndarray
    margin_n: np.ndarray
    tips: np.ndarray
    axes: np.ndarray


def _batch_verdict(robot: Robot, batch: BatchKinematics, Q: np.ndarray) -> _BatchVerdict:
    st = batch.placements(Q)
    sigma = singular_values(batch.tip_jacobians(st))[:, -1]
    margin = np.full(len(Q), math.inf)
    if robot.cables is not None:
        _, margin, _ = robot.tension_solver.solve_batch(*batch.balance_system(st))
    frame = robot.model.frames[robot.tip_frame_id]
    R_tip = st.R[frame.parentJoint] @ frame.placement.rotation
    axes = R_tip[:, :, 2] @ robot.mount.rotation.T
    return _BatchVerdict(sigma, margin, batch.tip_positions(st), axes)


class SeedLibrary:
    """Valid configurations (within limits, non-singular, tension-feasible under the robot's
    gravity) indexed by probe pose in the base frame."""

    def __init__(self, robot: Robot, batch: BatchKinematics, params: IKParams) -> None:
        rng = np.random.default_rng(params.library_seed)
        Q = robot.random_q(params.library_size, rng)
        v = _batch_verdict(robot, batch, Q)
        keep = (v.sigma_min >= params.sigma_required) & (v.margin_n >= params.tension_margin_n)
        M = robot.mount
        # Row vectors: base = Mᵀ (world - t) is (world - t) @ M.
        self.q = Q[keep]
        self.base_tips = (v.tips[keep] - M.translation) @ M.rotation
        self.base_axes = v.axes[keep] @ M.rotation
        self._scale = params.seed_direction_m
        self._tree = (cKDTree(np.hstack((self.base_tips, self._scale * self.base_axes)))
                      if len(self.q) else None)

    def __len__(self) -> int:
        return len(self.q)

    def nearest(self, base_target: np.ndarray, base_approach: np.ndarray, k: int) -> np.ndarray:
        """Indices of the k samples closest to (target, approach), both in the base frame."""
        if self._tree is None:
            return np.zeros(0, dtype=int)
        k = min(k, len(self.q))
        _, idx = self._tree.query(np.r_[base_target, self._scale * base_approach], k=k)
        return np.atleast_1d(idx)

    def gap(self, base_target: np.ndarray, base_approach: np.ndarray) -> float:
        """Distance of the pose to the nearest sample, tip metres + seed_direction_m per unit of
        axis chord (the sum, not the k-d tree's Euclidean metric); inf for an empty library."""
        if not len(self.q):
            return math.inf
        return float((np.linalg.norm(self.base_tips - base_target, axis=1)
                      + self._scale * np.linalg.norm(self.base_axes - base_approach, axis=1)).min())


def gravity_key(robot: Robot) -> tuple[float, ...]:
    """The base-frame gravity that decides a library's tension test, rounded so that the same
    tilt reached through different yaws gives one key."""
    return tuple(np.round(np.asarray(robot.model.gravity.linear, float), 9) + 0.0)


class SeedLibraries:
    """One SeedLibrary per base-frame gravity, built the first time a pose needs it."""

    def __init__(self, params: IKParams) -> None:
        self.params = params
        self._by_gravity: dict[tuple[float, ...], SeedLibrary] = {}

    def for_robot(self, robot: Robot, batch: BatchKinematics) -> SeedLibrary:
        key = gravity_key(robot)
        library = self._by_gravity.get(key)
        if library is None:
            library = self._by_gravity[key] = SeedLibrary(robot, batch, self.params)
        return library
