"""Timing benchmark (issue 9, Performance): TOPPRA with every limit of the arm on planned paths in `rect`.

    .venv/bin/python benchmarks/timing.py [--paths 100] [--quick] [--seed 1] [--repeats 3]
                                          [--check-joint-only 6]

Prints markdown tables; nothing is asserted. The machine may be noisy, so what is compared is
measured in the same run and also reported as ratios.

Paths. The built-in `rect` tunnel, the paper arm at the carrier stop (5, 0, 0) (as in
tests/test_motion.py). Random configurations (seeded) that the planner's checker accepts are
paired in turn; a pair that a barrier separates is skipped (no path exists), the others are
planned by one MotionPlanner with the default preset's [plan] table until `--paths` are solved
(a timeout is counted and skipped). Random valid states rather than IK viewpoints: timing does
not care where the probe points, and benchmarks/planning.py keeps its IK cache elsewhere.

What is measured, every path with the default preset's [timing] table (grid 100 per segment):

1. Time per path and per segment of `PathTimer.time`, every constraint on (joint speed and
   acceleration, cable speed, cable acceleration, the dynamic tension zonotopes), each path timed
   `--repeats` times (a segment's time includes its refinements, if a sample broke a limit).
   Against the goal: <= 25 ms for 100 grid points. Same run: the same segments with TOPPRA on the
   joint limits only, for the cost of the cable constraints.
2. Duration against a trapezoidal joint-space profile under the same limits: per straight
   segment the synchronized bang-coast-bang profile in s at the full joint speed and acceleration
   (the coordinate with the largest travel at the limits), then slowed uniformly, s(t / k), with
   k found by bisection until at the 100 Hz samples the cable speeds, the cable accelerations
   (difference quotients of L̇ over each interval) and the dynamic tensions (CableModel.rows and
   the tension solver's solve_batch feasibility, as PathTimer._within_limits) hold. Slowing down
   scales q̇ by 1/k and q̈ by 1/k², so the load moves towards the static one, which the planner's
   states hold: the limits are monotone in k up to sampling, and the bisection keeps a k that
   holds. The trapezoid gets the full limits; TOPPRA runs on them times `safety` (0.98).
3. What the cable constraints buy: TOPPRA with toppra's JointVelocityConstraint and
   JointAccelerationConstraint only (same limits times `safety`, same grid, no refinement),
   samples checked at 100 Hz by this file's evaluator (the same as in 2): how often a cable-speed,
   cable-acceleration or tension limit breaks. A few of these go through the independent checker
   (plan/check.py) to compare its verdict with the evaluator's.
4. Every full-constraint trajectory through the independent checker (`check_trajectory`, its own
   FK, coal clearance, HiGHS tension LP), as `tendonplan time` calls it; a failure is listed with
   its violations, and timed again with CableModel's grid cache cleared before each segment.

The probe around PathTimer also counts the TOPPRA runs that CableModel's cache (keyed by
id(path)) answers with the grid of an earlier, freed path object whose id the new one reuses:
such a run times the segment with another segment's cable coefficients.
"""

from __future__ import annotations

import argparse
import itertools
import os
import sys
import tempfile
import time
import traceback
import weakref
from collections import Counter
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from tendonplan.plan.motion import MotionPlanner
    from tendonplan.plan.timing import CableModel, PathTimer, TimingParams
    from tendonplan.robot import Robot
    from tendonplan.robot.batch import BatchKinematics

GOAL_MS = 25.0  # per 100 grid points (issue 9)
POSE = (5.0, 0.0, 0.0)
CHECKER_KIND = {"cable_speed": "cable_speed", "cable_accel": "cable_accel", "tension": "tension",
                "equilibrium": "tension", "tension_infeasible": "tension"}
TOL = 1e-9  # relative slack on a limit at the samples: rounding only


# --- samples and the evaluator ------------------------------------------------------------------


@dataclass
class Samples:
    """One segment at the control rate: t, q, q̇, q̈ (q̈ as the profile gives it at the sample)."""

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray


@dataclass
class Usage:
    """The largest ratio to its limit of each quantity over the samples (1 = at the limit), and
    whether the tension solver finds tensions in the box at every sample (its worst margin, N)."""

    joint_speed: float
    joint_accel: float
    cable_speed: float
    cable_accel: float
    tension_ok: bool
    tension_margin_n: float

    def broken(self) -> set[str]:
        out = set()
        if self.cable_speed > 1 + TOL:
            out.add("cable_speed")
        if self.cable_accel > 1 + TOL:
            out.add("cable_accel")
        if not self.tension_ok:
            out.add("tension")
        return out

    def joints_hold(self) -> bool:
        return self.joint_speed <= 1 + TOL and self.joint_accel <= 1 + TOL


