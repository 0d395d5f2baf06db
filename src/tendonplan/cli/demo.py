"""`tendonplan demo`: the main job on the built-in default, end to end as far as it exists."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from tendonplan.cli.arm import arm_summary, fk_report
from tendonplan.cli.common import to_jsonable
from tendonplan.config import write_text_atomic
from tendonplan.robot import PaperArmParams, export_paper_arm, paper_arm_robot

REFERENCE_POSES_DEG = {
    "rest": [0, 0, 0, 0, 0, 0, 0],
    "reference_2": [30, -20, 40, 90, -45, 10, 35],
    "reference_3": [-50, 55, -25, -60, 20, -35, 50],
}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the built-in default job into a folder",
                       description="Summarise the paper arm, export its URDF and routing, evaluate the "
                                   "reference poses and draw its workspace, into DIR.")
    p.add_argument("-o", "--output", type=Path, default=Path("out"), metavar="DIR")
    p.add_argument("--samples", type=int, default=100_000, help="workspace samples (default 100000)")
    p.set_defaults(func=cmd_demo)


def cmd_demo(args: argparse.Namespace) -> int:
    from tendonplan.analysis.workspace import WorkspaceOptions, run_workspace

    out = args.output
    params = PaperArmParams()
    robot = paper_arm_robot(params)
    urdf, routing = export_paper_arm(params, out / "urdf")
    print(f"paper arm: {robot.nq} DOF, {robot.total_mass():.2f} kg; wrote {urdf} and {routing}")
    poses = {name: fk_report(robot, np.radians(q)) for name, q in REFERENCE_POSES_DEG.items()}
    for name, r in poses.items():
        print(f"  {name:<12} tip {np.array2string(r['probe'], precision=4)}  "
              f"sigma_min {r['sigma_min']:.4f}  tension-feasible {r['tension_feasible']}")
    report = run_workspace(robot, WorkspaceOptions(samples=args.samples), out / "workspace")
    print(report.summary_text())
    summary = {"arm": arm_summary(robot), "reference_poses": poses, "workspace": report.as_json()}
    write_text_atomic(out / "demo.json", json.dumps(to_jsonable(summary), indent=2) + "\n")
    print(f"wrote {out / 'demo.json'} and the workspace figures in {out / 'workspace'}")
    return 0
