"""`tendonplan scene build|scan|cables|show|check`: tunnel scenes, the cables in a scan, collision checks."""

from __future__ import annotations

import argparse
import itertools
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from tendonplan.cli.common import (
    BASE_HELP,
    add_robot_arguments,
    finite_float,
    load_robot,
    parse_vector,
    print_json,
)
from tendonplan.errors import UserInputError
from tendonplan.outputs import output_set

# What a scene folder holds (built: a mesh, scanned: a cloud), for refusing a foreign folder.
SCENE_FILES = ("scene.toml", "cables.toml", "cables.json", "tunnel.ply", "tunnel.glb", "cloud.ply")

if TYPE_CHECKING:  # the scene modules load trimesh and coal: imported in the commands only
    from tendonplan.scene.scene import Scene


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("scene", help="tunnel scenes: build, scan, find cables, show, collision check",
                       description="Scene frame: x along the tunnel from its start, y across "
                                   "(left +, 0 on the centre line), z up from the floor; metres.")
    ssub = p.add_subparsers(dest="scene_command", metavar="SUBCOMMAND", required=True)

    b = ssub.add_parser("build", help="write a built-in tunnel: DIR/scene.toml, mesh, cables",
                        description="Write DIR/scene.toml, DIR/tunnel.ply and DIR/tunnel.glb (the "
                                    "mesh with the cables), and DIR/cables.toml.")
    b.add_argument("kind", choices=("rect", "shield"))
    b.add_argument("--length", type=finite_float, metavar="M", help="tunnel length (m)")
    b.add_argument("--params", type=Path, help="tunnel parameters TOML (RectTunnelParams or "
                                               "ShieldTunnelParams fields)")
    b.add_argument("-o", "--output", type=Path, required=True, metavar="DIR")
    b.add_argument("--json", action="store_true", help="machine-readable output")
    b.set_defaults(func=cmd_build)

    s = ssub.add_parser("scan", help="simulated LiDAR scan of a mesh scene into a point-cloud scene",
                        description="Ray-cast the scene from stations along its corridor with range "
                                    "noise, occlusion and dropouts (NaN rows); write DIR/scene.toml, "
                                    "DIR/cloud.ply (each point with the station that saw it: "
                                    "origin_x, origin_y, origin_z) and the same cables.")
    s.add_argument("scene", type=Path, metavar="SCENE.toml")
    s.add_argument("-o", "--output", type=Path, required=True, metavar="DIR")
    s.add_argument("--params", type=Path, help="LiDAR parameters TOML (LidarParams fields)")
    s.add_argument("--json", action="store_true", help="machine-readable output")
    s.set_defaults(func=cmd_scan)

    cb = ssub.add_parser(
        "cables", help="find the cables in a scan and write them as a cables file",
        description="Find every cable run in a tunnel scan (a point cloud: PLY, PCD, XYZ/CSV, NPY; or "
                    "a mesh, whose surface is sampled): its centre line, jacket radius and joint "
                    "sleeves, with ids by side (L/R of the tunnel's +x direction), tier counted from "
                    "the floor and position on the tier from the wall (A nearest), e.g. L2-C. Writes "
                    "CABLES.toml in the format `scene show --cables` reads and prints the count, "
                    "lengths, radii, fit residuals and the places it is unsure of. Exit code 3 when "
                    "the scan holds no cable.")
    cb.add_argument("scan", type=Path, metavar="SCAN", help="point cloud or mesh file, or a scene.toml")
    cb.add_argument("-o", "--output", type=Path, required=True, metavar="CABLES.toml",
                    help="the cables file to write (atomically; an existing one is replaced)")
    cb.add_argument("--voltage-kv", type=finite_float, metavar="KV",
                    help="voltage written for every cable (default 220 kV, stated in the file: "
                         "a scan cannot tell it)")
    cb.add_argument("--params", type=Path, metavar="FILE",
                    help="extraction parameters TOML (ExtractParams fields: radius_min_m, "
                         "radius_max_m, noise_scale_m, min_length_m, ...)")
    cb.add_argument("--json", action="store_true", help="machine-readable output")
    cb.set_defaults(func=cmd_cables)

    sh = ssub.add_parser("show", help="bounds, triangles or points, cables, corridor of a scene",
                         description="A bare scan with no cables file beside it has its cables found "
                                     "first (as `scene cables` does), said on stderr.")
    _scene_arguments(sh)
    sh.add_argument("--json", action="store_true", help="machine-readable output")
    sh.set_defaults(func=cmd_show)

    c = ssub.add_parser(
        "check", help="collision and clearance of the robot at a carrier pose",
        description="Check q (after --) at the carrier pose --base: collision (bool), the colliding "
                    "link/object pairs, the smallest link-scene distance and each link's distance "
                    "and required gap. Write a negative X as --base=-1,0,0.")
    _scene_arguments(c)
    add_robot_arguments(c)
    c.add_argument("--base", required=True, metavar="X,Y,YAW[,Z[,TILT]]", help=BASE_HELP)
    c.add_argument("--deg", action="store_true", help="YAW, TILT and Q in degrees")
    c.add_argument("--clearance", type=finite_float, metavar="M",
                   help="gap every link keeps (default 0.05 m)")
    c.add_argument("--standoff", type=finite_float, metavar="M",
                   help="gap the probe keeps from cable jackets (default 0.03 m)")
    c.add_argument("--probe-link", help="link allowed to the standoff (default: the tip's link)")
    c.add_argument("--preset", default="default", metavar="NAME|FILE",
                   help="planner preset whose [clearance] table applies (default: default)")
    c.add_argument("--json", action="store_true", help="machine-readable output")
    # nargs="+" (not "*") keeps argparse from matching Q, empty, together with SCENE.
    c.add_argument("q", nargs="+", metavar="Q", help="robot coordinates (after --)")
    c.set_defaults(func=cmd_check)


