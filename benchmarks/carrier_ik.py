"""The scene IK across carrier poses: one solver moved with `set_base` against a solver built per pose.

    .venv/bin/python benchmarks/carrier_ik.py [--poses 12]

The stops stage tries hundreds of carrier poses. Before the carrier pose became a parameter of
the NLP, each pose needed its own `IKSolver` (a C build of its NLP, ~10 s); now one solver moves.
This prints the time of both ways for the same poses on the built-in rect (the baseline builds a
fresh solver per pose with the compiled NLP cached on disk, so it is a lower bound of the old cost),
and the answers of both for one viewpoint per pose, which must agree.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

from tendonplan.plan.ik import IKParams, IKSolver
from tendonplan.plan.targets import ring
from tendonplan.robot import paper_arm_robot
from tendonplan.scene import CarrierPose, CollisionWorld, build_scene, load_scene


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--poses", type=int, default=12)
    args = ap.parse_args()
    scene = load_scene(build_scene("rect").write(Path(tempfile.mkdtemp())))
    cable = next(c for c in scene.cables if c.id == "L3-C")
    poses = [CarrierPose(3.0 + 0.4 * k, -0.2, 0.0, 0.7, (-math.pi / 4, 0.0, math.pi / 2)[k % 3])
             for k in range(args.poses)]
    base = paper_arm_robot()
    params = IKParams()
    t0 = time.perf_counter()
    arm, world = CollisionWorld.on_carrier(base, scene, poses[0], params=None)
    moved = IKSolver(arm, params, collision=world)
    first_build = time.perf_counter() - t0
    move_s = build_s = 0.0
    agree = 0
    for pose in poses:
        t = time.perf_counter()
        moved.set_base(pose)
        move_s += time.perf_counter() - t
        t = time.perf_counter()
        arm, world = CollisionWorld.on_carrier(base, scene, pose)
        built = IKSolver(arm, params, collision=world)
        build_s += time.perf_counter() - t
        vp = ring(cable, pose.x - cable.xyz[0, 0], sectors=8)[0]
        a = moved.solve(vp.position, vp.approach, acceptance_deg=15.0)
        b = built.solve(vp.position, vp.approach, acceptance_deg=15.0)
        agree += a.status == b.status
    n = len(poses)
    print(f"## scene IK over {n} carrier poses (rect, 3 tilts)\n")
    print("| way | per pose ms | total s |\n|---|---:|---:|")
    print(f"| one solver, `set_base` | {1e3 * move_s / n:.1f} | {move_s:.2f} |")
    print(f"| a solver built per pose (NLP cached on disk) | {1e3 * build_s / n:.1f} | {build_s:.2f} |")
    print(f"\nfirst build {first_build:.2f} s; ratio {build_s / max(move_s, 1e-9):.1f}x; "
          f"the same status for the viewpoint at {agree} of {n} poses")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
