"""Find the cables in a tunnel scan: centre lines, radii, joint sleeves, readable ids.

The stage that lets a scan alone be a scene. Cables run roughly along the tunnel, so:

1. *Frame.* The tunnel's centre line from the scan (`extract_frame`): s along, l across, z up.
2. *Detect.* Slabs across the axis every `slab_step_m`; in each, a Hough vote for circles
   (`extract_fit.CircleVote`) finds jackets, half-seen ones included.
3. *Link.* Circles of neighbouring slabs are joined into tracks along the tunnel through a
   KD-tree on the predicted centres (position plus the track's slope, so drops and bends follow).
4. *Fit.* Every `fit_step_m` along a track, the scan points near its axis are projected on the
   plane across the cable's own tangent and fitted by a robust geometric circle (Cauchy loss),
   first with a free radius, then with the cable's radius held (a far better centre for a
   jacket seen from one side), inside a joint sleeve with the sleeve's.
5. *Judge.* A cross-section is a cable only if its inliers cover an arc, fit the circle within
   the noise, leave the inside empty (a solid jacket hides it) and the band just outside
   nearly so (a corner or a bracket edge fills it), and its radius is plausible. Runs of such
   sections shorter than `min_length_m` are structure, not cables, and are dropped.
6. *Grow.* Each run is followed past its ends, a cross-section at a time across its own
   tangent, through the drops and bends the slabs lose (`extract_grow`).
7. *Name.* Side (L/R of the tunnel's axis, looking along +s), tier counted from the floor
   (tiers are the rest heights of all cables, found together), position on the tier from the
   wall (A nearest): `L2-C`, like the built-in scenes (`extract_assemble`).

Everything the stage is unsure of goes into `Extraction.unsure` with a place and a reason.

This module holds the parameters, the result, the input checks and the stage itself with its
passes over the tracks (detection, linking, the batched fits on threads). The cross-sections
(the points near each track, gathered, fitted and judged; the runs they make) are in
`extract_section`, the circle geometry under them in `extract_fit`, the following of the ends
in `extract_grow`, and the assembly into `Cable` records with their ids in `extract_assemble`.
"""
from __future__ import annotations

import itertools
import math
import os
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from scipy.spatial import cKDTree

from tendonplan.config import LENGTH, Checked, above, checked, ge, gt, le, lt
from tendonplan.errors import UserInputError
from tendonplan.scene.cables import Cable
from tendonplan.scene.extract_assemble import AssembleParams, Section, assemble
from tendonplan.scene.extract_fit import CircleVote, HoughParams
from tendonplan.scene.extract_frame import TunnelFrame, estimate_frame
from tendonplan.scene.extract_grow import _grow
from tendonplan.scene.extract_section import (
    _assign,
    _fit_and_judge,
    _gather,
    _Gathered,
    _held_radius,
    _Near,
    _plane_basis,
    _runs,
    _smooth_line,
    _tangents,
)
from tendonplan.scene.scan import ScanError, is_mesh_file, load_mesh, read_cloud_chunks

DEFAULT_VOLTAGE_KV = 220.0  # single-core XLPE in the built-in scenes; not measurable from a scan
MAX_SLOPE = 1.5  # of a track across or up the tunnel per metre along it (a drop at 56°)
OCCUPANCY_BITMAP_MAX = 400_000_000  # voxels (bytes) a spacing estimate may flag in one array
# Rows per chunk where a pass over the scan would otherwise make scan-sized temporaries: each
# new one of those is fresh memory from the kernel, and a page fault costs ~100 µs on these VMs
# (a 17 M-point extraction spent 45 s of its 86 in the kernel, most of it faulting).
CHUNK_ROWS = 1 << 20
FIT_BATCH_POINTS = 1 << 19  # cross-section points fitted at once: temporaries of 4 MB each
_FRACTION = (ge(0.0), le(1.0))
T = TypeVar("T")
R = TypeVar("R")


class NoCablesFound(UserInputError):
    """A scan in which no cable could be found: exit code 3 (the input was readable)."""

    exit_code = 3


class ScanTooSparse(ScanError):
    """A scan whose points lie too far apart to fit circles to; the message says the spacing."""


