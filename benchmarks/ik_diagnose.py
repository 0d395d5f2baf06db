"""The IK's diagnosis of the stops stage's failures: the closest-reach solve first against the
whole ladder, on the same failures, in one run.

    .venv/bin/python benchmarks/ik_diagnose.py [--length 4] [--pairs 200]

On the built-in `rect` with the default preset, (viewpoint, candidate stop) pairs the capability
maps call likely are drawn in a seeded random order (up to ten a stop) and solved as the
selection solves a pair it has no seed for (scene IK, the [probe] cone and force,
`diagnose=False`). Every failure is then diagnosed twice from that same prior
(`IKSolver.diagnose`): with the closest-reach solve first (plan/ik_diagnose.py, the default) and
with the whole ladder (`closest_first=False`: clearance, tensions, σmin, then closest reach, the
order before it). The table gives, per variant, the diagnoses, their mean time and IPOPT starts,
and the verdicts; then how many verdicts differ, by (ladder → first) pair. The stops stage's own
diagnoses are of the best-scoring stops of its unreached viewpoints, not of random pairs, so the
mix of verdicts differs. The machine may be shared: compare the rows of one run.
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

import numpy as np
from _stops_job import stops_job

from tendonplan.plan.ik import IKResult, IKSolver
from tendonplan.plan.stops import solve_viewpoint
from tendonplan.scene import CollisionWorld

PER_STOP = 10  # likely viewpoints tried per candidate stop
VARIANTS = {"closest reach first": True, "whole ladder": False}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--length", type=float, default=4.0, help="tunnel length (m)")
    ap.add_argument("--pairs", type=int, default=200,
                    help="likely pairs solved (the failures are diagnosed)")
    args = ap.parse_args()
    job = stops_job(args.length)
    preset, candidates, viewpoints, pairs = job.preset, job.candidates, job.viewpoints, job.pairs
    arm, world = CollisionWorld.on_carrier(job.robot, job.scene, candidates[0], params=preset.clearance)
    ik = IKSolver(arm, preset.ik, collision=world)
    force_n, cone_deg = preset.probe.contact_force_n, preset.probe.acceptance_deg
    failures = []
    for c, v in _likely_pairs(pairs, len(candidates), args.pairs):
        ik.set_base(candidates[c])
        prior = solve_viewpoint(ik, viewpoints[v], force_n, cone_deg, diagnose=False)
        if not prior.solved:
            failures.append((c, v, prior))
    print(f"{len(failures)} failures of {args.pairs} likely pairs, {args.length:g} m rect, default preset\n")
    print("| diagnosis | diagnoses | ms each | IPOPT starts each | verdicts |")
    print("|---|---:|---:|---:|---|")
    verdicts = {}
    for name, first in VARIANTS.items():
        verdicts[name] = _row(name, first, ik, failures, candidates, viewpoints, force_n, cone_deg)
    changed = Counter((b.status, a.status) for a, b in zip(*verdicts.values(), strict=True)
                      if a.status != b.status)
    print(f"\nverdicts that differ (whole ladder -> closest reach first): {sum(changed.values())} "
          + ", ".join(f"{k[0]} -> {k[1]}: {n}" for k, n in sorted(changed.items())))
    return 0


def _likely_pairs(pairs, n_candidates: int, count: int) -> list[tuple[int, int]]:
    out: list[tuple[int, int]] = []
    for c in np.random.default_rng(0).permutation(n_candidates):
        out += [(int(c), int(v)) for v in pairs.vps[c][:PER_STOP]]
        if len(out) >= count:
            break
    return out[:count]


def _row(name: str, first: bool, ik: IKSolver, failures, candidates, viewpoints, force_n: float,
         cone_deg: float) -> list[IKResult]:
    results, seconds = [], []
    for c, v, prior in failures:
        ik.set_base(candidates[c])
        vp = viewpoints[v]
        t0 = time.perf_counter()
        results.append(ik.diagnose(prior, vp.position, vp.approach, -force_n * vp.approach, cone_deg,
                                   closest_first=first))
        seconds.append(time.perf_counter() - t0)
    starts = [r.starts - prior.starts for r, (_, _, prior) in zip(results, failures, strict=True)]
    counts = Counter(r.status for r in results)
    print(f"| {name} | {len(results)} | {1e3 * np.mean(seconds):.0f} | {np.mean(starts):.2f} | "
          + ", ".join(f"{k} {n}" for k, n in sorted(counts.items())) + " |")
    return results


if __name__ == "__main__":
    raise SystemExit(main())
