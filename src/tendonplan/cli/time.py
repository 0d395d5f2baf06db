"""`tendonplan time`: a planned path into a time-optimal trajectory and cable-length profiles."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from tendonplan.cli.common import print_json, robot_from_record
from tendonplan.errors import UserInputError

TRAJECTORY_FILES = ("trajectory.csv", "trajectory.json", "*.png")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "time", help="time a planned path (TOPPRA) into cable-length profiles, checked and exported",
        description=(
            "Read the JSON that `tendonplan plan --json` printed (its waypoints, robot, scene and "
            "carrier pose), time each straight segment from rest to rest with TOPPRA under the "
            "joint, cable-speed, cable-acceleration and dynamic tension limits of the preset's "
            "[timing] table, sample it at the control rate, check it with the independent checker "
            "and write DIR/trajectory.csv (t, q, dq, L, dL, T, Lcmd), DIR/trajectory.json (what made "
            "it) and the plots. A path that cannot be timed, or whose trajectory the checker "
            "rejects, writes nothing and prints its status (exit 0); malformed input exits 2."
        ),
    )
    p.add_argument("path", type=Path, metavar="PATH.json", help="the output of `tendonplan plan --json`")
    p.add_argument("--preset", metavar="NAME|FILE",
                   help="preset whose [timing] and [clearance] apply (default: the plan's)")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="DIR")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_time)


def cmd_time(args: argparse.Namespace) -> int:
    from tendonplan.outputs import OutputSet
    from tendonplan.plan.check import TrajectoryLimits, check_trajectory
    from tendonplan.plan.timing import PathTimer
    from tendonplan.presets import load_preset
    from tendonplan.report.figures import trajectory_figures
    from tendonplan.report.trajectory import write_trajectory

    plan = _read_plan(args.path)
    preset_name = args.preset or plan["preset"]
    preset = load_preset(preset_name)
    robot = robot_from_record(plan["robot"], str(args.path))
    scene, base = _carrier(plan, str(args.path))
    waypoints = _waypoints(plan, robot, str(args.path))
    mounted = robot if base is None else robot.with_mount(base.se3())
    # -o is checked (a file, a foreign folder) before the timing, not after it.
    staged = OutputSet(args.output, "trajectory", robot.name, TRAJECTORY_FILES)
    staged.prepare()
    try:
        result = PathTimer(mounted, preset.timing).time(waypoints)
        out: dict[str, Any] = {"path": str(args.path), "preset": preset_name} | result.to_json()
        if result.timed:
            traj = result.trajectory
            traj.metadata = trajectory_metadata(plan, str(args.path.resolve()), preset_name, preset,
                                                robot)
            limits = TrajectoryLimits.from_metadata(traj.metadata, str(args.path))
            report = check_trajectory(robot, scene, base, traj, limits, preset.clearance)
            out["check"] = report.to_json()
            if report.ok:
                write_trajectory(traj, staged.staging / "trajectory.csv")
                trajectory_figures(traj, traj.metadata["limits"], staged.staging)
                out["files"] = [str(f) for f in staged.commit()]
            else:
                out["status"] = "check-failed"
                out["reason"] = "the independent checker rejects the timed trajectory: " + "; ".join(
                    f"{v.term} at t = {v.t_s:.3f} s ({v.detail})" for v in report.violations[:3])
    finally:
        if not staged.files:  # nothing committed: the previous set stays, no folder is left
            staged.abort()
    if args.json:
        print_json(out)
    else:
        print(f"status: {out['status']}" + (f" ({out['reason']})" if out["reason"] else ""))
        if out.get("files"):
            print(f"duration: {out['duration_s']:.3f} s over {out['segments']} segment(s); timed in "
                  f"{out['solve_ms']:.1f} ms; checked: no violation")
            for f in out["files"]:
                print(f"wrote {f}")
    return 0


def _read_plan(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise UserInputError(f"{path}: file not found") from None
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise UserInputError(f"{path}: not a JSON file ({exc})") from None
    keys = ("status", "waypoints", "robot", "scene", "base", "preset")
    if not isinstance(data, dict) or any(k not in data for k in keys):
        raise UserInputError(f"{path}: not the output of `tendonplan plan --json` (it needs "
                             f"{', '.join(keys)})")
    if data["status"] != "solved":
        raise UserInputError(f"{path}: the plan's status is {data['status']!r}; only a solved plan "
                             "has a path to time")
    return data


def _waypoints(plan: dict[str, Any], robot, where: str) -> np.ndarray:
    try:
        W = np.asarray(plan["waypoints"], dtype=float)
    except (TypeError, ValueError):
        raise UserInputError(f"{where}: waypoints must be lists of numbers") from None
    if W.ndim != 2 or W.shape[1] != robot.nq:
        raise UserInputError(f"{where}: waypoints must be rows of {robot.nq} coordinates, got "
                             f"shape {W.shape}")
    if len(W) < 2:
        raise UserInputError(f"{where}: a path needs at least 2 waypoints, got {len(W)}")
    if not np.isfinite(W).all():
        raise UserInputError(f"{where}: waypoints must be finite")
    for k, q in enumerate(W):
        violations = robot.limit_violations(q)
        if violations:
            raise UserInputError(f"{where}: waypoint {k} leaves the limits: {violations[0]}")
    return W


def _carrier(plan: dict[str, Any], where: str):
    from tendonplan.scene.collision import CarrierPose, check_carrier_pose
    from tendonplan.scene.scene import load_scene

    if plan["scene"] is None:
        return None, None
    scene = load_scene(plan["scene"])
    try:
        base = CarrierPose(**plan["base"])
    except TypeError:
        raise UserInputError(f"{where}: 'base' must hold x, y, yaw, z, tilt") from None
    check_carrier_pose(scene, base)
    return scene, base


def trajectory_metadata(plan: dict[str, Any], source: str, preset_name: str, preset, robot
                        ) -> dict[str, Any]:
    """What made a trajectory (plan/route.py's trajectory_metadata) from a `plan --json` record."""
    from tendonplan.plan.route import trajectory_metadata as metadata

    return metadata(plan["robot"], plan["scene"], plan["base"], source, preset_name, preset, robot)