@dataclass(frozen=True)
class ExtractParams(Checked):
    """How cables are found in a scan (m, deg); the defaults suit 0.02-0.2 m jackets, 1 cm noise."""

    radius_min_m: float = checked(0.03, *LENGTH)  # thinner "cables" are conduits or wiring
    radius_max_m: float = checked(0.2, *LENGTH, above("radius_min_m"))  # joint sleeves included
    slab_step_m: float = checked(0.1, *LENGTH)  # detection slabs along the tunnel
    slab_thickness_m: float = checked(0.1, *LENGTH)
    pixel_m: float = checked(0.015, *LENGTH)  # of the Hough vote: about the range noise
    min_ring_share: float = checked(0.33, gt(0.0), le(1.0))  # of a ring's pixels seen, to be a candidate
    # ... or this much, for any radius but the smallest: at 2.5 mm noise a jacket seen over 140°
    # (the shield's inner middle-tier phases, between two mast heights) scores 0.26-0.36. At or
    # above min_ring_share it changes nothing.
    weak_ring_share: float = checked(0.25, gt(0.0), le(1.0))
    link_gate_m: float = checked(0.06, *LENGTH)  # predicted centre to the next slab's circle
    max_gap_m: float = checked(0.45, ge(0.0), le(100.0))  # unseen cable bridged (brackets, posts)
    fit_step_m: float = checked(0.05, *LENGTH)  # cross-sections along each cable
    fit_half_length_m: float = checked(0.05, *LENGTH)  # points within this of a cross-section join it
    noise_scale_m: float = checked(0.01, gt(0.0), le(1.0))  # robust-loss scale: the range noise expected
    gather_m: float = checked(0.05, *LENGTH)  # points this far off the jacket first guessed join a fit
    min_points: int = checked(15, ge(3))
    min_arc_deg: float = checked(60.0, gt(0.0), le(360.0))  # a jacket seen over less is not judged
    max_rms_m: float = checked(0.02, *LENGTH)  # inlier residual RMS of a cable's cross-section
    max_interior: float = checked(0.15, *_FRACTION)  # points inside the jacket per inlier
    max_shell: float = checked(0.6, ge(0.0), le(100.0))  # points just outside it per inlier
    # mean direction of a jacket's seen points, towards the tunnel axis (cos); -1 turns it off
    min_facing: float = checked(-0.2, ge(-1.0), le(1.0))
    min_length_m: float = checked(0.5, *LENGTH)  # shorter runs are structure
    sleeve_ratio: float = checked(1.4, gt(1.0), le(10.0))  # a joint sleeve is this much thicker
    sleeve_min_length_m: float = checked(0.4, *LENGTH)
    sleeve_max_length_m: float = checked(3.0, *LENGTH, above("sleeve_min_length_m"))
    max_point_spacing_m: float = checked(0.03, *LENGTH)  # sparser scans cannot carry circle fits
    mesh_spacing_m: float = checked(0.01, *LENGTH)  # surface sampling of a mesh scan
    simplify_m: float = checked(0.002, ge(0.0), le(1.0))  # centre-line polyline tolerance
    edge_m: float = checked(0.3, ge(0.0), lt(100.0))  # a cable ending this near the scan's end runs out
    seed: int = checked(0, ge(0))


@dataclass
class Extraction:
    """What the extraction found: cables, per cable its fit figures, and where it is unsure."""

    cables: tuple[Cable, ...]
    sections: tuple[Section, ...]
    unsure: list[dict[str, Any]] = field(default_factory=list)
    points_used: int = 0
    point_spacing_m: float = 0.0
    wall_s: float = 0.0
    voltage_kv: float = DEFAULT_VOLTAGE_KV

    def summary(self) -> dict[str, Any]:
        """What `scene cables` prints: count, lengths, radii, residuals, joints, unsure places."""
        rows = []
        for c, sec in zip(self.cables, self.sections, strict=True):
            g = sec.good
            rows.append({
                "id": c.id, "length_m": round(c.length_m, 4), "radius_m": c.radius_m,
                "fit_rms_m": round(float(np.median(sec.rms_m[g])), 5),
                "arc_deg": round(float(np.median(sec.arc_deg[g])), 1),
                "fitted_share": round(float(g.mean()), 4),
                "joints": [{"s_m": j.s_m, "length_m": j.length_m, "radius_m": j.radius_m}
                           for j in c.joint],
            })
        return {"count": len(self.cables), "total_length_m": round(sum(c.length_m for c in self.cables), 3),
                "voltage_kv": self.voltage_kv, "points_used": self.points_used,
                "point_spacing_m": round(self.point_spacing_m, 4), "wall_s": round(self.wall_s, 2),
                "cables": rows, "unsure": self.unsure}


