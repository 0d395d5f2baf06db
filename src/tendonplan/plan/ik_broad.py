"""A much broader search than the stops stage's IK for one (viewpoint, carrier stop) pair, to check
a failure verdict (issue 10, item 5: "a failure verdict is only as good as the search behind it").

The same NLP, preset, acceptance cone and contact force as the stage, but one start per call
(`max_starts = 1`: every seed is the IK's Newton projection of it, plan/ik_project.py, then, if
the IK's check refuses that, one IPOPT start with its clearance rounds), from the seeds of four
sources in this order, stopping at the first accepted answer:

- witness: the capability map's valid samples near the probe pose (`witness_seeds`);
- library: the nearest samples of the IK's own seed library (the stage uses a handful);
- random: valid (σmin, tensions), collision-free configurations drawn uniformly in the box;
- dense: the witness and the nearest library seeds perturbed (N(0, `perturb_rad`)), the valid
  and collision-free ones ranked by their distance to the probe pose (tip metres +
  `DIRECTION_M` per unit of axis chord beyond the cone), IK from the best of them.

An answer counts only when the IK says "solved" and a re-check from the answer alone agrees, with
the robot and world standing at the stop being searched: `pose_verdict` (FK, limits, σmin, exact
statics under the force) and the collision world's exact `collides` (coal). These are the IK's
own verdict functions, not the independent checker of plan/check.py (that one judges exported
trajectories; an answer here only goes into a report): the re-check guards against a verdict
read at the wrong stop or from a stale solver state, not against a wrong verdict function.
"""

from __future__ import annotations

import math
import time
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from tendonplan.plan.capability import CapabilityMap
from tendonplan.plan.ik import IKResult, IKSolver, _batch_verdict, pose_verdict
from tendonplan.plan.ik_seeds import _BatchVerdict
from tendonplan.plan.targets import Viewpoint
from tendonplan.presets import Preset
from tendonplan.robot.batch import BatchKinematics
from tendonplan.robot.model import Robot
from tendonplan.scene.collision import CarrierPose, CollisionWorld
from tendonplan.scene.scene import Scene

SOURCES = ("witness", "library", "random", "dense")
DIRECTION_M = 0.3  # per unit axis chord, as the seed library's metric


@dataclass(frozen=True)
class BroadParams:
    """How many seeds each source gives (module docstring)."""

    witness: int = 20
    library: int = 50
    random: int = 20
    dense: int = 10
    random_draws: int = 4000  # uniform draws filtered down to the random seeds
    perturb_rad: float = 0.15
    perturb_per_seed: int = 20


@dataclass
class BroadAnswer:
    """What the broad search found for one pair: the source and index of the seed that led to an
    accepted answer ("" and -1 when none did), its configuration, starts and time."""

    found_by: str = ""
    found_at: int = -1
    q: np.ndarray | None = field(default=None, repr=False)
    starts: int = 0
    seconds: float = 0.0

    @property
    def found(self) -> bool:
        return bool(self.found_by)


