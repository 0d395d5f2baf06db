"""Kinematics speed: one FK + J + cable-length call, batch tip positions, the tension test.

Run: .venv/bin/python benchmarks/kinematics.py [--samples N] [--json]
Every figure is shown beside a baseline measured in the same run (the machine is noisy):
  - single call vs. bare Pinocchio (forwardKinematics + computeJointJacobians + frame updates);
  - batch tip positions vs. a Python loop of Pinocchio FK calls;
  - the exact interval tension test vs. the general LP path (HiGHS), single and batched.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable

import numpy as np
import pinocchio as pin

from tendonplan.robot import paper_arm_robot
from tendonplan.robot.batch import BatchKinematics
from tendonplan.robot.statics import balance_system


def per_call_us(fn: Callable[[int], object], n: int, repeats: int = 5) -> float:
    """Best-of-`repeats` mean time of fn(i) over n calls, in µs."""
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for i in range(n):
            fn(i)
        best = min(best, (time.perf_counter() - t0) / n)
    return best * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=1_000_000, help="batch size (default 1e6)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()

    robot = paper_arm_robot()
    rng = np.random.default_rng(0)
    Q = robot.random_q(2000, rng)
    model, data = robot.model, robot.model.createData()
    Qu = Q @ robot.E.T
    tip = robot.tip_frame_id

    def bare_pinocchio(i: int) -> None:
        pin.computeJointJacobians(model, data, Qu[i])
        pin.updateFramePlacements(model, data)
        pin.getFrameJacobian(model, data, tip, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)

    def ours(i: int) -> None:
        state = robot.state(Q[i])
        state.position_jacobian()
        robot.cables.lengths(state)

    def ours_with_JL(i: int) -> None:
        robot.cables.lengths_and_jacobian(robot.state(Q[i]))

    rows = [
        ("FK + J + cable lengths, one call (µs)", per_call_us(ours, 2000),
         "bare Pinocchio FK + J", per_call_us(bare_pinocchio, 2000)),
        ("FK + J + L + J_L, one call (µs)", per_call_us(ours_with_JL, 2000), "", float("nan")),
    ]

    bk = BatchKinematics(robot)
    Qb = robot.random_q(args.samples, rng)
    bk.tip_positions_only(Qb[:10_000])
    t0 = time.perf_counter()
    bk.tip_positions_only(Qb)
    batch_rate = args.samples / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    bk.tip_and_sigma(Qb[: args.samples // 4])
    sigma_rate = (args.samples // 4) / (time.perf_counter() - t0)

    def loop_fk(i: int) -> None:
        pin.framesForwardKinematics(model, data, Qu[i])
        data.oMf[tip].translation.copy()

    loop_rate = 1e6 / per_call_us(loop_fk, 2000)
    rows.append(("batch tip positions (1/s)", batch_rate, "Python loop of Pinocchio FK", loop_rate))
    rows.append(("batch tip + σmin (1/s)", sigma_rate, "", float("nan")))

    problems = [balance_system(robot, robot.state(q)) for q in Q[:500]]
    solver = robot.tension_solver
    exact = per_call_us(lambda i: solver.solve(*problems[i]), 500)
    lp = per_call_us(lambda i: solver.solve_lp(*problems[i]), 500, repeats=2)
    rows.append(("tension test, one pose, interval (µs)", exact, "LP (HiGHS)", lp))
    J_L = np.array([p[0] for p in problems])
    rhs = np.array([p[1] for p in problems])
    big = 200
    J_L, rhs = np.repeat(J_L, big, axis=0), np.repeat(rhs, big, axis=0)
    t0 = time.perf_counter()
    solver.solve_batch(J_L, rhs)
    rows.append(("tension test, batched interval (µs/pose)", (time.perf_counter() - t0) / len(J_L) * 1e6,
                 "LP (HiGHS) per pose", lp))

    if args.json:
        print(json.dumps([{"measure": a, "value": b, "baseline": c, "baseline_value": d}
                          for a, b, c, d in rows], indent=2))
        return
    print(f"{'measure':<44} {'ours':>12}   {'baseline':<30} {'baseline':>12} {'speed-up':>8}")
    for name, value, base_name, base in rows:
        ratio = (base / value if "(µs" in name else value / base) if np.isfinite(base) else float("nan")
        base_text = f"{base:12.4g}" if np.isfinite(base) else " " * 12
        ratio_text = f"{ratio:7.1f}x" if np.isfinite(ratio) else ""
        print(f"{name:<44} {value:12.4g}   {base_name:<30} {base_text} {ratio_text:>8}")
    print("goals: single call <= 20 µs; batch >= 1e6 tip positions per second")


if __name__ == "__main__":
    main()
