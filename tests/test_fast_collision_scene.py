"""The collision screen over the whole scene (plan/fast_collision_scene.py), each layer on its own:
the fields never free a state coal calls colliding, the proofs never call colliding a state coal
calls free, and the term's verdict is coal's (paper arm in `rect` at poses near the racks, one
tilted; a scan as an OcTree); and the shapes' proof points lie in their shapes."""

from __future__ import annotations

import math
from dataclasses import replace

import coal
import numpy as np
import pytest
import trimesh
from test_fast_collision import boundary_states

from tendonplan.plan.fast_collision_scene import SceneCollisionTerm
from tendonplan.plan.validity import StateBatch
from tendonplan.robot import Robot, paper_arm_robot
from tendonplan.robot.batch import BatchKinematics
from tendonplan.robot.shapes import points_in
from tendonplan.scene.collision import CarrierPose, CollisionWorld
from tendonplan.scene.scene import Scene

# Beside the racks and cables (the corridor widened to allow them), yawed, tilted, upside down.
POSES = (CarrierPose(5.0, 0.0, 0.0), CarrierPose(5.0, 0.5, 0.0, 0.6), CarrierPose(4.8, 0.25, 0.7, 1.0, 0.2),
         CarrierPose(2.0, -0.3, 2.0, 0.9, math.pi / 2), CarrierPose(8.0, 0.3, 0.0, 0.8, math.pi))


@pytest.fixture(scope="module")
def scene_term(wide_rect: Scene) -> tuple[Robot, SceneCollisionTerm]:
    robot, world = CollisionWorld.on_carrier(paper_arm_robot(), wide_rect, POSES[0])
    return robot, SceneCollisionTerm(world)


def layers_against_coal(robot: Robot, term: SceneCollisionTerm, Q: np.ndarray) -> tuple[float, float, float]:
    """Assert each layer against coal at the world's pose: the fields' free states are free, the
    proved states collide, the verdict is coal's; return the shares of states coal calls
    colliding, the proofs prove, and the fields free."""
    kinematics = BatchKinematics(robot)
    coal_hits = term.world.collides_many(Q)
    _, free = term.screen(StateBatch(Q, kinematics))
    assert not np.any(free & coal_hits), f"{int(np.sum(free & coal_hits))} colliding states called free"
    proved = term._proved(StateBatch(Q, kinematics), term.pose_screen())
    assert not np.any(proved & ~coal_hits), f"{int(np.sum(proved & ~coal_hits))} free states proved colliding"
    np.testing.assert_array_equal(term.valid_many(StateBatch(Q, kinematics)), ~coal_hits)
    return float(coal_hits.mean()), float(proved.mean()), float(free.mean())


def test_every_layer_agrees_with_coal_near_the_racks(scene_term: tuple[Robot, SceneCollisionTerm]) -> None:
    robot, term = scene_term
    rng = np.random.default_rng(1)
    hits = proved = 0.0
    for pose in POSES:
        term.world.set_base(pose)
        Q = robot.random_q(1_500, rng)
        Q = np.vstack([Q, boundary_states(term.world, Q[:300], steps=10)])
        h, p, f = layers_against_coal(robot, term, Q)
        print(f"\n{len(Q)} states at {pose}: coal collides {h:.1%}, proved {p:.1%}, fields free {f:.1%}")
        hits, proved = hits + h, proved + p
    assert proved >= 0.8 * hits  # the proofs are worth having: most collisions skip coal


def test_the_scene_fields_are_the_same_at_every_pose(scene_term: tuple[Robot, SceneCollisionTerm]) -> None:
    """One grid over the whole scene (not a cube about the base); a pose's screen shares its
    arrays and holds only the pose and its margins."""
    _, term = scene_term
    term.world.set_base(POSES[0])
    first = term.pose_screen()
    term.world.set_base(POSES[2])
    second = term.pose_screen()
    assert first is not second and first.slack is second.slack
    lo, hi = term.world.scene.mesh.bounds
    assert np.all(term.grid.origin <= lo + 1e-9)
    assert np.all(term.grid.origin + (np.array(term.grid.shape) - 1) * term.grid.spacing >= hi - 1e-9)


