"""The stops stage's scene screen (plan/stops_screen.py): coal on every sample against the
whole scene's distance fields and proofs of collision, coal deciding the rest
(plan/fast_collision_scene.py), on the same pairs.

For every `--stride`-th candidate stop of the built-in rect (every cable, the default preset),
the map's valid samples near each of its likely pairs are checked at the stop both ways; the free
samples must be the same, sample for sample. Prints the time per candidate and per sample.

    python benchmarks/stops_screen.py [--length-m 4] [--stride 10]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _stops_job import stops_job

from tendonplan.plan.fast_collision_scene import SceneCollisionTerm
from tendonplan.plan.stops_screen import SampleScreen
from tendonplan.scene import CollisionWorld


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--length-m", type=float, default=4.0, help="tunnel length (default 4)")
    ap.add_argument("--stride", type=int, default=10, help="every n-th candidate stop (default 10)")
    args = ap.parse_args()
    job = stops_job(args.length_m)
    stops = job.preset.stops
    _, world = CollisionWorld.on_carrier(job.robot, job.scene, job.candidates[0], params=job.preset.clearance)
    t0 = time.perf_counter()
    SceneCollisionTerm(world)
    build_s = time.perf_counter() - t0
    screens = {name: SampleScreen(job.maps, stops.max_sample_gap_m, job.preset.probe.acceptance_deg,
                                  stops.screen_samples, robot=robot, fields_after_s=0.0)
               for name, robot in (("coal", None), ("fields", job.robot))}
    screens["fields"].free_samples(world, world.base, [])  # its fields built before timing
    seconds = dict.fromkeys(screens, 0.0)
    chosen = [c for c in range(0, len(job.candidates), args.stride) if len(job.pairs.vps[c])]
    free = 0
    for c in chosen:
        pose = job.candidates[c]
        world.set_base(pose)
        vps = [job.viewpoints[v] for v in job.pairs.vps[c]]
        answers = {}
        for name, screen in screens.items():
            t0 = time.perf_counter()
            answers[name] = screen.free_samples(world, pose, vps)
            seconds[name] += time.perf_counter() - t0
        for a, b in zip(answers["coal"], answers["fields"], strict=True):
            np.testing.assert_array_equal(a, b)
        free += sum(len(Q) > 0 for Q in answers["coal"])
    pairs = sum(len(job.pairs.vps[c]) for c in chosen)
    print(f"{args.length_m:g} m rect, every cable: {len(chosen)} candidate stops, {pairs} likely pairs "
          f"({free} with a free sample), the same free samples both ways")
    print(f"{'screen':<34}{'samples':>10}{'s':>9}{'µs/sample':>11}{'ms/stop':>9}{'ratio':>7}")
    for name, screen in screens.items():
        s = seconds[name]
        label = "coal, every sample" if name == "coal" else "scene fields, proofs + coal"
        print(f"{label:<34}{screen.checked:>10}{s:>9.2f}{1e6 * s / max(1, screen.checked):>11.1f}"
              f"{1e3 * s / len(chosen):>9.1f}{seconds['coal'] / s:>7.2f}")
    print(f"scene fields built once in {build_s:.2f} s (not in the times above)")
    term = screens["fields"]._term
    if term is not None:
        st = term.stats
        print(f"of the {st.states} samples the fields decided, {st.by_screen - st.proved_colliding} were "
              f"proved free and {st.proved_colliding} proved colliding; coal decided {st.coal_states}, "
              f"{st.coal_pairs / max(1, st.coal_states):.1f} pairs each")

if __name__ == "__main__":
    main()
