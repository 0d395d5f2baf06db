"""How often the stops stage's IK calls a (viewpoint, stop) pair failed when a valid answer exists.

    .venv/bin/python benchmarks/ik_misses.py [--pairs 120] [--seed 0] [--length 4] [--cables L1-C,R3-B]
        [--grid coarse] [--preset NAME|FILE] [--params FILE] [--witness 20] [--library 50]
        [--random 20] [--dense 10]

Issue 10, item 5: "a failure verdict is only as good as the search behind it". What is measured:

1. The pairs. The same case as benchmarks/stops.py (rect, cables, candidate grid, preset): the
   capability maps score every (candidate stop, viewpoint) pair within reach, and the pairs the
   map calls likely are the ones the stage gives to the IK. They are drawn at random (fixed RNG
   seed) and solved by the stage's IK (`IKSolver` with clearance rows, the [probe] cone and force,
   `diagnose=True` as in the reasons stage) until `--pairs` of them have failed as unreachable,
   collision, singular or tension-infeasible.
2. The broad search, per failed pair, with the same NLP, preset, cone and force but one start per
   call (`max_starts = 1`, so every seed is one IPOPT start with its clearance rounds), the seed
   sources in this order, stopping at the first valid answer:
   - witness: the capability map's `witness_seeds` (k = 20), valid samples near the probe pose;
   - library: the 50 nearest samples of the IK's own seed library (its default uses 6);
   - random: valid (σ, tensions), collision-free configurations drawn uniformly in the box;
   - dense: the witness and library seeds perturbed (N(0, 0.15 rad), 20 each), the valid and
     collision-free ones ranked by distance to the probe pose (tip m + 0.3 per unit axis chord
     beyond the cone), IK from the best `--dense` of them.
   An answer counts only when the IK says "solved" and the independent re-check agrees:
   `pose_verdict` (FK, limits, σmin, exact statics under the force) and `CollisionWorld.collides`.
3. The share of failed pairs the broad search answers, per verdict class (goal < 1 %), the mean
   time of the stage's verdict and of the broad search, and which seed source found each miss.
   A collision verdict whose target itself leaves the probe's end within the clearance of the
   scene ("the target leaves the probe's end too close") is counted apart: no seed changes it.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from stops import DEFAULT_CABLES, Case, make_case, warm_maps

from tendonplan.errors import UserInputError
from tendonplan.plan.capability import CapabilityMap
from tendonplan.plan.carrier import candidate_stops
from tendonplan.plan.ik import IKResult, IKSolver, _batch_verdict, pose_verdict
from tendonplan.plan.stop_plan import capability_maps
from tendonplan.plan.stops import score_pairs
from tendonplan.plan.targets import Viewpoint, scene_viewpoints
from tendonplan.robot import PaperArmParams, Robot, paper_arm_robot
from tendonplan.robot.batch import BatchKinematics
from tendonplan.scene.collision import CarrierPose, CollisionWorld

FAILURES = ("unreachable", "collision", "singular", "tension-infeasible")
BLOCKED = "the target leaves the probe"
SOURCES = ("witness", "library", "random", "dense")
DIRECTION_M = 0.3  # per unit axis chord, as the seed library's metric
PERTURB_RAD = 0.15
PERTURB_PER_SEED = 20
RANDOM_DRAWS = 4000
GOAL = 0.01


@dataclass
class Pair:
    """One failed pair: the stage's verdict and what the broad search found."""

    stop: int
    viewpoint: int
    verdict: str
    reason: str
    stage_s: float
    broad_s: float = 0.0
    starts: int = 0
    found_by: str = ""  # a seed source, or "" when nothing valid was found
    found_at: int = -1  # index of the successful seed within its source

    @property
    def kind(self) -> str:
        if self.verdict == "collision" and BLOCKED in self.reason:
            return "collision (target itself too close)"
        return self.verdict


@dataclass
class Solvers:
    """The stage's IK and the broad search's one-start IK, each with its own world."""

    stage: IKSolver
    broad: IKSolver
    broad_world: CollisionWorld
    force_n: float
    acceptance_deg: float

    def at(self, pose: CarrierPose) -> None:
        for ik in (self.stage, self.broad):
            if ik.collision is None or ik.collision.base != pose:
                ik.set_base(pose)


def make_solvers(robot: Robot, case: Case, pose: CarrierPose) -> Solvers:
    preset = case.preset
    arm, world = CollisionWorld.on_carrier(robot, case.scene, pose, params=preset.clearance)
    stage = IKSolver(arm, preset.ik, collision=world)
    arm2, world2 = CollisionWorld.on_carrier(robot, case.scene, pose, params=preset.clearance)
    broad = IKSolver(arm2, replace(preset.ik, max_starts=1), collision=world2)
    return Solvers(stage, broad, world2, preset.probe.contact_force_n, preset.probe.acceptance_deg)


