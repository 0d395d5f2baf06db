"""Monte Carlo workspace: tip cloud, σmin and manipulability, self-collision, tension feasibility.

Configurations are drawn uniformly in the robot's coordinate box, in chunks; chunk k uses the
generator `default_rng([seed, k])`, so a run gives the same samples whatever the number of worker
processes. Each chunk is evaluated in batch (no Python loop per sample): placements once, then
tip and position Jacobian (σmin, w = Π σ_i), self-collision (capsule broad phase, coal exact),
J_L and ∇V, and the exact tension test of `J_Lᵀ T = -∇V + Jᵀ F` with T in the robot's limits.

A run given a checkpoint folder saves each chunk there as it completes and, started again with the
same robot and settings, evaluates only the chunks still missing: an interrupted long run resumes
where it stopped and ends with the same numbers as an uninterrupted one.

A robot without cables gets everything but the tension test (its fraction is then None).
Statistics are over the *accepted* samples (not in self-collision). The yoz projection is in the
base frame; the tunnel-section coverage places the base where the carrier holds it (`TunnelSection`)
and counts grid cells of the section hit by at least one projected accepted tip (world y, z).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import os
import shutil
import time
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from tendonplan import interrupts
from tendonplan.analysis.ellipse import Ellipse, min_area_ellipse
from tendonplan.analysis.singularity import (
    NOT_SINGULAR,
    SingularityRules,
    classify_singular,
    lost_directions,
    singular_summary,
)
from tendonplan.config import atomic_path, available_memory_bytes, write_text_atomic
from tendonplan.errors import UserInputError
from tendonplan.robot.batch import BatchKinematics, singular_values
from tendonplan.robot.selfcollision import SelfCollision

if TYPE_CHECKING:
    from tendonplan.robot.model import Robot

STAGES = ("sample", "kinematics", "sigma", "self_collision", "statics", "tension")
# Working set of one configuration inside a chunk (placements, J, J_L, blocks), bytes, generous.
CHUNK_BYTES_PER_SAMPLE = 16_384
WORKER_PROCESS_BYTES = 64 * 2**20  # an interpreter with numpy, Pinocchio, coal, less its chunk


@dataclass(frozen=True)
class TunnelSection:
    """The tunnel cross-section to cover (m) and where the carrier holds the arm's base in it."""

    width_m: float = 2.5
    height_m: float = 1.8
    base_height_m: float = 0.4  # base origin above the floor
    base_lateral_m: float = 0.0  # base origin from the centre line, along world y
    cell_m: float = 0.02  # coverage grid cell


@dataclass(frozen=True)
class WorkspaceParams:
    """Monte Carlo workspace settings (defaults: the issue, the paper's threshold and tunnel)."""

    samples: int = 100_000
    seed: int = 0
    workers: int = 2
    chunk: int = 8192
    tip_force_n: tuple[float, float, float] = (0.0, 0.0, 0.0)  # external tip force, world frame
    singularity: SingularityRules = field(default_factory=SingularityRules)
    section: TunnelSection = field(default_factory=TunnelSection)


@dataclass
class WorkspaceSamples:
    """Per-sample arrays of one Monte Carlo run, and the time spent per stage."""

    q: np.ndarray  # (N, n)
    tip_world: np.ndarray  # (N, 3)
    tip_base: np.ndarray  # (N, 3)
    sigma_min: np.ndarray  # (N,)
    manipulability: np.ndarray  # (N,)
    self_collision: np.ndarray  # (N,) bool
    tension_feasible: np.ndarray  # (N,) bool
    tension_margin_n: np.ndarray  # (N,)
    singular_class: np.ndarray  # (N,) int8, index into SINGULAR_CLASSES or NOT_SINGULAR
    stage_seconds: dict[str, float]  # summed over processes (CPU-side)
    wall_seconds: float

    @property
    def accepted(self) -> np.ndarray:
        return ~self.self_collision


@dataclass(frozen=True)
class SectionCoverage:
    """Which cells of the tunnel section the projected tips hit."""

    fraction: float
    hit: np.ndarray  # (nz, ny) bool, row 0 at the floor
    section: TunnelSection


DEGENERATE_YOZ = "the tips span no area in the base yoz plane: no ellipse"


