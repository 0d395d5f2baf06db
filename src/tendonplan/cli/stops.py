"""`tendonplan stops`: where the carrier stops, which viewpoints each stop serves, coverage with reasons."""

from __future__ import annotations

import argparse
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from tendonplan.cli.common import (
    Progress,
    add_robot_arguments,
    builtin_scene,
    dask_client,
    load_robot,
    nonnegative_int,
    positive_int,
    print_json,
    robot_record,
    scene_cables,
    seed_int,
    to_jsonable,
)

STOPS_FILES = ("stops.json", "coverage.png", "scene/*")
NOTHING_REACHED_EXIT = 3


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "stops", help="carrier stops and mounts that cover the cable jackets, with reasons for the rest",
        description=(
            "Sample viewpoints around every cable to inspect (the inspection domain's defaults), rank "
            "candidate carrier stops (corridor × mast × yaw × the preset's allowed tilts) with the "
            "arm's capability maps (built once per robot, preset and tilt, cached on disk), confirm "
            "the likely pairs with the scene-aware IK (clearance rows, the [probe] acceptance cone), "
            "and pick a small set of stops that covers the most jacket area. Writes DIR/stops.json "
            "(stops with pose [x, y, yaw, z, tilt]; every viewpoint with its stop, status, reason "
            "and q; coverage per cable and in total; timings) and DIR/coverage.png (each jacket "
            "unrolled, coloured by covered or by why not). Without SCENE the built-in 10 m `rect` "
            "is planned (its files go to DIR/scene/). Exit 0 when something is reached, 3 when no "
            "stop reaches anything, 2 for bad input."
        ),
    )
    p.add_argument("scene", nargs="?", metavar="SCENE.toml", help="scene file (default: the built-in rect)")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="DIR")
    add_robot_arguments(p)
    p.add_argument("--preset", default="default", metavar="NAME|FILE",
                   help="planner preset: [ik], [clearance], [probe] (force, acceptance cone) and "
                        "[carrier] (mast, tilts, yaw step, stop spacing) apply")
    p.add_argument("--cables", metavar="ID,...", help="the cables to inspect (default: all)")
    p.add_argument("--seed", type=seed_int,
                   help="seed of the capability maps' and the IK seed library's sampling (default: the "
                        "preset's [capability] seed); the same seed gives the same plan")
    p.add_argument("--max-ik-calls", type=positive_int, metavar="N",
                   help="the selection's IK budget (default: the preset's [stops] max_ik_calls)")
    p.add_argument("--check-reasons", type=nonnegative_int, metavar="N",
                   help="search N unreached viewpoints of every reason that is not a proof again with the "
                        "broad search (many IK starts from several seed sources, plan/ik_broad.py), and "
                        "estimate the uncovered area by what binds from them (default: the preset's "
                        "[stops] check_samples; 0: none)")
    p.add_argument("--workers", type=positive_int, default=1, metavar="N",
                   help="run the diagnoses of the unreached viewpoints (and, with [stops] confirm_batch "
                        "> 1, each selection round's confirmations) in N local Dask worker processes "
                        "(default 1: no cluster); the plan is the same")
    p.add_argument("--scheduler", metavar="ADDRESS", help="use an existing Dask cluster (tcp://host:port)")
    p.add_argument("--json", action="store_true", help="print the summary (the top of stops.json)")
    p.set_defaults(func=cmd_stops)


