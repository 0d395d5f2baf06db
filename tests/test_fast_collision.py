"""The fast collision screen: it never calls free a state coal calls colliding, and the term's
verdict is coal's on every state (paper arm, Panda, a sphere at known gaps from a box)."""

from __future__ import annotations

import ctypes
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import trimesh

from tendonplan.plan.collision_spheres import cover_cylinder
from tendonplan.plan.distance_fields import Grid, cable_capsules, cables_field, mesh_field
from tendonplan.plan.fast_collision import FastCollisionTerm
from tendonplan.plan.fast_collision_compiled import screen_library
from tendonplan.plan.validity import StateBatch, StateKernel
from tendonplan.robot import Robot, paper_arm_robot
from tendonplan.robot.batch import BatchKinematics
from tendonplan.robot.selfcollision import segment_distances
from tendonplan.robot.shapes import BoundingCylinder
from tendonplan.scene.cables import Cable, cables_mesh
from tendonplan.scene.collision import CarrierPose, CollisionWorld
from tendonplan.scene.scene import Corridor, Scene

CENTRE = CarrierPose(5.0, 0.0, 0.0)
# Bases beside the racks and cables (the corridor is widened to allow them), one yawed and tilted.
NEAR_RACKS = (CarrierPose(5.0, 0.5, 0.0, 0.6), CarrierPose(5.0, -0.5, 0.0, 0.8),
              CarrierPose(4.8, 0.25, 0.7, 1.0, 0.2))
BASE_IN_RACK = CarrierPose(5.0, 0.7, 0.0, 0.4)  # the shoulder's fixed platform is within the clearance


@pytest.fixture(scope="module")
def rect(wide_rect: Scene) -> Scene:
    return wide_rect


@pytest.fixture(scope="module")
def paper_term(rect: Scene) -> tuple[Robot, FastCollisionTerm]:
    robot, world = CollisionWorld.on_carrier(paper_arm_robot(), rect, CENTRE)
    return robot, FastCollisionTerm(world)


_KERNELS: dict[int, StateKernel] = {}


def compiled_kernel(robot: Robot, term: FastCollisionTerm) -> StateKernel:
    """The term's outputs compiled (one build per term: its grid and spheres are fixed)."""
    if id(term) not in _KERNELS:
        _KERNELS[id(term)] = StateKernel(robot, [term])
        assert _KERNELS[id(term)].function.compiled, "no C compiler: the kernel path is untested"
    return _KERNELS[id(term)]


def check_against_coal(robot: Robot, term: FastCollisionTerm, Q: np.ndarray) -> tuple[float, float]:
    """Assert the screen frees no state coal calls colliding and the term's verdict is coal's,
    on the numpy path and on the compiled one (screen.c), each on its own; return the fractions
    of states the compiled screen proves free, and that coal calls free."""
    kinematics = BatchKinematics(robot)
    coal = term.world.collides_many(Q)
    kernel = compiled_kernel(robot, term)
    frees = []
    for batch in (lambda: StateBatch(Q, kinematics), lambda: StateBatch(Q, kinematics, kernel=kernel)):
        _, free = term.screen(batch())
        assert not np.any(free & coal), f"{int(np.sum(free & coal))} colliding states called free"
        np.testing.assert_array_equal(term.valid_many(batch()), ~coal)
        frees.append(free)
    # screen.c proves all numpy does (its double-precision centres differ from float32 ones only
    # at rounding level) and more: a sphere the nearest node does not clear tries its cell's corners.
    assert np.mean(frees[0] & ~frees[1]) < 1e-3
    assert frees[1].sum() >= frees[0].sum()
    return float(frees[1].mean()), float(1.0 - coal.mean())


def boundary_states(world: CollisionWorld, Q: np.ndarray, steps: int = 12) -> np.ndarray:
    """States on both sides of coal's collision boundary: bisect between free and colliding
    states of Q until they are 2^-steps of the segment apart."""
    hit = world.collides_many(Q)
    n = min(int(hit.sum()), int((~hit).sum()))
    lo, hi = Q[~hit][:n], Q[hit][:n]  # lo free, hi colliding
    for _ in range(steps):
        mid = (lo + hi) / 2.0
        m = world.collides_many(mid)
        hi = np.where(m[:, None], mid, hi)
        lo = np.where(m[:, None], lo, mid)
    return np.vstack([lo, hi])


