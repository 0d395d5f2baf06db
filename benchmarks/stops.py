"""The stops stage against a brute-force reference: wall time, IK calls, coverage; time vs length.

    .venv/bin/python benchmarks/stops.py [--length 4] [--cables L1-C,L2-A,R3-B] [--grid coarse]
        [--preset default] [--max-ik-calls N] [--scaling 4,8] [--ik-calls-per-m R] [--no-brute]
        [--scan 0.02,0.01] [--full]

What is measured, on the built-in `rect` tunnel (issue 10, "Performance"):

1. Map-driven: `plan_stops` as `tendonplan stops` runs it (capability maps ranking every candidate
   stop for every viewpoint, the scene-aware IK confirming only the pairs the map calls likely,
   greedy cover + exact-cover ILP, then the reasons stage). Its wall time is given with and
   without the reasons stage, which the brute force has no counterpart of.
2. Brute force: the same scene, cables, viewpoints, candidate stops, preset and IK (one
   `IKSolver` with clearance rows, the [probe] cone and force, `diagnose=False` as in the
   selection), called for *every* (candidate stop, viewpoint) pair within the arm's reach
   (beyond it the IK answers "unreachable" without a start), each seeded from the previous
   answer at that stop as the selection does. Then the same `StopSelector` greedy cover and
   `prune_stops` ILP run over those answers (every pair "likely", so no further IK calls), and
   the same assignment and coverage code as `plan_stops`.
   The coverage of the brute force is the best this grid, IK and selection can give; the map may
   lose at most 1 point of it and must be ≥ 10× faster.
3. Scaling (`--scaling`): the map-driven run alone at several tunnel lengths (all cables), wall
   time per metre: about constant if the stage is linear in length. A fixed IK budget caps the
   longer tunnels' work, so `--ik-calls-per-m R` gives each length R calls a metre; the time
   outside the IK calls is printed apart.
4. Scans (`--scan 0.02,0.01`): the map-driven run on the comparison's mesh and on its simulated
   scan (`scene scan`'s LiDAR defaults, the cloud voxelised at each size given): the coverage on
   the scan must be within 2 points of the mesh's (issue 10, item 6).

The full issue sizes (`--full`: 10 m, all 15 cables, the comparison on the coarse grid, scaling
at 10, 20, 40 m on the preset's own grid) take hours on a 2-core machine; the default (4 m,
two cables of different sides and tiers, the coarse grid: 5310 pairs in reach) took 20 min on
the shared 2-core machine (`--cables L1-C` about halves it). Capability maps
are built (or loaded from the cache) before any timing; the machine may be shared, so compare
the ratios and the per-call times rather than absolute seconds.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from tendonplan.plan.carrier import CarrierParams, candidate_stops
from tendonplan.plan.coverage import GridParams
from tendonplan.plan.ik import IKSolver
from tendonplan.plan.stop_plan import _assign, _coverage, _outcomes, capability_maps, plan_stops
from tendonplan.plan.stops import CoverGrid, StopSelector, StopsParams, _Pairs, prune_stops
from tendonplan.plan.targets import Viewpoint, scene_viewpoints
from tendonplan.presets import Preset, load_preset
from tendonplan.robot import Robot, paper_arm_robot
from tendonplan.scene import build_scene
from tendonplan.scene.cables import Cable
from tendonplan.scene.collision import CarrierPose, CollisionWorld
from tendonplan.scene.scene import Scene, load_scene, write_scan_scene

DEFAULT_CABLES = "L1-C,R3-B"  # left bottom nearest the corridor; right top, whose drop bends down
# The coarse candidate grid: 1 m stations on the centre line, one mast height, two yaws, 3 tilts.
COARSE = CarrierParams(stop_step_m=1.0, lateral_steps=1, mast_steps=1, tilts_deg=(0.0, 90.0, -90.0),
                       yaw_step_deg=180.0)
COVERAGE_GOAL = 0.95
MAX_LOSS_POINTS = 1.0
MIN_SPEEDUP = 10.0


@dataclass
class Case:
    """One benchmark input: the scene, the cables to inspect, the preset (with its grid)."""

    scene: Scene
    cables: list[Cable]
    preset: Preset
    params: StopsParams


@dataclass
class Run:
    """What one method did: its stops, coverage, IK calls and times (s)."""

    method: str
    candidates: int
    pairs_in_reach: int
    ik_calls: int
    wall_s: float
    ik_s: float
    coverage: float
    stops: int
    per_cable: dict[str, float]


def make_case(length_m: float, cable_ids: str | None, preset_name: str, grid: str,
              max_ik_calls: int | None, directory: Path, carrier: dict[str, object] | None = None) -> Case:
    """The built-in rect of this length, the chosen cables, the preset with the chosen grid
    (`carrier` overrides single [carrier] fields of it)."""
    scene = load_scene(build_scene("rect", length_m=length_m).write(directory / f"rect_{length_m:g}m"))
    preset = load_preset(preset_name)
    if grid == "coarse":
        preset = replace(preset, carrier=COARSE)
    if carrier:
        preset = replace(preset, carrier=replace(preset.carrier, **carrier))
    params = preset.stops if max_ik_calls is None else replace(preset.stops, max_ik_calls=max_ik_calls)
    known = {c.id: c for c in scene.cables}
    wanted = list(known) if cable_ids in (None, "all") else [t.strip() for t in cable_ids.split(",")]
    missing = [w for w in wanted if w not in known]
    if missing:
        raise SystemExit(f"no cable {missing[0]!r} in rect; its cables are {', '.join(known)}")
    return Case(scene, [known[w] for w in wanted], preset, params)


def warm_maps(robot: Robot, preset: Preset) -> float:
    """Build (or load) the capability map of every tilt before any timing; seconds spent."""
    t0 = time.perf_counter()
    capability_maps(robot, preset)
    return time.perf_counter() - t0


def pairs_in_reach(viewpoints: Sequence[Viewpoint], candidates: Sequence[CarrierPose],
                   reach_m: float) -> _Pairs:
    """Every (stop, viewpoint) pair within the arm's reach, each "likely" with score 1; per stop
    the viewpoints in cable, side, arc-length order (so consecutive ones seed each other)."""
    P = np.array([vp.position for vp in viewpoints])
    tree = cKDTree(P)
    order = sorted(range(len(viewpoints)), key=lambda i: (viewpoints[i].cable, viewpoints[i].sector,
                                                          viewpoints[i].s_m))
    rank = np.empty(len(viewpoints), dtype=int)
    rank[order] = np.arange(len(viewpoints))
    within = np.zeros(len(P), dtype=int)
    vps, scores = [], []
    for pose in candidates:
        near = np.array(tree.query_ball_point((pose.x, pose.y, pose.z), reach_m), dtype=int)
        near = near[np.argsort(rank[near])] if near.size else near
        within[near] += 1
        vps.append(near)
        scores.append(np.ones(near.size))
    return _Pairs(vps, scores, within, (within > 0).astype(float), int(sum(v.size for v in vps)))


def brute_force(robot: Robot, case: Case) -> Run:
    """Scene IK for every pair within reach, then the stage's own cover, ILP and coverage."""
    t0 = time.perf_counter()
    preset, params = case.preset, replace(case.params, max_ik_calls=10**8)
    viewpoints = scene_viewpoints(case.cables)
    candidates = candidate_stops(case.scene, preset.carrier)
    pairs = pairs_in_reach(viewpoints, candidates, robot.reach_m)
    grid = GridParams(params.selection_axial_m, params.selection_angle_deg)
    cover = CoverGrid(case.cables, viewpoints, grid)
    arm, world = CollisionWorld.on_carrier(robot, case.scene, candidates[0], params=preset.clearance)
    ik = IKSolver(arm, preset.ik, collision=world)
    sel = StopSelector(viewpoints, candidates, pairs, cover, ik, acceptance_deg=preset.probe.acceptance_deg,
                       contact_force_n=preset.probe.contact_force_n, params=params)
    solve_all(sel, pairs, t0)
    chosen = sel.run()
    assert sel.ik_calls == pairs.scored, "the brute-force cover must not call the IK again"
    kept = prune_stops(chosen, sel, params.ilp_max_stops) if chosen else []
    stops, assigned = _assign(kept, sel, case.scene)
    cov = _coverage(case.cables, viewpoints, _outcomes(viewpoints, stops, assigned, sel), None)
    return Run("brute force (IK for every pair)", len(candidates), pairs.scored, sel.ik_calls,
               time.perf_counter() - t0, sel.ik_s, cov.total, len(stops), cov.per_cable)


