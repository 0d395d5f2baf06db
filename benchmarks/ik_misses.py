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
2. The broad search (`tendonplan.plan.ik_broad.BroadSearch`, the one the design study's reason
   checks use), per failed pair from the same stop: the same NLP, preset, cone and force, per
   seed the IK's Newton projection then one IPOPT start, seeds from the capability map's
   witnesses (`--witness`), the IK's seed library (`--library`), uniform valid draws
   (`--random`) and perturbations of the first two (`--dense`), stopping at the first answer
   that a re-check from the answer alone accepts (`pose_verdict` and `CollisionWorld.collides`).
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
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from stops import DEFAULT_CABLES, Case, make_case, warm_maps

from tendonplan.errors import UserInputError
from tendonplan.plan.capability import CapabilityMap
from tendonplan.plan.carrier import candidate_stops
from tendonplan.plan.ik import IKSolver
from tendonplan.plan.ik_broad import SOURCES, BroadParams, BroadSearch
from tendonplan.plan.stop_plan import capability_maps
from tendonplan.plan.stops import score_pairs
from tendonplan.plan.targets import Viewpoint, scene_viewpoints
from tendonplan.robot import PaperArmParams, Robot, paper_arm_robot
from tendonplan.scene.collision import CarrierPose, CollisionWorld

FAILURES = ("unreachable", "collision", "singular", "tension-infeasible")
BLOCKED = "the target leaves the probe"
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


def stage_solver(robot: Robot, case: Case, pose: CarrierPose) -> IKSolver:
    arm, world = CollisionWorld.on_carrier(robot, case.scene, pose, params=case.preset.clearance)
    return IKSolver(arm, case.preset.ik, collision=world)


def likely_pairs(robot: Robot, case: Case, viewpoints: Sequence[Viewpoint], candidates: Sequence[CarrierPose],
                 maps: dict[float, CapabilityMap]) -> np.ndarray:
    """(stop, viewpoint) rows the map calls likely: the pairs the stage gives to the IK."""
    pairs = score_pairs(viewpoints, candidates, maps, robot.reach_m, case.preset.probe.acceptance_deg,
                        case.params.min_score, max_gap_m=case.params.max_sample_gap_m)
    rows = [(c, int(v)) for c, vs in enumerate(pairs.vps) for v in vs]
    return np.array(rows, dtype=int).reshape(-1, 2)


def sample_failures(stage: IKSolver, broad: BroadSearch, viewpoints: Sequence[Viewpoint],
                    candidates: Sequence[CarrierPose], rows: np.ndarray, n: int,
                    rng: np.random.Generator) -> tuple[list[Pair], int, int]:
    """Random likely pairs solved by the stage's IK until n have failed; (failures, tried, solved)."""
    out: list[Pair] = []
    tried = solved = 0
    for k in rng.permutation(len(rows)):
        if len(out) >= n:
            break
        c, v = (int(x) for x in rows[k])
        stage.set_base(candidates[c])
        vp = viewpoints[v]
        t0 = time.perf_counter()
        res = stage.solve(vp.position, vp.approach, -broad.force_n * vp.approach,
                          acceptance_deg=broad.acceptance_deg, diagnose=True)
        tried += 1
        solved += res.solved
        if res.status in FAILURES:
            out.append(Pair(c, v, res.status, res.reason, time.perf_counter() - t0))
    return out, tried, solved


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
    stage = stage_solver(robot, case, candidates[0])
    broad = BroadSearch(robot, case.scene, case.preset, maps, candidates[0],
                        BroadParams(args.witness, args.library, args.random, args.dense))
    pairs, tried, solved = sample_failures(stage, broad, viewpoints, candidates, rows, args.pairs, rng)
    for k, pair in enumerate(pairs):
        answer = broad.search(viewpoints[pair.viewpoint], candidates[pair.stop], rng)
        pair.broad_s, pair.starts, pair.found_by, pair.found_at = (answer.seconds, answer.starts,
                                                                   answer.found_by, answer.found_at)
        if (k + 1) % 10 == 0:
            print(f"  searched {k + 1}/{len(pairs)}, found {sum(bool(p.found_by) for p in pairs[:k + 1])}",
                  file=sys.stderr, flush=True)
    report(pairs, tried, solved, viewpoints, candidates)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
