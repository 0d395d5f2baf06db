"""`tendonplan check`: re-validate a trajectory CSV with the independent checker (plan/check.py)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from tendonplan.cli.common import BASE_HELP, print_json

if TYPE_CHECKING:
    from tendonplan.plan.check import CheckReport


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "check", help="re-validate a trajectory: limits, clearance, σmin, tensions, cable speeds",
        description=(
            "Re-validate TRAJ.csv densely on the checker's own code path: coordinate limits, joint "
            "speeds and accelerations, clearance in the scene (every sample and every 5 mm of "
            "workspace travel between them), σmin, the tension box, equilibrium of the exported "
            "tensions under the dynamics, that some tensions hold the arm wherever a minor of its "
            "balance changes sign between two samples (a cable block losing rank), cable lengths, "
            "speeds and accelerations, motor commands. The robot, scene, carrier pose and limits "
            "come from the JSON beside the CSV. Exit 0 when safe, 1 when violations are found, 2 "
            "for bad input."
        ),
    )
    p.add_argument("trajectory", type=Path, metavar="TRAJ.csv", help="trajectory CSV (its JSON beside it)")
    p.add_argument("--scene", help="scene TOML instead of the one the trajectory records")
    p.add_argument("--base", metavar="X,Y,YAW[,Z[,TILT]]",
                   help=BASE_HELP + "; instead of the recorded pose")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_check)


def cmd_check(args: argparse.Namespace) -> int:
    from tendonplan.plan.check_file import check_file

    report = check_file(args.trajectory, args.scene, args.base)
    if args.json:
        print_json(report.to_json())
    else:
        _print_report(report)
    return 0 if report.ok else 1


def _print_report(report: CheckReport) -> None:
    for v in report.violations:
        print(f"t = {v.t_s:.6g} s  {v.term}: {v.value:.6g} {v.unit} (limit {v.limit:.6g})  {v.detail}")
    verdict = "safe" if report.ok else f"{len(report.violations)} violation(s)"
    print(f"{verdict}: {report.samples} samples, {report.states_checked} states checked, "
          f"{report.critical_states} critical states between samples")