# --- input ------------------------------------------------------------------------------------


def load_scan_points(path: Path, params: ExtractParams | None = None) -> tuple[np.ndarray, int]:
    """Finite points (n, 3) float32 of a cloud file, or sampled from a mesh; and the rows read.
    A cloud that records its scanner origins (scan.ORIGIN_FIELDS) gives (n, 6): each point and
    its origin (NaN where not known)."""
    params = params or ExtractParams()
    if not path.is_file():
        raise ScanError(f"{path}: file not found")
    if is_mesh_file(path):
        mesh = load_mesh(path)
        count = math.ceil(mesh.area / params.mesh_spacing_m**2)
        if count > 60_000_000:
            raise ScanError(f"{path}: sampling {mesh.area:.0f} m² of mesh every "
                            f"{params.mesh_spacing_m} m needs {count} points; raise mesh_spacing_m")
        import trimesh

        pts, _ = trimesh.sample.sample_surface(mesh, count, seed=params.seed)
        return np.asarray(pts, dtype=np.float32), count
    parts, read = [], 0
    for chunk in read_cloud_chunks(path, with_origins=True):
        read += len(chunk)
        parts.append(chunk[np.isfinite(chunk[:, :3]).all(axis=1)].astype(np.float32))
    if read == 0:
        raise ScanError(f"{path}: empty point cloud (no points)")
    pts = np.concatenate(parts) if parts else np.empty((0, 3), np.float32)
    if len(pts) == 0:
        raise ScanError(f"{path}: all {read} points are NaN or infinite")
    return pts, read


def point_spacing_m(points: np.ndarray, voxel_m: float = 0.05) -> float:
    """Typical distance between neighbouring points on the scanned surfaces (m).

    A surface crossing a voxel of side v shows about v² of itself there, so n points in V
    occupied voxels lie about v·√(V/n) apart.
    """
    if len(points) < 2:
        return math.inf
    points = points[:, :3]  # a scan's origins, if it has them, are not surfaces
    lo = np.floor(points.min(axis=0) / voxel_m).astype(np.int64)
    span = np.floor(points.max(axis=0) / voxel_m).astype(np.int64) - lo + 1
    cells = int(np.prod(span))
    bitmap = cells <= OCCUPANCY_BITMAP_MAX  # a flag per voxel; else np.unique, which sorts
    seen = np.zeros(cells if bitmap else 0, dtype=bool)
    keys = []
    for i in range(0, len(points), CHUNK_ROWS):  # chunks: no scan-sized temporaries (see CHUNK_ROWS)
        idx = np.floor(points[i:i + CHUNK_ROWS] / voxel_m).astype(np.int64) - lo
        key = (idx[:, 0] * span[1] + idx[:, 1]) * span[2] + idx[:, 2]
        if bitmap:
            seen[key] = True
        else:
            keys.append(key)
    occupied = int(np.count_nonzero(seen)) if bitmap else len(np.unique(np.concatenate(keys)))
    return voxel_m * math.sqrt(occupied / len(points))


def check_density(points: np.ndarray, params: ExtractParams, where: str) -> float:
    """The scan's point spacing; a scan too sparse to carry circle fits raises ScanTooSparse."""
    spacing = point_spacing_m(points)
    if spacing > params.max_point_spacing_m:
        shown = "inf" if not math.isfinite(spacing) else f"{spacing:.3g}"
        raise ScanTooSparse(
            f"{where}: too sparse to find cables in: {len(points)} finite point(s), about {shown} m "
            f"apart; circle fits need a point every {params.max_point_spacing_m} m or closer on "
            "the jackets (max_point_spacing_m)")
    return spacing


# --- the stage --------------------------------------------------------------------------------