@dataclass
class WorkspaceResult:
    """Monte Carlo workspace with its yoz ellipse, section coverage and singularity counts."""

    params: WorkspaceParams
    samples: WorkspaceSamples
    ellipse: Ellipse | None  # None when the tips span no area in yoz (a planar arm in xy)
    coverage: SectionCoverage
    coverage_feasible: SectionCoverage
    singular: dict[str, object]
    mount: str = "upright"
    mount_pose: np.ndarray = field(default_factory=lambda: np.eye(4))  # world_T_base
    has_cables: bool = True

    def _ellipse_summary(self) -> dict[str, object]:
        e = self.ellipse
        if e is None:
            return {"yoz_minor_axis": None, "yoz_major_axis": None, "yoz_ellipse_center": None,
                    "yoz_ellipse_angle_deg": None, "yoz_ellipse_reason": DEGENERATE_YOZ}
        return {"yoz_minor_axis": e.minor_axis, "yoz_major_axis": e.major_axis,
                "yoz_ellipse_center": list(e.center), "yoz_ellipse_angle_deg": math.degrees(e.angle_rad)}

    @property
    def base_aligned(self) -> bool:
        """True when the base axes are the world axes (the yoz ellipse is then in the section view)."""
        return bool(np.allclose(self.mount_pose[:3, :3], np.eye(3)))

    def summary(self) -> dict[str, object]:
        s, acc = self.samples, self.samples.accepted
        n_acc = int(acc.sum())
        yz = s.tip_base[acc][:, 1:]
        wall = max(s.wall_seconds, 1e-12)
        return {
            "samples": len(s.q),
            "accepted": n_acc,
            "self_collision_rejected": int(s.self_collision.sum()),
            **self._ellipse_summary(),
            "yoz_extent_y": float(np.ptp(yz[:, 0])) if n_acc else 0.0,
            "yoz_extent_z": float(np.ptp(yz[:, 1])) if n_acc else 0.0,
            "singular_fraction": _fraction(s.singular_class[acc] != NOT_SINGULAR),
            "singular": self.singular,
            # None for a robot without cables: there is no tension test to pass.
            "tension_feasible_fraction": _fraction(s.tension_feasible[acc]) if self.has_cables else None,
            "manipulability_median": float(np.median(s.manipulability[acc])) if n_acc else 0.0,
            "sigma_min_median": float(np.median(s.sigma_min[acc])) if n_acc else 0.0,
            "section_coverage": self.coverage.fraction,
            "section_coverage_tension_feasible": self.coverage_feasible.fraction if self.has_cables else None,
            "mount": self.mount,
            "seed": self.params.seed,
            "workers": self.params.workers,
            "wall_seconds": s.wall_seconds,
            "samples_per_second": len(s.q) / wall,
            "stage_samples_per_second": {k: len(s.q) / v for k, v in s.stage_seconds.items() if v > 0},
        }


def _fraction(mask: np.ndarray) -> float:
    return float(mask.mean()) if mask.size else 0.0


# --- evaluation of one chunk ---------------------------------------------------------------------


def chunk_samples(robot: Robot, seed: int, index: int, count: int) -> np.ndarray:
    """The configurations (count, n) of chunk `index`: uniform in the box, from rng([seed, index])."""
    return np.random.default_rng([seed, index]).uniform(robot.lower, robot.upper, (count, robot.nq))


