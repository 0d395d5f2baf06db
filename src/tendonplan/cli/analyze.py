"""`tendonplan analyze workspace|statics|field`: Monte Carlo workspace and statics sweeps (paper
Figs 8, 11), and the insulation check (the electric field along the arm at a pose, paper section 5)."""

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
FIELD_FILES = ("field.json", "field_profile.csv", "field_section.png", "field_profile.png")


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
    _register_field(asub)


def _register_field(asub: argparse._SubParsersAction) -> None:
    from tendonplan.cli.common import BASE_HELP

    f = asub.add_parser(
        "field", help="insulation check: the electric field along the arm at a pose (FEM)",
        description=(
            "Solve ∇·(ε∇φ) = 0 around the arm at pose Q (gmsh mesh, scikit-fem, pyamg): the arm's "
            "bodies epoxy, the probe and the conductor it touches at --voltage-kv, the fixed "
            "platform and the tunnel walls grounded. Without --scene the conductor is the paper's "
            "charged cylinder at the tip in open space. Writes field.json, field_profile.csv and "
            "two PNG figures into -o. Usage: analyze field [options] -o DIR -- Q.."),
    )
    add_robot_arguments(f)
    f.add_argument("q", nargs="*", metavar="Q", help="the pose (rad; degrees with --deg)")
    f.add_argument("--deg", action="store_true", help="Q, --base YAW and TILT in degrees")
    f.add_argument("--voltage-kv", type=finite_float, default=220.0,
                   help="potential of the probe and the contacted conductor (default 220 kV)")
    f.add_argument("--scene", type=Path, help="scene.toml: the tunnel walls bound the field")
    f.add_argument("--base", help=BASE_HELP + " (with --scene)")
    f.add_argument("--cable", help="id of the cable the probe touches (with --scene)")
    f.add_argument("--other-cables", choices=("ground", "phase"), default="ground",
                   help="the other cables grounded, or at their phase voltages (default ground)")
    f.add_argument("--epoxy-eps-r", type=finite_float, default=4.2,
                   help="relative permittivity of the arm's bodies (default 4.2)")
    f.add_argument("--mesh-size-m", type=finite_float, help="element size at the bodies (default 0.0035)")
    f.add_argument("--mesh-max-m", type=finite_float, help="largest element size (default 0.3)")
    f.add_argument("--box-margin-m", type=finite_float,
                   help="without --scene: open box this far beyond the arm (default 2.0)")
    f.add_argument("--solver", choices=("auto", "direct", "amg-cg"), default="auto",
                   help="linear solver (default auto: direct when small, pyamg-CG otherwise)")
    f.add_argument("-o", "--output", type=Path, default=Path("out/field"), metavar="DIR",
                   help="output folder (default out/field)")
    f.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    f.add_argument("--json", action="store_true", help="print the summary as JSON")
    f.set_defaults(func=cmd_field)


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


# --- analyze field --------------------------------------------------------------------------


def _field_params(args: argparse.Namespace):
    """FieldParams from the options; a value outside its rule is refused naming the option."""
    import dataclasses

    from tendonplan.analysis.field import FieldParams
    from tendonplan.analysis.field_fem import SolverParams
    from tendonplan.analysis.field_mesh import MeshSizing
    from tendonplan.config import ParamError
    from tendonplan.errors import UserInputError

    try:
        mesh = MeshSizing()
        if args.mesh_size_m is not None:
            mesh = dataclasses.replace(mesh, size_min_m=args.mesh_size_m)
        if args.mesh_max_m is not None:
            mesh = dataclasses.replace(mesh, size_max_m=args.mesh_max_m)
        extra = {} if args.box_margin_m is None else {"box_margin_m": args.box_margin_m}
        return FieldParams(voltage_kv=args.voltage_kv, epoxy_eps_r=args.epoxy_eps_r,
                           other_cables=args.other_cables, mesh=mesh,
                           solver=SolverParams(solver=args.solver), **extra)
    except ParamError as exc:
        option = {"voltage_kv": "--voltage-kv", "epoxy_eps_r": "--epoxy-eps-r",
                  "size_min_m": "--mesh-size-m", "size_max_m": "--mesh-max-m",
                  "box_margin_m": "--box-margin-m"}.get(exc.key, exc.key)
        raise UserInputError(f"{option}: {exc.text}, got {exc.value!r}") from None


