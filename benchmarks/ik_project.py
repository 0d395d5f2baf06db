"""The IK's projected start (plan/ik_project.py) against IPOPT alone, on the stops stage's own calls.

    .venv/bin/python benchmarks/ik_project.py [--length 4] [--pairs 60] [--projected 1]

On the built-in `rect` with the default preset, candidate stops are taken in a seeded random
order; at each, up to ten of its likely viewpoints with a scene-screened free sample are solved
as the stage's confirmation solves them (plan/stops_confirm.py): seeded from the previous answer
at that stop, the free samples as further starts. The same calls, in the same order, run once
with `[ik] projected_starts = 0` (IPOPT from every start: the baseline) and once with the given
value. The table gives the pairs solved, how many the projection answered, the mean time of a
call and of a solved call, the tension margin of the answers (IPOPT maximises it, the projection
does not), and how far each answer lies from the previous answer at its stop (the arm motion a
route between them needs). The machine may be shared: compare the two rows of one run.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
from _stops_job import stops_job

from tendonplan.plan.ik import IKResult, IKSolver
from tendonplan.plan.stops import solve_viewpoint
from tendonplan.plan.stops_screen import SampleScreen
from tendonplan.scene import CollisionWorld

PER_STOP = 10  # likely viewpoints screened per candidate stop


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--length", type=float, default=4.0, help="tunnel length (m)")
    ap.add_argument("--pairs", type=int, default=60)
    ap.add_argument("--projected", type=int, default=1, help="[ik] projected_starts of the second row")
    args = ap.parse_args()
    job = stops_job(args.length)
    scene, preset, robot, maps = job.scene, job.preset, job.robot, job.maps
    candidates, viewpoints, pairs = job.candidates, job.viewpoints, job.pairs
    screen = SampleScreen(maps, preset.stops.max_sample_gap_m, preset.probe.acceptance_deg,
                          preset.stops.screen_samples)
    solvers = {k: _solver(robot, scene, preset, candidates[0], k) for k in (0, args.projected)}
    work = _screened_pairs(solvers[0], screen, candidates, pairs, viewpoints, args.pairs)
    stops = len({c for c, _, _ in work})
    print(f"{len(work)} screened pairs at {stops} candidate stops, {args.length:g} m rect\n")
    print("| projected_starts | solved | by the projection | ms a call | ms a solved call | "
          "median margin (N) | median |Δq| to the previous answer (rad) |")
    print("|---|---|---|---|---|---|---|")
    for k, ik in solvers.items():
        _row(k, ik, work, candidates, viewpoints, preset)
    return 0


def _solver(robot, scene, preset, pose, projected: int) -> IKSolver:
    arm, world = CollisionWorld.on_carrier(robot, scene, pose, params=preset.clearance)
    ik = IKSolver(arm, dataclasses.replace(preset.ik, projected_starts=projected), collision=world)
    for tilt in sorted(set(preset.carrier.tilts_deg)):  # every tilt's seed library, untimed
        ik.set_base(dataclasses.replace(pose, tilt=np.radians(tilt)))
        _ = ik.library
    return ik


def _screened_pairs(ik: IKSolver, screen: SampleScreen, candidates, pairs, viewpoints, count: int):
    """(candidate, viewpoint, free samples) for pairs with a free sample, stops in a seeded order."""
    work = []
    for c in np.random.default_rng(0).permutation(len(candidates)):
        if len(work) >= count:
            break
        vs = pairs.vps[c][:PER_STOP]
        if not len(vs):
            continue
        ik.set_base(candidates[c])
        free = screen.free_samples(ik.collision, candidates[c], [viewpoints[v] for v in vs])
        work += [(int(c), int(v), Q) for v, Q in zip(vs, free, strict=True) if len(Q)]
    return work[:count]


def _row(k: int, ik: IKSolver, work, candidates, viewpoints, preset) -> None:
    results: list[IKResult] = []
    seconds: list[float] = []
    steps: list[float] = []
    last: dict[int, np.ndarray] = {}  # stop -> its previous answer, the confirmation's seed
    for c, v, Q in work:
        ik.set_base(candidates[c])
        seed = last.get(c)
        t0 = time.perf_counter()
        res = solve_viewpoint(ik, viewpoints[v], preset.probe.contact_force_n, preset.probe.acceptance_deg,
                              seed, more_seeds=list(Q))
        seconds.append(time.perf_counter() - t0)
        results.append(res)
        if res.solved:
            if seed is not None:
                steps.append(float(np.abs(res.q - seed).max()))
            last[c] = res.q
    solved = [i for i, r in enumerate(results) if r.solved]
    projected = sum(results[i].starts == 0 for i in solved)
    margin = np.median([results[i].tension_margin_n for i in solved]) if solved else float("nan")
    print(f"| {k} | {len(solved)} / {len(work)} | {projected} | {1e3 * np.mean(seconds):.1f} | "
          f"{1e3 * np.mean([seconds[i] for i in solved]):.1f} | {margin:.1f} | "
          f"{np.median(steps) if steps else float('nan'):.3f} |")


if __name__ == "__main__":
    raise SystemExit(main())
