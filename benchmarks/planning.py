"""Motion-planning benchmark (issue 8, Performance): tendonplan's planner against the goals and pyroboplan.

    .venv/bin/python benchmarks/planning.py [--pairs 200] [--quick] [--no-pyroboplan] [--cache FILE]

Prints markdown tables; nothing is asserted. The machine may be noisy, so what is compared is
measured in the same run (our variants query by query in turn) and reported as ratios.

Pairs. The built-in `rect` tunnel, the paper arm at three carrier stops in the corridor:
(5, 0, yaw 0, mast 0.4), (3.5, 0.15, yaw 0, mast 0.6) and (6.5, -0.15, yaw 0.3 rad, mast 0.8).
At each stop the viewpoints of plan/targets.py `ring` (8 sectors, 3 cm standoff) on every cable,
rings every RING_STEP_M of arc length within RING_SPAN_M of the stop's x, are solved by one
IKSolver (preset `default`, the stop's collision world), those within LIBRARY_GAP_M of its seed
library (the screen of benchmarks/ik.py); a start and a goal are two solved viewpoints of the
same stop, drawn at random. The IK answers are cached in a JSON file (by default in the system
temp directory: benchmarks/.cache is not git-ignored), keyed by every input that decides them.

Variants, each with the default preset's [plan] table and one MotionPlanner per stop:
all checks (the preset's default terms: limits, σmin, collision, tensions); checks off (limits
and the default's collision term only); and all checks with the other collision term
(CollisionTerm, coal alone, against tendonplan.plan.fast_collision's FastCollisionTerm, coal
behind a distance-field screen: whichever the default does not use).

pyroboplan's RRTConnect (benchmarks/_peers_planning.py, in the peers' venv of benchmarks/ik.py)
gets the exported paper-arm URDF, the same self pairs and the scene as our world crops it at the
stop (the structure and the cable tubes as two coal BVH meshes), contact only (its collision
padding applies one margin to every pair, so it gets none; ours keeps 5 cm): an easier problem
than ours. It runs twice: with a joint step that bounds every
link point's travel between checks by our 1 cm (step = 1 cm / |ρ|₂, ρ the joint levers of
plan/validity.py) and with its default step of 0.05 rad; bidirectional RRTConnect, its
connection distance 20 % of its joint box's diagonal (OMPL's default range), no shortcutting. It
samples in the URDF's joint box, which for the composed joints is wider than our coordinate box,
and it knows no σmin or tensions: its paths are re-checked by our checker and the first failing
check counted.

Then the Panda on pyroboplan's own example (its Panda URDF, its add_object_collisions
obstacles) for both planners, and the cost of one state and of a batched segment.
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import time
import traceback
from collections import Counter
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from ik import _peers_venv

if TYPE_CHECKING:
    from tendonplan.plan.motion import MotionParams, MotionPlanner
    from tendonplan.plan.validity import StateTerm, ValidityChecker
    from tendonplan.robot import Robot
    from tendonplan.scene import CarrierPose, CollisionWorld, Scene

HERE = Path(__file__).resolve().parent
PEER_SCRIPT = HERE / "_peers_planning.py"
DEFAULT_CACHE = Path(tempfile.gettempdir()) / "tendonplan-benchmarks" / "planning-ik.json"
RING_STEP_M = 0.05  # arc length between rings
RING_SPAN_M = 0.7  # rings whose centre is within this of the stop's x
SECTORS = 8
# Viewpoints farther than this from every seed-library pose are not tried: in a full sweep at
# (5, 0, 0) (1502 viewpoints within reach, 940 s of IK) all 14 solved ones were within 0.3.
LIBRARY_GAP_M = 0.3
PYROBOPLAN_DEFAULT_STEP = 0.05  # RRTPlannerOptions.max_step_size's default (rad)
PANDA_PAIRS = 50
STATE_POOL = 300  # valid states timed one by one
END_INVALID = ["start-invalid", "goal-invalid", "in collision"]  # ours, ours, pyroboplan's
NUMPY_PATH = "all checks, numpy path"  # the same checks without the compiled state kernel

GOALS = {
    "exact": 0.99,  # exact solutions within 1 s
    "median_ms": 20.0,  # median planning time, every check on
    "speedup": 20.0,  # times faster than pyroboplan
    "state_us": 50.0,  # one state's full validity
    "batch_us": 5.0,  # per state along a batched segment
}


# --- the stops, their viewpoints and the pairs ---------------------------------------------------


def stops() -> list[CarrierPose]:
    from tendonplan.scene import CarrierPose

    return [CarrierPose(5.0, 0.0, 0.0, 0.4), CarrierPose(3.5, 0.15, 0.0, 0.6),
            CarrierPose(6.5, -0.15, 0.3, 0.8)]


@dataclass
class Stop:
    pose: CarrierPose
    arm: Robot
    world: CollisionWorld
    solutions: list[dict[str, Any]] = field(default_factory=list)  # cable, s_m, sector, q
    planners: dict[str, MotionPlanner] = field(default_factory=dict)

    @property
    def label(self) -> str:
        p = self.pose
        return f"({p.x:g}, {p.y:g}, yaw {p.yaw:g}, mast {p.z:g})"


def cache_key(scene: Scene, preset: Any, poses: list[CarrierPose]) -> str:
    """Every input that decides the IK answers (the code too: the IK's, the targets', the arm's)."""
    import tendonplan

    src = Path(tendonplan.__file__).parent
    files = [*sorted((src / "plan").glob("ik*.py")), src / "plan/targets.py", src / "robot/arm.py"]
    code = hashlib.sha256(b"".join(f.read_bytes() for f in files)).hexdigest()
    text = json.dumps({
        "code": code,
        "ik": repr(preset.ik), "clearance": repr(preset.clearance), "poses": [asdict(p) for p in poses],
        "cables": repr(scene.cables), "mesh": hashlib.sha256(
            np.asarray(scene.mesh.vertices).tobytes() + np.asarray(scene.mesh.faces).tobytes()).hexdigest(),
        "rings": [RING_STEP_M, RING_SPAN_M, SECTORS, LIBRARY_GAP_M],
    }, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def viewpoints(scene: Scene, pose: CarrierPose) -> list[Any]:
    """The ring viewpoints near the stop."""
    from tendonplan.plan.targets import point_on, ring

    out = []
    for cable in scene.cables:
        for s_m in np.arange(0.0, cable.length_m + 1e-9, RING_STEP_M):
            if abs(point_on(cable, float(s_m))[0][0] - pose.x) <= RING_SPAN_M:
                out.extend(ring(cable, float(s_m), SECTORS))
    return out


def library_gap(ik: Any, vp: Any) -> float:
    """How far the viewpoint is from the IK's seed library: tip distance + seed_direction_m
    (0.3 m) per unit of axis chord (the screen of benchmarks/ik.py)."""
    return ik.seed_gap(vp.position, vp.approach)


def solve_viewpoints(stop: Stop, scene: Scene, preset: Any) -> tuple[list[dict[str, Any]], dict[str, int]]:
    from tendonplan.plan.ik import IKSolver

    ik = IKSolver(stop.arm, preset.ik, collision=stop.world)  # ~10 s with a scene: once per stop
    found, statuses = [], Counter()
    for vp in viewpoints(scene, stop.pose):
        if library_gap(ik, vp) > LIBRARY_GAP_M:
            statuses["screened out"] += 1
            continue
        result = ik.solve(vp.position, vp.approach)
        statuses[result.status] += 1
        if result.solved:
            found.append({"cable": vp.cable, "s_m": vp.s_m, "sector": vp.sector, "q": result.q.tolist()})
    return found, dict(statuses)


def load_stops(scene: Scene, preset: Any, cache: Path) -> tuple[list[Stop], dict[str, Any]]:
    from tendonplan.robot import paper_arm_robot
    from tendonplan.scene import CollisionWorld

    robot = paper_arm_robot()
    poses = stops()
    key = cache_key(scene, preset, poses)
    stored = json.loads(cache.read_text()) if cache.is_file() else {}
    hit = stored.get("key") == key
    out = []
    info: dict[str, Any] = {"cache": str(cache), "hit": hit, "ik_s": 0.0, "statuses": []}
    for k, pose in enumerate(poses):
        arm, world = CollisionWorld.on_carrier(robot, scene, pose, params=preset.clearance)
        stop = Stop(pose, arm, world)
        if hit:
            stop.solutions = stored["stops"][k]["solutions"]
            info["statuses"].append(stored["stops"][k]["statuses"])
        else:
            t0 = time.perf_counter()
            stop.solutions, statuses = solve_viewpoints(stop, scene, preset)
            info["ik_s"] += time.perf_counter() - t0
            info["statuses"].append(statuses)
            print(f"  IK at stop {stop.label}: {len(stop.solutions)} solved, {statuses}", file=sys.stderr)
        out.append(stop)
    if not hit:
        cache.parent.mkdir(parents=True, exist_ok=True)
        cache.write_text(json.dumps({"key": key, "stops": [
            {"pose": asdict(s.pose), "solutions": s.solutions, "statuses": st}
            for s, st in zip(out, info["statuses"], strict=True)]}))
    return out, info


def draw_pairs(all_stops: list[Stop], n: int, seed: int) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """n (stop index, start, goal) pairs of distinct viewpoints of one stop, spread over the stops."""
    rng = np.random.default_rng(seed)
    pools = []
    for k, stop in enumerate(all_stops):
        m = len(stop.solutions)
        ij = [(i, j) for i in range(m) for j in range(i + 1, m)]
        order = rng.permutation(len(ij))
        pools.append([(k, *ij[t]) for t in order])
    pairs: list[tuple[int, int, int]] = []
    while len(pairs) < n and any(pools):  # round robin over the stops
        for pool in pools:
            if pool and len(pairs) < n:
                pairs.append(pool.pop())
    out = []
    for k, i, j in pairs:
        sol = all_stops[k].solutions
        out.append((k, np.array(sol[i]["q"]), np.array(sol[j]["q"])))
    return out


# --- our planner ---------------------------------------------------------------------------------


def fast_collision_term() -> Any:
    try:
        from tendonplan.plan.fast_collision import FastCollisionTerm
    except ImportError:
        return None
    return FastCollisionTerm


def collision_class(terms: list[StateTerm]) -> type:
    """The class of the collision term among `terms` (CollisionTerm or a subclass)."""
    from tendonplan.plan.validity import CollisionTerm

    return next(type(t) for t in terms if isinstance(t, CollisionTerm))


def other_collision_class(cls: type) -> type | None:
    """The collision term the preset's default does not use: coal alone or the screened one."""
    from tendonplan.plan.validity import CollisionTerm

    return fast_collision_term() if cls is CollisionTerm else CollisionTerm


def variant_terms(name: str, arm: Robot, world: CollisionWorld, params: MotionParams) -> list[StateTerm]:
    """"all checks" (and NUMPY_PATH, the same terms without the compiled kernel): the preset's
    default terms; "all checks, <class>": the same with that collision term; "checks off": limits
    and the default's collision term (no σmin, no tensions)."""
    from tendonplan.plan.motion import default_terms
    from tendonplan.plan.validity import CollisionTerm, LimitsTerm

    terms = default_terms(arm, world, params)
    cls = collision_class(terms)
    if name == "checks off":
        return [LimitsTerm(arm), cls(world)]
    if name.startswith("all checks, ") and name != NUMPY_PATH:
        other = other_collision_class(cls)
        assert other is not None and name == f"all checks, {other.__name__}"
        return [other(world) if isinstance(t, CollisionTerm) else t for t in terms]
    return terms


def tip_length(checker: ValidityChecker, waypoints: np.ndarray) -> float:
    """The tip's path length (m) along the straight segments, at the checker's resolution."""
    if len(waypoints) < 2:
        return 0.0
    Q = np.concatenate([checker.segment_states(a, b)[:-1] for a, b in itertools.pairwise(waypoints)]
                       + [waypoints[-1:]])
    tips = checker.kinematics.tip_positions_only(Q)
    return float(np.linalg.norm(np.diff(tips, axis=0), axis=1).sum())


@dataclass
class Run:
    """One planner's results over the pairs, in pair order."""

    status: list[str] = field(default_factory=list)
    reason: list[str] = field(default_factory=list)
    ms: list[float] = field(default_factory=list)
    length: list[float] = field(default_factory=list)
    tip_m: list[float] = field(default_factory=list)
    checks: list[int] = field(default_factory=list)
    paths: list[np.ndarray] = field(default_factory=list)

    def add(self, status: str, ms: float, length: float = math.nan, tip_m: float = math.nan,
            checks: int = 0, reason: str = "", path: np.ndarray | None = None) -> None:
        self.status.append(status)
        self.reason.append(reason)
        self.ms.append(ms)
        self.length.append(length)
        self.tip_m.append(tip_m)
        self.checks.append(checks)
        self.paths.append(np.zeros((0, 0)) if path is None else path)

    def array(self, name: str) -> np.ndarray:
        return np.asarray(getattr(self, name))

    @property
    def solved(self) -> np.ndarray:
        return self.array("status") == "solved"


def plan_pairs(all_stops: list[Stop], pairs: list[tuple[int, np.ndarray, np.ndarray]],
               names: list[str]) -> dict[str, Run]:
    """Every pair with every variant in turn (so load changes hit them alike)."""
    runs = {name: Run() for name in names}
    for k, a, b in pairs:
        for name in names:
            planner = all_stops[k].planners[name]
            result = planner.plan(a, b)
            tip = tip_length(planner.checker, result.waypoints) if result.solved else math.nan
            runs[name].add(str(result.status), result.solve_ms, result.length if result.solved else math.nan,
                           tip, result.checks, result.reason, result.waypoints)
    return runs


# --- pyroboplan ----------------------------------------------------------------------------------


def run_peer(python: Path, meta: dict[str, Any], starts: np.ndarray, goals: np.ndarray,
             arrays: dict[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
    with tempfile.TemporaryDirectory() as tmp:
        job, out = Path(tmp) / "job.npz", Path(tmp) / "out.npz"
        np.savez(job, meta=np.array(json.dumps(meta)), starts=starts, goals=goals, **(arrays or {}))
        subprocess.run([str(python), str(PEER_SCRIPT), str(job), str(out)], check=True)
        return dict(np.load(out))


def peer_paths(result: dict[str, np.ndarray]) -> list[np.ndarray]:
    cuts = np.cumsum(result["counts"])[:-1]
    return np.split(result["waypoints"], cuts)


def bvh_arrays(obj: Any) -> tuple[np.ndarray, np.ndarray]:
    bvh = obj.geometry
    faces = np.array([[bvh.tri_indices(i)[c] for c in range(3)] for i in range(bvh.num_tris)])
    return np.asarray(bvh.vertices(), float), faces


def scene_obstacles(world: CollisionWorld) -> tuple[list[dict[str, Any]], dict[str, np.ndarray],
                                                      list[list[str]]]:
    """The world's cropped structure and cable tubes as meshes, and its self pairs by geometry name."""
    obstacles, arrays = [], {}
    for k in (world.structure_id, world.cables_id):
        if not world._present.get(k, False):
            continue
        obj = world.geom.geometryObjects[k]
        vertices, faces = bvh_arrays(obj)
        obstacles.append({"name": obj.name, "kind": "mesh", "placement": obj.placement.homogeneous.tolist()})
        arrays[f"{obj.name}.vertices"], arrays[f"{obj.name}.faces"] = vertices, faces
    names = [g.name for g in world.geom.geometryObjects]
    self_pairs = [[names[i], names[j]] for i, j in world.pairs if j < world.structure_id]
    return obstacles, arrays, self_pairs


def rrt_options(robot: Robot, step: float, params: MotionParams, seed: int) -> dict[str, Any]:
    lo, hi = robot.model.lowerPositionLimit, robot.model.upperPositionLimit
    return {"max_step_size": step, "max_connection_dist": 0.2 * float(np.linalg.norm(hi - lo)),
            "rrt_connect": True, "bidirectional_rrt": True, "rrt_star": False,
            "max_planning_time": params.time_limit_s, "rng_seed": seed, "fast_return": True,
            "goal_biasing_probability": 0.0, "collision_distance_padding": 0.0}


def fine_step(robot: Robot, resolution_m: float) -> float:
    """A joint step (URDF values, Euclidean) after which no link point moved more than resolution_m."""
    from tendonplan.plan.validity import joint_levers

    return resolution_m / float(np.linalg.norm(joint_levers(robot)))


def peer_steps(fine: float) -> dict[str, float]:
    """pyroboplan's two runs by label: our 1 cm guarantee, and its default step."""
    default = PYROBOPLAN_DEFAULT_STEP
    return {f"pyroboplan RRTConnect, step {fine:.4f} rad (1 cm)": fine,
            f"pyroboplan RRTConnect, step {default} rad (its default)": default}


def pyroboplan_rect(python: Path, all_stops: list[Stop], pairs: list[tuple[int, np.ndarray, np.ndarray]],
                    urdf: Path, params: MotionParams, steps: dict[str, float], seed: int) -> dict[str, Run]:
    """pyroboplan's RRTConnect on the pairs, stop by stop; its paths re-checked by our full checker."""
    runs = {label: Run() for label in steps}
    rows: dict[str, list[tuple[int, str, float, float, float, str]]] = {label: [] for label in steps}
    for k, stop in enumerate(all_stops):
        index = [t for t, (s, _, _) in enumerate(pairs) if s == k]
        if not index:
            continue
        obstacles, arrays, self_pairs = scene_obstacles(stop.world)
        starts = np.array([stop.arm.to_urdf(pairs[t][1]) for t in index])
        goals = np.array([stop.arm.to_urdf(pairs[t][2]) for t in index])
        checker = stop.planners["all checks"]
        for label, step in steps.items():
            meta = {"robot": {"urdf": str(urdf), "package_dirs": [str(urdf.parent)]},
                    "obstacles": obstacles, "self_pairs": self_pairs,
                    "options": rrt_options(stop.arm, step, params, seed)}
            result = run_peer(python, meta, starts, goals, arrays)
            for t, status, ms, path in zip(index, result["status"], result["ms"], peer_paths(result),
                                           strict=True):
                if status != 0:
                    rows[label].append((t, "in collision" if status == 2 else "timeout", ms, math.nan,
                                        math.nan, ""))
                    continue
                Q = np.array([stop.arm.from_urdf_values(u) for u in path])
                verdict = checker.check_path(Q)
                rows[label].append((t, "solved", ms, float(np.linalg.norm(np.diff(Q, axis=0), axis=1).sum()),
                                    tip_length(checker.checker, Q), "" if verdict.valid else verdict.term))
    for label in steps:
        for _, status, ms, length, tip, failed in sorted(rows[label]):
            runs[label].add(status, ms, length, tip, reason=failed)
    return runs


# --- Panda on pyroboplan's example ---------------------------------------------------------------


def panda_side_by_side(python: Path | None, preset: Any, n: int, seed: int) -> list[str]:
    import trimesh

    from tendonplan.plan.motion import MotionPlanner, default_terms
    from tendonplan.plan.validity import LimitsTerm
    from tendonplan.robot import Robot
    from tendonplan.scene import Cable, CarrierPose, ClearanceParams, CollisionWorld, Corridor, Scene

    if python is None:
        return ["(skipped: --no-pyroboplan)"]
    folder = Path(subprocess.run([str(python), "-c", "from pyroboplan.models.utils import "
                                  "get_example_models_folder as f; print(f())"],
                                 check=True, capture_output=True, text=True).stdout.strip())
    urdf = folder / "panda_description" / "urdf" / "panda.urdf"
    locked = {"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0}
    panda = Robot.from_urdf(urdf, package_dirs=[str(folder)], tip_frame="panda_hand", locked_joints=locked)
    specs = json.loads(subprocess.run([str(python), str(PEER_SCRIPT), "--panda-obstacles"], check=True,
                                      capture_output=True, text=True).stdout)
    parts = []
    for spec in specs:
        if spec["kind"] == "box":
            part = trimesh.creation.box(spec["size"])
        else:  # circumscribe the sphere: the icosphere's faces lie at most 0.1 % inside it
            part = trimesh.creation.icosphere(subdivisions=4, radius=spec["radius"] * 1.001)
        part.apply_transform(np.asarray(spec["placement"]))
        parts.append(part)
    far = Cable("far", ((-1.0, 50.0, 50.0), (1.0, 50.0, 50.0)), 0.01)  # a scene needs a cable
    scene = Scene("pyroboplan-panda", Path("pyroboplan-panda"), "mesh", (far,),
                  Corridor(((-1.0, 0.0), (1.0, 0.0)), 0.25, 0.0, 0.0), mesh=trimesh.util.concatenate(parts))
    contact = ClearanceParams(clearance_m=0.0, probe_standoff_m=0.0, probe_tolerance_m=0.0)
    arm, world = CollisionWorld.on_carrier(panda, scene, CarrierPose(0.0, 0.0, 0.0, 0.0), params=contact)
    collision = collision_class(default_terms(arm, world, preset.plan))
    ours = {"ours, all checks (limits, σmin, collision)": MotionPlanner(arm, world, preset.plan),
            "ours, limits and collision": MotionPlanner(arm, world, preset.plan,
                                                        terms=[LimitsTerm(arm), collision(world)])}
    full = next(iter(ours.values()))
    rng = np.random.default_rng(seed)
    Q = arm.random_q(20 * n, rng)
    ok = Q[full.checker.valid_mask(Q)]
    for planner in ours.values():  # first-use costs (a collision screen's fields) before timing
        planner.checker.first_invalid(ok[:10])
    pairs = [(0, a, b) for a, b in zip(ok[0::2], ok[1::2], strict=False)][:n]
    runs = {}
    for name, planner in ours.items():
        run = runs[name] = Run()
        for _, a, b in pairs:
            r = planner.plan(a, b)
            run.add(str(r.status), r.solve_ms, r.length if r.solved else math.nan, checks=r.checks,
                    reason=r.reason)
    starts = np.array([arm.to_urdf(a) for _, a, _ in pairs])
    goals = np.array([arm.to_urdf(b) for _, _, b in pairs])
    steps = peer_steps(fine_step(arm, preset.plan.resolution_m))
    for label, step in steps.items():
        meta = {"robot": {"pyroboplan_panda": True, "locked": locked},
                "options": rrt_options(arm, step, preset.plan, seed)}
        result = run_peer(python, meta, starts, goals)
        run = runs[label] = Run()
        for status, ms, path in zip(result["status"], result["ms"], peer_paths(result), strict=True):
            if status == 0:
                Q = np.array([arm.from_urdf_values(u) for u in path])
                run.add("solved", ms, float(np.linalg.norm(np.diff(Q, axis=0), axis=1).sum()))
            else:
                run.add("in collision" if status == 2 else "timeout", ms)
    lines = [f"Panda (pyroboplan's panda.urdf, fingers locked at 0, tip `panda_hand`) on pyroboplan's "
             f"example obstacles ({', '.join(s['name'] for s in specs)}), {len(pairs)} random pairs valid "
             f"for our checks (σmin >= {preset.plan.sigma_required:g}); contact only (clearance 0) for "
             f"both; ours: self pairs by tendonplan's rule, collision by {collision.__name__}; "
             "pyroboplan: its SRDF's self pairs.", ""]
    lines += table(runs, np.ones(len(pairs), bool), tip=False)
    base = runs["ours, all checks (limits, σmin, collision)"]
    for label in steps:
        lines.append(ratio_line(label, runs[label], base))
    lines.append(ratio_line(next(iter(steps)), runs[next(iter(steps))], runs["ours, limits and collision"],
                            "ours with limits and collision only"))
    return lines


# --- cost of one state and one segment -----------------------------------------------------------


def time_calls(fn: Any, items: list[Any], repeats: int) -> np.ndarray:
    """Seconds per call, each item `repeats` times (after one warm-up pass)."""
    for item in items[:5]:
        fn(item)
    out = []
    for _ in range(repeats):
        for item in items:
            t0 = time.perf_counter()
            fn(item)
            out.append(time.perf_counter() - t0)
    return np.array(out)


def state_costs(stop: Stop, params: MotionParams, runs: dict[str, Run],
                pairs: list[tuple[int, np.ndarray, np.ndarray]], quick: bool
                ) -> tuple[list[str], float, float]:
    """µs per state: single states and batched 1 cm segments, every check and each term alone."""
    from tendonplan.plan.validity import ValidityChecker

    full = stop.planners["all checks"].checker
    run = runs["all checks"]
    segments = [(a, b) for (k, _, _), path, ok in zip(pairs, run.paths, run.solved, strict=True)
                if k == 0 and ok for a, b in itertools.pairwise(path)]
    if not segments:
        return ["(no solved path at stop (5, 0, 0): no valid segments to time)"], math.nan, math.nan
    pool = np.concatenate([full.segment_states(a, b) for a, b in segments])
    pool = pool[np.random.default_rng(0).permutation(len(pool))[:STATE_POOL]]
    repeats = 2 if quick else 5
    terms = {"all checks": full.terms, **{f"{t.name} ({type(t).__name__})": [t] for t in full.terms}}
    terms[NUMPY_PATH] = full.terms
    for name, planner in stop.planners.items():  # the other collision term, its fields built
        if name.startswith("all checks, ") and name != NUMPY_PATH:
            terms[name] = planner.checker.terms
            other = next(t for t in planner.checker.terms if t.name == "collision")
            terms[f"collision ({type(other).__name__})"] = [other]
    lines = [f"Paper arm in rect at stop {stop.label}: {len(pool)} single states and {len(segments)} "
             f"segments ({sum(len(full.segment_states(a, b)) for a, b in segments)} states at "
             f"{params.resolution_m * 100:g} cm) from the solved paths there (all valid, so every term "
             "runs on every state); median over calls; per state along a segment = (segment_states + "
             "first_invalid on the batch) / its states.", "",
             "| checks | one state (µs) | p95 one state (µs) | per state, batched segment (µs) | "
             "segment total / states (µs) |", "|---|---:|---:|---:|---:|"]
    single_us = batch_us = math.nan
    for name, chosen in terms.items():
        checker = ValidityChecker(stop.arm, chosen, params.resolution_m, compiled=name != NUMPY_PATH)
        one = time_calls(lambda q, c=checker: c.first_invalid(q[None]), list(pool), repeats) * 1e6
        seg_states = [len(checker.segment_states(a, b)) for a, b in segments]
        seg = time_calls(lambda ab, c=checker: c.first_invalid(c.segment_states(*ab)), segments, repeats)
        per = seg * 1e6 / np.tile(seg_states, repeats)
        total = seg.sum() * 1e6 / (sum(seg_states) * repeats)
        lines.append(f"| {name} | {np.median(one):.1f} | {np.percentile(one, 95):.1f} | "
                     f"{np.median(per):.2f} | {total:.2f} |")
        if name == "all checks":
            single_us, batch_us = float(np.median(one)), float(np.median(per))
    return lines, single_us, batch_us


# --- tables --------------------------------------------------------------------------------------


def _med(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.median(x)) if len(x) else math.nan


def _p95(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.percentile(x, 95)) if len(x) else math.nan


def _pct(k: int | float, n: int) -> str:
    return f"{100.0 * k / n:.1f} %" if n else "-"


def exact_within(run: Run, limit_ms: float) -> np.ndarray:
    return run.solved & (run.array("ms") <= limit_ms)


def table(runs: dict[str, Run], joinable: np.ndarray, tip: bool = True,
          limit_ms: float = 1000.0) -> list[str]:
    """One row per planner; times and lengths over the joinable pairs (lengths: solved ones)."""
    n, nj = len(joinable), int(joinable.sum())
    head = ("| planner | pairs | exact ≤ 1 s (all) | exact ≤ 1 s (joinable) | disconnected | end "
            "invalid | no path in time | solved after 1 s | median ms | p95 ms | median length (rad) |"
            + (" median tip path (m) |" if tip else "") + " states checked / s |")
    lines = [head, "|---|" + "---:|" * (12 if tip else 11)]
    for name, run in runs.items():
        status = run.array("status")
        ok = exact_within(run, limit_ms)
        ms, checks = run.array("ms"), run.array("checks")
        rate = (f"{checks[joinable].sum() / (ms[joinable].sum() / 1e3):,.0f}"
                if checks[joinable].sum() else "-")
        row = (f"| {name} | {n} | {_pct(ok.sum(), n)} | {_pct((ok & joinable).sum(), nj)} | "
               f"{(status == 'disconnected').sum()} | {np.isin(status, END_INVALID).sum()} | "
               f"{(status == 'timeout').sum()} | {(run.solved & ~ok).sum()} | "
               f"{_med(ms[joinable]):.1f} | {_p95(ms[joinable]):.1f} | "
               f"{_med(run.array('length')[joinable]):.2f} |")
        if tip:
            row += f" {_med(run.array('tip_m')[joinable]):.2f} |"
        lines.append(row + f" {rate} |")
    return lines


def ratio_line(label: str, peer: Run, ours: Run, ours_name: str = "ours with all checks") -> str:
    both = peer.solved & ours.solved
    if not both.any():
        return f"- {label}: no pair both solved"
    a, b = _med(peer.array("ms")[both]), _med(ours.array("ms")[both])
    slower = f" (ours {b / a:.1f}× slower)" if a < b else ""
    return (f"- {label} / {ours_name}, median time over the {both.sum()} pairs both solve: "
            f"{a:.1f} ms / {b:.1f} ms = **{a / b:.2f}×**{slower}")


def reasons(run: Run) -> list[str]:
    """The disconnected pairs' reasons, with the start's and goal's own values left out."""
    counts: Counter[str] = Counter()
    for status, reason in zip(run.status, run.reason, strict=True):
        if status == "disconnected":
            counts[re.sub(r" \((?:\w+ = )?-?[\d.]+°\)", "", reason)] += 1
    return [f"- {k} × {text}" for text, k in counts.most_common()]


# --- main ----------------------------------------------------------------------------------------


def measure(args: argparse.Namespace) -> None:
    from tendonplan.plan.motion import MotionPlanner, default_terms
    from tendonplan.presets import load_preset
    from tendonplan.robot import PaperArmParams, export_paper_arm
    from tendonplan.scene import build_scene, load_scene

    t_start = time.perf_counter()
    preset = load_preset("default")
    params = preset.plan
    tmp = tempfile.TemporaryDirectory()
    scene = load_scene(build_scene("rect").write(Path(tmp.name) / "rect"))
    all_stops, ik_info = load_stops(scene, preset, Path(args.cache))
    pairs = draw_pairs(all_stops, args.pairs, args.seed)
    first = all_stops[0]
    default_cls = collision_class(default_terms(first.arm, first.world, params))
    other_cls = other_collision_class(default_cls)
    names = (["all checks", NUMPY_PATH, "checks off"]
             + ([f"all checks, {other_cls.__name__}"] if other_cls else []))
    build_s: dict[str, float] = {}
    for stop in all_stops:
        for name in names:
            t0 = time.perf_counter()
            chosen = replace(params, compiled_checks=False) if name == NUMPY_PATH else params
            planner = stop.planners[name] = MotionPlanner(
                stop.arm, stop.world, chosen, terms=variant_terms(name, stop.arm, stop.world, params))
            if stop.solutions:  # first-use costs (a collision screen's fields) belong to the set-up
                planner.checker.first_invalid(np.array([s["q"] for s in stop.solutions]))
            build_s[name] = build_s.get(name, 0.0) + time.perf_counter() - t0
    runs = plan_pairs(all_stops, pairs, names)
    full = runs["all checks"]
    joinable = full.array("status") != "disconnected"

    python = None if args.no_pyroboplan else _peers_venv()
    peer: dict[str, Run] = {}
    if python is not None:
        urdf, _ = export_paper_arm(PaperArmParams(), Path(tmp.name) / "arm")
        steps = peer_steps(fine_step(all_stops[0].arm, params.resolution_m))
        peer = pyroboplan_rect(python, all_stops, pairs, urdf, params, steps, args.seed)

    cost_lines, single_us, batch_us = state_costs(all_stops[0], params, runs, pairs, args.quick)
    panda_lines = panda_side_by_side(python, preset, 10 if args.quick else PANDA_PAIRS, args.seed)

    # --- print ---
    n = len(pairs)
    print("# Motion planning benchmark (issue 8)\n\npreset `default` [plan]: "
          + ", ".join(f"{k} = {v}" for k, v in asdict(params).items())
          + "; solve_ms includes the shortcutting; pyroboplan: the same time limit, no shortcutting.\n")
    print("## Pairs\n")
    print(f"| stop | ring viewpoints | screened out (library gap > {LIBRARY_GAP_M:g}) | IK tried | IK solved "
          "| pairs |\n|---|---:|---:|---:|---:|---:|")
    for k, (stop, statuses) in enumerate(zip(all_stops, ik_info["statuses"], strict=True)):
        total, out = sum(statuses.values()), statuses.get("screened out", 0)
        print(f"| {stop.label} | {total} | {out} | {total - out} | {len(stop.solutions)} | "
              f"{sum(1 for s, _, _ in pairs if s == k)} |")
    print(f"\nIK answers {'read from' if ik_info['hit'] else 'solved and written to'} {ik_info['cache']}"
          + ("" if ik_info["hit"] else f" ({ik_info['ik_s']:.0f} s)")
          + f"; IK statuses over all stops: {dict(sum(map(Counter, ik_info['statuses']), Counter()))}."
          f" Planner set-up (barrier search included), summed over the stops: "
          + ", ".join(f"{k} {v:.1f} s" for k, v in build_s.items()) + ".\n")
    if n < args.pairs:
        print(f"**Only {n} pairs could be formed (asked for {args.pairs}).**\n")
    print(f"## rect tunnel, paper arm, {n} pairs\n")
    print("Variants: all checks = the preset's default terms, in order "
          + ", ".join(f"{t.name} ({type(t).__name__})" for t in first.planners["all checks"].checker.terms)
          + f"; {NUMPY_PATH} = the same terms evaluated by numpy, without the compiled state kernel"
          + f"; checks off = limits and {default_cls.__name__}"
          + (f"; all checks, {other_cls.__name__} = the default terms with that collision term" if other_cls
             else "") + ".\n")
    print(f"Joinable = not reported `disconnected` by the all-checks planner ({int(joinable.sum())} of {n}); "
          "times, lengths and states/s are over the joinable pairs (lengths over the solved ones).\n")
    for line in table({**runs, **peer}, joinable):
        print(line)
    print(f"\nDisconnected ({(~joinable).sum()} pairs), by reason:")
    for line in reasons(full) or ["- none"]:
        print(line)
    print("\nOther failures (first three kinds per variant; numbers in the reasons vary per pair):")
    if all(s in ("solved", "disconnected") for run in runs.values() for s in run.status):
        print("- none")
    for name, run in runs.items():
        bad = Counter(f"{s}: {re.sub(r'[0-9.]+', '#', r)}"
                      for s, r in zip(run.status, run.reason, strict=True)
                      if s not in ("solved", "disconnected"))
        for text, count in bad.most_common(3):
            print(f"- {name}: {count} × {text[:240]}")
    if "checks off" in runs:
        off = runs["checks off"]
        print(f"\nChecks off on the {(~joinable).sum()} pairs disconnected with all checks: "
              f"{(off.solved & ~joinable).sum()} solved (through states the tension check refuses).")
    both = full.solved & runs["checks off"].solved & joinable
    ratios = []
    if both.any():
        a, b = _med(full.array("ms")[both]), _med(runs["checks off"].array("ms")[both])
        ratios.append(f"- all checks / checks off, median time over the {both.sum()} pairs both solve: "
                      f"{a:.1f} / {b:.1f} ms = {a / b:.2f}×")
    numpy_run = runs[NUMPY_PATH]
    both = full.solved & numpy_run.solved
    if both.any():
        a, b = _med(numpy_run.array("ms")[both]), _med(full.array("ms")[both])
        ratios.append(f"- {NUMPY_PATH} / all checks (compiled kernel), median time over the {both.sum()} "
                      f"pairs both solve: {a:.1f} / {b:.1f} ms = {a / b:.2f}×")
    if other_cls is not None:
        alt = runs[f"all checks, {other_cls.__name__}"]
        both = full.solved & alt.solved
        if both.any():
            a, b = _med(alt.array("ms")[both]), _med(full.array("ms")[both])
            ratios.append(f"- all checks, {other_cls.__name__} / {default_cls.__name__} (the default), "
                          f"median time over the {both.sum()} pairs both solve: {a:.1f} / {b:.1f} ms "
                          f"= {a / b:.2f}×")
    else:
        ratios.append("- FastCollisionTerm: tendonplan.plan.fast_collision not importable, variant skipped")
    speedup = math.nan
    for label, run in peer.items():
        ratios.append(ratio_line(label, run, full))
        ratios.append("  " + ratio_line(label, run, runs["checks off"], "ours with checks off"))
        invalid = Counter(r for r, ok in zip(run.reason, run.solved, strict=True) if ok and r)
        ratios.append(f"  - its {run.solved.sum()} paths under our checks at 1 cm: "
                      f"{run.solved.sum() - sum(invalid.values())} pass, failing first on {dict(invalid)}")
        both = run.solved & full.solved
        if both.any() and math.isnan(speedup):
            speedup = _med(run.array("ms")[both]) / _med(full.array("ms")[both])
    print("\n" + "\n".join(ratios))

    print("\n## Panda, side by side\n")
    print("\n".join(panda_lines))
    print("\n## Cost of one state and one segment\n")
    print("\n".join(cost_lines))

    exact = exact_within(full, 1000.0)
    median = _med(full.array("ms")[joinable])
    measured = [
        ("exact solutions within 1 s", "≥ 99 %",
         f"{_pct((exact & joinable).sum(), int(joinable.sum()))} of joinable "
         f"({_pct(exact.sum(), n)} of all {n})", (exact & joinable).sum() >= GOALS["exact"] * joinable.sum()),
        ("median planning time, every check on", f"≤ {GOALS['median_ms']:g} ms",
         f"{median:.1f} ms", median <= GOALS["median_ms"]),
        ("faster than pyroboplan (1 cm step, median ratio)", f"≥ {GOALS['speedup']:g}×",
         f"{speedup:.1f}×" if math.isfinite(speedup) else "not measured",
         math.isfinite(speedup) and speedup >= GOALS["speedup"]),
        ("one state's full validity", f"≤ {GOALS['state_us']:g} µs", f"{single_us:.1f} µs",
         single_us <= GOALS["state_us"]),
        ("per state along a batched segment", f"≤ {GOALS['batch_us']:g} µs", f"{batch_us:.2f} µs",
         batch_us <= GOALS["batch_us"]),
    ]
    print("\n## Goals (issue 8)\n\n| goal | target | measured | |\n|---|---|---|---|")
    for goal, target, value, met in measured:
        print(f"| {goal} | {target} | {value} | {'met' if met else '**not met**'} |")
    missed = [g for g, _, _, met in measured if not met]
    print(f"\n{'Goals not met: ' + '; '.join(missed) + '.' if missed else 'All goals met.'} "
          f"Total benchmark time {time.perf_counter() - t_start:.0f} s.")
    tmp.cleanup()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--pairs", type=int, default=200, help="start/goal pairs in rect (default 200)")
    parser.add_argument("--quick", action="store_true", help="smoke run: 20 pairs, fewer repeats")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--cache", default=str(DEFAULT_CACHE), help=f"IK answers (default {DEFAULT_CACHE})")
    parser.add_argument("--no-pyroboplan", action="store_true", help="skip the peer (no peers' venv)")
    args = parser.parse_args()
    if args.quick:
        args.pairs = min(args.pairs, 20)
    code = 0
    try:
        measure(args)
    except Exception:
        traceback.print_exc()
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)  # no interpreter shutdown: OMPL's leak warnings at exit stay off the output


if __name__ == "__main__":
    main()