def extract_cables(points: np.ndarray, params: ExtractParams | None = None,
                   voltage_kv: float = DEFAULT_VOLTAGE_KV, where: str = "scan") -> Extraction:
    """Every cable run in the scan `points` (scene frame, m; rows with NaN in x, y, z are dropped):
    (n, 3), or (n, 6) with each point's scanner origin in columns 3-5 (NaN where not known),
    which the circle fits use to take the range noise along each ray.

    Raises ScanTooSparse for a scan too sparse to fit circles in, NoCablesFound when nothing
    in it passes for a cable.
    """
    started = time.perf_counter()
    params = params or ExtractParams()
    pts = np.asarray(points, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] not in (3, 6):
        raise ValueError(f"{where}: points must be (n, 3) or (n, 6) with origins, got {pts.shape}")
    finite = np.isfinite(pts[:, :3]).all(axis=1)
    if not finite.all():  # a copy only when something is dropped
        pts = pts[finite]
    # views, not copies: the sorted scan below copies them once (a 21 M-point scan's origins
    # and points are 0.5 GB together)
    xyz = pts[:, :3]
    origin = pts[:, 3:] if pts.shape[1] == 6 else None
    spacing = check_density(xyz, params, where)
    rng = np.random.default_rng(params.seed)
    frame = estimate_frame(xyz, rng)
    scan = _SortedScan.build(xyz, frame, origin)
    tracks = _link(_detect(scan, params), params)
    near = _assign(scan, tracks, params)
    sections = _fit_tracks(near, tracks, frame, params)
    pieces = _grow([p for sec in sections for p in _runs(sec, params)], scan, params)
    if not pieces:
        raise NoCablesFound(f"{where}: no cables found in {len(pts)} points: nothing along the "
                            f"tunnel fits a round jacket of radius {params.radius_min_m}.."
                            f"{params.radius_max_m} m over at least {params.min_length_m} m")
    ap = AssembleParams(params.fit_step_m, params.sleeve_ratio, params.sleeve_min_length_m,
                        params.sleeve_max_length_m, params.simplify_m, params.edge_m)
    cables, sections_out, unsure = assemble(pieces, frame, (float(scan.s[0]), float(scan.s[-1])), ap,
                                            voltage_kv)
    return Extraction(cables, sections_out, unsure, len(pts), spacing,
                      time.perf_counter() - started, voltage_kv)


def extract_cables_from_file(path: Path, params: ExtractParams | None = None,
                             voltage_kv: float = DEFAULT_VOLTAGE_KV) -> Extraction:
    """`extract_cables` on a cloud file (PLY, PCD, XYZ/CSV, NPY) or a mesh (sampled)."""
    params = params or ExtractParams()
    pts, _ = load_scan_points(path, params)
    return extract_cables(pts, params, voltage_kv, str(path))


@dataclass(frozen=True)
class _SortedScan:
    """The points sorted along the tunnel, with their tunnel coordinates and the frame."""

    xyz: np.ndarray  # (n, 3) float32
    s: np.ndarray  # (n,) float64, increasing
    l: np.ndarray  # (n,) float32
    frame: TunnelFrame
    origin: np.ndarray | None = None  # (n, 3) float32: where the scanner stood for each point

    @staticmethod
    def build(pts: np.ndarray, frame: TunnelFrame, origin: np.ndarray | None = None) -> _SortedScan:
        s = np.empty(len(pts))
        l = np.empty(len(pts), dtype=np.float32)
        step = 1 << 21  # chunks: the float64 temporaries stay small
        for i in range(0, len(pts), step):
            s[i:i + step], l[i:i + step] = frame.to_tunnel(pts[i:i + step, :2].astype(float))
        order = np.argsort(s, kind="stable")
        return _SortedScan(pts[order], s[order], l[order], frame,
                           None if origin is None else origin[order])

    def between(self, s0: float, s1: float) -> slice:
        return slice(int(np.searchsorted(self.s, s0)), int(np.searchsorted(self.s, s1)))


# --- detect and link --------------------------------------------------------------------------


def _detect(scan: _SortedScan, p: ExtractParams) -> list[tuple[float, np.ndarray]]:
    """(s, circles (m, 4): l, z, r, share) of every slab."""
    hp = HoughParams(p.pixel_m, p.radius_min_m, p.radius_max_m, p.min_ring_share, p.weak_ring_share)
    z = scan.xyz[:, 2]
    vote = CircleVote(np.array([scan.l.min(), z.min()], dtype=float),
                      np.array([scan.l.max(), z.max()], dtype=float), hp)

    def slab(s: float) -> tuple[float, np.ndarray]:
        part = scan.between(s - p.slab_thickness_m / 2, s + p.slab_thickness_m / 2)
        lz = np.column_stack([scan.l[part], scan.xyz[part, 2]]).astype(float)
        return float(s), vote.find(lz)

    return _in_threads(slab, list(np.arange(scan.s[0] + p.slab_step_m / 2, scan.s[-1], p.slab_step_m)))