def solve_all(sel: StopSelector, pairs: _Pairs, t0: float) -> None:
    """The IK for every pair, stop by stop, each seeded from the last answer at that stop."""
    for c, vps in enumerate(pairs.vps):
        seed = None
        for v in vps:
            res = sel.solve(c, int(v), seed)
            if res.solved:
                seed = res.q
            if sel.ik_calls % 250 == 0:
                left = (time.perf_counter() - t0) / sel.ik_calls * (pairs.scored - sel.ik_calls)
                print(f"  brute force: {sel.ik_calls}/{pairs.scored} IK calls, ~{left / 60:.1f} min left",
                      file=sys.stderr, flush=True)


def map_driven(robot: Robot, case: Case) -> tuple[Run, Run]:
    """`plan_stops` as the CLI runs it; the same run without its reasons stage as a second row."""
    t0 = time.perf_counter()
    plan = plan_stops(robot, case.scene, case.preset, cables=case.cables, params=case.params,
                      capability=case.preset.capability)
    wall = time.perf_counter() - t0
    viewpoints = scene_viewpoints(case.cables)
    candidates = candidate_stops(case.scene, case.preset.carrier)
    within = pairs_in_reach(viewpoints, candidates, robot.reach_m).scored
    n, cov = plan.counts["candidate_stops"], plan.coverage
    full = Run("map-driven (`tendonplan stops`)", n, within, plan.counts["ik_calls"], wall,
               plan.timings_s["ik_solving"], cov.total, len(plan.stops), cov.per_cable)
    reasons_s = plan.timings_s.get("reasons", 0.0)
    selection_calls = plan.counts["ik_calls_selection"]
    lean = Run("map-driven, without the reasons stage", n, within, selection_calls, wall - reasons_s,
               math.nan, cov.total, len(plan.stops), cov.per_cable)  # the stage times its IK in all only
    return full, lean


