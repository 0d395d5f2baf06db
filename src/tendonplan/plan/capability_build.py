"""Building a capability map: configurations drawn in blocks, classified, counted into sparse cells.

The map (plan/capability.py) draws `samples` configurations uniformly in the coordinate box from
its seed, a block of SAMPLE_CHUNK at a time, and the same draws give its witnesses' and valid
samples' configurations again on demand. Each block is classified (non-singular, tension-feasible
under gravity and the contact force, both in the tilted base frame) and counted into cells: sorted
flat cell indices with per-cell counts, valid counts and one witness (`CellCounts`), the blocks'
counts merged now and then so that memory follows the cells.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from tendonplan.plan.capability_bins import DirectionBins, VoxelGrid
from tendonplan.plan.ik import _batch_verdict
from tendonplan.robot.batch import BatchKinematics
from tendonplan.robot.model import Robot

if TYPE_CHECKING:
    from tendonplan.plan.capability import CapabilityParams, ValiditySettings

SAMPLE_CHUNK = 8192  # configurations per block: build and witness regeneration use the same draws
ProgressFn = Callable[[int, int], None]


@dataclass
class CellCounts:
    """Sorted unique flat cells with their sample counts, valid counts and first valid sample."""

    cells: np.ndarray  # (C,) int64, voxel · D + bin
    count: np.ndarray  # (C,) int32
    valid: np.ndarray  # (C,) int32
    witness: np.ndarray  # (C,) int64 sample index of a valid sample, -1 if none

    @classmethod
    def of_samples(cls, cells: np.ndarray, valid: np.ndarray, first_index: int) -> CellCounts:
        uniq, inverse, count = np.unique(cells, return_inverse=True, return_counts=True)
        n_valid = np.bincount(inverse, weights=valid, minlength=len(uniq)).astype(np.int32)
        witness = np.full(len(uniq), -1, dtype=np.int64)
        rows = np.flatnonzero(valid)[::-1]  # reversed: the first valid sample is written last
        witness[inverse[rows]] = first_index + rows
        return cls(uniq, count.astype(np.int32), n_valid, witness)

    @classmethod
    def merged(cls, parts: list[CellCounts]) -> CellCounts:
        if not parts:
            empty = np.zeros(0, dtype=np.int64)
            return cls(empty, empty.astype(np.int32), empty.astype(np.int32), empty)
        cells = np.concatenate([p.cells for p in parts])
        uniq, inverse = np.unique(cells, return_inverse=True)
        count = np.bincount(inverse, np.concatenate([p.count for p in parts]), len(uniq))
        valid = np.bincount(inverse, np.concatenate([p.valid for p in parts]), len(uniq))
        witness = np.concatenate([p.witness for p in parts])
        big = np.iinfo(np.int64).max
        first = np.full(len(uniq), big, dtype=np.int64)
        np.minimum.at(first, inverse, np.where(witness >= 0, witness, big))
        return cls(uniq, count.astype(np.int32), valid.astype(np.int32),
                   np.where(first == big, -1, first))


def draw_configurations(rng: np.random.Generator, lower: np.ndarray, upper: np.ndarray, k: int) -> np.ndarray:
    """k configurations uniform in the box, as Robot.random_q draws them (same stream)."""
    return rng.uniform(lower, upper, size=(k, len(lower)))


class _Sampler:
    """Draws blocks of configurations for a robot mounted at Rx(tilt) and bins them."""

    def __init__(self, mounted: Robot, settings: ValiditySettings, params: CapabilityParams) -> None:
        self.robot = mounted
        self.settings = settings
        self.params = params
        self.batch = BatchKinematics(mounted)
        self.grid = VoxelGrid.around(mounted.reach_m, params.voxel_m)
        self.bins = DirectionBins(params.direction_bins)

    def run(self, progress: ProgressFn | None) -> tuple[CellCounts, dict[str, int], np.ndarray, np.ndarray]:
        """(cells, counts by test, every valid sample's tip and axis (V, 6) float32 and its
        index in the draw (V,) int64)."""
        rng = np.random.default_rng(self.params.seed)
        total = self.params.samples
        parts: list[CellCounts] = []
        poses: list[np.ndarray] = []
        index: list[np.ndarray] = []
        pending = 0
        totals = dict.fromkeys(("samples", "non_singular", "tension_feasible", "valid"), 0)
        for start in range(0, total, SAMPLE_CHUNK):
            Q = draw_configurations(rng, self.robot.lower, self.robot.upper, min(SAMPLE_CHUNK, total - start))
            cells, non_singular, feasible, tip_axis = self._classify(Q)
            valid = non_singular & feasible
            parts.append(CellCounts.of_samples(cells, valid, start))
            poses.append(tip_axis[valid].astype(np.float32))
            index.append(start + np.flatnonzero(valid))
            pending += len(parts[-1].cells)
            if pending > 4 * SAMPLE_CHUNK * 64:  # merge now and then: memory follows the cells
                parts, pending = [CellCounts.merged(parts)], len(parts[0].cells)
            for key, mask in (("non_singular", non_singular), ("tension_feasible", feasible),
                              ("valid", valid)):
                totals[key] += int(np.count_nonzero(mask))
            totals["samples"] += len(Q)
            if progress is not None:
                progress(start + len(Q), total)
        return (CellCounts.merged(parts), totals, np.concatenate(poses or [np.zeros((0, 6), np.float32)]),
                np.concatenate(index or [np.zeros(0, np.int64)]).astype(np.int64))

    def _classify(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Flat cells (N,), non-singular (N,), tension-feasible (N,) and tip and axis (N, 6),
        base frame, of a block."""
        v = _batch_verdict(self.robot, self.batch, Q)
        R = self.robot.mount.rotation  # the mount has no translation: base = Rᵀ world
        base_p, base_z = v.tips @ R, v.axes @ R
        margin = v.margin_n
        if self.settings.contact_force_n > 0.0 and self.robot.cables is not None:
            margin = self._contact_margins(Q, base_z)
        ijk, inside = self.grid.indices(base_p)
        if not inside.all():  # reach_m bounds every point of the arm: a tip outside is a bug
            raise AssertionError("a sampled tip lies outside the grid around reach_m")
        cells = self.grid.flat(ijk) * len(self.bins) + self.bins.of(base_z)
        return (cells, v.sigma_min >= self.settings.sigma_required,
                margin >= self.settings.tension_margin_n, np.hstack([base_p, base_z]))

    def _contact_margins(self, Q: np.ndarray, base_z: np.ndarray) -> np.ndarray:
        """Tension margins under gravity and F_base = -f z per sample.

        The load is linear in F, rhs(F) = rhs(0) + Σ_k F_k (rhs(e_k) - rhs(0)), and the batch
        statics take one force for the whole block: three unit loads give every sample its own.
        """
        st = self.batch.placements(Q)
        J_L, rhs0 = self.batch.balance_system(st)
        R = self.robot.mount.rotation
        force_base = -self.settings.contact_force_n * base_z
        rhs = rhs0.copy()
        for k in range(3):
            _, rhs_k = self.batch.balance_system(st, R[:, k])  # world force = base e_k
            rhs += force_base[:, k : k + 1] * (rhs_k - rhs0)
        _, margin, _ = self.robot.tension_solver.solve_batch(J_L, rhs)
        return margin