class ChunkEvaluator:
    """Everything a process needs to evaluate chunks of samples for one robot, built once."""

    def __init__(self, robot: Robot, params: WorkspaceParams) -> None:
        self.robot = robot
        self.params = params
        self.kinematics = BatchKinematics(robot)
        self.self_collision = SelfCollision(robot)
        # A robot without cables (e.g. a Panda) gets the kinematic analyses only.
        self.cables = robot.cables is not None
        self.force_world = np.asarray(params.tip_force_n, float) if any(params.tip_force_n) else None

    def run(self, index: int, count: int) -> dict[str, object]:
        """Draw chunk `index` and evaluate it (the sampling time goes to the "sample" stage)."""
        t0 = time.perf_counter()
        Q = chunk_samples(self.robot, self.params.seed, index, count)
        out = self.evaluate(Q)
        out["clock"]["sample"] = time.perf_counter() - t0 - sum(out["clock"].values())
        return out

    def evaluate(self, Q: np.ndarray) -> dict[str, object]:
        """All per-sample results for configurations Q (N, n), and the time per stage."""
        robot, bk, p = self.robot, self.kinematics, self.params
        count = len(Q)
        clock = dict.fromkeys(STAGES, 0.0)
        t1 = time.perf_counter()
        st = bk.placements(Q)
        tip_base = bk.frame_positions(st, robot.tip_frame_id)
        t2 = time.perf_counter()
        J = bk.tip_jacobians(st)
        sv = singular_values(J)
        sigma = sv[:, -1]
        singular_class = np.full(count, NOT_SINGULAR, np.int8)
        sing = np.flatnonzero(sigma < p.singularity.sigma_min_threshold)
        if sing.size:
            singular_class[sing] = classify_singular(Q[sing], tip_base[sing], lost_directions(J[sing]),
                                                     robot.coordinate_names, p.singularity)
        t3 = time.perf_counter()
        collide = self.self_collision.check_state(st)
        t4 = time.perf_counter()
        if not self.cables:
            feasible, margin = np.ones(count, bool), np.full(count, np.nan)
            t5 = t6 = t4
        else:
            J_L, rhs = bk.balance_system(st, self.force_world)
            t5 = time.perf_counter()
            feasible, margin, _ = robot.tension_solver.solve_batch(J_L, rhs)
            t6 = time.perf_counter()
        for stage, dt in zip(STAGES[1:], (t2 - t1, t3 - t2, t4 - t3, t5 - t4, t6 - t5), strict=True):
            clock[stage] = dt
        # q and world tips are not returned: the caller regenerates them (cheaper than sending them).
        return {"tip_base": tip_base, "sigma_min": sigma,
                "manipulability": sv.prod(axis=1), "self_collision": collide,
                "tension_feasible": feasible, "tension_margin_n": margin,
                "singular_class": singular_class, "clock": clock}


_EVALUATOR: ChunkEvaluator | None = None


def _init_worker(robot: Robot, params: WorkspaceParams, parent: int) -> None:
    interrupts.become_worker(parent)  # first: quiet on Ctrl-C, gone with the parent
    global _EVALUATOR
    _EVALUATOR = ChunkEvaluator(robot, params)


def _run_chunk(index: int, count: int) -> dict[str, object]:
    assert _EVALUATOR is not None, "worker not initialised"
    return _EVALUATOR.run(index, count)


# --- the run -------------------------------------------------------------------------------------


def memory_needed_bytes(samples: int, nq: int, params: WorkspaceParams) -> tuple[int, int]:
    """Peak memory of a run: the per-sample results (twice: chunks and their concatenation), and
    the worker processes (each an interpreter with the robot and one chunk: 188 MiB peak RSS
    measured at the default chunk of 8192)."""
    per_sample = 8 * nq + 6 * 8 + 4 * 8 + 3  # q, tips, σ/w/margin, flags and class
    per_worker = WORKER_PROCESS_BYTES + params.chunk * CHUNK_BYTES_PER_SAMPLE
    return 2 * per_sample * samples, max(1, params.workers) * per_worker


def check_samples(samples: int, nq: int, params: WorkspaceParams) -> None:
    """Refuse a sample count ≤ 0 or one that does not fit in memory, saying what it would need."""
    if samples <= 0:
        raise UserInputError(f"--samples must be > 0, got {samples}")
    results, workers = memory_needed_bytes(samples, nq, params)
    have = available_memory_bytes()
    if workers > have / 2:  # the workers alone: blame --workers, not --samples
        fit = max(1, int(params.workers * have / 2 / workers))
        raise UserInputError(
            f"--workers {params.workers} would need about {workers / 2**30:.1f} GiB of memory "
            f"({workers / max(1, params.workers) / 2**20:.0f} MiB each); {have / 2**30:.1f} GiB is "
            f"available (at most about {fit} workers fit; this machine has {os.cpu_count()} cores)")
    if results + workers > have:
        fit = int(samples * (have - workers) / results)
        raise UserInputError(
            f"--samples {samples} would need about {(results + workers) / 2**30:.1f} GiB of memory; "
            f"{have / 2**30:.1f} GiB is available (at most about {fit:d} samples fit)"
        )


