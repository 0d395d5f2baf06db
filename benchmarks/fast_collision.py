"""Per-state time of the fast collision screen and term against coal, and the field build time.

    .venv/bin/python benchmarks/fast_collision.py [--states 20000] [--segments 60] [--repeat 3]

Rect tunnel, paper arm at the carrier pose (5, 0, 0) (and the Panda, random states only). Rows:
coal's `CollisionWorld.collides_many`; the batched FK every validity term shares
(`BatchKinematics.placements`); the screen alone (FK included, and on placements already
computed, as the terms of one ValidityChecker batch share them); `FastCollisionTerm.valid_many`
(FK, screen and the coal fallback: coal's verdict on every state), on numpy's path and on the
compiled state kernel's (plan.validity.StateKernel: centres, nearest nodes and self gaps in C).
Inputs: uniform random states,
and the states `ValidityChecker.segment_states` checks at 1 cm of workspace travel along
segments between random coal-free states. Each time is the best of --repeat runs, all in this
run, on one core; the ratio is coal's time over the row's. The field build is timed at three
carrier poses (centre, beside a rack, yawed and tilted).
"""

from __future__ import annotations

import argparse
import os
import sysconfig
import tempfile
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from tendonplan.plan.fast_collision import FastCollisionTerm, PoseScreen, ScreenStats
from tendonplan.plan.validity import StateBatch, StateKernel, ValidityChecker
from tendonplan.robot import Robot, paper_arm_robot
from tendonplan.robot.batch import BatchKinematics
from tendonplan.scene.collision import CarrierPose, CollisionWorld
from tendonplan.scene.scene import Scene, load_scene
from tendonplan.scene.tunnel import build_scene

BASE = CarrierPose(5.0, 0.0, 0.0)
BUILD_POSES = (BASE, CarrierPose(5.0, 0.5, 0.0, 0.6), CarrierPose(4.8, 0.25, 0.7, 1.0, 0.2))