def cmd_stops(args: argparse.Namespace) -> int:
    from tendonplan.config import write_text_atomic
    from tendonplan.outputs import OutputSet
    from tendonplan.pipeline import JobSpec, stops_on_cluster
    from tendonplan.plan.stop_plan import plan_stops
    from tendonplan.plan.stops import StopsStatus
    from tendonplan.presets import load_preset
    from tendonplan.report.coverage_figure import coverage_figure
    from tendonplan.scene.scene import load_scene

    preset = load_preset(args.preset)
    seed = preset.capability.seed if args.seed is None else args.seed
    params = (preset.stops if args.max_ik_calls is None
              else replace(preset.stops, max_ik_calls=args.max_ik_calls))
    if args.check_reasons is not None:
        params = replace(params, check_samples=args.check_reasons)
    preset = replace(preset, ik=replace(preset.ik, library_seed=seed),
                     capability=replace(preset.capability, seed=seed))
    robot = load_robot(args)
    staged = OutputSet(args.output, "stops", robot.name, STOPS_FILES)
    # The cluster first: an unreachable scheduler is refused before the output folder is touched.
    with dask_client(args) as client:
        staged.prepare()
        try:
            scene_path = Path(args.scene) if args.scene else builtin_scene(staged.staging / "scene")
            scene = load_scene(scene_path)
            cables = scene_cables(scene, args.cables)
            record, where = robot_record(args), str(scene_path.resolve())
            job = JobSpec(record, where, args.preset, seed,
                          None if cables is None else tuple(c.id for c in cables), args.max_ik_calls)
            reporter = Progress(enabled=not args.json)
            plan = plan_stops(robot, scene, preset, cables=cables, params=params,
                              capability=preset.capability, progress=reporter,
                              **stops_on_cluster(client, job, params.confirm_batch))
            reporter.done()
            out: dict[str, Any] = {
                "scene": where if args.scene else "built-in rect (scene/scene.toml)",
                "preset": args.preset, "seed": seed, "robot": record,
                "carrier": asdict(preset.carrier), "probe": asdict(preset.probe),
            } | plan.to_json()
            write_text_atomic(staged.staging / "stops.json", _json_text(out))
            coverage_figure(plan.coverage, staged.staging / "coverage.png",
                            title=f"{scene.name}: jacket coverage from {len(plan.stops)} stop(s)")
            files = staged.commit()
        finally:
            if not staged.files:
                staged.abort()
    summary = {k: out[k] for k in ("scene", "preset", "seed")} | plan.summary() | {
        "files": [str(f) for f in files if f.name in ("stops.json", "coverage.png")]}
    if args.json:
        print_json(summary)
    else:
        _print(summary, plan)
    return 0 if plan.status is StopsStatus.PLANNED else NOTHING_REACHED_EXIT


def _json_text(obj: Any) -> str:
    import json

    return json.dumps(to_jsonable(obj), indent=1) + "\n"


def _print(summary: dict[str, Any], plan: Any) -> None:
    cov = summary["coverage"]
    print(f"status: {summary['status']}" + (f" ({summary['reason']})" if summary["reason"] else ""))
    print(f"{summary['stop_count']} stop(s); {summary['viewpoint_count']} viewpoints: "
          + ", ".join(f"{n} {s}" for s, n in summary["viewpoints_by_status"].items()))
    for stop in plan.stops:
        p = stop.pose
        print(f"  {stop.id}: x {p.x:.3f} y {p.y:.3f} yaw {p.yaw:.3f} mast {p.z:.2f} tilt {p.tilt:.3f} "
              f"({len(stop.viewpoints)} viewpoints, {stop.gain_m2:.4f} m²)")
    print(f"coverage: {100 * cov['total']:.1f}% of the jacket area")
    for cid, f in cov["per_cable"].items():
        print(f"  {cid}: {100 * f:.1f}%")
    print("jacket area by reason (m²): "
          + ", ".join(f"{k} {v:.4f}" for k, v in cov["area_by_reason_m2"].items()))
    if summary["reason_checks"]:
        from tendonplan.plan.reasons_check import describe

        for check in summary["reason_checks"]:
            print(f"  {describe(check)}")
        print("uncovered area by what binds, estimated from those samples (m²): "
              + ", ".join(f"{k} {v:.4f}" for k, v in cov["area_by_constraint_m2"].items()))
    print(f"counts: {summary['counts']}")
    for f in summary["files"]:
        print(f"wrote {f}")
