"""Workspace benchmark: samples per second for each stage, against a per-sample Pinocchio loop.

    .venv/bin/python benchmarks/workspace.py [--samples 1000000] [--workers 2] [--baseline 2000]

Two columns per stage, all single-core samples/s on the paper arm:

* naive: one Pinocchio call per sample (`Robot.state`, `statics.balance_system`,
  `TensionSolver.solve`, `pin.computeCollisions` on the same pairs), on `--baseline` samples;
* analysis: what `tendonplan analyze workspace` runs (`BatchKinematics` with the support-set J_L,
  `TensionSolver.solve_batch` with the closed-form line test, capsule broad phase + coal),
  measured inside `sample_workspace` with one worker.

Then the full run (`--samples`, `--workers` processes) with its wall time, which is the issue's
goal (1e6 samples incl. σmin, self-collision and tension feasibility in <= 10 s on 2 cores). The
machine is shared: the load average before the run is printed, since other processes slow it down.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pinocchio as pin

from tendonplan.analysis.workspace import STAGES, WorkspaceParams, sample_workspace
from tendonplan.robot import Robot, paper_arm_robot
from tendonplan.robot.selfcollision import SelfCollision
from tendonplan.robot.statics import balance_system


def _rate(n: int, fn: Callable[[], object], repeat: int = 3) -> float:
    """Samples per second of fn over n samples, best of `repeat` (the machine is shared)."""
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return n / best


def naive_rates(robot: Robot, Q: np.ndarray) -> dict[str, float]:
    """Per-sample Pinocchio loop, stage by stage."""
    n = len(Q)
    states = [robot.state(q) for q in Q]
    sc = SelfCollision(robot)
    gm = pin.GeometryModel(robot.collision_model)
    for pair in sc.pairs:
        gm.addCollisionPair(pin.CollisionPair(pair.first, pair.second))
    gd = gm.createData()
    solver = robot.tension_solver
    systems = [balance_system(robot, s) for s in states]

    def sigma() -> None:
        for s in states:
            np.linalg.svd(s.position_jacobian(), compute_uv=False)

    return {
        "kinematics": _rate(n, lambda: [robot.state(q) for q in Q], 1),
        "sigma": _rate(n, sigma, 1),
        "self_collision": _rate(n, lambda: [pin.computeCollisions(robot.model, robot.data, gm, gd,
                                                                  robot.E @ q, True) for q in Q], 1),
        "statics": _rate(n, lambda: [balance_system(robot, s) for s in states], 1),
        "tension": _rate(n, lambda: [solver.solve(*system) for system in systems], 1),
    }


def analysis_rates(robot: Robot, n: int) -> dict[str, float]:
    """Per-stage rates inside the workspace analysis (one process, best of three)."""
    best = dict.fromkeys(STAGES, np.inf)
    for _ in range(3):
        s = sample_workspace(robot, WorkspaceParams(samples=n, workers=1))
        for k, v in s.stage_seconds.items():
            best[k] = min(best[k], v)
    rates = {k: n / v for k, v in best.items()}
    rates["all stages"] = n / sum(best.values())
    return rates


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=1_000_000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--baseline", type=int, default=2000, help="samples for the per-sample loop")
    ap.add_argument("--stage-samples", type=int, default=200_000, help="samples for stage rates")
    ap.add_argument("--json", type=Path, help="also write the numbers to this file")
    args = ap.parse_args()

    robot = paper_arm_robot()
    rng = np.random.default_rng(0)
    print(f"cores: {os.cpu_count()}  load average before: {os.getloadavg()[0]:.2f}")
    naive = naive_rates(robot, robot.random_q(args.baseline, rng))
    ours = analysis_rates(robot, args.stage_samples)
    print(f"\nsingle-core samples/s (naive: {args.baseline} samples; analysis: "
          f"{args.stage_samples})")
    print(f"{'stage':16s} {'naive loop':>12s} {'analysis':>12s} {'vs naive':>9s}")
    for stage in (*STAGES, "all stages"):
        nv, an = naive.get(stage), ours[stage]
        naive_all = 1.0 / sum(1.0 / v for v in naive.values())
        nv = naive_all if stage == "all stages" else nv

        def cell(x: float | None) -> str:
            return f"{x:12.0f}" if x else f"{'-':>12s}"

        ratio = f"{an / nv:8.0f}x" if nv else f"{'-':>9s}"
        print(f"{stage:16s} {cell(nv)} {cell(an)} {ratio}")

    print(f"\nfull run: {args.samples} samples, {args.workers} workers "
          f"(load average {os.getloadavg()[0]:.2f})")
    t0 = time.perf_counter()
    s = sample_workspace(robot, WorkspaceParams(samples=args.samples, workers=args.workers))
    wall = time.perf_counter() - t0
    feasible = float(s.tension_feasible[s.accepted].mean())
    singular = float((s.sigma_min[s.accepted] < 0.06).mean())
    print(f"wall {wall:.2f} s = {args.samples / wall:.0f} samples/s "
          f"(goal: 1e6 in <= 10 s); accepted {int(s.accepted.sum())}, "
          f"tension-feasible {100 * feasible:.2f}%, singular {100 * singular:.2f}%")
    if args.json:
        args.json.write_text(json.dumps({"naive": naive, "analysis": ours,
                                         "full_run": {"samples": args.samples, "workers": args.workers,
                                                      "wall_s": wall}}, indent=2))


if __name__ == "__main__":
    main()