def _scene_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", type=Path, metavar="SCENE",
                   help="scene.toml, or a mesh/point-cloud file (with cables.toml beside it, or its "
                        "cables are found in it)")
    p.add_argument("--cables", type=Path, help="cables file for a bare scan")


def _load(args: argparse.Namespace) -> Scene:
    from tendonplan.scene.scene import load_scene

    scene = load_scene(args.scene, args.cables)
    for warning in scene.warnings:
        print(f"tendonplan: warning: {warning}", file=sys.stderr)
    return scene


def cmd_build(args: argparse.Namespace) -> int:
    from tendonplan.scene.tunnel import build_scene

    if args.length is not None and args.length <= 0:
        raise UserInputError(f"--length must be > 0, got {args.length}")
    built = build_scene(args.kind, args.length, args.params)
    with output_set(args.output, "scene", built.name, SCENE_FILES) as staged:
        built.write(staged.staging)
    path = staged.path / "scene.toml"
    out = {"scene": path, "triangles": len(built.structure.faces), "cables": len(built.cables)}
    if args.json:
        print_json(out)
    else:
        print(f"wrote {path} ({out['triangles']} structure triangles, {out['cables']} cables)")
    return 0


def cmd_scan(args: argparse.Namespace) -> int:
    from tendonplan.config import load_dataclass
    from tendonplan.scene.scan import LidarParams
    from tendonplan.scene.scene import load_scene, scan_scene_name, write_scan_scene

    params = load_dataclass(LidarParams, args.params) if args.params else LidarParams()
    scene = load_scene(args.scene)
    with output_set(args.output, "scene", scan_scene_name(scene), SCENE_FILES) as staged:
        write_scan_scene(scene, staged.staging, params)
    path = staged.path / "scene.toml"
    if args.json:
        print_json({"scene": path, "cloud": path.parent / "cloud.ply"})
    else:
        print(f"wrote {path} and {path.parent / 'cloud.ply'}")
    return 0


MAX_VOLTAGE_KV = 1200.0  # the highest in service is 1100 kV


def cmd_cables(args: argparse.Namespace) -> int:
    from tendonplan.config import load_dataclass, write_text_atomic
    from tendonplan.scene.extract import (
        DEFAULT_VOLTAGE_KV,
        ExtractParams,
        extract_cables_from_file,
    )
    from tendonplan.scene.scene import cables_toml

    voltage = DEFAULT_VOLTAGE_KV if args.voltage_kv is None else args.voltage_kv
    if not 0.0 < voltage <= MAX_VOLTAGE_KV:
        raise UserInputError(f"--voltage-kv must be > 0 and <= {MAX_VOLTAGE_KV:g}, got {voltage:g}")
    if args.output.is_dir():
        raise UserInputError(f"-o {args.output}: is a folder; give the cables file to write")
    if args.output.suffix.lower() != ".toml":
        raise UserInputError(f"-o {args.output}: the cables file is TOML; name it *.toml")
    params = load_dataclass(ExtractParams, args.params) if args.params else ExtractParams()
    found = extract_cables_from_file(_scan_file(args.scan), params, voltage)
    stated = ("the default (--voltage-kv), not measured" if args.voltage_kv is None
              else "given with --voltage-kv")
    header = (f"# cables found in {args.scan} by `tendonplan scene cables`\n"
              f"# voltage_kv = {voltage:g} is {stated}: a scan cannot tell it\n")
    write_text_atomic(args.output, header + cables_toml(found.cables))
    summary = found.summary() | {"cables_file": str(args.output), "scan": str(args.scan)}
    if args.json:
        print_json(summary)
        return 0
    print(f"found {summary['count']} cable(s) in {args.scan} ({summary['points_used']} points about "
          f"{summary['point_spacing_m']} m apart) in {summary['wall_s']} s, "
          f"{summary['total_length_m']} m in all")
    for c in summary["cables"]:
        joints = "".join(f", joint sleeve r {j['radius_m']} m over {j['length_m']} m at s {j['s_m']} m"
                         for j in c["joints"])
        print(f"  {c['id']}: {c['length_m']:.3f} m, r {c['radius_m']} m, fit rms {c['fit_rms_m']} m, "
              f"seen over {c['arc_deg']:.0f} deg, {100 * c['fitted_share']:.0f} % fitted{joints}")
    print(f"unsure: {len(summary['unsure'])} place(s)")
    for u in summary["unsure"]:
        print(f"  {u['cable']} at ({', '.join(f'{v:.3f}' for v in u['xyz_m'])}): {u['reason']}")
    print(f"wrote {args.output} ({voltage:g} kV, {stated})")
    return 0


