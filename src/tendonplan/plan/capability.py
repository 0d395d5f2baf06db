"""A capability map of the arm (as in Reuleaux): which probe poses valid configurations reach.

One map per robot, validity settings and tilt, in the arm's base frame. A carrier pose is
world_T_base = Trans(x, y, z) · Rz(yaw) · Rx(tilt), so gravity in the base frame is
g_base = Rx(tilt)ᵀ (0, 0, -9.81) m/s² whatever x, y, z and yaw are: the map depends on the tilt
only, and one map per allowed tilt serves every stop.

Build: draw `samples` configurations uniformly in the coordinate box (so within limits), take
each one's probe tip p and probe axis z (the tip frame's +Z, pointing at the jacket) in the base
frame, and count it in the cell (voxel of p) × (direction bin of z). A sample is valid when it is
non-singular (σmin of the tip position Jacobian ≥ sigma_required) and tension-feasible (the exact
max-margin statics test keeps every tension ≥ tension_margin_n inside its limits) under g_base and
the probe's contact force F_base = -contact_force_n · z (the jacket pushes back along the axis).
Self-collision and the scene are not in the map: the stops stage confirms with the scene IK.
The sampling and the counting into cells are plan/capability_build.py.

Score of a pose (p, d) with acceptance θ: the best valid share valid/count over the cells within
the map's resolution of it, i.e. the 3 × 3 × 3 voxels around p's voxel × every bin whose centre is
within θ + r of d (r the bins' covering radius). Those cells hold every sample whose tip is within
voxel_m of p on each axis and whose axis is within θ of d, so a score of 0 means that no valid
sample lies within that resolution: the IK need not be tried.

Sample gap. That resolution is coarse, so `score(..., max_gap_m=g)` also asks for a valid sample
near the pose itself (plan/capability_samples.py): the map keeps every valid sample's tip and axis
(float32, 24 bytes a valid sample) and its index in the draw (8 bytes), from which its
configuration is drawn again on demand.

Storage is sparse: sorted flat cell indices c = voxel · D + bin with per-cell counts, valid counts
and one witness (the index of a valid sample, regenerated on demand from the seed; `CellCounts`,
plan/capability_build.py). Scoring uses a dense copy of the valid shares over the box of valid
voxels, dilated by one voxel on every axis (a separable 3 × 3 × 3 max filter), so one query costs
one voxel row and one D-vector of dots.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import time
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tendonplan.config import (
    Checked,
    atomic_path,
    available_memory_bytes,
    checked,
    fits_memory,
    ge,
    gt,
    integer,
    le,
    memory_complaint,
)
from tendonplan.errors import UserInputError
from tendonplan.plan.capability_bins import DirectionBins, VoxelGrid
from tendonplan.plan.capability_build import (
    SAMPLE_CHUNK,
    CellCounts,
    ProgressFn,
    _Sampler,
    draw_configurations,
)
from tendonplan.plan.capability_samples import ValidSamples
from tendonplan.robot.joints import joint_kind
from tendonplan.robot.model import STANDARD_GRAVITY, Robot

FORMAT_VERSION = 3  # of the cache file: bump when the arrays or their meaning change
QUERY_CHUNK = 1 << 14  # poses per block of `score`: bounds its (N, D) arrays
SHARE_SCALE = 65535  # dense scores are uint16, rounded up so that a positive share stays positive
MAX_CONTACT_FORCE_N = 1e6  # as the IK's bound on a tip force
# Peak bytes per sample held while building: the block's batch kinematics and statics (3.5 KiB
# measured for 7 joints, see plan/ik_params.py) are per block; per sample only its cell entry stays
# (int64 cell, two int32 counts, int64 witness), twice while blocks are merged, and its tip and
# axis (six float32) and its index (int64) if it is valid, twice while they are joined.
BLOCK_BYTES = SAMPLE_CHUNK * 4096
CELL_BYTES = 2 * 24 + 2 * (24 + 8)


def _build_memory(p: CapabilityParams) -> tuple[float, str]:
    return BLOCK_BYTES + p.samples * CELL_BYTES, "the capability map's samples"


@dataclass(frozen=True)
class CapabilityParams(Checked):
    """Resolution and sampling of a capability map (a [capability] preset table later).

    Defaults from benchmarks/capability.py (paper arm, tilt 45°, 2° acceptance, 58 IK-solved
    poses): 5 cm voxels and 256 bins (covering radius 9.8°); the map scores every IK answer > 0
    from 1e6 samples (12 s to build on 2 cores, 15 MiB), but misses 1 of 58 with 1e5 or 3e5:
    conservative only as far as the samples are dense near the edge of the valid set.
    """

    voxel_m: float = checked(0.05, gt(0.0), le(1.0))  # side of a voxel in the base frame
    direction_bins: int = checked(256, integer, ge(8), le(100_000))  # bins on the sphere
    samples: int = checked(1_000_000, integer, ge(1), le(10**9), fits_memory(_build_memory))
    seed: int = checked(0, integer, ge(0))  # numpy's generators refuse negative seeds


@dataclass(frozen=True)
class ValiditySettings:
    """What makes a sample valid, besides the coordinate limits (units in the names)."""

    tilt_rad: float
    sigma_required: float
    tension_margin_n: float
    contact_force_n: float

    def __post_init__(self) -> None:
        for name, lo, hi in (("tilt_rad", -4 * math.pi, 4 * math.pi), ("sigma_required", 0.0, 1e3),
                             ("tension_margin_n", 0.0, 1e9), ("contact_force_n", 0.0, MAX_CONTACT_FORCE_N)):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and lo <= value <= hi):
                raise UserInputError(f"capability map: {name} must be a finite number in "
                                     f"[{lo:g}, {hi:g}], got {value!r}")


class CapabilityMap:
    """Sampled capability of one robot at one tilt and validity setting, in the base frame."""

    def __init__(self, *, key: str, params: CapabilityParams, settings: ValiditySettings,
                 reach_m: float, lower: np.ndarray, upper: np.ndarray, cells: CellCounts,
                 totals: dict[str, int], build_s: float, valid_poses: np.ndarray,
                 valid_index: np.ndarray) -> None:
        self.key = key
        self.params = params
        self.settings = settings
        self.reach_m = reach_m
        self.lower, self.upper = lower, upper
        self.grid = VoxelGrid.around(reach_m, params.voxel_m)
        self.bins = DirectionBins(params.direction_bins)
        self._cells = cells
        self.totals = totals
        self.build_s = build_s
        self._dense: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._centres32 = self.bins.centres.astype(np.float32)
        self._witness_q: np.ndarray | None = None  # (C, n) the witnesses' q, drawn on first use
        # Each valid sample's tip and axis (base frame) and index in the draw.
        self.samples = ValidSamples(valid_poses, valid_index, self.configurations, self.bins.radius_rad)

    # --- building ---------------------------------------------------------------------------

    @classmethod
    def build(cls, robot: Robot, *, tilt_rad: float, sigma_required: float, tension_margin_n: float,
              contact_force_n: float = 0.0, params: CapabilityParams | None = None,
              progress: ProgressFn | None = None) -> CapabilityMap:
        """Sample the robot's configurations and bin them (module docstring).

        Args:
            robot: any Robot; its own mount is ignored, the base is tilted by Rx(tilt_rad).
            tilt_rad: tilt of the base about the carrier's forward axis (rad).
            sigma_required: smallest admissible σmin of the tip position Jacobian (m/rad).
            tension_margin_n: required distance of every tension from both limits (N); a robot
                without cables has no tension test.
            contact_force_n: the probe's push along its axis (N), 0 for non-contact sensing.
            params: resolution and sampling; CapabilityParams() by default.
            progress: called with (samples done, samples) after every block.
        """
        return cls.build_tilts(robot, tilts_rad=[tilt_rad], sigma_required=sigma_required,
                               tension_margin_n=tension_margin_n, contact_force_n=contact_force_n,
                               params=params, progress=progress)[0]

    @classmethod
    def build_tilts(cls, robot: Robot, *, tilts_rad: Sequence[float], sigma_required: float,
                    tension_margin_n: float, contact_force_n: float = 0.0,
                    params: CapabilityParams | None = None,
                    progress: ProgressFn | None = None) -> list[CapabilityMap]:
        """`build` for each tilt, from one pass over the samples: the maps of one robot share
        everything but gravity's load and the tension test (plan/capability_build.py), and each
        is the map `build` makes for its tilt. `build_s` is the pass's time, shared."""
        params = params or CapabilityParams()
        settings = [ValiditySettings(float(t), float(sigma_required), float(tension_margin_n),
                                     float(contact_force_n)) for t in tilts_rad]
        # As many maps a pass as fit in memory (the parameters' own check passed one).
        need, _ = _build_memory(params)
        at_once = max(1, int((available_memory_bytes() - BLOCK_BYTES) // (need - BLOCK_BYTES)))
        maps = []
        for first in range(0, len(settings), at_once):
            group = settings[first : first + at_once]
            t0 = time.perf_counter()
            sampled = _Sampler(robot, group, params).run(progress)
            build_s = time.perf_counter() - t0
            maps += [cls(key=cache_key(robot, s, params), params=params, settings=s,
                         reach_m=float(robot.reach_m), lower=robot.lower.copy(), upper=robot.upper.copy(),
                         cells=m.cells(), totals=m.totals, build_s=build_s, valid_poses=m.valid_poses(),
                         valid_index=m.valid_index()) for s, m in zip(group, sampled, strict=True)]
        return maps

    @classmethod
    def load_or_build(cls, robot: Robot, *, tilt_rad: float, sigma_required: float,
                      tension_margin_n: float, contact_force_n: float = 0.0,
                      params: CapabilityParams | None = None, cache_dir: Path | None = None,
                      progress: ProgressFn | None = None) -> CapabilityMap:
        """The cached map for these inputs if there is one, else build it and cache it."""
        return cls.load_or_build_tilts(robot, tilts_rad=[tilt_rad], sigma_required=sigma_required,
                                       tension_margin_n=tension_margin_n, contact_force_n=contact_force_n,
                                       params=params, cache_dir=cache_dir, progress=progress)[tilt_rad]

    @classmethod
    def load_or_build_tilts(cls, robot: Robot, *, tilts_rad: Sequence[float], sigma_required: float,
                            tension_margin_n: float, contact_force_n: float = 0.0,
                            params: CapabilityParams | None = None, cache_dir: Path | None = None,
                            progress: ProgressFn | None = None) -> dict[float, CapabilityMap]:
        """tilt -> map: the cached ones, and the others built together (`build_tilts`) and cached."""
        params = params or CapabilityParams()
        folder = cache_dir or default_cache_dir()

        def path(tilt: float) -> Path:
            settings = ValiditySettings(float(tilt), float(sigma_required), float(tension_margin_n),
                                        float(contact_force_n))
            return folder / f"capability_{cache_key(robot, settings, params)}.npz"

        maps = {tilt: cls.load(path(tilt)) for tilt in tilts_rad}
        missing = [tilt for tilt, m in maps.items() if m is None]
        if missing:
            built = cls.build_tilts(robot, tilts_rad=missing, sigma_required=sigma_required,
                                    tension_margin_n=tension_margin_n, contact_force_n=contact_force_n,
                                    params=params, progress=progress)
            for tilt, cmap in zip(missing, built, strict=True):
                cmap.save(path(tilt))
                maps[tilt] = cmap
        return {tilt: m for tilt, m in maps.items() if m is not None}

    # --- the disk cache ---------------------------------------------------------------------

    def save(self, path: Path) -> Path:
        """Write the map as one .npz (arrays + a JSON header), atomically."""
        meta = {"format": FORMAT_VERSION, "key": self.key, "params": dataclasses.asdict(self.params),
                "settings": dataclasses.asdict(self.settings), "reach_m": self.reach_m,
                "totals": self.totals, "build_s": self.build_s}
        c = self._cells
        with atomic_path(path) as tmp, open(tmp, "wb") as out:
            np.savez(out, meta=np.array(json.dumps(meta)), lower=self.lower, upper=self.upper,
                     cells=c.cells, count=c.count, valid=c.valid, witness=c.witness,
                     valid_poses=self.samples.poses, valid_index=self.samples.index)
        return Path(path)

    @classmethod
    def load(cls, path: Path) -> CapabilityMap | None:
        """The map in `path`, or None if there is none or it is unreadable or of another format."""
        try:
            with np.load(path, allow_pickle=False) as data:
                meta = json.loads(str(data["meta"]))
                if meta.get("format") != FORMAT_VERSION:
                    return None
                arrays = {k: data[k] for k in ("lower", "upper", "cells", "count", "valid", "witness",
                                               "valid_poses", "valid_index")}
        except (OSError, KeyError, ValueError, zipfile.BadZipFile, EOFError):
            return None  # a missing, partial or foreign file: rebuild
        cells = CellCounts(arrays["cells"], arrays["count"], arrays["valid"], arrays["witness"])
        return cls(key=meta["key"], params=CapabilityParams(**meta["params"]),
                   settings=ValiditySettings(**meta["settings"]), reach_m=float(meta["reach_m"]),
                   lower=arrays["lower"], upper=arrays["upper"], cells=cells,
                   totals={k: int(v) for k, v in meta["totals"].items()}, build_s=float(meta["build_s"]),
                   valid_poses=arrays["valid_poses"], valid_index=arrays["valid_index"])

    # --- queries ----------------------------------------------------------------------------

    @property
    def cells(self) -> np.ndarray:
        """Sorted flat cell indices (C,) = voxel · direction_bins + bin."""
        return self._cells.cells

    @property
    def count(self) -> np.ndarray:
        return self._cells.count

    @property
    def valid(self) -> np.ndarray:
        return self._cells.valid

    @property
    def witness(self) -> np.ndarray:
        """Per cell the index of its first valid sample (-1 if none); see `configurations`."""
        return self._cells.witness

    @property
    def valid_poses(self) -> np.ndarray:
        """Every valid sample's tip and axis (V, 6) float32, base frame."""
        return self.samples.poses

    def cell_pose(self, cell: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Voxel centres (N, 3) m and bin centres (N, 3) of flat cell indices, base frame."""
        cell = np.asarray(cell, dtype=np.int64)
        D = len(self.bins)
        return self.grid.centres(cell // D), self.bins.centres[cell % D]

    def configurations(self, sample_index: np.ndarray) -> np.ndarray:
        """The sampled configurations (k, n) with these indices, drawn again from the seed."""
        wanted = np.asarray(sample_index, dtype=np.int64)
        if wanted.size and (wanted.min() < 0 or wanted.max() >= self.params.samples):
            raise UserInputError(f"sample indices must be in [0, {self.params.samples})")
        out = np.empty((wanted.size, len(self.lower)))
        rng = np.random.default_rng(self.params.seed)
        last = int(wanted.max(initial=-1))
        for start in range(0, last + 1, SAMPLE_CHUNK):
            Q = draw_configurations(rng, self.lower, self.upper,
                                    min(SAMPLE_CHUNK, self.params.samples - start))
            here = (wanted >= start) & (wanted < start + len(Q))
            out[here] = Q[wanted[here] - start]
        return out

    def witness_seeds(self, base_p_tip: np.ndarray, base_d_approach: np.ndarray, acceptance_deg: float,
                      k: int = 3, direction_m: float = 0.3) -> np.ndarray:
        """Up to k valid sampled configurations (k, n) near one probe pose: the witnesses of the
        cells in the 3×3×3 voxels about it whose bin is within the cone (+ the bin radius),
        nearest first by voxel-centre distance + direction_m per unit of bin-centre chord. They
        are starts for the IK that the map has seen valid within its resolution of the pose."""
        p, d = _poses(base_p_tip, base_d_approach)
        p, d = p[0], d[0]
        D = len(self.bins)
        ijk, inside = self.grid.indices(p[None])
        if not inside[0]:
            return np.zeros((0, len(self.lower)))
        offsets = np.array(np.meshgrid(*[[-1, 0, 1]] * 3, indexing="ij")).reshape(3, -1).T
        near = ijk[0] + offsets
        near = near[np.all((near >= 0) & (near < self.grid.n), axis=1)]
        voxels = self.grid.flat(near)
        lo = np.searchsorted(self._cells.cells, voxels * D)
        hi = np.searchsorted(self._cells.cells, (voxels + 1) * D)
        rows = np.concatenate([np.arange(a, b) for a, b in zip(lo, hi, strict=True)]) if len(lo) else []
        rows = np.asarray(rows, dtype=np.int64)
        rows = rows[self._cells.witness[rows] >= 0]
        centre_p, centre_d = self.cell_pose(self._cells.cells[rows])
        cos_cone = math.cos(min(math.pi, math.radians(acceptance_deg) + self.bins.radius_rad))
        ok = centre_d @ d >= cos_cone - 1e-9
        rows, centre_p, centre_d = rows[ok], centre_p[ok], centre_d[ok]
        cost = np.linalg.norm(centre_p - p, axis=1) + direction_m * np.linalg.norm(centre_d - d, axis=1)
        best = rows[np.argsort(cost, kind="stable")[:k]]
        return self._witness_configurations()[best]

    def _witness_configurations(self) -> np.ndarray:
        """Every cell's witness q (C, n), NaN where a cell has none: one redraw of the samples."""
        if self._witness_q is None:
            has = self._cells.witness >= 0
            out = np.full((len(self._cells.cells), len(self.lower)), np.nan)
            out[has] = self.configurations(self._cells.witness[has])
            self._witness_q = out
        return self._witness_q

    def score(self, base_p_tip: np.ndarray, base_d_approach: np.ndarray,
              acceptance_deg: float, max_gap_m: float = 0.0) -> np.ndarray:
        """Best valid share (N,) in [0, 1] within the map's resolution of each pose (module
        docstring); 0 where no valid sample is near, and beyond the robot's reach.

        Args:
            base_p_tip: probe tip positions (N, 3) or (3,), base frame, m.
            base_d_approach: probe axes (N, 3) or (3,), pointing at the jacket (any length).
            acceptance_deg: the sensor's acceptance cone half-angle (deg).
            max_gap_m: > 0 also scores 0 where no valid sample lies within this of the tip and
                the cone of the axis (module docstring, "Sample gap"); 0 leaves that test out.
        """
        p, d = _poses(base_p_tip, base_d_approach)
        if not (math.isfinite(acceptance_deg) and 0.0 <= acceptance_deg <= 180.0):
            raise UserInputError(f"acceptance_deg must be in [0, 180], got {acceptance_deg!r}")
        out = np.zeros(len(p))
        if not self._cells.valid.any():
            return out
        # float32 dots: the threshold is lowered by far more than their rounding (conservative).
        cos_cone = math.cos(min(math.pi, math.radians(acceptance_deg) + self.bins.radius_rad)) - 1e-6
        for s in range(0, len(p), QUERY_CHUNK):
            block = slice(s, s + QUERY_CHUNK)
            out[block] = self._score_block(p[block], d[block], cos_cone)
        if max_gap_m > 0.0:
            scored = np.flatnonzero(out > 0.0)
            out[scored[~self.samples.near_any(p[scored], d[scored], acceptance_deg, max_gap_m)]] = 0.0
        return out

    def _score_block(self, p: np.ndarray, d: np.ndarray, cos_cone: float) -> np.ndarray:
        """Scores of a block: the dilated shares of p's voxel row, masked to the bins whose
        centre c has cᵀd ≥ cos(θ + r), maximised over the bins."""
        lo, shape, rows, shares = self._dense_shares()
        ijk, inside = self.grid.indices(p)
        local = ijk - lo
        inside &= np.all((local >= 0) & (local < shape), axis=1)
        inside &= np.einsum("ni,ni->n", p, p) <= self.reach_m**2
        local = np.where(inside[:, None], local, 0)
        row = rows[(local[:, 0] * shape[1] + local[:, 1]) * shape[2] + local[:, 2]]
        hit = np.flatnonzero(inside & (row >= 0))
        out = np.zeros(len(p))
        if hit.size:
            in_cone = d[hit].astype(np.float32) @ self._centres32.T >= cos_cone  # (H, D)
            # uint16 × bool stays uint16 (np.where with a Python 0 would widen to int64).
            out[hit] = (shares[row[hit]] * in_cone).max(axis=1) / SHARE_SCALE
        return out

    def _dense_shares(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(box corner (3,), box shape (3,), row per box voxel (-1: none), shares (R, D) uint16):
        the valid shares over the box of valid voxels ± 1, max-dilated by one voxel per axis."""
        if self._dense is None:
            self._dense = _dilated_shares(self._cells, self.grid, len(self.bins), self.params)
        return self._dense

    # --- summary ----------------------------------------------------------------------------

    def to_json(self) -> dict[str, Any]:
        c, t = self._cells, self.totals
        return {
            "key": self.key,
            "params": dataclasses.asdict(self.params),
            "tilt_deg": math.degrees(self.settings.tilt_rad),
            "sigma_required": self.settings.sigma_required,
            "tension_margin_n": self.settings.tension_margin_n,
            "contact_force_n": self.settings.contact_force_n,
            "reach_m": self.reach_m,
            "voxels_per_axis": self.grid.n,
            "direction_bin_radius_deg": math.degrees(self.bins.radius_rad),
            "cells": len(c.cells),
            "valid_cells": int(np.count_nonzero(c.valid)),
            "voxels": len(np.unique(c.cells // len(self.bins))),
            **{k: int(v) for k, v in t.items()},
            "valid_share": t["valid"] / max(1, t["samples"]),
            "build_s": self.build_s,
            "self_collision": "not checked (the scene IK confirms)",
        }


# --- scoring helpers -------------------------------------------------------------------------


def _dilated_shares(cells: CellCounts, grid: VoxelGrid, D: int, params: CapabilityParams
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    keep = cells.valid > 0
    flat, share = cells.cells[keep], cells.valid[keep] / cells.count[keep]
    ijk = grid.unflat(flat // D)
    lo = np.maximum(ijk.min(axis=0) - 1, 0)
    hi = np.minimum(ijk.max(axis=0) + 1, grid.n - 1)
    shape = hi - lo + 1
    need = 3.0 * float(np.prod(shape)) * D * 2  # the grid, one shifted copy, the compacted rows
    complaint = memory_complaint(need, "the capability map's score grid")
    if complaint is not None:
        raise UserInputError(f"capability map (voxel_m = {params.voxel_m:g}, direction_bins = "
                             f"{D}): {complaint}; use larger voxels or fewer bins")
    dense = np.zeros((*shape, D), dtype=np.uint16)
    local = ijk - lo
    dense[local[:, 0], local[:, 1], local[:, 2], flat % D] = np.ceil(share * SHARE_SCALE)
    for axis in range(3):  # the 3×3×3 max filter, one axis at a time
        dense = _dilate(dense, axis)
    dense = dense.reshape(-1, D)
    occupied = dense.any(axis=1)
    rows = np.where(occupied, np.cumsum(occupied) - 1, -1).astype(np.int64)
    return lo, shape, rows, np.ascontiguousarray(dense[occupied])


def _dilate(a: np.ndarray, axis: int) -> np.ndarray:
    """out[i] = max(a[i-1], a[i], a[i+1]) along `axis` (ends take what exists)."""
    out = a.copy()
    head = [slice(None)] * a.ndim
    tail = [slice(None)] * a.ndim
    head[axis], tail[axis] = slice(1, None), slice(None, -1)
    np.maximum(out[tuple(head)], a[tuple(tail)], out=out[tuple(head)])
    np.maximum(out[tuple(tail)], a[tuple(head)], out=out[tuple(tail)])
    return out


def _poses(base_p: Any, base_d: Any) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) positions and unit directions from user input, else UserInputError."""
    p = np.atleast_2d(np.asarray(base_p, dtype=float))
    d = np.atleast_2d(np.asarray(base_d, dtype=float))
    if p.ndim != 2 or p.shape[1] != 3 or d.shape != p.shape:
        raise UserInputError(f"positions and approaches must both be (N, 3), got {p.shape} and {d.shape}")
    if not (np.isfinite(p).all() and np.isfinite(d).all()):
        raise UserInputError("positions and approaches must be finite")
    d = d / np.maximum(np.abs(d).max(axis=1, keepdims=True), 1e-300)  # no overflow in the norm
    norm = np.linalg.norm(d, axis=1)
    if np.any(norm == 0.0):
        raise UserInputError(f"approach {int(np.argmin(norm))} is the zero vector")
    return p, d / norm[:, None]


# --- the cache key ---------------------------------------------------------------------------


def robot_fingerprint(robot: Robot) -> dict[str, Any]:
    """Everything of a robot a map depends on, as JSON data (its mount left out): joints, frames,
    inertias, coordinates and limits, the routing (cables and tension limits), tip, reach."""
    model = robot.model
    joints = []
    for j in range(1, model.njoints):
        kind, axis = joint_kind(model.joints[j])
        joints.append([model.names[j], int(model.parents[j]), kind, axis.tolist(),
                       model.jointPlacements[j].homogeneous.tolist()])
    frames = [[f.name, int(f.parentJoint), f.placement.homogeneous.tolist()] for f in model.frames]
    inertias = [[float(I.mass), I.lever.tolist(), I.inertia.tolist()] for I in model.inertias]
    routing = dataclasses.asdict(robot.routing) if robot.routing is not None else None
    return {"joints": joints, "frames": frames, "inertias": inertias, "E": robot.E.tolist(),
            "lower": robot.lower.tolist(), "upper": robot.upper.tolist(), "tip": robot.tip_frame,
            "routing": routing, "reach_m": robot.reach_m, "gravity_m_s2": STANDARD_GRAVITY}


def cache_key(robot: Robot, settings: ValiditySettings, params: CapabilityParams) -> str:
    data = {"format": FORMAT_VERSION, "robot": robot_fingerprint(robot),
            "settings": dataclasses.asdict(settings), "params": dataclasses.asdict(params)}
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:20]


def default_cache_dir() -> Path:
    """(TENDONPLAN_CACHE or XDG_CACHE_HOME or ~/.cache)/tendonplan/capability, as the IK's."""
    root = os.environ.get("TENDONPLAN_CACHE") or os.environ.get("XDG_CACHE_HOME")
    return (Path(root) if root else Path.home() / ".cache") / "tendonplan" / "capability"