# --- (a) the paper arm in the rect tunnel ---------------------------------------------------


def test_random_states_never_freed_when_colliding(paper_term: tuple[Robot, FastCollisionTerm]) -> None:
    robot, term = paper_term
    term.world.set_base(CENTRE)
    Q = robot.random_q(20_000, np.random.default_rng(1))
    free, coal_free = check_against_coal(robot, term, Q)
    print(f"\npaper arm, 20000 random states at {CENTRE}: screen frees {free:.1%}, coal {coal_free:.1%}")
    assert free >= 0.7 * coal_free  # the screen is worth having: most free states skip coal


def test_states_near_racks_and_on_the_boundary(paper_term: tuple[Robot, FastCollisionTerm]) -> None:
    robot, term = paper_term
    rng = np.random.default_rng(2)
    total = 0
    for pose in NEAR_RACKS:
        term.world.set_base(pose)
        Q = robot.random_q(2_000, rng)
        Q = np.vstack([Q, boundary_states(term.world, Q[:500], steps=10)])
        free, coal_free = check_against_coal(robot, term, Q)
        total += len(Q)
        print(f"\n{len(Q)} states at {pose}: screen frees {free:.1%}, coal {coal_free:.1%}")
    assert total >= 5_000


def test_a_pose_whose_base_collides_is_decided_without_coal(
        paper_term: tuple[Robot, FastCollisionTerm]) -> None:
    robot, term = paper_term
    term.world.set_base(BASE_IN_RACK)
    Q = robot.random_q(300, np.random.default_rng(3))
    assert term.pose_screen().base_collides
    sent = term.stats.coal_states
    check_against_coal(robot, term, Q)
    assert term.stats.coal_states == sent


def test_fields_follow_the_carrier_pose(paper_term: tuple[Robot, FastCollisionTerm]) -> None:
    robot, term = paper_term
    term.world.set_base(CENTRE)
    at_centre = term.pose_screen()
    term.world.set_base(NEAR_RACKS[0])
    assert term.pose_screen() is not at_centre
    check_against_coal(robot, term, robot.random_q(500, np.random.default_rng(4)))
    term.world.set_base(CENTRE)
    assert term.pose_screen() is at_centre  # cached per pose


# --- (b) hand-built distances ---------------------------------------------------------------


def test_mesh_field_is_exact_at_nodes_and_a_lower_bound_between() -> None:
    grid, cap = Grid.cube(0.8, 0.02), 0.2
    centre, half = np.array([0.3, 0.1, -0.2]), np.array([0.2, 0.15, 0.1])
    box = trimesh.creation.box(2 * half)
    box.apply_translation(centre)
    field = mesh_field(grid, np.asarray(box.vertices), np.asarray(box.faces), cap)

    def exact(x: np.ndarray) -> np.ndarray:  # distance to the box's surface
        q = np.abs(x - centre) - half
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
        return np.where(q.max(axis=-1) > 0.0, outside, -q.max(axis=-1))

    nodes = grid.nodes(np.stack(np.unravel_index(np.arange(grid.size), grid.shape), axis=1))
    np.testing.assert_allclose(field, np.minimum(exact(nodes), cap), atol=1e-12)
    x = np.random.default_rng(5).uniform(-0.8, 0.8, (3, 50_000))
    flat, gap2 = grid.nearest(x)
    bound = field[flat] - np.sqrt(gap2)
    assert np.all(bound <= exact(x.T) + 1e-12)
    near = exact(x.T) < cap - grid.spacing
    assert np.all(exact(x.T)[near] - bound[near] <= math.sqrt(3.0) * grid.spacing)


