"""The design study on the built-in `rect` (issue 14, "Goals"): a sweep of at least 50 designs,
its wall time beside a naive sweep's, the paper arm's confirmed coverage beside the chosen design's.

    .venv/bin/python benchmarks/design.py [--length 10] [--cables ID,...] [--workers 2]
        [--preset design] [--vary NAME=SPEC ...] [--budget-s 1200] [--final-ik-calls N] [--keep DIR]

It runs `tendonplan design` (the CLI's default sweep unless --vary is given) on N local Dask
workers and prints:

1. the sweep: designs screened, designs confirmed, wall time, mean time per bound and per
   confirmation (each confirmation is the stops stage with the preset's IK budget);
2. the naive baseline in the same run: confirming every design with the stops stage instead of
   screening by the bound (designs × this run's mean confirmation time / workers, an estimate from
   the measured confirmations, not a run), and the ratio;
3. the paper arm's confirmed coverage beside the chosen design's, against the 95 % target, and each
   confirmed design's ceiling (what the viewpoints the wrist proof leaves could cover, from any stop);
4. the ablation (the chosen design's changes one at a time) and the chosen design's uncovered
   jacket area by reason, i.e. which constraint binds for the last patches;
5. with --final-ik-calls N: the paper arm and the chosen design confirmed again by the stops stage
   with an IK budget of N calls (the sweep's budget is small, so its confirmed coverage is a floor).

The machine may be shared: compare ratios, not absolute seconds.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from tendonplan.cli import main as tendonplan
from tendonplan.config import to_toml
from tendonplan.plan.reasons_check import describe
from tendonplan.presets import load_preset
from tendonplan.scene import build_scene

GOAL_COVERAGE = 0.95
GOAL_DESIGNS = 50
GOAL_WALL_S = 600.0


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f}%"


def run_sweep(args: argparse.Namespace, work: Path) -> tuple[dict, float]:
    scene = build_scene("rect", length_m=args.length).write(work / "scene")
    argv = ["design", str(scene), "-o", str(work / "design"), "--preset", args.preset,
            "--workers", str(args.workers), "--budget-s", str(args.budget_s)]
    argv += ["--cables", args.cables] if args.cables else []
    for v in args.vary:
        argv += ["--vary", v]
    t0 = time.perf_counter()
    code = tendonplan(argv)
    wall = time.perf_counter() - t0
    if code != 0:
        sys.exit(f"tendonplan design exited {code}")
    return json.loads((work / "design" / "design.json").read_text()), wall


def final_confirmation(args: argparse.Namespace, work: Path, chosen: Path) -> dict[str, float]:
    """The paper arm and the chosen design through `tendonplan stops` with a larger IK budget."""
    # The paper arm on the study's own carrier (the chosen preset may have other tilts).
    study = load_preset(chosen / "preset.toml")
    paper_preset = work / "paper_preset.toml"
    paper_preset.write_text(to_toml(replace(study, carrier=load_preset(args.preset).carrier)))
    out = {}
    runs = (("paper arm", paper_preset, []),
            ("chosen", chosen / "preset.toml", ["--params", str(chosen / "params.toml")]))
    for name, preset, extra in runs:
        target = work / f"final_{name.replace(' ', '_')}"
        argv = ["stops", str(work / "scene" / "scene.toml"), "-o", str(target), "--preset", str(preset),
                "--max-ik-calls", str(args.final_ik_calls), "--json", *extra]
        argv += ["--cables", args.cables] if args.cables else []
        t0 = time.perf_counter()
        if tendonplan(argv) not in (0, 3):
            sys.exit(f"tendonplan stops exited with an error for the {name}")
        data = json.loads((target / "stops.json").read_text())
        out[name] = data["coverage"]["total"]
        out[f"{name} s"] = time.perf_counter() - t0
    return out


def report(data: dict, wall: float, workers: int) -> None:
    rows, paper = data["designs"], data["paper_arm"]
    confirmed = [r for r in [paper, *rows] if r["confirm_s"] is not None]
    bound_s = sum(r["bound_s"] for r in [paper, *rows]) / (len(rows) + 1)
    confirm_s = sum(r["confirm_s"] for r in confirmed) / len(confirmed)
    naive = (len(rows) + 1) * confirm_s / workers
    print("| sweep | designs | confirmed | wall time | per bound | per confirmation |")
    print("|---|---|---|---|---|---|")
    print(f"| bound screen + confirm best (this run) | {len(rows)} | {len(confirmed)} | {wall:.0f} s | "
          f"{bound_s:.1f} s | {confirm_s:.0f} s |")
    print(f"| naive: confirm every design (estimate) | {len(rows)} | {len(rows) + 1} | {naive:.0f} s | - | "
          f"{confirm_s:.0f} s |")
    print(f"\nratio naive / this run: {naive / wall:.1f}x; goal: >= {GOAL_DESIGNS} designs in <= "
          f"{GOAL_WALL_S:.0f} s: {'met' if len(rows) >= GOAL_DESIGNS and wall <= GOAL_WALL_S else 'not met'}")
    print("\n| design | bound | bound (sampled rings) | confirmed (sampled rings) | ceiling (wrist proof) | "
          "stops | mass (kg) | peak tension (N) |")
    print("|---|---|---|---|---|---|---|---|")
    best = sorted(rows, key=lambda r: -r["bound"])[:8]
    for r in [paper, *best]:
        peak = "-" if r["peak_tension_n"] is None else f"{r['peak_tension_n']:.0f}"
        print(f"| {r['label']} | {_pct(r['bound'])} | {_pct(r['bound_sampled'])} | {_pct(r['confirmed'])} | "
              f"{_pct(r.get('ceiling'))} | {r['stops'] or '-'} | "
              f"{r['mass_kg']:.2f} | {peak} |")
    chosen = rows[data["chosen"]] if data["chosen"] is not None else None
    if chosen is not None:
        print(f"\nchosen: {chosen['label']}: confirmed {_pct(chosen['confirmed'])} (paper arm "
              f"{_pct(paper['confirmed'])}); goal {_pct(GOAL_COVERAGE)}: "
              f"{'met' if chosen['confirmed'] >= GOAL_COVERAGE else 'not met'}")
    print("\n| ablation step | confirmed | stops |")
    print("|---|---|---|")
    for step in data["ablation"]:
        print(f"| {step['step']} | {_pct(step['confirmed'])} | {step['stops']} |")
    uncovered = data["uncovered"]
    print(f"\nuncovered jacket area of the chosen design by reason (m²): binding = {uncovered['binding']}; "
          f"unexplored by the search: {uncovered['unexplored_m2']:.3f}")
    for label, area in sorted(data["uncovered"]["area_by_reason_m2"].items(), key=lambda kv: -kv[1]):
        print(f"  {label}: {area:.3f}")
    print("\nthe broad search on each reason that is not a proof:")
    for check in uncovered["reason_checks"]:
        print(f"  - {describe(check)} ({check['seconds']:.0f} s)")
    print(f"\nthe same area by what binds, estimated from those samples (m²): binding = "
          f"{uncovered['binding']}; reachable, left by the search: {uncovered['reachable_m2']:.3f}")
    for label, area in uncovered["area_by_constraint_m2"].items():
        print(f"  {label}: {area:.3f}")
    checks_s = sum(c["seconds"] for c in uncovered["reason_checks"])
    print(f"\nreason checks: {checks_s:.0f} s of work, about {checks_s / workers:.0f} s of the wall time "
          f"on {workers} workers")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--length", type=float, default=10.0, help="tunnel length (m)")
    p.add_argument("--cables", help="cables to inspect (default: all)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--preset", default="design")
    p.add_argument("--vary", action="append", default=[], help="as `tendonplan design --vary`")
    p.add_argument("--budget-s", type=float, default=1200.0)
    p.add_argument("--final-ik-calls", type=int, default=0,
                   help="confirm the paper arm and the chosen design again with this IK budget")
    p.add_argument("--keep", type=Path,
                   help="write the study (design.json, chosen/) here, not to a temporary folder")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = args.keep or Path(tmp)
        data, wall = run_sweep(args, work)
        report(data, wall, args.workers)
        if args.final_ik_calls and data["chosen"] is not None:
            final = final_confirmation(args, work, work / "design" / "chosen")
            print(f"\nfinal confirmation with {args.final_ik_calls} IK calls: paper arm "
                  f"{_pct(final['paper arm'])} ({final['paper arm s']:.0f} s), chosen "
                  f"{_pct(final['chosen'])} ({final['chosen s']:.0f} s)")


if __name__ == "__main__":
    main()
