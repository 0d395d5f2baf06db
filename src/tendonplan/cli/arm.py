"""`tendonplan arm`, `tendonplan urdf`, `tendonplan fk`: the robot itself."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

import numpy as np

from tendonplan.cli.common import add_robot_arguments, load_robot, parse_vector, print_json
from tendonplan.outputs import output_set
from tendonplan.robot import PaperArmParams, Robot, export_paper_arm
from tendonplan.robot.arm import ROUTING_NAME, URDF_NAME
from tendonplan.robot.statics import balance_system


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("arm", help="summary of the robot: DOF, dimensions, masses, limits, cables",
                       description="Print a readable summary of the robot (the paper arm by default).")
    add_robot_arguments(p)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_arm)

    p = sub.add_parser("urdf", help="export the paper arm as URDF + cable-routing file",
                       description="Write paper_arm.urdf (equivalent Z-Y-Z joints) and "
                                   "paper_arm.routing.toml (coordinate map, limits, cables) into DIR.")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="DIR")
    p.add_argument("--params", type=Path, help="paper-arm parameters TOML ([paper_arm] table)")
    p.set_defaults(func=cmd_urdf)

    p = sub.add_parser(
        "fk", help="forward kinematics, cable lengths, σmin and the tension test at one pose",
        description="Forward kinematics at q (radians unless --deg). Put the coordinates after -- "
                    "or directly; negative values parse. Prints the probe tip and axis, the elbow "
                    "point, cable lengths, σmin, manipulability and whether the pose is "
                    "tension-feasible under gravity (base upright, no external force).",
    )
    add_robot_arguments(p)
    p.add_argument("--deg", action="store_true", help="coordinates are in degrees")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument("q", nargs="*", metavar="Q", help="the robot's coordinates, in order")
    p.set_defaults(func=cmd_fk)


def cmd_urdf(args: argparse.Namespace) -> int:
    params = PaperArmParams.load(args.params) if args.params else PaperArmParams()
    with output_set(args.output, "urdf", "paper_arm", (URDF_NAME, ROUTING_NAME)) as out:
        export_paper_arm(params, out.staging)
    for path in out.files:
        print(f"wrote {path}")
    return 0


def arm_summary(robot: Robot) -> dict[str, Any]:
    out: dict[str, Any] = {
        "name": robot.name,
        "dof": robot.nq,
        "coordinates": robot.coordinate_names,
        "lower_rad": robot.lower,
        "upper_rad": robot.upper,
        "tip_frame": robot.tip_frame,
        "total_mass_kg": robot.total_mass(),
        "masses_kg": {f"moved by {robot.model.names[j]}" if j else "fixed to the base":
                      robot.model.inertias[j].mass
                      for j in range(robot.model.njoints) if robot.model.inertias[j].mass > 0},
        "cables": robot.cables.names if robot.cables else [],
    }
    if robot.tension:
        out["tension_n"] = [robot.tension.min_n, robot.tension.max_n]
        out["cable_stiffness_n_per_m"] = robot.tension.stiffness_n_per_m
    rest = robot.state(np.zeros(robot.nq), jacobians=False)
    out["rest_tip"] = rest.tip_position
    return out


def cmd_arm(args: argparse.Namespace) -> int:
    robot = load_robot(args)
    summary = arm_summary(robot)
    if args.urdf is None:
        params = PaperArmParams.load(args.params) if args.params else PaperArmParams()
        summary["paper_arm"] = _params_dict(params)
        summary["masses_kg"] = vars(params.masses)
    if args.json:
        print_json(summary)
        return 0
    print(f"{summary['name']}: {summary['dof']} DOF, mass {summary['total_mass_kg']:.3f} kg, "
          f"tip frame {summary['tip_frame']!r}")
    if "paper_arm" in summary:
        p = summary["paper_arm"]
        print("dimensions (m): " + ", ".join(f"{k[:-2]}={v:g}" for k, v in p.items()
                                             if k.endswith("_m") and not k.endswith("_per_m")))
        print(f"probe bend (deg): {p['probe_bend_deg']:g}")
    print("coordinates and limits (deg):")
    for name, lo, hi in zip(robot.coordinate_names, robot.lower, robot.upper, strict=True):
        print(f"  {name:<10} [{math.degrees(lo):8.2f}, {math.degrees(hi):8.2f}]")
    print("masses (kg): " + ", ".join(f"{k.removesuffix('_kg')}={v:g}"
                                     for k, v in summary["masses_kg"].items()))
    if robot.cables:
        lo, hi = summary["tension_n"]
        print(f"cables: {len(robot.cables)} ({', '.join(robot.cables.names)}); tension [{lo:g}, {hi:g}] N, "
              f"stiffness {summary['cable_stiffness_n_per_m']:g} N/m")
    else:
        print("cables: none (no routing file)")
    print(f"rest pose tip (m): {np.array2string(summary['rest_tip'], precision=4)}")
    return 0


def _params_dict(p: PaperArmParams) -> dict[str, float]:
    """Every number of the arm's own table (dimensions, the probe bend, the elbow offset, limits);
    masses and collision sizes are tables of their own."""
    return {k: v for k, v in vars(p).items() if isinstance(v, float)}


def fk_report(robot: Robot, q: np.ndarray) -> dict[str, Any]:
    """Everything `fk` prints, for a q already checked for size and finiteness."""
    state = robot.state(q)
    out: dict[str, Any] = {
        "q": q,
        "probe": state.tip_position,
        "probe_axis": state.probe_axis,
        "elbow": None,
        "cable_lengths": None,
        "sigma_min": state.sigma_min,
        "manipulability": state.manipulability,
        "tension_feasible": None,
        "tensions": None,
        "tension_margin_n": None,
        "within_limits": robot.within_limits(q),
        "limit_violations": [str(v) for v in robot.limit_violations(q)],
    }
    if robot.elbow_frame:
        out["elbow"] = (robot.mount * state.placement(robot.frame_id(robot.elbow_frame))).translation
    if robot.cables:
        out["cable_lengths"] = robot.cables.lengths(state)
        result = robot.tension_solver.solve(*balance_system(robot, state))
        out["tension_feasible"] = result.feasible
        out["tensions"] = result.tensions if result.feasible else None
        out["tension_margin_n"] = result.margin_n if math.isfinite(result.margin_n) else None
        if not result.feasible:
            out["tension_reason"] = result.reason
    return out


def cmd_fk(args: argparse.Namespace) -> int:
    robot = load_robot(args)
    q = parse_vector(args.q, robot.nq, "q")
    if args.deg:
        q = np.radians(q)
    report = fk_report(robot, q)
    if args.json:
        print_json(report)
        return 0
    _print_fk(robot, report)
    return 0


def _print_fk(robot: Robot, r: dict[str, Any]) -> None:
    def vec(v: np.ndarray, digits: int = 6) -> str:
        return "(" + ", ".join(f"{x:.{digits}f}" for x in v) + ")"

    print(f"probe tip (m):      {vec(r['probe'])}")
    print(f"probe axis:         {vec(r['probe_axis'])}")
    if r["elbow"] is not None:
        print(f"elbow point C (m):  {vec(r['elbow'])}")
    if r["cable_lengths"] is not None:
        print("cable lengths (m):  " + " ".join(f"{x:.6f}" for x in r["cable_lengths"]))
    print(f"sigma_min:          {r['sigma_min']:.6f}")
    print(f"manipulability w:   {r['manipulability']:.6f}")
    if r["tension_feasible"] is not None:
        verdict = "yes" if r["tension_feasible"] else f"no ({r.get('tension_reason', '')})"
        print(f"tension-feasible:   {verdict}")
        if r["tensions"] is not None:
            print("tensions (N):       " + " ".join(f"{x:.2f}" for x in r["tensions"]))
    print(f"within limits:      {'yes' if r['within_limits'] else 'no'}")
    for v in r["limit_violations"]:
        print(f"  {v}")
