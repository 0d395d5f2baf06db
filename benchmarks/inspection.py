"""The main job's benchmark (issue 11, Performance): `tendonplan inspect` on the built-in rect.

    .venv/bin/python benchmarks/inspection.py [--lengths 10,20,40] [--preset default]
        [--cables IDS] [--max-ik-calls N | --ik-calls-per-m R] [--workers 1,2]
        [--length-workers N] [--quick]

Runs the command as a user does (a subprocess, `--json`), one run per tunnel length with
`--length-workers` workers (default 1), and at the first length once per `--workers` count, and
reads each run's plan.json. A fixed IK budget (`--max-ik-calls`, or a preset's) bounds a long
tunnel's stops stage before its length does; `--ik-calls-per-m R` gives each run R calls per metre
of tunnel, so that the time against length measures the job and not the budget.
Prints, per run: wall time and the stages' times, stops, viewpoints reached, coverage, the
trajectories the independent checker rejected (goal 0), arm-motion time per metre of tunnel and
the share of it spent dwelling at viewpoints; then time against length (goal: about linear,
judged by seconds per metre) and 1 against 2 workers (goal ≥ 1.7×). `--quick` is the demo's job
(preset demo, two cables, 10 m). Nothing is asserted; the machine may be shared, so compare the
runs of one invocation with each other.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
TENDONPLAN = Path(sys.executable).parent / "tendonplan"
GOALS = {"wall_s_10m": 300.0, "worker_speedup": 1.7}


@dataclass
class Run:
    length_m: float
    workers: int
    wall_s: float
    exit_code: int
    plan: dict[str, Any]

    @property
    def ok(self) -> bool:
        return self.exit_code in (0, 3) and bool(self.plan)

    def stops(self) -> list[dict[str, Any]]:
        return self.plan.get("stops", [])

    def reached(self) -> int:
        return int(self.plan.get("viewpoints_by_status", {}).get("reached", 0))

    def check_failed(self) -> int:
        return sum(1 for s in self.stops() if s.get("status") == "check-failed")

    def motion_s(self) -> float:
        return sum(float(s.get("duration_s") or 0.0) for s in self.stops() if s.get("status") == "done")

    def dwell_s(self, dwell_per_viewpoint_s: float) -> float:
        return dwell_per_viewpoint_s * sum(len(s.get("viewpoints", [])) for s in self.stops()
                                           if s.get("status") == "done")


def scene_file(length_m: float, root: Path) -> Path:
    from tendonplan.scene import build_scene

    return build_scene("rect", length_m=length_m).write(root / f"rect_{length_m:g}m")


def ik_budget(args: argparse.Namespace, length_m: float) -> int | None:
    """The stops stage's IK calls for a run: R per metre, a fixed count, or the preset's (None)."""
    if args.ik_calls_per_m:
        return max(1, round(args.ik_calls_per_m * length_m))
    return args.max_ik_calls


def inspect(scene: Path, out: Path, args: argparse.Namespace, workers: int, length_m: float
            ) -> tuple[float, int, dict[str, Any]]:
    command = [str(TENDONPLAN), "inspect", str(scene), "-o", str(out), "--preset", args.preset,
               "--json", "--workers", str(workers)]
    if args.cables:
        command += ["--cables", args.cables]
    budget = ik_budget(args, length_m)
    if budget is not None:
        command += ["--max-ik-calls", str(budget)]
    t0 = time.perf_counter()
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    done = subprocess.run(command, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    if done.returncode not in (0, 3):
        print(f"  {' '.join(command)}: exit {done.returncode}\n{done.stderr[-2000:]}", file=sys.stderr)
        return wall, done.returncode, {}
    plan = json.loads((out / "plan.json").read_text())
    return wall, done.returncode, plan


def dwell_per_viewpoint(preset: str) -> float:
    from tendonplan.presets import load_preset

    return float(load_preset(preset).timing.dwell_s)


def row(run: Run, dwell: float) -> str:
    if not run.ok:
        return f"| {run.length_m:g} | {run.workers} | {run.wall_s:.0f} | exit {run.exit_code} | | | | | | | |"
    timings = run.plan.get("timings", {})
    motion = run.motion_s()
    share = run.dwell_s(dwell) / motion if motion > 0 else math.nan
    return (f"| {run.length_m:g} | {run.workers} | {run.wall_s:.0f} | "
            f"{timings.get('stops_s', math.nan):.0f} | {timings.get('routes_s', math.nan):.0f} | "
            f"{len(run.stops())} | {run.reached()} | "
            f"{100 * run.plan['coverage']['total']:.2f} % | {run.check_failed()} | "
            f"{motion / run.length_m:.1f} | {100 * share:.0f} % |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lengths", default="10,20,40", help="tunnel lengths, m (default 10,20,40)")
    parser.add_argument("--preset", default="default")
    parser.add_argument("--cables", help="cables to inspect (default: all)")
    parser.add_argument("--max-ik-calls", type=int,
                        help="the stops stage's IK budget (default: the preset's)")
    parser.add_argument("--ik-calls-per-m", type=float,
                        help="the stops stage's IK budget per metre of tunnel (instead of --max-ik-calls)")
    parser.add_argument("--workers", default="1,2", help="worker counts compared at the first length")
    parser.add_argument("--length-workers", type=int, default=1,
                        help="workers of the runs at the other lengths (default 1)")
    parser.add_argument("--quick", action="store_true", help="the demo's job: preset demo, L3-C,L2-B, 10 m")
    args = parser.parse_args()
    if args.max_ik_calls and args.ik_calls_per_m:
        parser.error("give --max-ik-calls or --ik-calls-per-m, not both")
    if args.ik_calls_per_m is not None and not args.ik_calls_per_m > 0:
        parser.error(f"--ik-calls-per-m must be > 0, got {args.ik_calls_per_m}")
    if args.quick:
        args.preset, args.cables, args.lengths = "demo", args.cables or "L3-C,L2-B", "10"
    lengths = [float(x) for x in args.lengths.split(",")]
    worker_counts = [int(x) for x in args.workers.split(",")]
    dwell = dwell_per_viewpoint(args.preset)
    runs: list[Run] = []
    with tempfile.TemporaryDirectory(prefix="tendonplan-inspection-") as tmp:
        root = Path(tmp)
        for k, length in enumerate(lengths):
            scene = scene_file(length, root)
            for workers in worker_counts if k == 0 else [args.length_workers]:
                out = root / f"out_{length:g}_{workers}"
                wall, code, plan = inspect(scene, out, args, workers, length)
                runs.append(Run(length, workers, wall, code, plan))
                print(f"  {length:g} m, {workers} worker(s): {wall:.0f} s, exit {code}", file=sys.stderr)
    print(f"# The main job (issue 11): `tendonplan inspect` on the built-in rect\n\npreset `{args.preset}`, "
          f"cables {args.cables or 'all'}, IK budget {budget_text(args)}, "
          f"dwell {dwell:g} s per viewpoint; wall time of the whole command (scene loading and the "
          "report included).\n")
    print("| length (m) | workers | wall (s) | stops stage (s) | routes (s) | stops | viewpoints reached | "
          "coverage | rejected by the checker | motion s per m | dwell share |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for run in runs:
        print(row(run, dwell))
    single = [r for r in runs if r.workers == args.length_workers and r.ok]
    if len(single) > 1:
        rates = ", ".join(f"{r.length_m:g} m: {r.wall_s / r.length_m:.1f} s/m" for r in single)
        ratio = (single[-1].wall_s / single[0].wall_s) / (single[-1].length_m / single[0].length_m)
        print(f"\nTime against length ({args.length_workers} worker(s)): {rates}; the longest run took "
              f"{ratio:.2f}× the time that linear scaling from the shortest predicts.")
    first = [r for r in runs if r.length_m == lengths[0] and r.ok]
    one = next((r for r in first if r.workers == 1), None)
    for r in first:
        if one is not None and r.workers > 1:
            print(f"\n{r.workers} workers against 1 at {lengths[0]:g} m: {one.wall_s / r.wall_s:.2f}× "
                  f"(goal ≥ {GOALS['worker_speedup']}×)")
    ten = next((r for r in runs if r.ok and r.workers == 1 and r.length_m == 10.0), None)
    if ten is not None:
        verdict = "met" if ten.wall_s <= GOALS["wall_s_10m"] else "**not met**"
        if args.preset != "default" or args.cables or ik_budget(args, 10.0) is not None:
            verdict = "the goal is for the default preset and every cable: not measured by this run"
        print(f"\n10 m with one worker: {ten.wall_s:.0f} s (goal ≤ {GOALS['wall_s_10m']:.0f} s on 2 cores: "
              f"{verdict}); checker rejections: {sum(r.check_failed() for r in runs if r.ok)} (goal 0).")


def budget_text(args: argparse.Namespace) -> str:
    if args.ik_calls_per_m:
        return f"{args.ik_calls_per_m:g} calls per metre"
    return str(args.max_ik_calls) if args.max_ik_calls else "the preset’s"


if __name__ == "__main__":
    main()