def test_first_free_gives_the_first_free_rows_by_coal(scene_term: tuple[Robot, SceneCollisionTerm]) -> None:
    """Per group, the first `keep` rows coal calls free, in order; rows after them undecided."""
    robot, term = scene_term
    term.world.set_base(POSES[1])
    Q = robot.random_q(400, np.random.default_rng(2))
    free = ~term.world.collides_many(Q)
    groups = [slice(0, 37), slice(37, 37), slice(37, 250), slice(250, 400)]
    before = term.stats.states
    found = term.first_free(StateBatch(Q, BatchKinematics(robot)), groups, 3)
    for g, rows in zip(groups, found, strict=True):
        np.testing.assert_array_equal(rows, (g.start + np.flatnonzero(free[g]))[:3])
    assert term.stats.states - before < len(Q)  # stopped at the third free row of each group


def test_a_scan_proves_no_structure_pair_and_stays_exact(wide_rect: Scene) -> None:
    """The structure as coal's OcTree: its field bounds from below only, so it proves nothing;
    the cables (meshes) still do, and the verdict is coal's."""
    points = trimesh.sample.sample_surface(wide_rect.mesh, 200_000, seed=9)[0]
    points = points[np.abs(points[:, 0] - 5.0) < 1.8]
    voxels = (np.unique(np.floor(points / 0.02), axis=0) + 0.5) * 0.02
    scan = replace(wide_rect, kind="cloud", mesh=None, voxels=voxels, voxel_m=0.02)
    robot, world = CollisionWorld.on_carrier(paper_arm_robot(), scan, POSES[1])
    term = SceneCollisionTerm(world)
    assert term.exact[0] is None and term.exact[1] is not None
    hits, proved, _ = layers_against_coal(robot, term, robot.random_q(1_500, np.random.default_rng(3)))
    assert 0.0 < proved < hits


@pytest.mark.parametrize("shape", [coal.Cylinder(0.06, 0.01), coal.Cylinder(0.02, 0.65),
                                   coal.Capsule(0.03, 0.2), coal.Sphere(0.05), coal.Box(0.2, 0.1, 0.04)])
def test_proof_points_lie_in_their_shape_and_cover_its_surface(shape: coal.CollisionGeometry) -> None:
    """Every point is in the shape (coal: a tiny ball there touches it); every point of the
    surface (trimesh samples of the same primitive) is within 1.5 spacings of one of them."""
    spacing = 0.02
    P = points_in(shape, spacing)
    probe, at = coal.Sphere(1e-9), coal.Transform3s()
    for p in P:
        at.setTranslation(p)
        assert coal.distance(probe, at, shape, coal.Transform3s(), coal.DistanceRequest(),
                             coal.DistanceResult()) <= 1e-7, p
    if isinstance(shape, coal.Cylinder):
        mesh = trimesh.creation.cylinder(shape.radius, 2 * shape.halfLength, sections=64)
    elif isinstance(shape, coal.Capsule):
        mesh = trimesh.creation.capsule(2 * shape.halfLength, shape.radius, count=[32, 32])
    elif isinstance(shape, coal.Sphere):
        mesh = trimesh.creation.icosphere(4, shape.radius)
    else:
        mesh = trimesh.creation.box(2 * np.asarray(shape.halfSide))
    surface = trimesh.sample.sample_surface(mesh, 4000, seed=4)[0]
    gap = np.min(np.linalg.norm(surface[:, None] - P[None], axis=2), axis=1)
    assert gap.max() <= 1.5 * spacing


def test_proof_points_of_a_mesh_are_its_vertices() -> None:
    box = trimesh.creation.box((0.1, 0.2, 0.3))
    bvh = coal.BVHModelOBBRSS()
    bvh.beginModel(len(box.faces), len(box.vertices))
    bvh.addVertices(np.asarray(box.vertices, float))
    bvh.addTriangles(np.asarray(box.faces, np.int32))
    bvh.endModel()
    np.testing.assert_allclose(points_in(bvh, 0.02), box.vertices)
    assert points_in(coal.makeOctree(np.zeros((1, 3)), 0.1), 0.02).shape == (0, 3)  # none: coal decides