class Evaluator:
    """Limits at 100 Hz samples on this file's own finite differences (the tension feasibility
    by the robot's tension solver, as the timing's own test does)."""

    def __init__(self, robot: Robot, params: TimingParams, cables: CableModel, kin: BatchKinematics
                 ) -> None:
        self.robot, self.p, self.cables, self.kin = robot, params, cables, kin

    def usage(self, s: Samples) -> Usage:
        p = self.p
        h = np.diff(s.t)[:, None]
        st = self.kin.placements(s.q)
        _, J_L = self.kin.cable_lengths_and_jacobian(st)
        dL = np.einsum("nmj,nj->nm", J_L, s.dq)
        A, _ = self.kin.balance_system(st)
        feasible, margin, _ = self.robot.tension_solver.solve_batch(A, self.cables.rows(st, s.dq, s.ddq))
        return Usage(
            joint_speed=float(np.abs(s.dq).max()) / p.joint_speed_rad_s,
            joint_accel=float(np.abs(np.diff(s.dq, axis=0) / h).max(initial=0.0)) / p.joint_accel_rad_s2,
            cable_speed=float(np.abs(dL).max()) / p.cable_speed_m_s,
            cable_accel=float(np.abs(np.diff(dL, axis=0) / h).max(initial=0.0)) / p.cable_accel_m_s2,
            tension_ok=bool(feasible.all()),
            tension_margin_n=float(margin.min()),
        )


# --- the trapezoidal joint-space profile ---------------------------------------------------------


@dataclass
class Trapezoid:
    """The synchronized bang-coast-bang profile of s ∈ [0, 1] along q0 + s Δ at the joint limits."""

    q0: np.ndarray
    delta: np.ndarray
    v: float  # peak ṡ allowed
    a: float  # peak s̈ allowed
    t_acc: float = field(init=False)
    duration: float = field(init=False)

    def __post_init__(self) -> None:
        if self.v * self.v / self.a >= 1.0:  # no coast: a triangle
            self.t_acc = 1.0 / np.sqrt(self.a)
            self.v = self.a * self.t_acc
            self.duration = 2.0 * self.t_acc
        else:
            self.t_acc = self.v / self.a
            self.duration = 1.0 / self.v + self.t_acc

    @classmethod
    def at_limits(cls, q0: np.ndarray, q1: np.ndarray, params: TimingParams) -> Trapezoid:
        delta = q1 - q0
        D = float(np.abs(delta).max())
        return cls(q0, delta, params.joint_speed_rad_s / D, params.joint_accel_rad_s2 / D)

    def samples(self, k: float, rate_hz: float) -> Samples:
        """The profile slowed by k (s(t / k)), sampled at rate_hz with the end appended."""
        T = k * self.duration
        t = np.append(np.arange(0.0, T, 1.0 / rate_hz), T)
        tau = t / k
        ta, te, v, a = self.t_acc, self.duration - self.t_acc, self.v, self.a
        s = np.where(tau < ta, 0.5 * a * tau**2,
                     np.where(tau < te, 0.5 * a * ta**2 + v * (tau - ta),
                              1.0 - 0.5 * a * np.maximum(self.duration - tau, 0.0) ** 2))
        ds = np.where(tau < ta, a * tau, np.where(tau < te, v, a * np.maximum(self.duration - tau, 0.0)))
        dds = np.where(tau < ta, a, np.where(tau < te, 0.0, -a))
        s[-1], ds[-1] = 1.0, 0.0
        ds, dds = ds / k, dds / k**2
        return Samples(t, self.q0 + s[:, None] * self.delta, ds[:, None] * self.delta,
                       dds[:, None] * self.delta)


def slowed_trapezoid(trap: Trapezoid, ev: Evaluator, rate_hz: float, rel_tol: float = 1e-3
                     ) -> tuple[float, set[str], int]:
    """The smallest k (within rel_tol) at which the slowed profile keeps the cable and tension
    limits at the samples; what broke just below it (empty when k = 1); evaluations made."""
    evals = 0

    def broken(k: float) -> set[str]:
        nonlocal evals
        evals += 1
        return ev.usage(trap.samples(k, rate_hz)).broken()

    why = broken(1.0)
    if not why:
        return 1.0, set(), evals
    lo, hi = 1.0, 2.0
    while now := broken(hi):
        lo, hi, why = hi, 2.0 * hi, now
        if hi > 1e4:
            raise RuntimeError("the trapezoid does not hold its limits even slowed 10⁴ times")
    while hi - lo > rel_tol * lo:
        mid = 0.5 * (lo + hi)
        now = broken(mid)
        if now:
            lo, why = mid, now
        else:
            hi = mid
    return hi, why, evals


# --- TOPPRA, with every constraint (PathTimer, instrumented) and on the joint limits only ---------


@dataclass
class SegmentRecord:
    ms: float
    runs: int  # TOPPRA runs: 1 when the first grid's samples held, more when it refined
    cable_model_ms: float
    sample_check_ms: float
    samples: Samples | None
    stale: int  # TOPPRA runs given the cached grid of another (freed) path object


