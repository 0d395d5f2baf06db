"""`tendonplan ik`: tension-feasible, non-singular inverse kinematics for one probe target."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from tendonplan.cli.common import (
    BASE_HELP,
    add_robot_arguments,
    load_robot,
    parse_vector,
    print_json,
    robot_on_carrier,
)
from tendonplan.errors import UserInputError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "ik",
        help="IK for a probe target: reach, approach, tensions within limits, not singular",
        description=(
            "Solve q and cable tensions that put the probe tip at TARGET (m, world frame) with the "
            "probe pointing along APPROACH (wrist to tip; roll free), with every cable within its "
            "tension limits under gravity and an optional tip FORCE (N), and σmin above the "
            "singular threshold plus margin. Exit 0 with a failure status for well-formed but "
            "impossible targets; exit 2 for malformed arguments."
        ),
    )
    add_robot_arguments(p)
    p.add_argument("--target", nargs=3, required=True, metavar=("X", "Y", "Z"))
    p.add_argument("--approach", nargs=3, required=True, metavar=("AX", "AY", "AZ"))
    p.add_argument("--force", nargs=3, metavar=("FX", "FY", "FZ"), help="tip force, N, world")
    p.add_argument(
        "--scene", type=Path, help="scene TOML: keep the links' clearance, checked exactly by coal"
    )
    p.add_argument("--base", metavar="X,Y,YAW[,Z[,TILT]]", help=BASE_HELP + "; needs --scene")
    p.add_argument("--preset", default="default", metavar="NAME|FILE",
                   help="planner preset: a name in planners/ (default, contact) or a TOML file with "
                        "[ik], [clearance], [probe] tables; a [probe] contact force pushes back "
                        "along the approach unless --force is given")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_ik)


def cmd_ik(args: argparse.Namespace) -> int:
    from tendonplan.plan.ik import IKSolver
    from tendonplan.presets import load_preset

    target = parse_vector(args.target, 3, "--target")
    approach = parse_vector(args.approach, 3, "--approach")
    if not approach.any():
        raise UserInputError("--approach: must be a non-zero direction")
    if args.base and not args.scene:
        raise UserInputError("--base places the carrier in a scene; give --scene too")
    preset = load_preset(args.preset)
    force = parse_vector(args.force, 3, "--force") if args.force else None
    if force is None and preset.probe.contact_force_n > 0.0:
        # The sensor presses on the jacket along the approach; the jacket pushes the tip back.
        unit = approach / np.max(np.abs(approach))  # scaled first: 1e300 or 1e-320 stay finite
        force = -preset.probe.contact_force_n * unit / np.linalg.norm(unit)
    robot = load_robot(args)
    collision = None
    if args.scene:
        robot, collision = robot_on_carrier(robot, args.scene, args.base, preset.clearance,
                                             carrier=preset.carrier)
    result = IKSolver(robot, preset.ik, collision=collision).solve(target, approach, force)
    out = result.to_json()
    if args.json:
        print_json(out)
    else:
        print(f"status: {out['status']}" + (f" ({out['reason']})" if out["reason"] else ""))
        for key in ("q", "tensions"):
            if out[key] is not None:
                print(f"{key}: " + " ".join(f"{v:.6g}" for v in out[key]))
        for key in ("sigma_min", "position_error", "angle_error_deg", "solve_ms"):
            print(f"{key}: {out[key]:.6g}")
    return 0