def cmd_field(args: argparse.Namespace) -> int:
    import sys

    from tendonplan.errors import UserInputError

    params = _field_params(args)  # refused before any geometry or disk work
    robot = load_robot(args)
    q = parse_vector(args.q, robot.nq, "Q")
    if args.deg:
        q = np.radians(q)
    scene = None
    if args.scene is None:
        for flag, value in (("--base", args.base), ("--cable", args.cable)):
            if value is not None:
                raise UserInputError(f"{flag} places the arm in a scene; give --scene too")
    else:
        from tendonplan.cli.common import robot_on_carrier

        robot, world = robot_on_carrier(robot, args.scene, args.base, None, deg=args.deg)
        scene = world.scene
    from tendonplan.analysis.field import analyse_field
    from tendonplan.analysis.field_plots import potential_section, profile_figure

    def progress(message: str) -> None:
        if not args.json:
            print(f"field: {message}", file=sys.stderr, flush=True)

    with output_set(args.output, "field", robot.name, FIELD_FILES) as out:
        result = analyse_field(robot, q, params, scene, args.cable, progress)
        summary = result.summary()
        summary["q"] = q
        _write_json(out.staging / "field.json", summary)
        _write_profile_csv(out.staging / "field_profile.csv", summary["profile"])
        if not args.no_plots:
            potential_section(result, out.staging)
            profile_figure(result, out.staging)
    return _report(args, summary, out, _print_field)


def _write_profile_csv(path: Path, profile: dict[str, Any]) -> Path:
    with atomic_path(path) as tmp, tmp.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["distance_from_probe_m", "potential_kv", "field_kv_per_m", "in_electrode"])
        for row in zip(profile["distance_m"], profile["potential_kv"], profile["field_kv_per_m"],
                       profile["in_electrode"], strict=True):
            w.writerow([f"{row[0]:.6g}", f"{row[1]:.6g}", f"{row[2]:.6g}", int(row[3])])
    return path


def _print_field(s: dict[str, Any]) -> None:
    m = s["margins"]
    print(f"insulation check at {s['voltage_kv']:g} kV, contact: {s['contact']}")
    print("plane                      s (m)   φ min..max (kV)   |E| max (kV/m)")
    for p in s["planes"]:
        print(f"{p['name']:<26} {p['distance_from_probe_m']:5.3f}  {p['potential_kv_min']:7.2f}.."
              f"{p['potential_kv_max']:<7.2f}  {p['field_kv_per_m_max']:10.1f}")
    print(f"|E| max: along the arm {s['max_field_profile_kv_per_m']:.1f} kV/m; air near the arm "
          f"{s['max_field_air_kv_per_m']:.1f} kV/m (anywhere {s['max_field_air_anywhere_kv_per_m']:.1f}); "
          f"epoxy {s['max_field_solid_kv_per_m']:.1f} kV/m")
    print(f"margins: air x{_fmt_factor(m['air_factor'])} of {m['air_breakdown_kv_per_m']:g} kV/m "
          f"({'ok' if m['air_ok'] else 'BREAKDOWN'}), epoxy x{_fmt_factor(m['epoxy_factor'])} of "
          f"{m['epoxy_strength_kv_per_m']:g} kV/m ({'ok' if m['epoxy_ok'] else 'BREAKDOWN'})")
    print(f"mesh {s['mesh']['tetrahedra']} tets in {s['mesh']['mesh_s']:.1f} s; "
          f"{s['solver']['unknowns']} unknowns, {s['solver']['name']} in {s['solver']['solve_s']:.1f} s")
    for note in s["notes"]:
        print(f"note: {note}")
    for f in s["files"]:
        print(f"wrote {f}")


def _fmt_factor(x: float | None) -> str:
    return "inf" if x is None else f"{x:.2f}"