class Probe:
    """Wraps a PathTimer's segment, sample test and cable model to time them one by one.

    It also watches CableModel's cache, keyed by id(path): CPython reuses the id of a freed
    object, so a segment's new path can be handed the grid of the previous segment's. A weak
    reference to the path last seen tells such a hit from a true one without keeping the old
    path alive (which would prevent the reuse it is there to see)."""

    def __init__(self, timer: PathTimer) -> None:
        self.records: list[SegmentRecord] = []
        self._runs = 0
        self._model_ms = 0.0
        self._check_ms = 0.0
        self._stale = 0
        self._last: weakref.ref | None = None
        cables = timer.cables
        segment, within, compute, grid = timer._segment, timer._within_limits, cables._compute, cables.grid

        def timed_segment(a: np.ndarray, b: np.ndarray) -> Any:
            runs0, model0, check0, stale0 = self._runs, self._model_ms, self._check_ms, self._stale
            t0 = time.perf_counter()
            seg = segment(a, b)
            ms = 1e3 * (time.perf_counter() - t0)
            samples = None if seg is None else Samples(seg.t_s, seg.q, seg.dq, seg.ddq)
            self.records.append(SegmentRecord(ms, self._runs - runs0, self._model_ms - model0,
                                              self._check_ms - check0, samples, self._stale - stale0))
            return seg

        def watched_grid(path: Any, gridpoints: np.ndarray) -> Any:
            cache = cables._cache
            seen = self._last is not None and self._last() is path
            if not seen and cache is not None and cache[:2] == (id(path), np.asarray(gridpoints).tobytes()):
                self._stale += 1
            out = grid(path, gridpoints)
            if not seen:
                self._last = weakref.ref(path)
            return out

        def timed_within(seg: Any) -> bool:
            self._runs += 1
            t0 = time.perf_counter()
            ok = within(seg)
            self._check_ms += 1e3 * (time.perf_counter() - t0)
            return ok

        def timed_compute(path: Any, s: np.ndarray) -> Any:
            t0 = time.perf_counter()
            out = compute(path, s)
            self._model_ms += 1e3 * (time.perf_counter() - t0)
            return out

        timer._segment = timed_segment
        timer._within_limits = timed_within
        cables._compute = timed_compute
        cables.grid = watched_grid

    def take(self) -> list[SegmentRecord]:
        out, self.records = self.records, []
        return out


def joint_only_segment(constraints: list[Any], a: np.ndarray, b: np.ndarray, params: TimingParams
                       ) -> tuple[Samples | None, float]:
    """TOPPRA on the joint constraints alone, same path, grid and sampling as PathTimer's."""
    import toppra
    import toppra.algorithm

    t0 = time.perf_counter()
    path = toppra.SplineInterpolator([0.0, 1.0], np.vstack([a, b]))
    algo = toppra.algorithm.TOPPRA(constraints, path,
                                   gridpoints=np.linspace(0.0, 1.0, params.grid_points + 1),
                                   parametrizer="ParametrizeConstAccel")
    traj = algo.compute_trajectory(0.0, 0.0)
    if traj is None:
        return None, 1e3 * (time.perf_counter() - t0)
    t = np.append(np.arange(0.0, traj.duration, 1.0 / params.control_rate_hz), traj.duration)
    out = Samples(t, traj(t), traj(t, 1), traj(t, 2))
    return out, 1e3 * (time.perf_counter() - t0)


def as_trajectory(timer: PathTimer, segments: list[Samples], start: np.ndarray) -> Any:
    """Segments joined as PathTimer joins its own (a corner's rest sample once), with the
    max-margin tensions; where no tension in the box exists the solver gives none (NaN), and
    the box's middle stands in (the checker then names the sample)."""
    from tendonplan.plan.timing import _Segment

    traj = timer._trajectory([_Segment(s.t, s.q, s.dq, s.ddq) for s in segments], start)
    bad = ~np.isfinite(traj.tensions_n)
    if bad.any():
        limits = timer.robot.tension
        traj.tensions_n[bad] = 0.5 * (limits.min_n + limits.max_n)
        traj.motor_lengths_m = traj.cable_lengths_m - traj.tensions_n / limits.stiffness_n_per_m
    return traj