def table(runs: Sequence[Run]) -> str:
    head = ("| method | candidates | pairs in reach | IK calls | wall s | IK s | ms / IK call "
            "| coverage % | stops |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    rows = [f"| {r.method} | {r.candidates} | {r.pairs_in_reach} | {r.ik_calls} | {r.wall_s:.1f} "
            f"| {_num(r.ik_s, 1)} | {_num(1000 * r.ik_s / max(1, r.ik_calls), 0)} | {100 * r.coverage:.2f} "
            f"| {r.stops} |" for r in runs]
    return "\n".join([head, *rows])


def _num(x: float, digits: int) -> str:
    return "–" if math.isnan(x) else f"{x:.{digits}f}"


def _met(ok: bool) -> str:
    return "met" if ok else "NOT met"


def ratio_lines(full: Run, lean: Run, brute: Run) -> list[str]:
    loss = 100 * (brute.coverage - full.coverage)
    speed, speed_lean = brute.wall_s / full.wall_s, brute.wall_s / lean.wall_s
    per_cable = ", ".join(f"{cid} {100 * full.per_cable[cid]:.1f} / {100 * brute.per_cable[cid]:.1f} %"
                          for cid in full.per_cable)
    return [
        f"- coverage: map {100 * full.coverage:.2f} %, brute force {100 * brute.coverage:.2f} %: the map "
        f"loses {loss:+.2f} points (goal ≤ {MAX_LOSS_POINTS:g}): {_met(loss <= MAX_LOSS_POINTS)}",
        f"- speed-up, whole stage: {speed:.2f}× (goal ≥ {MIN_SPEEDUP:g}×): "
        f"{_met(speed >= MIN_SPEEDUP)}",
        f"- speed-up, without the reasons stage: {speed_lean:.2f}×; IK calls {brute.ik_calls} / "
        f"{full.ik_calls} = {brute.ik_calls / max(1, full.ik_calls):.2f}× (selection only: "
        f"{brute.ik_calls / max(1, lean.ik_calls):.2f}×)",
        f"- per cable, map / brute force: {per_cable}",
        f"- coverage vs the {100 * COVERAGE_GOAL:.0f} % goal: map {100 * full.coverage:.2f} %, brute force "
        f"{100 * brute.coverage:.2f} % ({_met(full.coverage >= COVERAGE_GOAL)} by the map)",
    ]