THREADS = max(1, min(2, os.cpu_count() or 1))  # the machine: 2 cores


def _in_threads(fn: Callable[[T], R], items: list[T]) -> list[R]:
    """fn over items in order, on THREADS threads. The slab votes and the fit batches are
    independent, and their numpy and scipy.ndimage loops release the GIL. On an exception
    (Ctrl-C included) `Executor.map` cancels the items not started, so the pool is left at once."""
    if THREADS == 1 or len(items) < 2:
        return [fn(x) for x in items]
    with ThreadPoolExecutor(THREADS) as pool:
        return list(pool.map(fn, items))


@dataclass
class _Track:
    s: list[float]
    lzr: list[np.ndarray]
    slope: np.ndarray  # (dl/ds, dz/ds)

    def predict(self, s: float, reach_m: float) -> np.ndarray:
        """Where the track goes on to at s: its slope followed for at most reach_m past its last
        circle. Further on, across an occlusion, a slope set by a few noisy circles leads
        astray: at a drop of the 10 m rect scan one track's slope, taken from rack-edge circles
        beside its jacket, carried it 0.4 m on to the next cable's circles."""
        return self.lzr[-1][:2] + self.slope * min(s - self.s[-1], reach_m)


def _link(slabs: list[tuple[float, np.ndarray]], p: ExtractParams) -> list[_Track]:
    """Tracks of circles along the tunnel: each slab's circles matched to the open tracks' predicted
    centres (nearest first, through a KD-tree), unmatched ones opening tracks of their own."""
    open_: list[_Track] = []
    done: list[_Track] = []
    for s, circles in slabs:
        still = []
        for t in open_:
            (still if s - t.s[-1] <= p.max_gap_m + 1e-9 else done).append(t)
        open_ = still
        taken = np.zeros(len(circles), dtype=bool)
        if len(circles) and open_:
            tree = cKDTree(circles[:, :2])
            pred = np.array([t.predict(s, p.slab_step_m) for t in open_])
            gate = np.full(len(open_), p.link_gate_m)
            dist, idx = tree.query(pred, k=min(3, len(circles)), distance_upper_bound=float(gate.max()))
            dist, idx = np.atleast_2d(dist.T).T.reshape(len(open_), -1), idx.reshape(len(open_), -1)
            pairs = sorted((d, ti, ci) for ti in range(len(open_)) for d, ci in zip(dist[ti], idx[ti],
                                                                                     strict=True)
                           if d <= gate[ti])
            matched: set[int] = set()
            for _, ti, ci in pairs:
                if ti in matched or taken[ci]:
                    continue
                t, c = open_[ti], circles[ci]
                slope = np.clip((c[:2] - t.lzr[-1][:2]) / (s - t.s[-1]), -MAX_SLOPE, MAX_SLOPE)
                t.slope = 0.7 * t.slope + 0.3 * slope  # smoothed: one noisy centre does not steer it
                t.s.append(s)
                t.lzr.append(c[:3])
                matched.add(ti)
                taken[ci] = True
        open_ += [_Track([s], [c[:3]], np.zeros(2)) for c in circles[~taken]]
    tracks = done + open_
    # a track seen in few slabs is clutter: fitting it would cost and find nothing
    least = max(3, round(0.5 * p.min_length_m / p.slab_step_m))
    return [t for t in tracks if t.s[-1] - t.s[0] >= p.min_length_m / 2 and len(t.s) >= least]


# --- fit and judge ----------------------------------------------------------------------------


def _fit_tracks(nears: list[_Near], tracks: list[_Track], frame: TunnelFrame,
                p: ExtractParams) -> list[Section]:
    """Cross-sections along every track: a free-radius pass on the tracks' own lines, then a pass
    across the fitted lines' tangents with each cable's (or a sleeve's) radius held. Each pass
    fits the sections of all tracks at once."""
    jobs = []
    for near, t in zip(nears, tracks, strict=True):
        ts, lzr = np.asarray(t.s), np.asarray(t.lzr)
        s = np.arange(ts[0], ts[-1] + 1e-9, p.fit_step_m)
        if len(s) >= 3 and len(near.s) >= p.min_points:
            guess = np.column_stack([np.interp(s, ts, lzr[:, i]) for i in range(3)])
            centre = frame.to_scene(s, guess[:, 0], guess[:, 1])
            jobs.append((near, s, centre, guess[:, 2]))
    jobs = _screened(jobs, frame, p)
    first = _fit_pass(jobs, frame, p, held=False)
    second_jobs, firsts = [], []
    for (near, s, _, _), f in zip(jobs, first, strict=True):
        if f.good.sum() >= 3:
            second_jobs.append((near, s, _smooth_line(f.centre, f.good), _held_radius(f.radius, f.good, p)))
            firsts.append(f)
    second = _fit_pass(second_jobs, frame, p, held=True)
    return [Section(job[1], f2.centre, job[3], f2.rms, f2.arc_deg, f2.good & f1.good)
            for job, f1, f2 in zip(second_jobs, firsts, second, strict=True)]