def best_us(run: Callable[[], object], n: int, repeat: int) -> float:
    """Best wall time of `run` over `repeat` runs, per state (µs)."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        run()
        times.append(time.perf_counter() - t0)
    return min(times) / n * 1e6


def segment_states(robot: Robot, world: CollisionWorld, count: int, rng: np.random.Generator) -> np.ndarray:
    """The 1 cm states of `count` segments between random coal-free states."""
    Q = robot.random_q(4 * count, rng)
    free = Q[~world.collides_many(Q)]
    checker = ValidityChecker(robot, [], resolution_m=0.01)
    return np.vstack([checker.segment_states(free[2 * k], free[2 * k + 1]) for k in range(count)])


Row = tuple[str, int, float, float, str]


def rows_for(label: str, robot: Robot, term: FastCollisionTerm, Q: np.ndarray, repeat: int) -> list[Row]:
    """(label, states, µs per state, ratio to coal, note) for coal, FK, screen and term on Q."""
    kinematics, world = BatchKinematics(robot), term.world
    coal = best_us(lambda: world.collides_many(Q), len(Q), repeat)
    fk = best_us(lambda: kinematics.placements(Q), len(Q), repeat)
    screen = best_us(lambda: term.screen(StateBatch(Q, kinematics)), len(Q), repeat)
    placed = StateBatch(Q, kinematics, kinematics.placements(Q))
    lookup = best_us(lambda: term.screen(placed), len(Q), repeat)
    term.stats = ScreenStats()
    valid = term.valid_many(StateBatch(Q, kinematics))
    assert np.array_equal(valid, ~world.collides_many(Q)), "the term must give coal's verdict"
    stats = term.stats
    decided = (f"screen decides {stats.screen_fraction:.1%}; coal on {stats.coal_states / stats.states:.1%} "
               f"of states, {stats.coal_pairs / max(stats.coal_states, 1):.1f} of "
               f"{len(world.pairs)} pairs each")
    term_us = best_us(lambda: term.valid_many(StateBatch(Q, kinematics)), len(Q), repeat)
    kernel = StateKernel(robot, [term])
    compiled = best_us(lambda: term.valid_many(StateBatch(Q, kinematics, kernel=kernel)), len(Q), repeat)
    assert np.array_equal(term.valid_many(StateBatch(Q, kinematics, kernel=kernel)), valid)
    return [(f"{label}: coal collides_many", len(Q), coal, 1.0, f"{1 - valid.mean():.1%} collide"),
            (f"{label}: batch FK (shared)", len(Q), fk, coal / fk, "BatchKinematics.placements"),
            (f"{label}: screen (FK incl.)", len(Q), screen, coal / screen, "no coal"),
            (f"{label}: screen (FK excl.)", len(Q), lookup, coal / lookup, "spheres, fields, capsules"),
            (f"{label}: FastCollisionTerm", len(Q), term_us, coal / term_us, decided),
            (f"{label}: FastCollisionTerm, compiled (kernel + screen.c)", len(Q), compiled, coal / compiled,
             "the same verdicts" + ("" if kernel.function.compiled else " (no C compiler: CasADi VM)"))]


def build_times(robot: Robot, scene: Scene) -> str:
    """Field build time (s) at each of BUILD_POSES, a fresh term each (no cache)."""
    out = []
    for pose in BUILD_POSES:
        _, world = CollisionWorld.on_carrier(robot, scene, pose)
        term = FastCollisionTerm(world)  # builds the pose's fields already: time a fresh build
        t0 = time.perf_counter()
        screen = PoseScreen.of_pose(world, term.spheres, term.grid)
        out.append(f"{time.perf_counter() - t0:.2f}")
    grid = screen.grid
    return (f"{', '.join(out)} s  ({grid.shape[0]}^3 = {grid.size / 1e6:.2f} M nodes of "
            f"{grid.spacing * 100:g} cm, {len(term.spheres.radius)} spheres, cap {screen.cap:.3f} m)")


def panda() -> Robot | None:
    share = Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix" / "share"
    urdf = share / "example-robot-data/robots/panda_description/urdf/panda.urdf"
    if not urdf.is_file():
        return None
    return Robot.from_urdf(urdf, package_dirs=[share], tip_frame="panda_hand_tcp",
                           locked_joints={"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=20000)
    ap.add_argument("--segments", type=int, default=60)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    scene = load_scene(build_scene("rect").write(Path(tempfile.mkdtemp(prefix="tendonplan-fast-"))))
    scene = replace(scene, corridor=replace(scene.corridor, half_width_m=1.2))  # the rack pose
    rng = np.random.default_rng(0)
    robot, world = CollisionWorld.on_carrier(paper_arm_robot(), scene, BASE)
    term = FastCollisionTerm(world)
    rows = rows_for("paper arm, random", robot, term, robot.random_q(args.states, rng), args.repeat)
    rows += rows_for("paper arm, 1 cm segments", robot, term,
                     segment_states(robot, world, args.segments, rng), args.repeat)
    builds = [("paper arm", build_times(paper_arm_robot(), scene))]
    arm = panda()
    if arm is not None:
        robot_p, world_p = CollisionWorld.on_carrier(arm, scene, BASE)
        rows += rows_for("Panda, random", robot_p, FastCollisionTerm(world_p),
                         arm.random_q(min(args.states, 5000), rng), args.repeat)
        builds.append(("Panda", build_times(arm, scene)))

    print(f"rect tunnel, carrier pose {BASE}; best of {args.repeat} runs")
    print(f"{'':44s} {'states':>7s} {'us/state':>9s} {'x coal':>7s}  note")
    for label, n, us, ratio, note in rows:
        print(f"{label:44s} {n:7d} {us:9.2f} {ratio:7.1f}  {note}")
    print("\nfield build per carrier pose (centre, beside a rack, yawed and tilted):")
    for label, text in builds:
        print(f"  {label:10s} {text}")


if __name__ == "__main__":
    main()
