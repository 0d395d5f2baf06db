"""`tendonplan analyze workspace|statics`: Monte Carlo workspace and statics sweeps (paper Figs 8, 11)."""

from __future__ import annotations

import argparse
import csv
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from tendonplan.cli.common import (
    add_robot_arguments,
    finite_float,
    load_robot,
    parse_vector,
    positive_int,
    print_json,
    seed_int,
    to_jsonable,
)
from tendonplan.config import atomic_path, write_text_atomic
from tendonplan.outputs import OutputSet, output_set

DEFAULT_OUT = Path("out/analysis")
CHECKPOINT = ".workspace_chunks"  # finished chunks of a run in progress, in the staging folder
WORKSPACE_FILES = ("workspace.json", "workspace_samples.npz", "*.png")
STATICS_FILES = ("statics.json", "fig8_cable_stretch.csv", "fig8_cable_stretch.png")


def _samples(text: str) -> int:
    """--samples: a positive integer; 1e6 style accepted (refused with exit 2 otherwise)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value.is_integer():
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number")
    return positive_int(str(int(value)))


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("analyze", help="workspace, manipulability, singularity and statics analyses",
                       description="Analyses of the robot design (the paper's Figures 8 and 11).")
    asub = p.add_subparsers(dest="analysis", metavar="ANALYSIS", required=True)

    w = asub.add_parser(
        "workspace", help="Monte Carlo workspace: tip cloud, σmin/w, singular and tension-feasible maps",
        description=(
            "Sample configurations uniformly in the coordinate limits; reject self-collisions "
            "(coal, pairs from the URDF); report the tip cloud, its yoz projection with the "
            "minimum-area enclosing ellipse, the covered fraction of the tunnel section, σmin and "
            "manipulability, the singular fraction and kinds, and the tension-feasible fraction "
            "under gravity. Writes workspace.json, workspace_samples.npz and PNG figures into -o. "
            "An interrupted run, started again with the same arguments, resumes from the chunks "
            "it had finished."
        ),
    )
    add_robot_arguments(w)
    w.add_argument("--samples", type=_samples, default=100_000, help="number of samples (default 1e5)")
    w.add_argument("--seed", type=seed_int, default=0, help="random seed, >= 0 (default 0)")
    w.add_argument("--workers", type=positive_int, default=2, help="worker processes (default 2)")
    _add_common(w)
    w.add_argument("--tip-force", nargs=3, metavar=("FX", "FY", "FZ"),
                   help="constant tip force (N, world) in the tension test (default none)")
    w.set_defaults(func=cmd_workspace)

    s = asub.add_parser(
        "statics", help="joint torques for a tip force, cable-length sweep (Fig. 8), probe deflection",
        description=(
            "At one pose (default: the documented Figure 8 pose): τ = Jᵀ F for --force; the change "
            "of each cable's length ΔL = ΔT/k against an end load (default 0.1..1 kg) through the "
            "max-margin tension distribution; the probe deflection from cable compliance "
            "K_q = k J_Lᵀ J_L. Writes statics.json, fig8_cable_stretch.csv and a PNG into -o."
        ),
    )
    add_robot_arguments(s)
    s.add_argument("--pose", nargs="+", metavar="Q", help="the pose in degrees (radians with --rad)")
    s.add_argument("--rad", action="store_true", help="--pose is in radians")
    s.add_argument("--loads-kg", nargs="+", type=finite_float, metavar="M", help="end loads (kg)")
    s.add_argument("--force", nargs=3, metavar=("FX", "FY", "FZ"), help="tip force for τ = Jᵀ F (N)")
    s.add_argument("--stiffness", type=finite_float, help="cable stiffness k (N/m; default: routing)")
    _add_common(s)
    s.set_defaults(func=cmd_statics)


def _add_common(p: argparse.ArgumentParser) -> None:
    from tendonplan.analysis.mounts import MOUNT_HELP

    p.add_argument("--mount", default="upright", help=f"base mounting: {MOUNT_HELP}")
    p.add_argument("-o", "--output", type=Path, default=DEFAULT_OUT, metavar="DIR",
                   help=f"output folder (default {DEFAULT_OUT})")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


def _mounted_robot(args: argparse.Namespace):
    from tendonplan.analysis.mounts import parse_mount

    mount = parse_mount(args.mount)
    return load_robot(args).with_mount(mount)


def _report(args: argparse.Namespace, summary: dict[str, Any], out: OutputSet,
            printer: Callable[[dict[str, Any]], None]) -> int:
    """List every file written (the set now in place), print JSON or text."""
    summary["files"] = [str(f) for f in out.files]
    if args.json:
        print_json(summary)
    else:
        printer(summary)
    return 0


def _write_json(path: Path, data: dict[str, Any]) -> Path:
    return write_text_atomic(path, json.dumps(to_jsonable(data), indent=2) + "\n")


def cmd_workspace(args: argparse.Namespace) -> int:
    from tendonplan.analysis.workspace import WorkspaceParams, analyse_workspace, check_samples

    robot = _mounted_robot(args)
    force = tuple(parse_vector(args.tip_force, 3, "--tip-force")) if args.tip_force else (0.0, 0.0, 0.0)
    params = WorkspaceParams(samples=args.samples, seed=args.seed, workers=args.workers,
                             tip_force_n=force)
    check_samples(params.samples, robot.nq, params)  # refuse before touching the disk
    from tendonplan.analysis.plots import workspace_figures

    with output_set(args.output, "workspace", robot.name, WORKSPACE_FILES,
                    keep_on_failure=(CHECKPOINT,)) as out:
        result = analyse_workspace(robot, params, mount=args.mount,
                                   checkpoint=out.staging / CHECKPOINT)
        summary = result.summary()
        _write_json(out.staging / "workspace.json", summary)
        _write_samples(out.staging / "workspace_samples.npz", result)
        if not args.no_plots:
            workspace_figures(result, out.staging)
    return _report(args, summary, out, _print_workspace)


def _write_samples(path: Path, result) -> Path:
    """The accepted samples (float32 to keep 1e6 samples near 60 MB) for later analysis."""
    s = result.samples
    acc = s.accepted
    with atomic_path(path) as tmp, tmp.open("wb") as fh:
        np.savez(fh, q=s.q[acc].astype(np.float32), tip_world=s.tip_world[acc].astype(np.float32),
                 sigma_min=s.sigma_min[acc].astype(np.float32),
                 manipulability=s.manipulability[acc].astype(np.float32),
                 tension_feasible=s.tension_feasible[acc],
                 tension_margin_n=s.tension_margin_n[acc].astype(np.float32),
                 singular_class=s.singular_class[acc])
    return path


def _print_workspace(s: dict[str, Any]) -> None:
    print(f"samples: {s['samples']}  accepted: {s['accepted']} "
          f"(self-collision rejected {s['self_collision_rejected']})")
    ellipse = (s["yoz_ellipse_reason"] if s["yoz_minor_axis"] is None else
               f"minor {s['yoz_minor_axis']:.3f} m, major {s['yoz_major_axis']:.3f} m")
    print(f"yoz ellipse (min-area enclosing): {ellipse}; extent y {s['yoz_extent_y']:.3f} m, "
          f"z {s['yoz_extent_z']:.3f} m")
    print(f"tunnel section covered: {100 * s['section_coverage']:.1f}% "
          f"(tension-feasible tips: {_pct(s['section_coverage_tension_feasible'])})")
    print(f"singular (σmin < threshold): {100 * s['singular_fraction']:.2f}%  "
          f"kinds: {s['singular']['classes']}")
    print(f"tension-feasible under gravity: {_pct(s['tension_feasible_fraction'])}")
    print(f"manipulability median: {s['manipulability_median']:.4g}  "
          f"σmin median: {s['sigma_min_median']:.4g}")
    print(f"time: {s['wall_seconds']:.2f} s ({s['samples_per_second']:.0f} samples/s, "
          f"{s['workers']} workers)")
    for f in s["files"]:
        print(f"wrote {f}")


def _pct(x: float | None) -> str:
    return "n/a (no cables)" if x is None else f"{100 * x:.1f}%"


def cmd_statics(args: argparse.Namespace) -> int:
    from tendonplan.analysis.statics_sweep import StaticsSweepParams, cable_stretch_sweep, joint_torques

    robot = _mounted_robot(args)
    params = StaticsSweepParams()
    if args.pose:
        pose = parse_vector(args.pose, robot.nq, "--pose")
        params = StaticsSweepParams(pose_deg=tuple(np.degrees(pose) if args.rad else pose))
    if args.loads_kg:
        params = StaticsSweepParams(params.pose_deg, tuple(args.loads_kg))
    params = StaticsSweepParams(params.pose_deg, params.loads_kg, args.stiffness)
    force = parse_vector(args.force, 3, "--force") if args.force else None
    from tendonplan.analysis.plots import cable_stretch_figure

    with output_set(args.output, "statics", robot.name, STATICS_FILES) as out:
        sweep = cable_stretch_sweep(robot, params)
        summary = sweep.summary()
        summary["mount"] = args.mount
        if force is not None:
            summary["force_n"] = force
            summary["force_joint_torques_nm"] = joint_torques(robot, sweep.q, force)
        _write_json(out.staging / "statics.json", summary)
        _write_sweep_csv(out.staging / "fig8_cable_stretch.csv", sweep)
        if not args.no_plots:
            cable_stretch_figure(sweep, out.staging)
    return _report(args, summary, out, _print_statics)


def _write_sweep_csv(path: Path, sweep) -> Path:
    with atomic_path(path) as tmp, tmp.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["load_kg", "feasible", "margin_n"]
                   + [f"dL_{c}_m" for c in sweep.cable_names] + [f"T_{c}_n" for c in sweep.cable_names]
                   + ["deflection_x_m", "deflection_y_m", "deflection_z_m"])
        for i, m in enumerate(sweep.loads_kg):
            w.writerow([f"{m:g}", int(sweep.feasible[i]), f"{sweep.margin_n[i]:.6g}"]
                       + [f"{v:.9g}" for v in sweep.delta_length_m[i]]
                       + [f"{v:.9g}" for v in sweep.tensions_n[i]]
                       + [f"{v:.9g}" for v in sweep.deflection_m[i]])
    return path


def _print_statics(s: dict[str, Any]) -> None:
    print("pose (deg): " + " ".join(f"{v:.3g}" for v in s["pose_deg"]))
    print(f"cable stiffness k = {s['stiffness_n_per_m']:g} N/m; loads {s['loads_kg'][0]:g}.."
          f"{s['loads_kg'][-1]:g} kg; all tension-feasible: {s['all_feasible']}")
    last = zip(s["cables"], s["delta_length_m"][-1], strict=True)
    print("ΔL at the largest load (mm): " + " ".join(f"{c}={1000 * v:.2f}" for c, v in last))
    print(f"probe deflection from cable compliance at the largest load: "
          f"{1000 * s['deflection_norm_m'][-1]:.1f} mm (linear model, see statics.json)")
    if "force_joint_torques_nm" in s:
        print("τ = Jᵀ F (N·m): " + " ".join(f"{v:.4g}" for v in s["force_joint_torques_nm"]))
    for f in s["files"]:
        print(f"wrote {f}")
