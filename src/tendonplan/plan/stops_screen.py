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
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from tendonplan.plan.capability import CapabilityMap
from tendonplan.plan.targets import Viewpoint
from tendonplan.scene.collision import CarrierPose, CollisionWorld

CHUNK = 8  # samples checked per call of the collision world: most free pairs stop at the first
DEFAULT_GAP_M = 0.06  # the neighbourhood searched when the preset has no sample gap (StopsParams)


class SampleScreen:
    """Up to `keep` collision-free valid samples near each viewpoint at a stop, nearest first,
    out of the `max_samples` nearest valid samples of the stop's map (module docstring)."""

    def __init__(self, maps: Mapping[float, CapabilityMap], gap_m: float, acceptance_deg: float,
                 max_samples: int = 32, keep: int = 2) -> None:
        self.maps, self.gap_m, self.acceptance_deg = maps, gap_m, acceptance_deg
        self.max_samples, self.keep = max_samples, keep
        self.checked = 0  # configurations checked against the scene, in all

    def free_samples(self, world: CollisionWorld, pose: CarrierPose,
                     viewpoints: Sequence[Viewpoint]) -> list[np.ndarray]:
        """Per viewpoint the free samples' configurations (k, n), k ≤ keep, with the world at
        the stop (its base must be `pose`)."""
        if world.base != pose:
            raise ValueError(f"the collision world stands at {world.base}, not at {pose}")
        samples = self.maps[pose.tilt].samples
        M = pose.se3()
        out = []
        for vp in viewpoints:
            # Row vectors: base = Rᵀ (world - t) is (world - t) @ R.
            rows = samples.near((vp.position - M.translation) @ M.rotation, vp.approach @ M.rotation,
                                self.acceptance_deg, self.gap_m)[: self.max_samples]
            out.append(self._free(world, samples.configurations(rows)))
        return out

    def _free(self, world: CollisionWorld, Q: np.ndarray) -> np.ndarray:
        free: list[np.ndarray] = []
        for start in range(0, len(Q), CHUNK):
            block = Q[start : start + CHUNK]
            self.checked += len(block)
            free.extend(block[~world.collides_many(block)])
            if len(free) >= self.keep:
                break
        return np.array(free[: self.keep]).reshape(-1, Q.shape[1])
