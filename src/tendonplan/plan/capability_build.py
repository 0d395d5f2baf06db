"""Building a capability map: configurations drawn in blocks, classified, counted into sparse cells.

The map (plan/capability.py) draws `samples` configurations uniformly in the coordinate box from
its seed, a block of SAMPLE_CHUNK at a time, and the same draws give its witnesses' and valid
samples' configurations again on demand. Each block is classified (non-singular, tension-feasible
under gravity and the contact force, both in the tilted base frame) and counted into cells: sorted
flat cell indices with per-cell counts, valid counts and one witness (`CellCounts`), the blocks'
counts merged now and then so that memory follows the cells. The maps of several tilts are built
in one pass: a block's placements, σmin, cells and cable Jacobian are the same at every tilt.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from tendonplan.plan.capability_bins import DirectionBins, VoxelGrid
from tendonplan.robot.batch import BatchKinematics, BatchState, singular_values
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


def rx(angle_rad: float) -> np.ndarray:
    """Rotation about the base x axis (the carrier's forward axis) by angle_rad."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def draw_configurations(rng: np.random.Generator, lower: np.ndarray, upper: np.ndarray, k: int) -> np.ndarray:
    """k configurations uniform in the box, as Robot.random_q draws them (same stream)."""
    return rng.uniform(lower, upper, size=(k, len(lower)))


class _Sampler:
    """Draws blocks of configurations and bins them for maps of one robot at several tilts.

    The joint placements, σmin, the tip and axis in the base frame (so the cells) and the statics'
    cable Jacobian do not depend on the mount: a block computes them once, and each tilt only its
    gravity load and the tension test."""

    def __init__(self, robot: Robot, settings: list[ValiditySettings], params: CapabilityParams) -> None:
        if len({(s.sigma_required, s.tension_margin_n, s.contact_force_n) for s in settings}) > 1:
            raise ValueError("one pass builds maps that differ in their tilt only")
        self.settings = settings
        self.params = params
        self.robot = robot
        self.batches = [BatchKinematics(robot.with_mount(pin.SE3(rx(s.tilt_rad), np.zeros(3))))
                        for s in settings]
        self.grid = VoxelGrid.around(robot.reach_m, params.voxel_m)
        self.bins = DirectionBins(params.direction_bins)

    def run(self, progress: ProgressFn | None) -> list[SampledMap]:
        """One SampledMap per tilt, in the order of the settings."""
        rng = np.random.default_rng(self.params.seed)
        total = self.params.samples
        maps = [SampledMap() for _ in self.settings]
        for start in range(0, total, SAMPLE_CHUNK):
            Q = draw_configurations(rng, self.robot.lower, self.robot.upper, min(SAMPLE_CHUNK, total - start))
            block = self._block(Q)
            for sampled, settings, batch in zip(maps, self.settings, self.batches, strict=True):
                feasible = self._margins(batch, block) >= settings.tension_margin_n
                sampled.add(start, block, block.sigma_min >= settings.sigma_required, feasible)
            if progress is not None:
                progress(start + len(Q), total)
        return maps

    def _block(self, Q: np.ndarray) -> _Block:
        """What every tilt shares of a block: placements, σmin, tip and axis, cells, J_L."""
        batch = self.batches[0]
        st = batch.placements(Q)
        sigma = singular_values(batch.tip_jacobians(st))[:, -1]
        base_p, base_z = batch.tip_base(st), batch.tip_axis_base(st)
        ijk, inside = self.grid.indices(base_p)
        if not inside.all():  # reach_m bounds every point of the arm: a tip outside is a bug
            raise AssertionError("a sampled tip lies outside the grid around reach_m")
        cells = self.grid.flat(ijk) * len(self.bins) + self.bins.of(base_z)
        J_L = contact = None
        if self.robot.cables is not None:
            J_L = batch.balance_jacobian(st)
            force_n = self.settings[0].contact_force_n  # the jacket pushes back along the axis
            contact = batch.force_rhs(st, -force_n * base_z) if force_n > 0.0 else None
        return _Block(st, sigma, np.hstack([base_p, base_z]), cells, J_L, contact)

    def _margins(self, batch: BatchKinematics, block: _Block) -> np.ndarray:
        """Tension margins (N,) under the tilt's gravity and the block's contact loads."""
        if block.J_L is None:
            return np.full(len(block.cells), math.inf)
        rhs = batch.gravity_rhs(block.st)
        if block.contact_rhs is not None:
            rhs += block.contact_rhs
        _, margin, _ = self.robot.tension_solver.solve_batch(block.J_L, rhs)
        return margin


@dataclass
class _Block:
    st: BatchState
    sigma_min: np.ndarray  # (N,)
    tip_axis: np.ndarray  # (N, 6) tip and probe axis in the base frame
    cells: np.ndarray  # (N,) flat cells
    J_L: np.ndarray | None  # (N, m, n), None for a robot without cables
    contact_rhs: np.ndarray | None  # (N, n) the contact force's loads, None without a force or cables


@dataclass
class SampledMap:
    """One tilt's samples as they are counted: cells, totals, every valid sample's pose and index."""

    parts: list[CellCounts] = field(default_factory=list)
    poses: list[np.ndarray] = field(default_factory=list)
    index: list[np.ndarray] = field(default_factory=list)
    pending: int = 0
    totals: dict[str, int] = field(default_factory=lambda: dict.fromkeys(
        ("samples", "non_singular", "tension_feasible", "valid"), 0))

    def add(self, start: int, block: _Block, non_singular: np.ndarray, feasible: np.ndarray) -> None:
        valid = non_singular & feasible
        self.parts.append(CellCounts.of_samples(block.cells, valid, start))
        self.poses.append(block.tip_axis[valid].astype(np.float32))
        self.index.append(start + np.flatnonzero(valid))
        self.pending += len(self.parts[-1].cells)
        if self.pending > 4 * SAMPLE_CHUNK * 64:  # merge now and then: memory follows the cells
            self.parts = [CellCounts.merged(self.parts)]
            self.pending = len(self.parts[0].cells)
        for key, mask in (("non_singular", non_singular), ("tension_feasible", feasible), ("valid", valid)):
            self.totals[key] += int(np.count_nonzero(mask))
        self.totals["samples"] += len(valid)

    def cells(self) -> CellCounts:
        return CellCounts.merged(self.parts)

    def valid_poses(self) -> np.ndarray:
        """Every valid sample's tip and axis (V, 6) float32, base frame."""
        return np.concatenate(self.poses or [np.zeros((0, 6), np.float32)])

    def valid_index(self) -> np.ndarray:
        """Every valid sample's index in the draw (V,) int64."""
        return np.concatenate(self.index or [np.zeros(0, np.int64)]).astype(np.int64)