class ChunkStore:
    """Finished chunks of one run on disk (one .npz each), keyed by what makes the run."""

    def __init__(self, folder: Path, robot: Robot, params: WorkspaceParams) -> None:
        self.folder = folder
        run = {"params": dataclasses.asdict(dataclasses.replace(params, workers=1)),
               "robot": robot.name, "lower": robot.lower.tolist(), "upper": robot.upper.tolist(),
               "mount": robot.mount.homogeneous.tolist(),
               "tension": dataclasses.asdict(robot.tension) if robot.tension else None}
        self.key = hashlib.sha256(json.dumps(run, sort_keys=True).encode()).hexdigest()[:16]
        marker = folder / "run.key"
        if marker.is_file() and marker.read_text() != self.key:
            shutil.rmtree(folder)  # another run's chunks: of no use to this one
        folder.mkdir(parents=True, exist_ok=True)
        write_text_atomic(marker, self.key)

    def _path(self, index: int) -> Path:
        return self.folder / f"chunk_{index:06d}.npz"

    def load(self, index: int) -> dict[str, object] | None:
        try:
            with np.load(self._path(index)) as data:
                part: dict[str, object] = {k: data[k] for k in data.files if not k.startswith("clock_")}
                part["clock"] = {k[6:]: float(data[k]) for k in data.files if k.startswith("clock_")}
                return part
        except (OSError, ValueError, KeyError):
            return None  # missing or cut short by the interruption: evaluate it again

    def save(self, index: int, part: dict[str, object]) -> None:
        arrays = {k: v for k, v in part.items() if k != "clock"}
        arrays |= {f"clock_{k}": np.float64(v) for k, v in part["clock"].items()}
        with atomic_path(self._path(index)) as tmp, tmp.open("wb") as fh:
            np.savez(fh, **arrays)


def sample_workspace(robot: Robot, params: WorkspaceParams, checkpoint: Path | None = None
                     ) -> WorkspaceSamples:
    """Evaluate `params.samples` uniform configurations, in chunks, over `params.workers` processes.

    With `checkpoint`, finished chunks are kept in that folder, and a repeated call evaluates only
    the missing ones (module docstring); removing the folder is the caller's, after its outputs
    are safely written.
    """
    check_samples(params.samples, robot.nq, params)
    counts = [min(params.chunk, params.samples - s) for s in range(0, params.samples, params.chunk)]
    start = time.perf_counter()  # wall time of the whole run, regenerating q included
    store = ChunkStore(checkpoint, robot, params) if checkpoint is not None else None
    parts: dict[int, dict[str, object]] = {}
    if store is not None:
        parts = {i: part for i in range(len(counts)) if (part := store.load(i)) is not None}
    todo = [i for i in range(len(counts)) if i not in parts]
    # closing(): an interrupt here (e.g. in store.save) stops the worker pool at once as well.
    with contextlib.closing(_evaluate_chunks(robot, params, todo, [counts[i] for i in todo])) as done:
        for i, part in zip(todo, done, strict=True):
            parts[i] = part
            if store is not None:
                store.save(i, part)
            interrupts.raise_if_interrupted()  # a signal something swallowed: stop at this chunk
    # The chunks stay: the caller removes them once its outputs are in place (outputs.py).
    return _assemble(robot, params, counts, [parts[i] for i in range(len(counts))], start)


def _evaluate_chunks(robot: Robot, params: WorkspaceParams, indices: list[int], counts: list[int]
                     ) -> Iterator[dict[str, object]]:
    """The chunks' results in order, each as soon as it and those before it are done."""
    if params.workers <= 1 or len(indices) <= 1:
        evaluator = ChunkEvaluator(robot, params)
        yield from (evaluator.run(i, c) for i, c in zip(indices, counts, strict=True))
        return
    pool = ProcessPoolExecutor(max_workers=params.workers, initializer=_init_worker,
                               initargs=(robot, params, os.getpid()))
    try:
        with interrupts.signals_blocked():  # the workers are forked here, by the first submit
            futures = [pool.submit(_run_chunk, i, c) for i, c in zip(indices, counts, strict=True)]
        for future in futures:
            yield future.result()
    except BaseException:  # an interrupt, a failed chunk, or the consumer closing us
        _stop_pool(pool)
        raise
    pool.shutdown()