def bracket(records: list[SegmentRecord], t_s: float) -> str:
    """At the sample nearest t_s: s̈ there (at which PathTimer computes the exported tensions)
    against the one-sided difference quotients of ṡ, between which the checker looks for the q̈
    that the tensions must balance (along a straight segment q̈ = s̈ Δ, so s̈ says it all)."""
    offset = 0.0
    for rec in records:
        s = rec.samples
        if s is None:
            return "segment not timed"
        if t_s <= offset + s.t[-1] + 1e-9:
            k = int(np.argmin(np.abs(s.t + offset - t_s)))
            if not 0 < k < len(s.t) - 1:
                return f"sample {k} is a segment end"
            delta = s.q[-1] - s.q[0]
            j = int(np.argmax(np.abs(delta)))
            sd, sdd = s.dq[:, j] / delta[j], s.ddq[:, j] / delta[j]
            left = (sd[k] - sd[k - 1]) / (s.t[k] - s.t[k - 1])
            right = (sd[k + 1] - sd[k]) / (s.t[k + 1] - s.t[k])
            lo, hi = min(left, right), max(left, right)
            inside = lo - 1e-9 <= sdd[k] <= hi + 1e-9
            return (f"s̈ at the sample {sdd[k]:.4f} 1/s², "
                    + ("inside" if inside else "outside")
                    + f" the one-sided quotients [{lo:.4f}, {hi:.4f}]"
                    + ("" if inside else " (so s̈ changes more than once in the two sample intervals "
                       "around it)"))
        offset += s.t[-1]
    return "after the last segment"


# --- paths -----------------------------------------------------------------------------------


@dataclass
class PathCase:
    waypoints: np.ndarray
    plan_ms: float


def planned_paths(planner: MotionPlanner, n: int, seed: int) -> tuple[list[PathCase], Counter]:
    """n solved paths between random valid states (seeded), pairs a barrier separates skipped."""
    rng = np.random.default_rng(seed)
    robot = planner.robot
    paths: list[PathCase] = []
    tally: Counter = Counter()
    while len(paths) < n:
        Q = robot.random_q(4000, rng)
        ok = Q[planner.checker.valid_mask(Q)]
        for a, b in zip(ok[0::2], ok[1::2], strict=False):
            tally["pairs"] += 1
            if any(bar.separates(a, b) for bar in planner.barriers):
                tally["separated by a barrier"] += 1
                continue
            result = planner.plan(a, b)
            tally[str(result.status)] += 1
            if result.solved:
                paths.append(PathCase(result.waypoints, result.solve_ms))
                if len(paths) == n:
                    break
        if tally["pairs"] > 200 * n:
            raise RuntimeError(f"only {len(paths)} paths solved from {tally['pairs']} pairs")
    return paths, tally


# --- reporting -------------------------------------------------------------------------------


def pct(x: float) -> str:
    return f"{100.0 * x:.1f} %"


def p95(x: Any) -> float:
    return float(np.percentile(np.asarray(x, float), 95))


def row(*cells: Any) -> str:
    return "| " + " | ".join(str(c) for c in cells) + " |"


def table(header: list[str], rows: list[list[Any]]) -> None:
    print(row(*header))
    print(row(*(["---"] * len(header))))
    for r in rows:
        print(row(*r))
    print()


def met(value: float) -> str:
    return "met" if value <= GOAL_MS else "not met"


