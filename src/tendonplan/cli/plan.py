"""`tendonplan plan`: a collision-free, non-singular, tension-feasible motion between two poses."""

from __future__ import annotations

import argparse
import math
from dataclasses import asdict
from pathlib import Path

import numpy as np

from tendonplan.cli.common import (
    BASE_HELP,
    add_robot_arguments,
    load_robot,
    parse_vector,
    print_json,
    robot_on_carrier,
    robot_record,
)
from tendonplan.errors import UserInputError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plan", help="motion between two configurations: collision-free, non-singular, tension-feasible",
        description=(
            "Plan a motion from --start to --goal (robot coordinates; radians unless --deg) with "
            "OMPL. Every state on the returned straight segments is within the limits, keeps σmin "
            "above the preset's threshold plus margin, is held by tensions within the cable "
            "limits under gravity (robots with cables), and keeps the preset's clearances in the "
            "scene (with --scene). Exit 0 with a failure status (start-invalid, goal-invalid, "
            "disconnected, timeout, rejected: a path found that fails the final re-check) for a "
            "well-formed but impossible query; exit 2 for malformed "
            "input. Negative values parse: --start -0.5 0 ..."
        ),
    )
    add_robot_arguments(p)
    p.add_argument("--start", nargs="+", required=True, metavar="Q", help="start configuration")
    p.add_argument("--goal", nargs="+", required=True, metavar="Q", help="goal configuration")
    p.add_argument("--deg", action="store_true", help="--start, --goal and YAW/TILT in degrees")
    p.add_argument("--scene", help="scene TOML: keep the links' clearances (coal)")
    p.add_argument("--base", metavar="X,Y,YAW[,Z[,TILT]]", help=BASE_HELP + "; needs --scene")
    p.add_argument("--preset", default="default", metavar="NAME|FILE",
                   help="planner preset: a name in planners/ (default, fast, thorough, contact) or a "
                        "TOML file; its [plan] table picks the planner, budgets and margins")
    p.add_argument("--seed", type=int, help="OMPL seed, 1..2**32-1 (default: the preset's); the "
                                            "same seed gives the same path")
    p.add_argument("--time-limit", type=float, metavar="S", help="planning budget (s), overrides "
                                                                 "the preset")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_plan)


def cmd_plan(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from tendonplan.config import ConfigError
    from tendonplan.plan.motion import MotionPlanner
    from tendonplan.presets import load_preset

    preset = load_preset(args.preset)
    params = preset.plan
    if args.time_limit is not None:
        if not (math.isfinite(args.time_limit) and args.time_limit > 0):
            raise UserInputError(f"--time-limit must be a number > 0, got {args.time_limit}")
        try:
            params = replace(params, time_limit_s=args.time_limit)
        except ConfigError as exc:
            raise UserInputError(f"--time-limit: {exc}") from None
    robot = load_robot(args)
    start = parse_vector(args.start, robot.nq, "--start")
    goal = parse_vector(args.goal, robot.nq, "--goal")
    if args.deg:
        start, goal = np.radians(start), np.radians(goal)
    for flag, q in (("--start", start), ("--goal", goal)):
        violations = robot.limit_violations(q)
        if violations:  # a typo, not a query: the planner's space is the limits' box
            raise UserInputError(f"{flag}: " + "; ".join(map(str, violations)))
    world = None
    if args.base and not args.scene:
        raise UserInputError("--base places the carrier in a scene; give --scene too")
    if args.scene:
        robot, world = robot_on_carrier(robot, args.scene, args.base, preset.clearance, args.deg,
                                        preset.carrier)
    planner = MotionPlanner(robot, world, params)
    result = planner.plan(start, goal, seed=args.seed)
    out = result.to_json() | {
        "preset": args.preset,
        # what made the plan, so `tendonplan time` rebuilds the same robot, scene and carrier pose
        "robot": robot_record(args),
        "scene": None if world is None else str(Path(args.scene).resolve()),
        "base": None if world is None else asdict(world.base),
    }
    if args.json:
        print_json(out)
        return 0
    print(f"status: {out['status']}" + (f" ({out['reason']})" if out["reason"] else ""))
    for k, q in enumerate(out["waypoints"]):
        print(f"  q[{k}]: " + " ".join(f"{v:.6g}" for v in q))
    print(f"length: {out['length']:.6g} rad; solve: {out['solve_ms']:.1f} ms; "
          f"{out['checks']} states checked; planner {out['planner']}, seed {out['seed']}")
    return 0