def likely_pairs(robot: Robot, case: Case, viewpoints: Sequence[Viewpoint], candidates: Sequence[CarrierPose],
                 maps: dict[float, CapabilityMap]) -> np.ndarray:
    """(stop, viewpoint) rows the map calls likely: the pairs the stage gives to the IK."""
    pairs = score_pairs(viewpoints, candidates, maps, robot.reach_m, case.preset.probe.acceptance_deg,
                        case.params.min_score, max_gap_m=case.params.max_sample_gap_m)
    rows = [(c, int(v)) for c, vs in enumerate(pairs.vps) for v in vs]
    return np.array(rows, dtype=int).reshape(-1, 2)


def sample_failures(sv: Solvers, viewpoints: Sequence[Viewpoint], candidates: Sequence[CarrierPose],
                    rows: np.ndarray, n: int, rng: np.random.Generator) -> tuple[list[Pair], int, int]:
    """Random likely pairs solved by the stage's IK until n have failed; (failures, tried, solved)."""
    out: list[Pair] = []
    tried = solved = 0
    for k in rng.permutation(len(rows)):
        if len(out) >= n:
            break
        c, v = (int(x) for x in rows[k])
        sv.at(candidates[c])
        res, dt = solve_timed(sv.stage, viewpoints[v], sv, seed=None, diagnose=True)
        tried += 1
        solved += res.solved
        if res.status in FAILURES:
            out.append(Pair(c, v, res.status, res.reason, dt))
    return out, tried, solved


def solve_timed(ik: IKSolver, vp: Viewpoint, sv: Solvers, seed: np.ndarray | None,
                diagnose: bool) -> tuple[IKResult, float]:
    t0 = time.perf_counter()
    res = ik.solve(vp.position, vp.approach, -sv.force_n * vp.approach, seed=seed,
                   acceptance_deg=sv.acceptance_deg, diagnose=diagnose)
    return res, time.perf_counter() - t0


def accepted(sv: Solvers, vp: Viewpoint, res: IKResult) -> bool:
    """The IK's "solved" confirmed by the independent re-check (pose verdict + coal)."""
    if not res.solved or res.q is None:
        return False
    status, _ = pose_verdict(sv.broad.robot, res.q, None, vp.position, vp.approach,
                             -sv.force_n * vp.approach, sv.broad.params, sv.acceptance_deg)
    return status == "solved" and not sv.broad_world.collides(res.q)


def base_pose(robot: Robot, vp: Viewpoint) -> tuple[np.ndarray, np.ndarray]:
    M = robot.mount
    return M.rotation.T @ (vp.position - M.translation), M.rotation.T @ vp.approach


def valid_free(sv: Solvers, Q: np.ndarray) -> np.ndarray:
    """The rows of Q within limits (clipped), non-singular, tension-feasible and collision-free."""
    robot, prm = sv.broad.robot, sv.broad.params
    if not len(Q):
        return Q
    Q = np.clip(Q, robot.lower, robot.upper)
    v = _batch_verdict(robot, BatchKinematics(robot), Q)
    Q = Q[(v.sigma_min >= prm.sigma_required) & (v.margin_n >= prm.tension_margin_n)]
    return Q[~sv.broad_world.collides_many(Q)] if len(Q) else Q


def pose_distance(sv: Solvers, Q: np.ndarray, vp: Viewpoint) -> np.ndarray:
    """Tip metres + DIRECTION_M per unit axis chord beyond the acceptance cone (world frame)."""
    v = _batch_verdict(sv.broad.robot, BatchKinematics(sv.broad.robot), Q)
    tip = np.linalg.norm(v.tips - vp.position, axis=1)
    angle = np.arccos(np.clip(v.axes @ vp.approach, -1.0, 1.0))
    beyond = np.maximum(0.0, angle - math.radians(sv.acceptance_deg))
    return tip + DIRECTION_M * 2.0 * np.sin(beyond / 2.0)


def seed_sources(sv: Solvers, cmap: CapabilityMap, vp: Viewpoint, args: argparse.Namespace,
                 rng: np.random.Generator) -> dict[str, np.ndarray]:
    """The broad search's seeds by source (module docstring); dense is built from the others."""
    p_base, d_base = base_pose(sv.broad.robot, vp)
    witness = cmap.witness_seeds(p_base, d_base, sv.acceptance_deg, k=args.witness)
    library = sv.broad.library.q[sv.broad.library.nearest(p_base, d_base, args.library)]
    drawn = valid_free(sv, sv.broad.robot.random_q(RANDOM_DRAWS, rng))
    random = drawn[rng.permutation(len(drawn))[: args.random]]
    parents = np.vstack([witness, library[:10]]) if len(witness) else library[:10]
    noise = rng.normal(0.0, PERTURB_RAD, size=(len(parents), PERTURB_PER_SEED, parents.shape[1]))
    near = valid_free(sv, (parents[:, None, :] + noise).reshape(-1, parents.shape[1]))
    dense = near[np.argsort(pose_distance(sv, near, vp))[: args.dense]] if len(near) else near
    return {"witness": witness, "library": library, "random": random, "dense": dense}