class BroadSearch:
    """The broad search for one robot, scene and preset; `search` moves it to any carrier stop."""

    def __init__(self, robot: Robot, scene: Scene, preset: Preset, maps: Mapping[float, CapabilityMap],
                 pose: CarrierPose, params: BroadParams | None = None) -> None:
        arm, self.world = CollisionWorld.on_carrier(robot, scene, pose, params=preset.clearance)
        self.ik = IKSolver(arm, replace(preset.ik, max_starts=1), collision=self.world)
        self._stage_args = (robot, scene, preset)
        self._stage: IKSolver | None = None
        self.maps = maps
        self.force_n = preset.probe.contact_force_n
        self.acceptance_deg = preset.probe.acceptance_deg
        self.params = params or BroadParams()

    def search(self, vp: Viewpoint, pose: CarrierPose, rng: np.random.Generator) -> BroadAnswer:
        """One-start IK from every seed of every source until an accepted answer."""
        t0 = time.perf_counter()
        self.ik.set_base(pose)
        answer = BroadAnswer()
        for source, seeds in self.seed_sources(vp, pose, rng).items():
            for i, q0 in enumerate(seeds):
                res = self.solve(vp, q0, diagnose=False)
                answer.starts += 1
                if self.accepted(vp, res):
                    answer.found_by, answer.found_at, answer.q = source, i, res.q
                    answer.seconds = time.perf_counter() - t0
                    return answer
        answer.seconds = time.perf_counter() - t0
        return answer

    def solve(self, vp: Viewpoint, seed: np.ndarray | None, diagnose: bool) -> IKResult:
        return self._solve(self.ik, vp, seed, diagnose)

    def diagnose(self, vp: Viewpoint, pose: CarrierPose) -> IKResult:
        """The stops stage's own verdict at a stop, with its diagnosis: the preset's IK (its
        starts), in a world of its own (each solver moves its world to its stop). The search
        moves there too, so that `accepted` re-checks the answer at the stop it was found at."""
        if self._stage is None:
            robot, scene, preset = self._stage_args
            arm, world = CollisionWorld.on_carrier(robot, scene, pose, params=preset.clearance)
            self._stage = IKSolver(arm, preset.ik, collision=world)
        self._stage.set_base(pose)
        self.ik.set_base(pose)
        return self._solve(self._stage, vp, None, True)

    def _solve(self, ik: IKSolver, vp: Viewpoint, seed: np.ndarray | None, diagnose: bool) -> IKResult:
        return ik.solve(vp.position, vp.approach, -self.force_n * vp.approach, seed=seed,
                        acceptance_deg=self.acceptance_deg, diagnose=diagnose)

    def accepted(self, vp: Viewpoint, res: IKResult) -> bool:
        """The IK's "solved" confirmed from the answer alone at the search's stop (module docstring)."""
        if not res.solved or res.q is None:
            return False
        status, _ = pose_verdict(self.ik.robot, res.q, None, vp.position, vp.approach,
                                 -self.force_n * vp.approach, self.ik.params, self.acceptance_deg)
        return status == "solved" and not self.world.collides(res.q)

    def seed_sources(self, vp: Viewpoint, pose: CarrierPose,
                     rng: np.random.Generator) -> dict[str, np.ndarray]:
        """The seeds by source at the solver's current stop (module docstring)."""
        prm = self.params
        p_base, d_base = self.base_pose(vp)
        witness = self.maps[pose.tilt].witness_seeds(p_base, d_base, self.acceptance_deg, k=prm.witness)
        library = self.ik.library.q[self.ik.library.nearest(p_base, d_base, prm.library)]
        drawn = self.valid_free(self.ik.robot.random_q(prm.random_draws, rng))
        random = drawn[rng.permutation(len(drawn))[: prm.random]]
        parents = np.vstack([witness, library[:10]]) if len(witness) else library[:10]
        noise = rng.normal(0.0, prm.perturb_rad, size=(len(parents), prm.perturb_per_seed, parents.shape[1]))
        near, verdict = self._valid_free((parents[:, None, :] + noise).reshape(-1, parents.shape[1]))
        dense = near[np.argsort(self._pose_distance(verdict, vp))[: prm.dense]] if len(near) else near
        return {"witness": witness, "library": library, "random": random, "dense": dense}

    def base_pose(self, vp: Viewpoint) -> tuple[np.ndarray, np.ndarray]:
        M = self.ik.robot.mount
        return M.rotation.T @ (vp.position - M.translation), M.rotation.T @ vp.approach

    def valid_free(self, Q: np.ndarray) -> np.ndarray:
        """The rows of Q within limits (clipped), non-singular, tension-feasible and collision-free."""
        return self._valid_free(Q)[0]

    def _valid_free(self, Q: np.ndarray) -> tuple[np.ndarray, _BatchVerdict | None]:
        """valid_free's rows and their batch verdict (FK tips and axes among it); None when empty."""
        robot, prm = self.ik.robot, self.ik.params
        if not len(Q):
            return Q, None
        Q = np.clip(Q, robot.lower, robot.upper)
        v = _batch_verdict(robot, BatchKinematics(robot), Q)
        ok = np.flatnonzero((v.sigma_min >= prm.sigma_required) & (v.margin_n >= prm.tension_margin_n))
        if len(ok):
            ok = ok[~self.world.collides_many(Q[ok])]
        return Q[ok], _BatchVerdict(v.sigma_min[ok], v.margin_n[ok], v.tips[ok], v.axes[ok])

    def _pose_distance(self, v: _BatchVerdict | None, vp: Viewpoint) -> np.ndarray:
        """Tip metres + DIRECTION_M per unit axis chord beyond the acceptance cone (world frame)."""
        if v is None:
            return np.zeros(0)
        tip = np.linalg.norm(v.tips - vp.position, axis=1)
        angle = np.arccos(np.clip(v.axes @ vp.approach, -1.0, 1.0))
        beyond = np.maximum(0.0, angle - math.radians(self.acceptance_deg))
        return tip + DIRECTION_M * 2.0 * np.sin(beyond / 2.0)


def pair_rng(seed: int, viewpoint_id: str, candidate: int) -> np.random.Generator:
    """The random seeds of one pair, the same whichever process searches it and in which order."""
    return np.random.default_rng([seed, zlib.crc32(viewpoint_id.encode()), candidate])


def stops_to_search(vp: Viewpoint, candidates: Sequence[CarrierPose], maps: Mapping[float, CapabilityMap],
                    reach_m: float, acceptance_deg: float, max_gap_m: float, k: int) -> list[int]:
    """The k candidate stops within the arm's reach of a viewpoint where its probe pose looks
    most reachable: the capability map's score as the stops stage ranks pairs (with its
    sample-gap test, `max_gap_m`), then the score without that test, then whether the map holds
    a valid sample near the pose at all (its witnesses). Ties go to the candidate's order.
    The scores are computed for all of a tilt's candidates in one call."""
    poses = [pose.se3() for pose in candidates]
    near = [c for c, M in enumerate(poses) if np.linalg.norm(vp.position - M.translation) <= reach_m]
    ranked = []
    for tilt in sorted({candidates[c].tilt for c in near}):
        cs = [c for c in near if candidates[c].tilt == tilt]
        # Row vectors: base = Rᵀ (world - t) is (world - t) @ R.
        p = np.array([(vp.position - poses[c].translation) @ poses[c].rotation for c in cs])
        d = np.array([vp.approach @ poses[c].rotation for c in cs])
        cmap = maps[tilt]
        gap, plain = (cmap.score(p, d, acceptance_deg, g) for g in (max_gap_m, 0.0))
        for i, c in enumerate(cs):
            witness = cmap.witness_seeds(p[i], d[i], acceptance_deg, k=1)
            ranked.append((-float(gap[i]), -float(plain[i]), 0 if len(witness) else 1, c))
    return [c for *_, c in sorted(ranked)[:k]]
