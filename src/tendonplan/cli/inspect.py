"""`tendonplan inspect`: the main job. Stops, one checked trajectory per stop, coverage, report."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from tendonplan.analysis.field_check import mesh_size_arg
from tendonplan.cli.common import (
    Progress,
    add_robot_arguments,
    builtin_scene,
    dask_client,
    load_robot,
    positive_int,
    print_json,
    robot_record,
    scene_cables,
    seed_int,
)
from tendonplan.cli.stops import NOTHING_REACHED_EXIT

DEFAULT_OUT = Path("out/inspect")
INSPECT_FILES = ("plan.json", "scene_view.json", "coverage.png", "report.html", "scene", "stop*")
MAX_VIEW_FACES = 4000  # the report redraws every triangle on a drag: a few thousand show the tunnel
PATH_STRIDE = 10  # every 10th sample of a trajectory draws the probe path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "inspect", help="the main job: carrier stops, checked arm trajectories, coverage and a report",
        description=(
            "Plan the inspection of a tunnel: the stops stage (`tendonplan stops`) picks the carrier "
            "stops and the configurations that reach each viewpoint; each stop's viewpoints are "
            "ordered (nearest neighbour + 2-opt in joint space), joined by straight segments or "
            "OMPL motions, timed with TOPPRA with a dwell at each viewpoint ([timing] dwell_s), "
            "checked by the independent checker and exported as DIR/stopNNN/trajectory.csv "
            "(t, q, dq, cable lengths and speeds, tensions, motor commands) with its JSON and "
            "plots. DIR/plan.json holds the stops, every viewpoint's status and reason, coverage "
            "per cable and in total, and timings; DIR/report.html is one page that opens offline. "
            "An interrupted run, started again with the same arguments into the same folder, "
            "resumes and skips finished stops. Exit 0 when something is reached, 3 when nothing "
            "is, 2 for bad input, 130 on Ctrl-C."
        ),
    )
    p.add_argument("scene", nargs="?", metavar="SCENE.toml", help="scene file (default: the built-in rect)")
    p.add_argument("-o", "--output", type=Path, default=DEFAULT_OUT, metavar="DIR",
                   help=f"output folder (default {DEFAULT_OUT})")
    add_robot_arguments(p)
    p.add_argument("--preset", default="default", metavar="NAME|FILE",
                   help="planner preset (every table applies)")
    p.add_argument("--cables", metavar="ID,...", help="the cables to inspect (default: all)")
    p.add_argument("--seed", type=seed_int, default=1, help="seed of every sampling stage (default 1); "
                                                            "the same seed gives the same plan")
    p.add_argument("--max-ik-calls", type=positive_int, metavar="N",
                   help="the stops stage's IK budget (default: the preset's)")
    p.add_argument("--workers", type=positive_int, default=1, metavar="N",
                   help="run the stops stage's diagnoses and the routes in N local Dask worker "
                        "processes (default 1: no cluster)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="use an existing Dask cluster (tcp://host:port)")
    p.add_argument("--json", action="store_true", help="print the summary (the top of plan.json)")
    p.add_argument("--field-check", action="store_true",
                   help="after the routes, the insulation check (`analyze field`) at each done stop's "
                        "closest approach of the probe to a cable, into plan.json's field_check and "
                        "the report; about 50 s and 1.5 GiB per stop at the default mesh in the "
                        "built-in rect (every cable within 1.5 m of the arm is in the model)")
    p.add_argument("--field-mesh-m", type=mesh_size_arg, metavar="M",
                   help="with --field-check: element size at the arm's bodies (default 0.0035; "
                        "0.01-0.02 is several times faster and coarser at the edges)")
    p.set_defaults(func=cmd_inspect)


def cmd_inspect(args: argparse.Namespace) -> int:
    from tendonplan.outputs import OutputSet
    from tendonplan.pipeline import CHECKPOINT, Checkpoint, JobSpec, inputs_digest
    from tendonplan.presets import load_preset
    from tendonplan.scene.scene import load_scene

    robot = load_robot(args)
    preset = load_preset(args.preset)  # refused here, before any folder or cluster exists
    staged = OutputSet(args.output, "inspection", robot.name, INSPECT_FILES, keep_on_failure=(CHECKPOINT,))
    # The cluster first: an unreachable scheduler is refused before the output folder is touched.
    with dask_client(args) as client:
        staged.prepare()
        try:
            scene_path = (Path(args.scene).resolve() if args.scene
                          else builtin_scene(staged.staging / "scene"))
            scene = load_scene(scene_path)
            cables = scene_cables(scene, args.cables)
            record = scene_path if args.scene else staged.path / "scene" / "scene.toml"
            job = JobSpec(robot_record(args), str(scene_path), args.preset, args.seed,
                          None if cables is None else tuple(c.id for c in cables), args.max_ik_calls,
                          str(record), inputs_digest(scene, preset))
            checkpoint = Checkpoint(staged.staging / CHECKPOINT, job)
            summary, status = _run(job, checkpoint, staged.staging, args, client)
            files = staged.commit()
        finally:
            if not staged.files:
                staged.abort()
    summary["files"] = [str(f) for f in files if f.name in ("plan.json", "report.html")]
    if args.json:
        print_json(summary)
    else:
        _print(summary)
    return 0 if status == "planned" else NOTHING_REACHED_EXIT


def _run(job: Any, checkpoint: Any, staging: Path, args: argparse.Namespace,
         client: Any) -> tuple[dict[str, Any], str]:
    import time

    from tendonplan.pipeline import final_coverage, run_routes, run_stops_stage

    t0 = time.perf_counter()
    progress = Progress(enabled=not args.json)
    stops = checkpoint.stops()
    resumed = stops is not None
    if stops is None:
        stops = run_stops_stage(job, progress, client)
        checkpoint.save_stops(stops)
    t_stops = time.perf_counter() - t0
    routes = run_routes(job, stops, checkpoint, client, progress)
    progress.done()
    cov, records = final_coverage(job, stops, routes)
    timings = {"stops_s": t_stops, "routes_s": time.perf_counter() - t0 - t_stops}
    timings |= {f"stops.{name}": float(v) for name, v in stops["timings"].items()}
    plan = _plan_json(job, stops, routes, cov, records, timings, resumed)
    if args.field_check:
        from tendonplan.analysis.field_check import check_stops

        plan["field_check"] = check_stops(job, plan["stops"], routes, args.field_mesh_m, progress)
        progress.done()
    _write_outputs(job, plan, routes, cov, staging, checkpoint)
    summary = {k: v for k, v in plan.items() if k not in ("stops", "viewpoints")}
    return summary, plan["status"]


def _plan_json(job: Any, stops: dict[str, Any], routes: dict[str, Any], cov: Any, records: dict[str, Any],
               timings: dict[str, Any], resumed: bool) -> dict[str, Any]:
    out_stops = []
    for stop in stops["stops"]:
        route, traj = routes.get(stop["id"], ({}, None))
        ok = route.get("status") == "done"
        out_stops.append({
            "id": stop["id"], "pose": stop["pose"], "status": "done" if ok else "failed",
            "reason": route.get("reason", ""), "viewpoints": route.get("visited", stop["viewpoints"]),
            "dropped": route.get("dropped", {}), "transitions": route.get("transitions", {}),
            "reaimed": sorted(route.get("reaimed", {})),
            "trajectory": f"{stop['id']}/trajectory.csv" if ok and traj is not None else None,
            "duration_s": route.get("duration_s") if ok else None, "timing": route.get("timings", {}),
        })
    reached = sum(r["status"] == "reached" for r in records.values())
    by_status: dict[str, int] = {}
    for r in records.values():
        by_status[r["status"]] = by_status.get(r["status"], 0) + 1
    status = "planned" if reached else "nothing-reached"
    return {
        "status": status,
        "reason": "" if reached else "no viewpoint is reached on an exported trajectory; see the reasons",
        "scene": job.scene_record, "preset": job.preset, "seed": job.seed, "robot": job.robot,
        "resumed": resumed, "stop_count": len(out_stops),
        "viewpoint_count": len(records), "viewpoints_by_status": dict(sorted(by_status.items())),
        "coverage": {"total": cov.total, "per_cable": cov.per_cable,
                     "area_by_reason_m2": cov.area_by_label()},
        "duration_s": sum(s["duration_s"] or 0.0 for s in out_stops),
        "timings": timings, "counts": stops["counts"],
        "stops": out_stops, "viewpoints": list(records.values()),
    }


def _write_outputs(job: Any, plan: dict[str, Any], routes: dict[str, Any], cov: Any, staging: Path,
                   checkpoint: Any) -> None:
    from tendonplan.cli.common import to_jsonable
    from tendonplan.config import write_text_atomic
    from tendonplan.pipeline import _context
    from tendonplan.report.coverage_figure import coverage_figure
    from tendonplan.scene.collision import CarrierPose

    robot, scene, _ = _context(job)
    paths = []
    for stop in plan["stops"]:
        _, traj = routes.get(stop["id"], ({}, None))
        if stop["trajectory"] is None or traj is None:
            continue
        checkpoint.export_stop(stop["id"], traj, staging / stop["id"])
        arm = robot.with_mount(CarrierPose(*stop["pose"]).se3())
        paths.append({"stop": stop["id"], "points": [arm.state(q).tip_position.tolist()
                                                     for q in traj.q[::PATH_STRIDE]]})
    coverage_figure(cov, staging / "coverage.png", title=f"{scene.name}: jacket coverage")
    write_text_atomic(staging / "plan.json", json.dumps(to_jsonable(plan), indent=1) + "\n")
    view = _scene_view(scene, plan, cov, paths)
    write_text_atomic(staging / "scene_view.json", json.dumps(to_jsonable(view)))
    try:
        from tendonplan.report.html import render_report
    except ImportError:  # the report module is optional until it lands
        return
    render_report(staging, staging / "report.html")


def _scene_view(scene: Any, plan: dict[str, Any], cov: Any, paths: list[dict[str, Any]]) -> dict[str, Any]:
    """What the report draws: a subset of the tunnel's triangles, the cables, stops, probe paths."""
    structure: dict[str, Any] = {"vertices": [], "faces": []}
    if scene.mesh is not None:
        faces = np.asarray(scene.mesh.faces)
        if len(faces) > MAX_VIEW_FACES:
            faces = faces[np.linspace(0, len(faces) - 1, MAX_VIEW_FACES).astype(int)]
        used, inverse = np.unique(faces, return_inverse=True)
        structure = {"vertices": np.asarray(scene.mesh.vertices)[used].round(4).tolist(),
                     "faces": inverse.reshape(-1, 3).tolist()}
    elif scene.voxels is not None:
        pts = np.asarray(scene.voxels)
        keep = np.linspace(0, len(pts) - 1, min(len(pts), MAX_VIEW_FACES)).astype(int)
        structure["points"] = pts[keep].tolist()
    per_cable = cov.per_cable
    return {
        "structure": structure,
        "cables": [{"id": c.id, "points": np.asarray(c.xyz).tolist(), "radius_m": c.radius_m,
                    "coverage": per_cable.get(c.id)} for c in scene.cables],  # None: not inspected
        "stops": [{"id": s["id"], "pose": s["pose"]} for s in plan["stops"]],
        "probe_paths": paths,
    }


def _print(summary: dict[str, Any]) -> None:
    cov = summary["coverage"]
    print(f"status: {summary['status']}" + (f" ({summary['reason']})" if summary["reason"] else ""))
    print(f"{summary['stop_count']} stop(s), {summary['duration_s']:.1f} s of arm motion; "
          f"{summary['viewpoint_count']} viewpoints: "
          + ", ".join(f"{n} {s}" for s, n in summary["viewpoints_by_status"].items()))
    print(f"coverage: {100 * cov['total']:.1f}% of the jacket area "
          + "(" + ", ".join(f"{c} {100 * f:.0f}%" for c, f in cov["per_cable"].items()) + ")")
    t = summary["timings"]
    print(f"time: stops {t['stops_s']:.1f} s, routes {t['routes_s']:.1f} s"
          + (" (resumed)" if summary["resumed"] else ""))
    for f in summary["files"]:
        print(f"wrote {f}")
