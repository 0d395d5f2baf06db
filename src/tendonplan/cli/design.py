"""`tendonplan design`: which mount, probe and arm dimensions reach the whole jacket (plan/design.py)."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from typing import Any

from tendonplan.cli.common import (
    Progress,
    builtin_scene,
    dask_client,
    positive_int,
    print_json,
    scene_cables,
    seed_int,
    to_jsonable,
)
from tendonplan.errors import UserInputError

DESIGN_FILES = ("design.json", "pareto.png", "chosen", "chosen/*", "scene/*")
CHECKPOINT = ".design_checkpoint"
# Swept when no --vary is given (5 × 4 × 2 × 2 = 80 designs): the probe's bend and length, the
# elbow's cable guide and the carrier's yaw step. A bend turns the sensor to undersides and far
# sides the upright wrist cannot face; a longer probe keeps the wrist platform's clearance then.
# Carrier options share the arm's capability maps, so the yaw step costs no map.
DEFAULT_VARIES = (
    "probe_bend_deg=0,30,45,60,90",
    "probe_length_m=0.05,0.1,0.15,0.2",
    "elbow_sheave_radius_m=0,0.03",
    "carrier.yaw_step_deg=180,90",
)


def register(sub: argparse._SubParsersAction) -> None:
    from tendonplan.plan.design_space import parameter_names

    p = sub.add_parser(
        "design", help="sweep arm and carrier designs: coverage bound, confirmed coverage, what to change",
        description=(
            "Sweep designs of the paper arm and the carrier (the product of every --vary's values): "
            "for each, the coverage bound from its capability maps (every viewpoint some candidate "
            "stop's map calls likely, footprints grown by the acceptance cone: an upper bound on "
            "what the stops stage can confirm with those maps, not a physical reach), its mass; "
            "then the stops stage (scene-aware IK) confirms the paper arm and the [design] "
            "confirm_best best bounds. The chosen design is the smallest change that reaches the "
            "[design] target_coverage, else the best confirmed; its changes are then confirmed one "
            "at a time (the ablation). A confirmed design also gets its ceiling: what the "
            "viewpoints the wrist proof leaves could cover, from any stop (a proof, not a map, but "
            "loose: only a ceiling under the target is a verdict). "
            "Writes DIR/design.json (every design with its parameters, "
            "bound, confirmed coverage, ceiling, stops, mass, peak tension; the chosen one; the paper arm; "
            "the ablation; the chosen design's uncovered jacket area by reason), DIR/pareto.png "
            "and DIR/chosen/ (params.toml, preset.toml, the URDF and routing, for `stops --params "
            "DIR/chosen/params.toml --preset DIR/chosen/preset.toml` and `inspect`). A sweep "
            "estimated to take longer than the budget is refused with the estimate. An "
            "interrupted run resumes. Without SCENE the built-in 10 m `rect` is studied."),
    )
    p.add_argument("scene", nargs="?", metavar="SCENE.toml", help="scene file (default: the built-in rect)")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="DIR")
    p.add_argument("--vary", action="append", default=[], metavar="NAME=SPEC",
                   help="a parameter and its values: A:B:N (N values from A to B) or V1,V2,...; a "
                        "list parameter takes alternatives split by '/' (carrier.tilts_deg=0,90,-90/"
                        "0,45,-45,90,-90,180). Repeatable; the designs are the product. Names: "
                        + ", ".join(parameter_names())
                        + f". Default: {' '.join(DEFAULT_VARIES)}")
    p.add_argument("--params", type=Path, help="the arm every design changes (default: the paper arm)")
    p.add_argument("--preset", default="design", metavar="NAME|FILE",
                   help="planner preset; its [design] table (map samples, confirm_best, target, "
                        "budget), [carrier] (the base carrier options) and [stops] (the IK budget of "
                        "each confirmation) apply (default: design)")
    p.add_argument("--cables", metavar="ID,...", help="the cables to inspect (default: all)")
    p.add_argument("--seed", type=seed_int, default=0, help="seed of the maps and the IK seed library")
    p.add_argument("--budget-s", type=float, metavar="S",
                   help="refuse a sweep estimated to take longer (default: the preset's [design] budget_s)")
    p.add_argument("--workers", type=positive_int, default=1, metavar="N",
                   help="run the designs as tasks in N local Dask worker processes (default 1: no cluster)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="use an existing Dask cluster (tcp://host:port)")
    p.add_argument("--json", action="store_true", help="print the summary (design.json without the designs)")
    p.set_defaults(func=cmd_design)


def cmd_design(args: argparse.Namespace) -> int:
    from tendonplan.outputs import OutputSet
    from tendonplan.plan.design import ResultStore, StudySpec, run_study
    from tendonplan.plan.design_space import parse_vary
    from tendonplan.presets import load_preset
    from tendonplan.robot import PaperArmParams
    from tendonplan.scene.scene import load_scene

    if args.budget_s is not None and not args.budget_s > 0:
        raise UserInputError(f"--budget-s must be > 0 s, got {args.budget_s:g}")
    varies = [parse_vary(text) for text in (args.vary or DEFAULT_VARIES)]
    arm = PaperArmParams.load(args.params) if args.params else PaperArmParams()
    load_preset(args.preset)  # refused here, before any folder or cluster exists
    staged = OutputSet(args.output, "design", "paper_arm", DESIGN_FILES, keep_on_failure=(CHECKPOINT,))
    with dask_client(args) as client:
        staged.prepare()
        try:
            scene_path = Path(args.scene).resolve() if args.scene else builtin_scene(staged.staging / "scene")
            cables = scene_cables(load_scene(scene_path), args.cables)
            spec = StudySpec(str(scene_path), _preset_ref(args.preset), args.seed, arm,
                             None if cables is None else tuple(c.id for c in cables))
            workers = args.workers if client is None else max(1, len(client.scheduler_info()["workers"]))
            progress = Progress(enabled=not args.json)
            result = run_study(spec, varies, workers=workers, client=client, progress=progress,
                               store=ResultStore(staged.staging / CHECKPOINT), budget_s=args.budget_s)
            progress.done()
            data = {"scene": str(scene_path) if args.scene else "built-in rect (scene/scene.toml)",
                    "preset": args.preset, "seed": args.seed,
                    "base_arm": dataclasses.asdict(arm)} | result.data
            _write(staged.staging, data, result)
            files = staged.commit()
        finally:
            if not staged.files:
                staged.abort()
    summary = {k: v for k, v in data.items() if k != "designs"} | {
        "design_count": len(data["designs"]), "files": [str(f) for f in files if f.name == "design.json"]}
    summary["uncovered"] = {k: v for k, v in data["uncovered"].items() if k != "viewpoints"}
    if args.json:
        print_json(summary)
    else:
        _print(data, staged.path)
    return 0


def _preset_ref(name: str) -> str:
    """A preset path made absolute (workers may run elsewhere); a preset name stays a name."""
    return str(Path(name).resolve()) if name.endswith(".toml") else name


def _write(folder: Path, data: dict[str, Any], result: Any) -> None:
    from tendonplan.config import to_toml, write_text_atomic
    from tendonplan.report.design_figure import design_figure
    from tendonplan.robot import export_paper_arm

    write_text_atomic(folder / "design.json", json.dumps(to_jsonable(data), indent=1) + "\n")
    design_figure(data, folder / "pareto.png")
    if result.chosen is None:
        return
    chosen = folder / "chosen"
    result.chosen.arm.save(chosen / "params.toml")
    preset = dataclasses.replace(result.preset, carrier=result.chosen.carrier)
    # The study's preset (its seed, its maps' samples) with the chosen carrier: `stops` with it
    # and params.toml confirms what the study confirmed.
    header = ("# tendonplan preset written by `tendonplan design`: the study's preset with the chosen "
              "design's [carrier].\n")
    write_text_atomic(chosen / "preset.toml", header + to_toml(preset))
    export_paper_arm(result.chosen.arm, chosen)


def _print(data: dict[str, Any], out: Path) -> None:
    paper, rows = data["paper_arm"], data["designs"]
    print(f"{len(rows)} designs screened by their capability maps, "
          f"{sum(r['confirmed'] is not None for r in rows)} confirmed by the stops stage")
    print(f"paper arm: bound {100 * paper['bound']:.1f}%, confirmed {100 * paper['confirmed']:.1f}% "
          f"from {paper['stops']} stop(s), {paper['mass_kg']:.2f} kg")
    for r in sorted(rows, key=lambda r: -r["bound"])[:10]:
        conf = "-" if r["confirmed"] is None else f"{100 * r['confirmed']:.1f}%"
        print(f"  bound {100 * r['bound']:5.1f}%  confirmed {conf:>6}  {r['label']}")
    if data["chosen"] is not None:
        c = rows[data["chosen"]]
        verdict = "reaches" if data["reached_target"] else "does not reach"
        print(f"chosen: {c['label']} (confirmed {100 * c['confirmed']:.1f}%, {verdict} the target "
              f"{100 * data['target_coverage']:.0f}%)")
        if c["ceiling"] is not None:
            print(f"  ceiling {100 * c['ceiling']:.1f}%: the wrist proof leaves no more to any stop or "
                  "arm behind this tip body")
    for step in data["ablation"]:
        print(f"  ablation: {step['step']}: {100 * step['confirmed']:.1f}%")
    _print_uncovered(data["uncovered"])
    print(f"wrote {out / 'design.json'}")


def _print_uncovered(uncovered: dict[str, Any]) -> None:
    from tendonplan.plan.reasons_check import describe

    if uncovered["binding"]:
        print(f"the largest uncovered area is: {uncovered['binding']} "
              f"({uncovered['area_by_constraint_m2'][uncovered['binding']]:.3f} m²)")
    for check in uncovered["reason_checks"]:
        print(f"  {describe(check)}")