def _scan_file(path: Path) -> Path:
    """The geometry file of a scene.toml, or the scan itself."""
    if path.suffix.lower() != ".toml":
        return path
    from tendonplan.config import from_mapping, read_toml
    from tendonplan.scene.scene import SceneSpec

    spec = from_mapping(SceneSpec, read_toml(path), str(path))
    return path.parent / (spec.geometry.cloud or spec.geometry.mesh or "")


def cmd_show(args: argparse.Namespace) -> int:
    summary = _load(args).summary()
    if args.json:
        print_json(summary)
        return 0
    lo, hi = summary["bounds_m"]["min"], summary["bounds_m"]["max"]
    print(f"scene {summary['name']} ({summary['kind']}, {summary['source']})")
    print("bounds: " + " .. ".join("(" + ", ".join(f"{v:.3f}" for v in c) + ")" for c in (lo, hi)))
    if "triangles" in summary:
        print(f"triangles: {summary['triangles']}")
    else:
        pts = summary["points"]
        print(f"points: {pts['read']} read, {pts['non_finite_dropped']} non-finite dropped, "
              f"{pts['voxels']} voxels of {pts['voxel_m']} m")
    print(f"removed as cable: {summary['removed_as_cable']}")
    print(f"cables: {len(summary['cables'])} ({summary['cables_source']})")
    for c in summary["cables"]:
        joints = f", {c['joints']} joint(s)" if c["joints"] else ""
        print(f"  {c['id']}: {c['length_m']:.3f} m, r {c['radius_m']} m, {c['voltage_kv']} kV{joints}")
    cor = summary["corridor"]
    print(f"corridor: {len(cor['centerline'])} points, {_length(cor['centerline']):.3f} m long, "
          f"half width {cor['half_width_m']} m, mast {cor['mast_min_m']}..{cor['mast_max_m']} m")
    return 0


def _length(points: list[list[float]] | tuple[tuple[float, ...], ...]) -> float:
    return sum(math.dist(a, b) for a, b in itertools.pairwise(points))


def cmd_check(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from tendonplan.presets import load_preset
    from tendonplan.scene.collision import CarrierPose, CollisionWorld, check_carrier_pose

    robot = load_robot(args)
    q = parse_vector(args.q, robot.nq, "Q")
    if args.deg:
        q = q * (math.pi / 180.0)
    preset = load_preset(args.preset).clearance
    try:
        params = replace(
            preset,
            clearance_m=preset.clearance_m if args.clearance is None else args.clearance,
            probe_standoff_m=preset.probe_standoff_m if args.standoff is None else args.standoff,
        )
    except ValueError as exc:
        raise UserInputError(f"--clearance/--standoff: {exc}") from None
    scene = _load(args)
    pose = CarrierPose.parse(args.base, args.deg, default_z=scene.corridor.mast_min_m)
    check_carrier_pose(scene, pose)  # before the world is built: a refusal costs nothing
    world = CollisionWorld.for_robot(robot, scene, probe_link=args.probe_link, params=params)
    world.set_base(pose)
    result = world.check(q)
    if args.json:
        print_json(result.as_dict())
        return 0
    print(f"collision: {'yes' if result.collision else 'no'}")
    for a, b in result.pairs:
        print(f"  {a} - {b}")
    print(f"min_clearance: {result.min_clearance_m:.4f} m")
    for link, c in result.clearances.items():
        flag = "  TOO CLOSE" if c.distance_m <= c.required_m else ""
        print(f"  {link}: {c.distance_m:.4f} m (needs {c.required_m:.4f}) to {c.nearest}{flag}")
    return 0