def scaling(robot: Robot, lengths: Sequence[float], args: argparse.Namespace, grid: str,
            directory: Path) -> None:
    """The map-driven stage alone at each length, all cables unless --cables says otherwise."""
    print(f"\n### Map-driven wall time vs tunnel length ({grid} grid)\n")
    print("| length m | candidates | viewpoints | IK calls | wall s | s / m | wall without reasons s "
          "| IK s | rest s / m | coverage % |\n|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    per_m, rest_per_m = [], []
    for length in lengths:
        budget = args.max_ik_calls if args.ik_calls_per_m is None else round(args.ik_calls_per_m * length)
        case = make_case(length, args.scaling_cables, args.preset, grid, budget, directory)
        warm_maps(robot, case.preset)
        t0 = time.perf_counter()
        plan = plan_stops(robot, case.scene, case.preset, cables=case.cables, params=case.params,
                          capability=case.preset.capability)
        wall = time.perf_counter() - t0
        per_m.append(wall / length)
        lean = wall - plan.timings_s.get("reasons", 0.0)
        ik_s = plan.timings_s.get("ik_solving", 0.0)
        rest_per_m.append((wall - ik_s) / length)
        print(f"| {length:g} | {plan.counts['candidate_stops']} | {len(plan.outcomes)} | "
              f"{plan.counts['ik_calls']} | {wall:.1f} | {wall / length:.2f} | {lean:.1f} | {ik_s:.1f} | "
              f"{rest_per_m[-1]:.2f} | {100 * plan.coverage.total:.2f} |", flush=True)
    if len(per_m) > 1:
        print(f"\n- seconds per metre, longest / shortest: {per_m[-1] / per_m[0]:.2f} (1.0 = linear); "
              f"without the IK's own time: {rest_per_m[-1] / rest_per_m[0]:.2f}")


MAX_SCAN_LOSS_POINTS = 2.0


def scans(robot: Robot, case: Case, voxels_m: Sequence[float], directory: Path) -> None:
    """The map-driven stage on the mesh and on its simulated scan at each voxel size."""
    print("\n### The same job on the scan of the tunnel\n")
    print("| scene | voxel m | structure voxels | wall s | IK calls | stops | coverage % | points from mesh |"
          "\n|---|---:|---:|---:|---:|---:|---:|---:|")
    rows = [("mesh", None, case.scene)]
    for voxel in voxels_m:
        scan = write_scan_scene(case.scene, directory / f"scan_{voxel:g}", voxel_m=voxel)
        rows.append(("scan", voxel, load_scene(scan)))
    mesh_cov = None
    wanted = {c.id for c in case.cables}
    for name, voxel, scene in rows:
        cables = [c for c in scene.cables if c.id in wanted]
        t0 = time.perf_counter()
        plan = plan_stops(robot, scene, case.preset, cables=cables, params=case.params,
                          capability=case.preset.capability)
        wall = time.perf_counter() - t0
        cov = 100 * plan.coverage.total
        mesh_cov = cov if mesh_cov is None else mesh_cov
        count = "" if scene.voxels is None else str(len(scene.voxels))
        print(f"| {name} | {'' if voxel is None else f'{voxel:g}'} | {count} | {wall:.1f} | "
              f"{plan.counts['ik_calls']} | {len(plan.stops)} | {cov:.2f} | {cov - mesh_cov:+.2f} |",
              flush=True)
        if voxel is not None:
            print(f"  (scan at {voxel:g} m: {_met(abs(cov - mesh_cov) <= MAX_SCAN_LOSS_POINTS)}, "
                  f"goal within {MAX_SCAN_LOSS_POINTS:g} points)")


def carrier_overrides(args: argparse.Namespace) -> dict[str, object]:
    out: dict[str, object] = {}
    if args.stop_step is not None:
        out["stop_step_m"] = args.stop_step
    if args.tilts:
        out["tilts_deg"] = tuple(float(t) for t in args.tilts.split(","))
    return out


def _voxel_sizes(text: str) -> list[float]:
    """--scan's comma-separated voxel sizes (m), each positive."""
    try:
        sizes = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a list of sizes in metres: {text!r}") from None
    if not all(0.0 < v < 1.0 for v in sizes):
        raise argparse.ArgumentTypeError(f"voxel sizes must lie in (0, 1) m: {text!r}")
    return sizes


def parse(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--length", type=float, default=4.0, help="tunnel length of the comparison (m)")
    p.add_argument("--cables", default=DEFAULT_CABLES, help="cable ids, comma-separated, or 'all'")
    p.add_argument("--grid", choices=("coarse", "preset"), default="coarse",
                   help="candidate grid of the comparison: the coarse one, or the preset's [carrier]")
    p.add_argument("--preset", default="default")
    p.add_argument("--max-ik-calls", type=int, default=None, help="the map-driven selection's IK budget")
    p.add_argument("--scaling", default="", help="lengths (m) of the map-driven time vs length: 10,20,40")
    p.add_argument("--scaling-grid", choices=("coarse", "preset"), default="preset")
    p.add_argument("--scaling-cables", default="all")
    p.add_argument("--ik-calls-per-m", type=float, default=None,
                   help="the scaling runs' IK budget per metre (default: the preset's fixed budget)")
    p.add_argument("--stop-step", type=float, default=None, help="override [carrier] stop_step_m (m)")
    p.add_argument("--tilts", default=None, help="override [carrier] tilts_deg, e.g. 0,90,-90")
    p.add_argument("--no-brute", action="store_true", help="skip the comparison (scaling only)")
    p.add_argument("--scan", type=_voxel_sizes, default=[], metavar="VOXELS",
                   help="voxel sizes (m) of the same job on the tunnel's simulated scan: 0.02,0.01")
    p.add_argument("--full", action="store_true",
                   help="the issue's sizes: 10 m, all cables, scaling at 10,20,40 m (hours)")
    args = p.parse_args(argv)
    if args.full:
        args.length, args.cables, args.scaling = 10.0, "all", "10,20,40"
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse(argv)
    robot = paper_arm_robot()
    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(tmp)
        if not args.no_brute:
            case = make_case(args.length, args.cables, args.preset, args.grid, args.max_ik_calls, directory,
                             carrier_overrides(args))
            build_s = warm_maps(robot, case.preset)
            print(f"## stops stage vs brute force: rect {args.length:g} m, cables "
                  f"{', '.join(c.id for c in case.cables)}, {args.grid} grid, preset {args.preset!r}\n")
            print(f"capability maps ready in {build_s:.1f} s (not timed below); {case.preset.carrier}\n",
                  flush=True)
            full, lean = map_driven(robot, case)
            print(table([full, lean]) + "\n", flush=True)
            brute = brute_force(robot, case)
            print(table([full, lean, brute]) + "\n")
            print("\n".join(ratio_lines(full, lean, brute)), flush=True)
        voxels = args.scan
        if voxels:
            case = make_case(args.length, args.cables, args.preset, args.grid, args.max_ik_calls, directory,
                             carrier_overrides(args))
            warm_maps(robot, case.preset)
            scans(robot, case, voxels, directory)
        lengths = [float(x) for x in args.scaling.split(",") if x.strip()]
        if lengths:
            scaling(robot, lengths, args, args.scaling_grid, directory)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