# --- main ------------------------------------------------------------------------------------


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--paths", type=int, default=100, help="planned paths to time (default 100)")
    parser.add_argument("--quick", action="store_true", help="10 paths, 1 repeat")
    parser.add_argument("--seed", type=int, default=1, help="seed of the random start/goal states")
    parser.add_argument("--repeats", type=int, default=3, help="times each path is timed (default 3)")
    parser.add_argument("--check-joint-only", type=int, default=6, metavar="K",
                        help="joint-limits-only trajectories sent through the independent checker")
    args = parser.parse_args()
    if args.quick:
        args.paths, args.repeats, args.check_joint_only = 10, 1, min(args.check_joint_only, 3)
    if args.paths < 1 or args.repeats < 1:
        parser.error("--paths and --repeats must be >= 1")

    from tendonplan.plan.check import TrajectoryLimits, check_trajectory
    from tendonplan.plan.motion import MotionPlanner
    from tendonplan.plan.timing import PathTimer, timing_constraints
    from tendonplan.presets import load_preset
    from tendonplan.robot import paper_arm_robot
    from tendonplan.scene import CarrierPose, CollisionWorld, build_scene, load_scene

    t_start = time.perf_counter()
    preset = load_preset("default")
    tp = preset.timing
    arm = paper_arm_robot()
    base = CarrierPose(*POSE)
    with tempfile.TemporaryDirectory() as tmp:
        scene = load_scene(build_scene("rect").write(tmp))
    robot, world = CollisionWorld.on_carrier(arm, scene, base)
    planner = MotionPlanner(robot, world, preset.plan)
    paths, tally = planned_paths(planner, args.paths, args.seed)
    plan_s = time.perf_counter() - t_start

    timer = PathTimer(robot, tp)
    probe = Probe(timer)
    ev = Evaluator(robot, tp, timer.cables, timer.kin)
    joint_constraints = timing_constraints(robot, tp, None, tp.safety)
    tension = arm.tension
    limits = TrajectoryLimits(tp.joint_speed_rad_s, tp.joint_accel_rad_s2, tp.cable_speed_m_s,
                              tp.cable_accel_m_s2, tension.min_n, tension.max_n,
                              preset.plan.sigma_required, tp.tension_margin_n, None,
                              tension.stiffness_n_per_m)

    # 1. Time per path and per segment, every constraint on; joint-only TOPPRA on the same segments.
    path_ms = np.zeros((len(paths), args.repeats))
    seg_ms: list[list[float]] = []  # per segment, over repeats
    seg_first: list[SegmentRecord] = []  # per segment, the first repeat's record
    seg_path: list[int] = []
    results = []
    joint_ms: list[float] = []
    stale_runs_all = 0
    joint_samples: list[list[Samples | None]] = []
    for i, case in enumerate(paths):
        W = case.waypoints
        pairs = [(a, b) for a, b in itertools.pairwise(W) if not np.array_equal(a, b)]
        per_seg = []
        for r in range(args.repeats):
            res = timer.time(W)
            recs = probe.take()
            path_ms[i, r] = res.solve_ms
            per_seg.append(recs)
            stale_runs_all += sum(rec.stale for rec in recs)
            if r == 0:
                results.append(res)
                seg_first += recs
                seg_path += [i] * len(recs)
        for k in range(len(per_seg[0])):
            seg_ms.append([recs[k].ms for recs in per_seg if k < len(recs)])
        mine = []
        for a, b in pairs:
            samples, ms = joint_only_segment(joint_constraints, a, b, tp)
            joint_ms.append(ms)
            mine.append(samples)
        joint_samples.append(mine)

    timed = [r.timed for r in results]
    n_seg = len(seg_first)
    seg_all = np.array([m for ms in seg_ms for m in ms])
    seg_best = np.array([min(ms) for ms in seg_ms])
    first_grid = np.array([rec.runs == 1 for rec in seg_first])
    runs = np.array([rec.runs for rec in seg_first])
    seg_best_first_grid = seg_best[first_grid] if first_grid.any() else np.array([np.nan])
    path_best = path_ms.min(axis=1)
    n_segments = np.array([len(p.waypoints) - 1 for p in paths])
    joint_ms_arr = np.array(joint_ms)

    print(f"\n## Timing benchmark: {len(paths)} planned paths in `rect`, paper arm at carrier "
          f"{POSE}, preset `default`\n")
    print(f"Paths: {tally['pairs']} random valid pairs (seed {args.seed}): "
          + ", ".join(f"{k} {v}" for k, v in tally.items() if k != "pairs")
          + f"; planning took {plan_s:.1f} s. Segments per path: median "
          f"{np.median(n_segments):.0f}, max {n_segments.max()}, {int((n_segments == 1).sum())} "
          f"straight (one segment); {n_seg} segments in all.\n")
    print(f"Limits ([timing]): joints {tp.joint_speed_rad_s:g} rad/s, {tp.joint_accel_rad_s2:g} rad/s²; "
          f"cables {tp.cable_speed_m_s:g} m/s, {tp.cable_accel_m_s2:g} m/s²; tensions "
          f"[{tension.min_n:g}, {tension.max_n:g}] N with {tp.tension_margin_n:g} N margin; grid "
          f"{tp.grid_points} per segment, safety {tp.safety:g}, samples at {tp.control_rate_hz:g} Hz. "
          f"Timed: {sum(timed)}/{len(results)} paths.\n")

    print(f"### 1. Time of PathTimer.time, every constraint on (goal <= {GOAL_MS:g} ms for "
          f"{tp.grid_points} grid points)\n")
    rows = [
        ["per segment, every run", f"{np.median(seg_all):.1f}", f"{p95(seg_all):.1f}",
         met(np.median(seg_all)), met(p95(seg_all))],
        [f"per segment, best of {args.repeats}", f"{np.median(seg_best):.1f}", f"{p95(seg_best):.1f}",
         met(np.median(seg_best)), met(p95(seg_best))],
        [f"per segment solved on the first grid ({tp.grid_points} points), best of {args.repeats}",
         f"{np.median(seg_best_first_grid):.1f}", f"{p95(seg_best_first_grid):.1f}",
         met(np.median(seg_best_first_grid)), met(p95(seg_best_first_grid))],
        ["per path, every run", f"{np.median(path_ms):.1f}", f"{p95(path_ms):.1f}", met(np.median(path_ms)),
         met(p95(path_ms))],
        [f"per path, best of {args.repeats}", f"{np.median(path_best):.1f}", f"{p95(path_best):.1f}",
         met(np.median(path_best)), met(p95(path_best))],
        ["TOPPRA on joint limits only, per segment (same run)", f"{np.median(joint_ms_arr):.1f}",
         f"{p95(joint_ms_arr):.1f}", "", ""],
    ]
    table(["what", "median ms", "p95 ms", "goal (median)", "goal (p95)"], rows)
    model_ms = np.array([rec.cable_model_ms for rec in seg_first])
    check_ms = np.array([rec.sample_check_ms for rec in seg_first])
    first_ms = np.array([rec.ms for rec in seg_first])
    print(f"Segments refined (a sample broke a limit on the first grid, TOPPRA again on a grid "
          f"twice as fine): {int((runs > 1).sum())}/{n_seg} ({pct((runs > 1).mean())}), TOPPRA runs "
          f"per segment max {runs.max()}. Where a segment's time goes (first repeat, sums): cable "
          f"model at the grid points (FK, J_L, ∂J_L, RNEA rows) {pct(model_ms.sum() / first_ms.sum())}, "
          f"sample test at the full limits {pct(check_ms.sum() / first_ms.sum())}, the rest (toppra's "
          f"constraint set-up, zonotope facets, the LPs, sampling) "
          f"{pct(1 - (model_ms.sum() + check_ms.sum()) / first_ms.sum())}. Every constraint against "
          f"joint limits only, median per segment: {np.median(seg_best) / np.median(joint_ms_arr):.1f}x.\n")
    print(f"CableModel's grid cache (keyed by id(path)) handed a new path the grid of a freed one in "
          f"{stale_runs_all} of {int(sum(rec.runs for rec in seg_first)) * args.repeats} TOPPRA runs "
          "(all repeats; the run then used another segment's cable coefficients).\n")
    worst = np.argsort(-path_best)[:3]
    print("Slowest paths (best of repeats): " + "; ".join(
        f"path {i}: {path_best[i]:.1f} ms, {n_segments[i]} segment(s)" for i in worst) + ".\n")

    # The evaluator on the full-constraint samples (what is active along TOPPRA's answer).
    full_usage = [ev.usage(rec.samples) for rec in seg_first if rec.samples is not None]
    active = Counter()
    for u in full_usage:
        for name, value in (("joint speed", u.joint_speed), ("joint accel", u.joint_accel),
                            ("cable speed", u.cable_speed), ("cable accel", u.cable_accel)):
            if value >= 0.97 * tp.safety:
                active[name] += 1
    full_broken = sum(bool(u.broken()) or not u.joints_hold() for u in full_usage)

    # 2. Against the trapezoid: at the full limits (as the brief states the comparison) and at
    # the limits times `safety`, as TOPPRA runs (like for like).
    t2 = time.perf_counter()
    full_tp, safe_tp = tp, replace(tp, joint_speed_rad_s=tp.safety * tp.joint_speed_rad_s,
                                   joint_accel_rad_s2=tp.safety * tp.joint_accel_rad_s2)
    trap_path_s = {"full": np.zeros(len(paths)), "safe": np.zeros(len(paths))}
    trap_seg_s: dict[str, list[float]] = {"full": [], "safe": []}
    scale: dict[str, list[float]] = {"full": [], "safe": []}
    binding: Counter = Counter()
    evals = 0
    for i, case in enumerate(paths):
        for a, b in itertools.pairwise(case.waypoints):
            if np.array_equal(a, b):
                continue
            for name, params in (("full", full_tp), ("safe", safe_tp)):
                trap = Trapezoid.at_limits(a, b, params)
                k, why, n_eval = slowed_trapezoid(trap, ev, tp.control_rate_hz)
                evals += n_eval
                scale[name].append(k)
                trap_path_s[name][i] += k * trap.duration
                trap_seg_s[name].append(k * trap.duration)
                if name == "full":
                    for kind in why or {"none (the joint limits suffice)"}:
                        binding[kind] += 1
    trap_s = time.perf_counter() - t2
    toppra_path_s = np.array([r.trajectory.duration_s if r.timed else np.nan for r in results])
    toppra_seg_s = np.array([np.nan if rec.samples is None else rec.samples.t[-1] for rec in seg_first])
    ok = np.isfinite(toppra_path_s)
    top = toppra_path_s[ok]

    def stats(x: np.ndarray, total: str) -> list[str]:
        return [f"{np.median(x):.3f}", f"{p95(x):.3f}", f"{x.min():.3f}", f"{x.max():.3f}", total]

    rows = [["TOPPRA, every constraint: duration per path (s)", *stats(top, f"{top.sum():.1f} s")]]
    for name, label in (("full", "at the full joint limits"),
                        ("safe", f"at {tp.safety:g} x the joint limits")):
        trap = trap_path_s[name][ok]
        ratio = trap / top
        rows += [[f"trapezoid {label}: duration per path (s)", *stats(trap, f"{trap.sum():.1f} s")],
                 [f"trapezoid {label} / TOPPRA, per path", *stats(ratio, f"{trap.sum() / top.sum():.3f}")]]
    k_full = np.array(scale["full"])
    slowed = k_full > 1.0
    seg_ratio = np.array(trap_seg_s["full"]) / toppra_seg_s
    rows.append(["trapezoid's slow-down k per segment (full limits)", *stats(k_full, "")])
    if slowed.any():
        total = np.nansum(np.array(trap_seg_s["full"])[slowed]) / np.nansum(toppra_seg_s[slowed])
        rows.append([f"trapezoid / TOPPRA on the {int(slowed.sum())} segments where it slows down (k > 1)",
                     *stats(seg_ratio[slowed], f"{total:.3f}")])
    print("### 2. Duration against a trapezoidal joint-space profile under the same limits\n")
    table(["what", "median", "p95", "min", "max", "all paths (sum)"], rows)
    full_ratio = trap_path_s["full"][ok] / top
    safe_ratio = trap_path_s["safe"][ok] / top
    print(f"Time TOPPRA saves against the trapezoid (1 − TOPPRA / trapezoid; negative: the trapezoid "
          f"is done first): at the full limits median path {pct(1 - 1 / np.median(full_ratio))}, all "
          f"paths {pct(1 - top.sum() / trap_path_s['full'][ok].sum())}; like for like ({tp.safety:g} x "
          f"the joint limits for both) median path {pct(1 - 1 / np.median(safe_ratio))}, all paths "
          f"{pct(1 - top.sum() / trap_path_s['safe'][ok].sum())}. On a straight segment under joint "
          f"limits alone the time-optimal profile is this trapezoid, so TOPPRA gains only where a cable "
          f"or tension limit binds: it slows down there alone, the trapezoid everywhere. What made the "
          f"trapezoid slow down (the limit broken just below its k, per segment): "
          + ", ".join(f"{k} {v}" for k, v in binding.most_common())
          + f" ({evals} evaluations, {trap_s:.1f} s). Along TOPPRA's segments, limits reached (>= "
          f"{0.97 * tp.safety:.3f} of their value): " + (", ".join(f"{k} {v}/{len(full_usage)}"
                                                               for k, v in active.most_common())
                                                       or "none") +
          f"; this file's evaluator finds a broken limit in {full_broken}/{len(full_usage)} "
          f"full-constraint segments.\n")

    # 3. Joint limits only: what breaks.
    per_kind_seg: Counter = Counter()
    per_kind_path: Counter = Counter()
    worst_ratio = {k: 0.0 for k in ("cable_speed", "cable_accel")}
    min_margin = np.inf
    any_path, any_seg, total_seg, joint_fail = 0, 0, 0, 0
    joint_broken_paths: list[set[str]] = []
    joint_path_s = np.zeros(len(paths))
    for i, segs in enumerate(joint_samples):
        kinds: set[str] = set()
        for s in segs:
            total_seg += 1
            if s is None:
                joint_fail += 1
                continue
            joint_path_s[i] += s.t[-1]
            u = ev.usage(s)
            b = u.broken()
            kinds |= b
            any_seg += bool(b)
            for k in b:
                per_kind_seg[k] += 1
            worst_ratio["cable_speed"] = max(worst_ratio["cable_speed"], u.cable_speed)
            worst_ratio["cable_accel"] = max(worst_ratio["cable_accel"], u.cable_accel)
            min_margin = min(min_margin, u.tension_margin_n)
        for k in kinds:
            per_kind_path[k] += 1
        any_path += bool(kinds)
        joint_broken_paths.append(kinds)
    n_p = len(paths)
    print("### 3. TOPPRA on the joint limits only: how often a cable or tension limit breaks "
          "(100 Hz samples, this file's evaluator)\n")
    table(["limit broken", "paths", "segments", "worst over all samples"], [
        ["cable speed", f"{per_kind_path['cable_speed']}/{n_p} ({pct(per_kind_path['cable_speed'] / n_p)})",
         f"{per_kind_seg['cable_speed']}/{total_seg} ({pct(per_kind_seg['cable_speed'] / total_seg)})",
         f"{worst_ratio['cable_speed']:.2f} x limit"],
        ["cable acceleration",
         f"{per_kind_path['cable_accel']}/{n_p} ({pct(per_kind_path['cable_accel'] / n_p)})",
         f"{per_kind_seg['cable_accel']}/{total_seg} ({pct(per_kind_seg['cable_accel'] / total_seg)})",
         f"{worst_ratio['cable_accel']:.2f} x limit"],
        ["tension (no tensions in the box hold the dynamics)",
         f"{per_kind_path['tension']}/{n_p} ({pct(per_kind_path['tension'] / n_p)})",
         f"{per_kind_seg['tension']}/{total_seg} ({pct(per_kind_seg['tension'] / total_seg)})",
         f"best margin {min_margin:.1f} N"],
        ["any of them", f"{any_path}/{n_p} ({pct(any_path / n_p)})",
         f"{any_seg}/{total_seg} ({pct(any_seg / total_seg)})", ""],
    ])
    jok = ok & (joint_path_s > 0)
    print(f"Joint-only TOPPRA found no parameterization on {joint_fail} segment(s). Its duration "
          f"against every constraint's: median path {np.median(joint_path_s[jok] / toppra_path_s[jok]):.3f}, "
          f"all paths {joint_path_s[jok].sum() / toppra_path_s[jok].sum():.3f} (the time the cable "
          "constraints cost).\n")

    # The independent checker on a few joint-only trajectories: the flagged ones first.
    flagged = [i for i in range(n_p) if joint_broken_paths[i]]
    clean = [i for i in range(n_p) if not joint_broken_paths[i]]
    k_check = args.check_joint_only
    chosen = flagged[: max(k_check - min(2, len(clean)), k_check // 2)]
    chosen += clean[: k_check - len(chosen)]
    rows = []
    agree = 0
    for i in chosen:
        segs = joint_samples[i]
        if any(s is None for s in segs):
            continue
        traj = as_trajectory(timer, segs, paths[i].waypoints[0])
        try:
            report = check_trajectory(arm, scene, base, traj, limits, preset.clearance)
            terms = Counter(v.term for v in report.violations)
            kinds = {CHECKER_KIND[t] for t in terms if t in CHECKER_KIND}
            other = sorted(t for t in terms if t not in CHECKER_KIND)
            same = kinds == joint_broken_paths[i]
            agree += same
            rows.append([i, ", ".join(sorted(joint_broken_paths[i])) or "none",
                         ", ".join(f"{t} ×{c}" for t, c in sorted(terms.items())) or "none",
                         ", ".join(other) or "none", "yes" if same else "no"])
        except Exception as exc:  # reported, the benchmark goes on
            rows.append([i, ", ".join(sorted(joint_broken_paths[i])) or "none", f"error: {exc}", "", "no"])
    print(f"The independent checker on {len(rows)} joint-only trajectories ({len(flagged)} of "
          f"{n_p} flagged by the evaluator; flagged ones first):\n")
    table(["path", "evaluator: broken", "checker: violations (runs)", "checker: other terms",
           "same kinds"], rows)
    print(f"Agreement on the kinds of cable/tension limit broken: {agree}/{len(rows)}.\n")

    # 4. Every full-constraint trajectory through the independent checker.
    t4 = time.perf_counter()
    passed, failures = 0, []
    failure_reports: dict[int, list[Any]] = {}
    for i, res in enumerate(results):
        if not res.timed:
            failures.append((i, f"not timed: {res.reason}"))
            continue
        try:
            report = check_trajectory(arm, scene, base, res.trajectory, limits, preset.clearance)
        except Exception as exc:  # reported, the benchmark goes on
            failures.append((i, f"checker error: {exc}"))
            continue
        if report.ok:
            passed += 1
        else:
            failure_reports[i] = report.violations
            failures.append((i, "; ".join(f"{v.term} at t = {v.t_s:.3f} s: {v.value:.6g} {v.unit} "
                                          f"(limit {v.limit:.6g}; {v.detail})" for v in report.violations)))
    check_s = time.perf_counter() - t4
    stale_path = np.zeros(len(paths), int)
    for i, rec in zip(seg_path, seg_first, strict=True):
        stale_path[i] += rec.stale
    failed = {i for i, _ in failures}
    print("### 4. Every full-constraint trajectory through the independent checker\n")
    each = f"{check_s:.1f} s ({1e3 * check_s / len(results):.0f} ms each)"
    rows = [["all", len(results), passed, len(failures), each]]
    for label, mask in (("timed with a stale cable grid (CableModel cache, id reuse)", stale_path > 0),
                        ("timed without one", stale_path == 0)):
        idx = np.flatnonzero(mask)
        bad = sum(int(i) in failed for i in idx)
        rows.append([label, len(idx), len(idx) - bad, bad, ""])
    table(["trajectories", "count", "pass", "fail", "checker time"], rows)
    fresh = PathTimer(robot, tp)
    segment = fresh._segment

    def uncached_segment(a: np.ndarray, b: np.ndarray) -> Any:
        fresh.cables._cache = None  # no grid of an earlier path can be taken for this one's
        return segment(a, b)

    fresh._segment = uncached_segment
    for i, why in failures:
        recs = [rec for j, rec in zip(seg_path, seg_first, strict=True) if j == i]
        print(f"- path {i} ({stale_path[i]} stale TOPPRA run(s); TOPPRA runs per segment "
              f"{[rec.runs for rec in recs]}): {why}")
        for t_s in sorted({v.t_s for v in failure_reports.get(i, []) if v.term == "equilibrium"}):
            print(f"  - at t = {t_s:.3f} s: {bracket(recs, t_s)}")
        again = fresh.time(paths[i].waypoints)
        verdict = "not timed" if not again.timed else (
            "passes" if check_trajectory(arm, scene, base, again.trajectory, limits, preset.clearance).ok
            else "fails again")
        print(f"  - re-timed with the grid cache cleared before each segment: {verdict}")
    if failures:
        print()
    print(f"Total run time {time.perf_counter() - t_start:.1f} s.")
    return 0


if __name__ == "__main__":
    try:
        code = main()
    except Exception:  # printed; the exit below must still skip OMPL's teardown
        traceback.print_exc()
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)  # no interpreter shutdown: OMPL's leak warnings at exit stay off the output