def broad_search(sv: Solvers, maps: dict[float, CapabilityMap], pair: Pair, vp: Viewpoint,
                 pose: CarrierPose, args: argparse.Namespace, rng: np.random.Generator) -> None:
    """One-start IK from every seed of every source until an accepted answer (fills `pair`)."""
    t0 = time.perf_counter()
    sv.at(pose)
    for source, seeds in seed_sources(sv, maps[pose.tilt], vp, args, rng).items():
        for i, q0 in enumerate(seeds):
            res, _ = solve_timed(sv.broad, vp, sv, seed=q0, diagnose=False)
            pair.starts += 1
            if accepted(sv, vp, res):
                pair.found_by, pair.found_at = source, i
                pair.broad_s = time.perf_counter() - t0
                return
    pair.broad_s = time.perf_counter() - t0


def report(pairs: Sequence[Pair], tried: int, solved: int, viewpoints: Sequence[Viewpoint],
           candidates: Sequence[CarrierPose]) -> None:
    print(f"likely pairs solved by the stage's IK until {len(pairs)} failed: {tried} tried, "
          f"{solved} solved\n")
    print("| verdict class | pairs sampled | found by broad search | share % | mean stage IK s "
          "| mean broad search s | mean starts |\n|---|---:|---:|---:|---:|---:|---:|")
    kinds = sorted({p.kind for p in pairs})
    for kind, group in [(k, [p for p in pairs if p.kind == k]) for k in kinds] + [("all", list(pairs))]:
        found = sum(bool(p.found_by) for p in group)
        print(f"| {kind} | {len(group)} | {found} | {100 * found / max(1, len(group)):.1f} | "
              f"{np.mean([p.stage_s for p in group]):.2f} | {np.mean([p.broad_s for p in group]):.1f} | "
              f"{np.mean([p.starts for p in group]):.0f} |")
    found = [p for p in pairs if p.found_by]
    share = len(found) / max(1, len(pairs))
    print(f"\n- misses: {len(found)} of {len(pairs)} failed pairs = {100 * share:.1f} % "
          f"(goal < {100 * GOAL:g} %): {'met' if share < GOAL else 'NOT met'}")
    print("- found first by source: " + ", ".join(
        f"{s} {sum(p.found_by == s for p in found)}" for s in SOURCES))
    for p in found:
        c = candidates[p.stop]
        print(f"  - {viewpoints[p.viewpoint].id} from ({c.x:.2f}, {c.y:.2f}, yaw {math.degrees(c.yaw):.0f}°, "
              f"mast {c.z:.2f}, tilt {math.degrees(c.tilt):.0f}°): stage said {p.verdict} "
              f"({p.reason[:110]}); found by {p.found_by} seed #{p.found_at}")


def parse(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--pairs", type=int, default=120, help="failed pairs to search again")
    p.add_argument("--seed", type=int, default=0, help="RNG seed of the sample and the random seeds")
    p.add_argument("--length", type=float, default=4.0)
    p.add_argument("--cables", default=DEFAULT_CABLES)
    p.add_argument("--grid", choices=("coarse", "preset"), default="coarse")
    p.add_argument("--preset", default="default", help="preset name or file")
    p.add_argument("--params", type=Path, help="the arm's parameter file (default: the paper arm), e.g. a "
                   "design study's chosen/params.toml with --preset chosen/preset.toml --grid preset")
    p.add_argument("--witness", type=int, default=20)
    p.add_argument("--library", type=int, default=50)
    p.add_argument("--random", type=int, default=20)
    p.add_argument("--dense", type=int, default=10)
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse(argv)
    rng = np.random.default_rng(args.seed)
    with tempfile.TemporaryDirectory() as tmp:
        try:  # a bad --params or --preset: one line naming the file, exit 2
            robot = paper_arm_robot(PaperArmParams.load(args.params) if args.params else None)
            case = make_case(args.length, args.cables, args.preset, args.grid, None, Path(tmp))
        except UserInputError as exc:
            print(f"ik_misses: {exc}", file=sys.stderr)
            return 2
        return run(robot, case, args, rng)


def run(robot: Robot, case: Case, args: argparse.Namespace, rng: np.random.Generator) -> int:
    warm_maps(robot, case.preset)
    viewpoints = scene_viewpoints(case.cables)
    candidates = candidate_stops(case.scene, case.preset.carrier)
    maps = capability_maps(robot, case.preset)
    rows = likely_pairs(robot, case, viewpoints, candidates, maps)
    print(f"## IK misses: rect {args.length:g} m, cables {args.cables}, {args.grid} grid, preset "
          f"{args.preset!r}, seed {args.seed}; {len(rows)} likely pairs over {len(candidates)} "
          "candidate stops\n",
          flush=True)
    sv = make_solvers(robot, case, candidates[0])
    pairs, tried, solved = sample_failures(sv, viewpoints, candidates, rows, args.pairs, rng)
    for k, pair in enumerate(pairs):
        broad_search(sv, maps, pair, viewpoints[pair.viewpoint], candidates[pair.stop], args, rng)
        if (k + 1) % 10 == 0:
            print(f"  searched {k + 1}/{len(pairs)}, found {sum(bool(p.found_by) for p in pairs[:k + 1])}",
                  file=sys.stderr, flush=True)
    report(pairs, tried, solved, viewpoints, candidates)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
