"""`tendonplan demo`: the built-in default job, end to end as far as the pipeline goes today.

The paper arm: summary, URDF export, the model page's reference poses, the Monte Carlo workspace
with its figures; the built-in `rect` tunnel: scene files, the collision checks at two carrier
poses, the IK of two rings of viewpoints around one cable from the centre-line stop, and the
motion between a viewpoint of each: planned (OMPL), timed (TOPPRA), checked by the independent
checker and written as cable-length profiles. Everything goes into one folder, with demo.json as
the index.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from tendonplan.cli.arm import arm_summary, fk_report
from tendonplan.cli.common import paper_arm_record, positive_int, to_jsonable
from tendonplan.config import write_text_atomic
from tendonplan.outputs import output_set
from tendonplan.presets import Preset, load_preset
from tendonplan.robot import PaperArmParams, Robot, export_paper_arm, paper_arm_robot

DEFAULT_OUT = Path("out/demo")
DEMO_FILES = ("demo.json", "urdf", "workspace", "scene", "motion")
REFERENCE_POSES_DEG = {
    "rest": [0, 0, 0, 0, 0, 0, 0],
    "reference_2": [30, -20, 40, 90, -45, 10, 35],
    "reference_3": [-50, 55, -25, -60, 20, -35, 50],
}
# Carrier poses (x, y, yaw) of issue 4's acceptance check, with the arm at q = (0 0 0 0.5 0 0 0);
# the second is outside the corridor, so the demo shows its refusal.
CARRIER_CHECKS = {"centre line": (5.0, 0.0, 0.0), "against the left rack": (5.0, 1.05, 0.0)}
CHECK_Q = np.array([0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0])
# A ring of viewpoints (inspection-domain.md: 8 sectors of 45°, 3 cm standoff) around the right
# rack's top-tier inner cable, 0.3 m behind the carrier stop on the centre line.
# A second ring 0.3 m ahead of the stop gives the motion between two viewpoints its far end.
RING_CABLE, RING_XS_M, RING_SECTORS = "L3-C", (4.7, 5.3), 8


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the built-in default job into a folder",
                       description="Summarise the paper arm, export its URDF and routing, evaluate "
                                   "the reference poses, sample its workspace with figures, build "
                                   "the rect tunnel and check the arm in it; all into DIR.")
    p.add_argument("-o", "--output", type=Path, default=DEFAULT_OUT, metavar="DIR",
                   help=f"output folder, replaced whole by each run (default {DEFAULT_OUT})")
    p.add_argument("--samples", type=positive_int, default=100_000,
                   help="workspace samples (default 100000)")
    p.add_argument("--preset", default="default", metavar="NAME|FILE",
                   help="planner preset for the IK and clearances (default: default)")
    p.set_defaults(func=cmd_demo)


def cmd_demo(args: argparse.Namespace) -> int:
    preset = load_preset(args.preset)
    with output_set(args.output, "demo", "paper_arm in rect", DEMO_FILES) as staged:
        index = _run(staged.staging, args.samples, preset)
        write_text_atomic(staged.staging / "demo.json", json.dumps(to_jsonable(index), indent=2) + "\n")
    print(f"wrote {staged.path / 'demo.json'} and the files it lists (under {staged.path})")
    return 0


def _run(out: Path, samples: int, preset: Preset) -> dict[str, Any]:
    """Every part of the demo into `out` (paths in the index are relative to it)."""
    params = PaperArmParams()
    robot = paper_arm_robot(params)
    export_paper_arm(params, out / "urdf")
    print(f"paper arm: {robot.nq} DOF, {robot.total_mass():.2f} kg; URDF and cable routing in urdf/")
    poses = {name: fk_report(robot, np.radians(q)) for name, q in REFERENCE_POSES_DEG.items()}
    for name, r in poses.items():
        print(f"  {name:<12} tip {np.array2string(r['probe'], precision=4)}  "
              f"sigma_min {r['sigma_min']:.4f}  tension-feasible {r['tension_feasible']}")
    return {"arm": arm_summary(robot), "reference_poses": poses,
            "workspace": _workspace(robot, samples, out, "workspace"),
            "scene": _scene(robot, out, "scene", preset)}


def _workspace(robot: Robot, samples: int, root: Path, folder: str) -> dict[str, Any]:
    from tendonplan.analysis.plots import workspace_figures
    from tendonplan.analysis.workspace import WorkspaceParams, analyse_workspace

    result = analyse_workspace(robot, WorkspaceParams(samples=samples))
    summary = result.summary()
    summary["files"] = [str(f.relative_to(root)) for f in workspace_figures(result, root / folder)]
    print(f"workspace ({samples} samples): yoz ellipse {summary['yoz_minor_axis']:.3f} x "
          f"{summary['yoz_major_axis']:.3f} m, singular {100 * summary['singular_fraction']:.1f}%, "
          f"tension-feasible {100 * summary['tension_feasible_fraction']:.1f}%, section covered "
          f"{100 * summary['section_coverage']:.1f}%; figures in {folder}/")
    return summary


def _scene(robot: Robot, root: Path, folder: str, preset: Preset) -> dict[str, Any]:
    from tendonplan.scene import CarrierPose, CarrierPoseError, CollisionWorld, build_scene, load_scene

    path = build_scene("rect").write(root / folder)
    world = CollisionWorld.for_robot(robot, load_scene(path), params=preset.clearance)
    checks = {}
    for name, (x, y, yaw) in CARRIER_CHECKS.items():
        try:
            world.set_base(CarrierPose(x, y, yaw))
        except CarrierPoseError as exc:  # the corridor refuses it: no verdict about the arm there
            checks[name] = {"base": [x, y, yaw], "refused": str(exc)}
            print(f"rect tunnel, base at ({x}, {y}, {yaw}): refused, {exc}")
            continue
        result = world.check(CHECK_Q)
        checks[name] = {"base": [x, y, yaw], **result.as_dict()}
        verdict = "collides with " + ", ".join(f"{a}-{b}" for a, b in result.pairs[:3]) \
            if result.collision else f"free, min clearance {result.min_clearance_m:.3f} m"
        print(f"rect tunnel, base at ({x}, {y}, {yaw}): {verdict}")
    world.set_base(CarrierPose(*CARRIER_CHECKS["centre line"]))
    mounted = robot.with_mount(world.base.se3())
    rings = [_viewpoint_ring(mounted, world, preset, x) for x in RING_XS_M]
    return {"scene": str(path.relative_to(root)), "checks": checks, "viewpoints": rings[0],
            "motion": _motion(robot, mounted, world, preset, rings, root, path)}


def _motion(robot: Robot, mounted: Robot, world: Any, preset: Preset,
            rings: list[list[dict[str, Any]]], root: Path, scene_path: Path) -> dict[str, Any]:
    """From a solved viewpoint of the first ring to one of the second: plan (OMPL), time
    (TOPPRA), check independently, and write the trajectory and its plots into motion/."""
    from dataclasses import asdict

    from tendonplan.cli.time import trajectory_metadata
    from tendonplan.plan.check import TrajectoryLimits, check_trajectory
    from tendonplan.plan.motion import MotionPlanner
    from tendonplan.plan.timing import PathTimer
    from tendonplan.report.figures import trajectory_figures
    from tendonplan.report.trajectory import write_trajectory

    ends = [next((np.array(v["q"]) for v in ring if v["status"] == "solved"), None) for ring in rings]
    if any(q is None for q in ends):
        print("motion: skipped (a ring has no solved viewpoint)")
        return {"status": "skipped", "reason": "a ring has no solved viewpoint"}
    plan = MotionPlanner(mounted, world, preset.plan).plan(*ends)
    out: dict[str, Any] = {"plan": plan.to_json()}
    print(f"motion between the rings: {plan.status} in {plan.solve_ms:.0f} ms, "
          f"{len(plan.waypoints)} waypoints")
    if not plan.solved:
        return out
    timed = PathTimer(mounted, preset.timing).time(plan.waypoints)
    out["timing"] = timed.to_json()
    if not timed.timed:
        return out
    traj = timed.trajectory
    traj.metadata = trajectory_metadata(
        {"robot": paper_arm_record(), "scene": str(scene_path.resolve()), "base": asdict(world.base)},
        "demo", "default", preset, robot)
    report = check_trajectory(robot, world.scene, world.base, traj,
                              TrajectoryLimits.from_metadata(traj.metadata, "demo"), preset.clearance)
    out["check"] = report.to_json()
    if report.ok:
        files = write_trajectory(traj, root / "motion" / "trajectory.csv")
        figures = trajectory_figures(traj, traj.metadata["limits"], root / "motion")
        out["files"] = [str(f.relative_to(root)) for f in (*files, *figures)]
    print(f"timed: {traj.duration_s:.2f} s over {timed.segments} segment(s) in {timed.solve_ms:.0f} ms; "
          f"independent check: {'no violation' if report.ok else report.violations[:2]}")
    return out


def _viewpoint_ring(robot: Robot, world: Any, preset: Preset, x_m: float) -> list[dict[str, Any]]:
    """IK (tensions, σmin, clearance, exact coal verdict) for each viewpoint of the ring, with
    `robot` mounted where `world` has its base."""
    from tendonplan.plan.ik import IKSolver
    from tendonplan.plan.targets import ring

    ik = IKSolver(robot, preset.ik, collision=world)
    cable = next(c for c in world.scene.cables if c.id == RING_CABLE)
    s_m = x_m - cable.xyz[0, 0]  # the cable runs straight along +x from the tunnel start
    out = []
    for vp in ring(cable, s_m, RING_SECTORS, preset.clearance.probe_standoff_m):
        result = ik.solve(vp.position, vp.approach)
        out.append({"sector": vp.sector, "target": vp.position, "approach": vp.approach,
                    **result.to_json()})
    counts = {status: sum(v["status"] == status for v in out) for status in {v["status"] for v in out}}
    print(f"viewpoints around {RING_CABLE} at x = {x_m} m from the stop at "
          f"{CARRIER_CHECKS['centre line']}: " + ", ".join(f"{n} {s}" for s, n in sorted(counts.items())))
    return out