def _stop_pool(pool: ProcessPoolExecutor) -> None:
    """End the running chunks now instead of waiting for them; the queued ones then fail with
    BrokenProcessPool, unrun (finished chunks are with the caller, or in its checkpoint folder).

    Not cancel_futures: on Python < 3.12 the pool's thread, cleaning up after the killed workers,
    sets an exception on every pending future and dies with a traceback on a cancelled one.
    """
    # No public handle on the workers or the results pipe before Python 3.14: the pool's own.
    workers = list((pool._processes or {}).values())
    results = pool._result_queue
    for w in workers:
        w.terminate()  # SIGTERM, which the workers leave at its default: they end, silently
    for w in workers:
        w.join(timeout=5.0)
        if w.is_alive():
            w.kill()
            w.join(timeout=5.0)
    # A worker ended while sending a chunk (0.4 MB by default, many pipe-fulls) leaves half a
    # message, and the pool's thread waiting for the rest forever. With the workers gone ours is the
    # last write end: closing it turns that wait into an end of file, handled as a broken pool.
    if results is not None:
        results._writer.close()
    # Join the pool's thread here: left running into interpreter exit, Python 3.11's exit hook
    # can race with its cleanup (a traceback from a closed pipe).
    pool.shutdown(wait=True)


def _assemble(robot: Robot, params: WorkspaceParams, counts: list[int],
              parts: list[dict[str, object]], start: float) -> WorkspaceSamples:
    """One WorkspaceSamples from the chunks' results, q regenerated from the chunk seeds."""
    clock = dict.fromkeys(STAGES, 0.0)
    for part in parts:
        for stage, dt in part["clock"].items():
            clock[stage] += dt
    arrays = {key: np.concatenate([part[key] for part in parts]) for key in parts[0] if key != "clock"}
    q = np.concatenate([chunk_samples(robot, params.seed, i, c) for i, c in enumerate(counts)])
    tip_world = arrays["tip_base"] @ robot.mount.rotation.T + robot.mount.translation
    wall = time.perf_counter() - start
    return WorkspaceSamples(q=q, tip_world=tip_world, **arrays, stage_seconds=clock, wall_seconds=wall)


def section_coverage(tip_world: np.ndarray, base_world: np.ndarray, section: TunnelSection
                     ) -> SectionCoverage:
    """Fraction of the section's grid cells hit by tips (N, 3) projected along the tunnel axis (x)."""
    ny = max(1, round(section.width_m / section.cell_m))
    nz = max(1, round(section.height_m / section.cell_m))
    y = tip_world[:, 1] - base_world[1] + section.base_lateral_m + 0.5 * section.width_m
    z = tip_world[:, 2] - base_world[2] + section.base_height_m
    iy = np.floor(y / section.cell_m).astype(np.int64)
    iz = np.floor(z / section.cell_m).astype(np.int64)
    inside = (iy >= 0) & (iy < ny) & (iz >= 0) & (iz < nz)
    hit = np.zeros((nz, ny), bool)
    hit[iz[inside], iy[inside]] = True
    return SectionCoverage(float(hit.mean()), hit, section)


def analyse_workspace(robot: Robot, params: WorkspaceParams, mount: str = "upright",
                      checkpoint: Path | None = None) -> WorkspaceResult:
    """The full workspace analysis: samples, yoz ellipse, coverage, singular classes."""
    s = sample_workspace(robot, params, checkpoint)
    acc = s.accepted
    if acc.sum() < 3:
        raise UserInputError(f"the ellipse fit needs at least 3 samples free of self-collision; got "
                             f"{int(acc.sum())} of {len(acc)} (more --samples, or check the geometry)")
    try:
        ellipse: Ellipse | None = min_area_ellipse(s.tip_base[acc][:, 1:])
    except ValueError:  # the tips lie on a line or a point of the yoz plane
        ellipse = None
    base = robot.mount.translation
    coverage = section_coverage(s.tip_world[acc], base, params.section)
    feasible = acc & s.tension_feasible
    coverage_feasible = section_coverage(s.tip_world[feasible], base, params.section)
    singular = singular_summary(s.singular_class[acc], s.q[acc], robot.coordinate_names,
                                params.singularity)
    return WorkspaceResult(params, s, ellipse, coverage, coverage_feasible, singular, mount,
                           robot.mount.homogeneous.copy(), robot.cables is not None)
