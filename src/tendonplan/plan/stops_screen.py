"""The scene screen of the stops stage: the map's valid samples near a pair, checked at the stop.

The capability maps know nothing of the scene, so beside the racks most (viewpoint, stop) pairs
they call likely are not solved by the scene IK: on the demo job (10 m `rect`, L3-C + L2-B, the
`demo` preset, 300 IK calls; a one-off script over the 377 pairs the selection tried) 89 were
solved. The same script took, for each pair, the valid samples of the stop's map whose tip is
within `max_sample_gap_m` of the viewpoint and whose axis is within the acceptance cone (18 on
average, at most 200), placed them at the stop and checked each against the scene with the
collision world the IK's answers are checked with:

    free samples   pairs   solved by the scene IK
    0               304     23 (8 %)
    1-2              33     29
    3-9              15     12
    >= 10            25     25 (100 %)

So a pair with a collision-free valid sample near it is worth an IK call (90 % are solved), and
one without mostly is not. The screen is a ranking, not a proof: a pair without a free sample is
left for last (`StopSelector`), never called unreachable on that ground. Its free samples are also
the IK's first starts there, after the neighbouring answer.

Most samples collide (86 % on the 4 m `rect`, every cable), and coal took ~50 µs for each. Given
the robot, once coal has spent what they cost, the screen checks them with the whole scene's
distance fields, which prove most of them free or colliding, and coal decides the rest
(plan/fast_collision_scene.py): coal's verdict on every sample, 2.4x faster over the screen
(`benchmarks/stops_screen.py`).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence

import numpy as np

from tendonplan.plan.capability import CapabilityMap
from tendonplan.plan.fast_collision import SPACING_M
from tendonplan.plan.fast_collision_scene import SceneCollisionTerm, scene_grid
from tendonplan.plan.targets import Viewpoint
from tendonplan.plan.validity import StateBatch
from tendonplan.robot import Robot
from tendonplan.robot.batch import BatchKinematics
from tendonplan.scene.collision import CarrierPose, CollisionWorld

CHUNK = 8  # samples checked per call of the collision world: most free pairs stop at the first
# The scene fields' build, per node of their 2 cm grid: 2.3 s for the 4 m `rect` (2.3 M nodes), 5-8 s
# for the 10 m (5.8 M), mostly the cables' exact field.
FIELDS_S_PER_NODE = 1e-6
DEFAULT_GAP_M = 0.06  # the neighbourhood searched when the preset has no sample gap (StopsParams)


class SampleScreen:
    """Up to `keep` collision-free valid samples near each viewpoint at a stop, nearest first,
    out of the `max_samples` nearest valid samples of the stop's map (module docstring).

    Coal checks each sample. With the `robot` (the one the maps were built for), once coal has
    spent on it what the whole scene's fields are expected to cost (`fields_after_s`; by default
    FIELDS_S_PER_NODE a node of their grid), the fields check the samples instead, coal deciding
    what they cannot (plan/fast_collision_scene.py): the same verdicts, sooner. A job too small
    to repay the fields never builds them, a large one pays at most twice their cost for them."""

    def __init__(self, maps: Mapping[float, CapabilityMap], gap_m: float, acceptance_deg: float,
                 max_samples: int = 32, keep: int = 2, robot: Robot | None = None,
                 fields_after_s: float | None = None) -> None:
        self.maps, self.gap_m, self.acceptance_deg = maps, gap_m, acceptance_deg
        self.max_samples, self.keep = max_samples, keep
        self.checked = 0  # configurations checked against the scene, in all
        self.coal_s = 0.0  # spent by coal alone on them
        self._kinematics = None if robot is None else BatchKinematics(robot)
        self._fields_after_s = fields_after_s
        self._term: SceneCollisionTerm | None = None  # the scene's fields, for one collision world

    def free_samples(self, world: CollisionWorld, pose: CarrierPose,
                     viewpoints: Sequence[Viewpoint]) -> list[np.ndarray]:
        """Per viewpoint the free samples' configurations (k, n), k ≤ keep, with the world at
        the stop (its base must be `pose`)."""
        if world.base != pose:
            raise ValueError(f"the collision world stands at {world.base}, not at {pose}")
        samples = self.maps[pose.tilt].samples
        M = pose.se3()
        # Row vectors: base = Rᵀ (world - t) is (world - t) @ R.
        P = np.array([vp.position for vp in viewpoints]).reshape(-1, 3)
        D = np.array([vp.approach for vp in viewpoints]).reshape(-1, 3)
        near = [samples.configurations(rows) for rows in samples.near_many(
            (P - M.translation) @ M.rotation, D @ M.rotation, self.acceptance_deg, self.gap_m,
            self.max_samples)]
        if self._fields_pay(world):
            return self._screened(world, near)
        t0 = time.perf_counter()
        out = [self._free(world, Q) for Q in near]
        self.coal_s += time.perf_counter() - t0
        return out

    def _fields_pay(self, world: CollisionWorld) -> bool:
        """Whether to check with the scene's fields now (class docstring), building them if so."""
        if self._kinematics is None:
            return False
        if self._term is not None and self._term.world is world:
            return True
        if self._fields_after_s is None:
            self._fields_after_s = FIELDS_S_PER_NODE * scene_grid(world, SPACING_M).size
        if self.coal_s < self._fields_after_s:
            return False
        self._term = SceneCollisionTerm(world)
        return True

    def _screened(self, world: CollisionWorld, near: list[np.ndarray]) -> list[np.ndarray]:
        """_free for every viewpoint's samples at once, by the scene's fields and coal."""
        assert self._kinematics is not None and self._term is not None
        n = len(self._kinematics.robot.lower)
        Q = np.vstack([np.zeros((0, n)), *near])
        ends = np.cumsum([len(q) for q in near])
        groups = [slice(int(e - len(q)), int(e)) for q, e in zip(near, ends, strict=True)]
        before = self._term.stats.states
        rows = self._term.first_free(StateBatch(Q, self._kinematics), groups, self.keep)
        self.checked += self._term.stats.states - before
        return [Q[r].reshape(-1, n) for r in rows]

    def _free(self, world: CollisionWorld, Q: np.ndarray) -> np.ndarray:
        free: list[np.ndarray] = []
        for start in range(0, len(Q), CHUNK):
            block = Q[start : start + CHUNK]
            self.checked += len(block)
            free.extend(block[~world.collides_many(block)])
            if len(free) >= self.keep:
                break
        return np.array(free[: self.keep]).reshape(-1, Q.shape[1])