def test_a_sphere_at_known_gaps_from_a_box(slider: Robot) -> None:
    """A ball of radius 5 cm slides along the base x axis towards a wall whose face is at
    x = 0.5 m: its gap is 0.45 − q, coal calls it colliding below the 5 cm clearance."""
    wall = trimesh.creation.box((0.4, 2.0, 2.0))
    wall.apply_translation((0.7, 0.0, 0.5))  # face at scene x = 0.5, the base at z = 0.5
    far = Cable("far", ((100.0, 5.0, 0.0), (101.0, 5.0, 0.0)), 0.06)
    scene = Scene("wall", Path("none"), "mesh", (far,), Corridor(((-1.0, 0.0), (1.0, 0.0))), mesh=wall)
    robot, world = CollisionWorld.on_carrier(slider, scene,
                                             CarrierPose(0.0, 0.0, 0.0, 0.5))
    term = FastCollisionTerm(world)
    q = np.linspace(0.2, 0.5, 3001)[:, None]
    gap = 0.45 - q[:, 0]
    _, free = term.screen(StateBatch(q, BatchKinematics(robot)))
    margin = world.params.clearance_m
    assert np.all(gap[free] > margin)  # never free within the clearance
    assert np.all(free[gap > margin + math.sqrt(3.0) * term.spacing_m])  # and tight to √3 spacings
    np.testing.assert_array_equal(term.valid_many(StateBatch(q, BatchKinematics(robot))),
                                  ~world.collides_many(q))
    # screen.c: the same guarantee, and the cell's corners make it tighter: within a spacing of the
    # clearance it frees far more, and everything beyond 0.8 spacing (the best corner's loss
    # against a plane is at most about s/√2 here, the nearest node's up to √3 s).
    kernel = compiled_kernel(robot, term)
    _, compiled_free = term.screen(StateBatch(q, BatchKinematics(robot), kernel=kernel))
    assert np.all(gap[compiled_free] > margin)
    assert np.all(compiled_free[free]) and compiled_free.sum() > free.sum()
    near = (gap > margin) & (gap < margin + term.spacing_m)
    print(f"\nwithin a spacing of the clearance: numpy frees {free[near].mean():.0%}, "
          f"screen.c {compiled_free[near].mean():.0%}")
    assert compiled_free[near].mean() > 2.0 * free[near].mean()
    assert np.all(compiled_free[gap > margin + 0.8 * term.spacing_m])
    np.testing.assert_array_equal(term.valid_many(StateBatch(q, BatchKinematics(robot), kernel=kernel)),
                                  ~world.collides_many(q))


def test_cable_field_stays_below_the_distance_to_the_cable_mesh(rect: Scene) -> None:
    """Cable L2-C bends and carries a joint sleeve: its capsules hold its tube mesh."""
    cable = next(c for c in rect.cables if c.joint)
    mesh = cables_mesh([cable])[0]
    a, b, radius = cable_capsules([cable])
    points = np.vstack([mesh.vertices, trimesh.sample.sample_surface(mesh, 5000, seed=6)[0]])
    inside = np.zeros(len(points), bool)
    for s0, s1, r in zip(a, b, radius, strict=True):
        t = np.clip((points - s0) @ (s1 - s0) / ((s1 - s0) @ (s1 - s0)), 0.0, 1.0)
        inside |= np.linalg.norm(points - (s0 + t[:, None] * (s1 - s0)), axis=1) <= r + 1e-12
    assert inside.all()
    centre = np.asarray(mesh.vertices).mean(axis=0)
    base_T_scene = CarrierPose(*centre[:2], 0.3, centre[2]).se3().inverse()
    grid, cap = Grid.cube(0.6, 0.02), 0.15
    moved = np.asarray(mesh.vertices) @ base_T_scene.rotation.T + base_T_scene.translation
    exact = mesh_field(grid, moved, np.asarray(mesh.faces), cap)
    assert np.all(cables_field(grid, [cable], base_T_scene, cap) <= exact + 1e-12)