SCREEN_EVERY = 4  # a track's sections fitted in its screen: every 4th


def _screened(jobs: list[tuple[_Near, np.ndarray, np.ndarray, np.ndarray]], frame: TunnelFrame,
              p: ExtractParams) -> list[tuple[_Near, np.ndarray, np.ndarray, np.ndarray]]:
    """The jobs worth a full first pass: those with two good fits among every SCREEN_EVERY-th
    section. Most candidate tracks are structure (a rack's edge makes circles in slab after
    slab) and none of their sections is good; a cable's are 85-100 % good."""
    # by distance to the circle, the scanner origins left out: the screen only tells cable from
    # structure, and the range residuals cost a third more
    sample = [(replace(near, origin=None), s[::SCREEN_EVERY], c[::SCREEN_EVERY], r[::SCREEN_EVERY])
              for near, s, c, r in jobs]
    screen = _fit_pass(sample, frame, p, held=False)
    return [job for job, f in zip(jobs, screen, strict=True) if f.good.sum() >= 2]


@dataclass(frozen=True)
class _Pass:
    centre: np.ndarray  # (k, 3) fitted, scene frame
    radius: np.ndarray
    rms: np.ndarray
    arc_deg: np.ndarray
    good: np.ndarray


def _fit_pass(jobs: list[tuple[_Near, np.ndarray, np.ndarray, np.ndarray]], frame: TunnelFrame,
              p: ExtractParams, held: bool) -> list[_Pass]:
    """One fit of the sections (s, guessed centres, radii) of every job, split back per job.
    Jobs are fitted together in batches of about FIT_BATCH_POINTS points (see CHUNK_ROWS)."""
    gathered = []
    for near, s, centre, radius in jobs:
        tangent = _tangents(centre)
        gathered.append((_gather(near, s, centre, tangent, radius, frame, p), tangent))
    batches: list[list[int]] = []
    batch: list[int] = []
    points = 0
    for i, (g, _) in enumerate(gathered):
        batch.append(i)
        points += len(g.q)
        if points >= FIT_BATCH_POINTS or i == len(jobs) - 1:
            batches.append(batch)
            batch, points = [], 0
    fitted = _in_threads(lambda b: _fit_batch([jobs[j] for j in b], [gathered[j] for j in b], frame, p, held),
                         batches)
    return [f for part in fitted for f in part]


def _fit_batch(jobs: list[tuple[_Near, np.ndarray, np.ndarray, np.ndarray]],
               gathered: list[tuple[_Gathered, np.ndarray]], frame: TunnelFrame,
               p: ExtractParams, held: bool) -> list[_Pass]:
    """The fits of some jobs' gathered sections at once."""
    offsets = np.cumsum([0] + [len(j[1]) for j in jobs])
    pts = _Gathered.joined([g for g, _ in gathered], offsets[:-1])
    s_all = np.concatenate([j[1] for j in jobs])
    centre = np.concatenate([j[2] for j in jobs])
    radius = np.concatenate([j[3] for j in jobs])
    tangent = np.concatenate([t for _, t in gathered])
    e1, e2 = _plane_basis(tangent)
    axis = frame.to_scene(s_all, np.zeros(len(s_all)), np.full(len(s_all), frame.mid_z)) - centre
    toward = np.column_stack([(axis * e1).sum(axis=1), (axis * e2).sum(axis=1)])
    judged = _fit_and_judge(pts, radius, toward, p, radius if held else None)
    fitted = centre + judged.centre_q[:, :1] * e1 + judged.centre_q[:, 1:] * e2
    return [_Pass(fitted[a:b], judged.radius[a:b], judged.rms[a:b], judged.arc_deg[a:b], judged.good[a:b])
            for a, b in itertools.pairwise(offsets)]