@pytest.mark.parametrize("cyl", [
    BoundingCylinder(np.zeros(3), np.array([0.0, 0.0, 1.0]), 0.02, 0.325, 0.0),  # a rod
    BoundingCylinder(np.array([0.1, 0, 0]), np.array([0.0, 1.0, 0.0]), 0.06, 0.005, 0.0),  # a disc
    BoundingCylinder(np.zeros(3), np.array([0.6, 0.0, 0.8]), 0.12, 0.1, 0.0),  # fat, oblique
    BoundingCylinder(np.zeros(3), np.array([1.0, 0.0, 0.0]), 0.0, 0.2, 0.03),  # a capsule
    BoundingCylinder(np.zeros(3), np.array([0.0, 0.0, 1.0]), 0.0, 0.0, 0.04),  # a sphere
])
def test_spheres_cover_the_bounding_cylinder(cyl: BoundingCylinder) -> None:
    rng = np.random.default_rng(7)
    n = 20_000
    e1 = np.cross(cyl.axis, [0.3, 0.5, 0.7])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(cyl.axis, e1)
    rho, phi = cyl.radius * np.sqrt(rng.random(n)), rng.uniform(0, 2 * np.pi, n)
    ball = rng.normal(size=(n, 3))
    ball *= (cyl.sweep * rng.random(n) ** (1 / 3) / np.linalg.norm(ball, axis=1))[:, None]
    points = (cyl.centre + rng.uniform(-1, 1, n)[:, None] * cyl.half_length * cyl.axis
              + (rho * np.cos(phi))[:, None] * e1 + (rho * np.sin(phi))[:, None] * e2 + ball)
    centres, radius = cover_cylinder(cyl, 0.03)
    nearest = np.min(np.linalg.norm(points[:, None] - centres[None], axis=2), axis=1)
    assert np.all(nearest <= radius + 1e-12)


def test_a_scan_scene_as_an_octree(rect: Scene) -> None:
    """The structure as coal's OcTree of 2 cm voxels (surface samples of the rect tunnel); a
    3 cm grid, to check another spacing too."""
    points = trimesh.sample.sample_surface(rect.mesh, 200_000, seed=9)[0]
    points = points[np.abs(points[:, 0] - 5.0) < 1.8]
    voxels = (np.unique(np.floor(points / 0.02), axis=0) + 0.5) * 0.02
    scan = replace(rect, kind="cloud", mesh=None, voxels=voxels, voxel_m=0.02)
    robot, world = CollisionWorld.on_carrier(paper_arm_robot(), scan, CENTRE)
    term = FastCollisionTerm(world, spacing_m=0.03)
    free, coal_free = check_against_coal(robot, term, robot.random_q(2_000, np.random.default_rng(10)))
    print(f"\nscan (OcTree), 2000 random states: screen frees {free:.1%}, coal {coal_free:.1%}")
    assert free >= 0.7 * coal_free


# --- (c) screen.c against its numpy twin ----------------------------------------------------


def test_compiled_segment_distance_is_numpys() -> None:
    """screen.c's segment distance (the self pairs' exact test) against segment_distances,
    on general, point-against-segment, parallel and point-against-point pairs."""
    fn = screen_library().tp_segment_distances
    fn.argtypes, fn.restype = [ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p], None
    ends = np.random.default_rng(11).normal(size=(5000, 4, 3))
    ends[:1000, 1] = ends[:1000, 0]  # a point against a segment
    ends[1000:2000, 3] = ends[1000:2000, 2] + 2.0 * (ends[1000:2000, 1] - ends[1000:2000, 0])  # parallel
    ends[2000:2500, 1], ends[2000:2500, 3] = ends[2000:2500, 0], ends[2000:2500, 2]  # two points
    ends = np.ascontiguousarray(ends)
    got = np.empty(len(ends))
    fn(len(ends), ends.ctypes.data, got.ctypes.data)
    np.testing.assert_allclose(got, segment_distances(ends[:, 0], ends[:, 1], ends[:, 2], ends[:, 3]),
                               rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("robot_name", ["paper", "panda"])
def test_compiled_self_pairs_are_numpys(robot_name: str, rect: Scene, request: pytest.FixtureRequest) -> None:
    """The self pairs screen.c leaves open are the ones numpy's SelfScreen cannot clear (its
    float32 points differ at rounding level, far inside SLACK_M), on random states."""
    robot = paper_arm_robot() if robot_name == "paper" else request.getfixturevalue("panda")
    robot, world = CollisionWorld.on_carrier(robot, rect, CENTRE)
    term = FastCollisionTerm(world)
    Q = robot.random_q(5_000, np.random.default_rng(12))
    kinematics = BatchKinematics(robot)
    _, own = term.proofs(StateBatch(Q, kinematics))
    _, open_ = term.open_pairs(StateBatch(Q, kinematics, kernel=compiled_kernel(robot, term)),
                               term.pose_screen())
    compiled_open = open_[:, term.self_screen.pair_ids].T
    assert np.mean(compiled_open != ~own) < 1e-4
    if robot_name == "panda":  # the paper arm's random states never bring its capsules that close
        assert 0.01 < compiled_open.mean() < 0.99


def test_a_nan_state_opens_every_pair_in_c(paper_term: tuple[Robot, FastCollisionTerm]) -> None:
    """NaN clears nothing: every world pair a proof could cover is left to coal."""
    robot, term = paper_term
    term.world.set_base(CENTRE)
    Q = np.vstack([robot.random_q(1, np.random.default_rng(13)), np.full((1, robot.nq), np.nan)])
    free, open_ = term.open_pairs(StateBatch(Q, BatchKinematics(robot), kernel=compiled_kernel(robot, term)),
                                  term.pose_screen())
    provable = np.zeros(len(term.world.pairs), bool)
    provable[term.layout.group_pair[term.layout.group_pair >= 0]] = True
    provable[term.self_screen.pair_ids] = True
    assert not free[1] and np.array_equal(open_[1], provable)


# --- (d) the Panda --------------------------------------------------------------------------


def test_panda_against_the_same_scene(panda: Robot, rect: Scene) -> None:
    """No cables on the arm, meshes bounded by fat cylinders: the capsule screen seldom clears
    its self pairs, so coal checks those, and only the pairs left open, on most states."""
    robot, world = CollisionWorld.on_carrier(panda, rect, CENTRE)
    term = FastCollisionTerm(world)
    rng = np.random.default_rng(8)
    for pose, n in ((CENTRE, 2_000), (CarrierPose(5.0, -0.25, 0.0, 0.7), 1_000)):
        world.set_base(pose)
        Q = robot.random_q(n, rng)
        scene_clear, _ = term.screen(StateBatch(Q, BatchKinematics(robot)))
        free, coal_free = check_against_coal(robot, term, Q)
        print(f"\nPanda, {n} states at {pose}: scene pairs cleared {scene_clear.mean():.1%}, "
              f"all pairs {free:.1%}, coal free {coal_free:.1%}")
    assert term.stats.coal_states > 0.3 * term.stats.states
    # coal is asked about the open pairs alone: far fewer than every pair of those states
    assert term.stats.coal_pairs < 0.5 * term.stats.coal_states * len(world.pairs)


def test_a_segment_check_stops_coal_at_the_first_collision(
        paper_term: tuple[Robot, FastCollisionTerm]) -> None:
    """With StateBatch.first_only the verdicts up to the first colliding state are coal's, that
    state is invalid, later ones are reported invalid unchecked, and coal saw none of them."""
    robot, term = paper_term
    term.world.set_base(NEAR_RACKS[0])
    R = robot.random_q(400, np.random.default_rng(21))
    hit = term.world.collides_many(R)
    Q = np.vstack([R[~hit][:30], R[hit][:1], R[:100]])  # free states, a collision, then a mix
    coal = term.world.collides_many(Q)
    first = int(np.argmax(coal))
    assert first == 30 and (~coal[31:]).any()
    kernel = compiled_kernel(robot, term)
    sent = term.stats.coal_states
    got = term.valid_many(StateBatch(Q, BatchKinematics(robot), kernel=kernel, first_only=True))
    np.testing.assert_array_equal(got[:first], ~coal[:first])
    assert not got[first:].any()
    assert term.stats.coal_states - sent <= first + 1
