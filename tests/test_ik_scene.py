"""IK in the built-in `rect` tunnel: clearance rows, the exact coal verdict, blocked targets, CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import trimesh

from tendonplan.cli import main
from tendonplan.plan.ik import UNDIAGNOSED, IKParams, IKResult, IKSolver
from tendonplan.plan.ik_clearance import robot_sections
from tendonplan.plan.ik_diagnose import diagnose_failure
from tendonplan.plan.ik_verdict import _target_of
from tendonplan.plan.targets import ring
from tendonplan.robot import Robot, paper_arm_robot
from tendonplan.scene import CarrierPose, CollisionWorld, Scene, build_scene, load_scene

BASE = CarrierPose(5.0, 0.0, 0.0)
# Interpreted: the scene NLP compiles in about 15 s once per machine and solves no slower here.
PARAMS = IKParams(compile=False)


@pytest.fixture(scope="module")
def scene_toml(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_scene("rect").write(tmp_path_factory.mktemp("rect"))


@pytest.fixture(scope="module")
def arm() -> Robot:
    return paper_arm_robot().with_mount(BASE.se3())


def _world(arm: Robot, scene: Scene) -> CollisionWorld:
    world = CollisionWorld.for_robot(arm, scene)
    world.set_base(BASE)
    return world


@pytest.fixture(scope="module")
def world(arm: Robot, scene_toml: Path) -> CollisionWorld:
    return _world(arm, load_scene(scene_toml))


@pytest.fixture(scope="module")
def ik(arm: Robot, world: CollisionWorld) -> IKSolver:
    return IKSolver(arm, PARAMS, collision=world)


def _viewpoint(world: CollisionWorld, cable: str, x: float, sector: int) -> tuple[np.ndarray, np.ndarray]:
    """Tip 3 cm off the jacket of a cable running along +x from the tunnel start, in sector
    `sector` of 16 about its axis (0 faces -y, 4 faces down), probe along the inward normal."""
    c = next(c for c in world.scene.cables if c.id == cable)
    vp = ring(c, x - c.xyz[0, 0], sectors=16)[sector]
    return vp.position, vp.approach


def test_sections_cover_the_moving_links(arm: Robot) -> None:
    sections = robot_sections(arm, 0.2)
    geoms = arm.collision_model.geometryObjects
    assert {geoms[s.geometry].name for s in sections} == {g.name for g in geoms if g.parentJoint}
    upper = [s for s in sections if geoms[s.geometry].name == "upper_arm_0"]
    assert len(upper) == 4 and sum(2 * s.half_length for s in upper) == pytest.approx(0.65)
    probe = next(s for s in sections if geoms[s.geometry].name == "probe_tip_0")
    assert (probe.radius, probe.half_length, probe.sweep) == (0.008, 0.025, 0.0)  # exact, flat end


def test_viewpoint_is_solved_collision_free(ik: IKSolver, world: CollisionWorld) -> None:
    target, approach = _viewpoint(world, "L3-C", 4.7, 2)  # the underside facing the arm
    res = ik.solve(target, approach)
    assert res.status == "solved", res.reason
    assert res.position_error <= 1e-3 and res.angle_error_deg <= 2.0
    hit = world.check(res.q)
    assert not hit.collision
    probe = hit.clearances["probe_tip"]
    # the probe alone sits at the standoff (less the tube's facets), every link keeps its gap
    assert probe.nearest == "cable L3-C" and 0.0265 < probe.distance_m < 0.0301
    assert all(c.distance_m >= c.required_m for c in hit.clearances.values())


def test_clearance_rows_move_the_arm_off_an_obstacle(arm: Robot, scene_toml: Path) -> None:
    """A small box next to the upper arm of the answer found without a scene: that answer now
    collides, the clearance rows find another pose of the same viewpoint that does not."""
    scene = load_scene(scene_toml)
    target, approach = _viewpoint(_world(arm, scene), "L3-C", 4.7, 2)
    plain = IKSolver(arm, PARAMS).solve(target, approach)
    assert plain.solved
    data = arm.model.createData()
    pin.forwardKinematics(arm.model, data, arm.E @ plain.q)
    elbow_end = arm.mount.act(data.oMi[3].act(np.array([0.0, 0.0, 0.735])))
    box = trimesh.creation.box((0.01, 0.01, 0.01))
    box.apply_translation(elbow_end + np.array([0.045, 0.0, 0.0]))
    assert scene.mesh is not None
    scene.mesh = trimesh.util.concatenate([scene.mesh, box])
    world = _world(arm, scene)
    assert world.collides(plain.q)
    res = IKSolver(arm, PARAMS, collision=world).solve(target, approach)
    assert res.status == "solved", res.reason
    assert not world.check(res.q).collision
    assert np.abs(res.q - plain.q).max() > 0.05


def test_targets_inside_the_rack(ik: IKSolver) -> None:
    # inside the middle-tier bracket at station x = 5.5: reachable, but the probe is in the steel
    res = ik.solve([5.5, 0.47, 0.825], [0.21, 0.74, -0.64])
    assert res.status == "collision", res.reason
    assert "probe_tip / structure" in res.reason and "min clearance" in res.reason
    assert res.position_error <= 1e-3  # the pose found reaches the target: only the scene fails
    # inside the rack post at the wall: beyond reach as well
    post = ik.solve([5.5, 1.22, 0.8], [0.0, 1.0, 0.0])
    assert post.status in ("collision", "unreachable") and post.reason


def test_a_failure_at_a_valid_pose_that_collides_is_diagnosed_without_a_solve(
        ik: IKSolver, world: CollisionWorld) -> None:
    """`IKSolver.diagnose` of a failure whose best pose is valid but collides (what
    `solve(diagnose=False)` keeps) is the "collision" verdict at that pose with its pairs named:
    no IPOPT start runs (the prior's counts and q are the result's)."""
    q = next(q for q in ik.library.q if world.collides(q))
    state = ik.robot.state(q)
    target, approach = state.tip_position, state.probe_axis
    prior = IKResult("collision", f"{UNDIAGNOSED}: at the best pose found: collides", q=q, starts=3,
                     iterations=40, solve_ms=5.0)
    res = ik.diagnose(prior, target, approach)
    assert res.status == "collision" and res.reason.startswith("every valid pose found collides: ")
    assert " / " in res.reason and "min clearance" in res.reason
    assert (res.starts, res.iterations) == (3, 40) and res.solve_ms >= 5.0
    np.testing.assert_array_equal(res.q, q)


def test_a_closest_reach_pose_that_is_valid_but_collides_is_the_collision_verdict(
        ik: IKSolver, world: CollisionWorld) -> None:
    """The closest-reach solve goes first when no start reached the target; a pose it ends on
    that reaches the target, valid but colliding, is the clearance level's witness: the verdict
    is "collision" with that pose and no clearance-level solve runs (one run from one seed)."""
    q = next(q for q in ik.library.q if world.collides(q))
    state = ik.robot.state(q)
    tgt = _target_of(state.tip_position, state.probe_axis, None)
    status, reason, check, starts, _ = diagnose_failure(ik, tgt, [q], None, None)
    assert status == "collision" and reason.startswith("every valid pose found collides: ")
    assert starts == 1 and check is not None and check.colliding
    assert check.position_error <= ik.params.position_tol_m


def test_cli_with_scene(scene_toml: Path, world: CollisionWorld, tmp_path: Path,
                        capsys: pytest.CaptureFixture[str]) -> None:
    params = tmp_path / "ik.toml"
    params.write_text("[ik]\ncompile = false\n")
    target, approach = _viewpoint(world, "L3-C", 4.7, 2)
    argv = ["ik", "--json", "--target", *map(str, target), "--approach", *map(str, approach),
            "--scene", str(scene_toml), "--base", "5,0,0", "--preset", str(params)]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["status"] == "solved", out["reason"]
    assert not world.collides(np.array(out["q"]))
    assert main(["ik", "--json", "--target", "5.5", "0.47", "0.825", "--approach", "0.21", "0.74",
                 "-0.64", "--scene", str(scene_toml), "--base", "5,0,0", "--preset",
                 str(params)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["status"] == "collision" and "probe_tip" in out["reason"]


def test_mount_and_carrier_pose_must_agree(scene_toml: Path) -> None:
    """The IK's world frame is the robot's mount; the scene check's is the carrier pose."""
    scene = load_scene(scene_toml)
    arm, world = CollisionWorld.on_carrier(paper_arm_robot(), scene, BASE)
    assert arm.mount.isApprox(world.base.se3())
    ik = IKSolver(arm, PARAMS, collision=world)
    world.set_base(CarrierPose(4.0, 0.0, 0.0))  # moved the carrier but not the robot
    with pytest.raises(ValueError, match="on_carrier"):
        ik.solve([4.7, 0.5864, 1.2464], [0.0, 0.7071, 0.7071])


def test_the_obstacle_witness_is_the_same_for_an_octree_and_a_box() -> None:
    """coal returns an OcTree's witness first, whatever the argument order (fcl issue #504);
    the clearance planes must take the obstacle's point and the normal towards the section
    either way: a capsule beside a 0.2 m cube and one into it, the cube as a box and as 1 cm
    voxels. (Told apart by position alone, the overlapping box's witnesses swapped, and the
    inspect test job's plan changed.)"""
    import coal

    from tendonplan.plan.ik_clearance import _obstacle_witness

    cells = np.mgrid[-0.1:0.1:0.01, -0.1:0.1:0.01, -0.1:0.1:0.01].reshape(3, -1).T + 0.005
    centre, axis = np.array([0.3, 0.05, 0.0]), np.array([0.0, 0.0, 1.0])
    capsule, at = coal.Capsule(0.02, 0.2), coal.Transform3s(np.eye(3), centre)
    for obstacle in (coal.Box(0.2, 0.2, 0.2), coal.makeOctree(cells, 0.01)):
        res = coal.DistanceResult()
        d = coal.distance(capsule, at, obstacle, coal.Transform3s(), coal.DistanceRequest(), res)
        foot, normal = _obstacle_witness(res, obstacle, centre, axis, 0.1)
        assert d == pytest.approx(0.18, abs=1e-9)
        assert foot[0] == pytest.approx(0.1, abs=1e-9)  # on the cube's +x face
        assert normal == pytest.approx([1.0, 0.0, 0.0], abs=1e-9)  # from the cube to the capsule
        # 5 mm into the cube (an IK answer that collides sets the next planes): the same sides
        inside = np.array([0.115, 0.05, 0.0])
        res = coal.DistanceResult()
        d = coal.distance(capsule, coal.Transform3s(np.eye(3), inside), obstacle, coal.Transform3s(),
                          coal.DistanceRequest(), res)
        foot, normal = _obstacle_witness(res, obstacle, inside, axis, 0.1)
        assert d < 0.0 and foot[0] == pytest.approx(0.1, abs=1e-9)
        assert normal[0] > 0.8  # out of the cube (the octree's voxel corner tilts it by 34°)


def test_the_selector_diagnoses_its_own_failure_without_its_starts(
        ik: IKSolver, world: CollisionWorld, monkeypatch: pytest.MonkeyPatch) -> None:
    """`StopSelector.solve(c, v, diagnose=True)` of a pair its selection failed (an undiagnosed
    failure, cached) diagnoses that failure (`IKSolver.diagnose`) instead of solving the pair
    again: no new `solve` call, the prior's starts counted, the verdict a full diagnosed solve
    gives; the diagnosed answer is then the one kept."""
    from tendonplan.plan.coverage import GridParams
    from tendonplan.plan.stops import CoverGrid, LikelyPairs, StopSelector, StopsParams

    cable = next(c for c in world.scene.cables if c.id == "L1-A")
    vps = ring(cable, BASE.x - cable.xyz[0, 0], sectors=8)
    pairs = LikelyPairs([np.arange(len(vps))], [np.full(len(vps), 0.5)], np.ones(len(vps), int),
                   np.full(len(vps), 0.5), len(vps))
    selector = StopSelector(vps, [BASE], pairs, CoverGrid([cable], vps, GridParams(0.02, 10.0)), ik,
                            acceptance_deg=15.0, contact_force_n=0.0, params=StopsParams())
    solves = []
    solve = ik.solve
    monkeypatch.setattr(ik, "solve", lambda *a, **k: solves.append(a) or solve(*a, **k))
    failed = next(v for v in range(len(vps)) if not selector.solve(0, v).solved)
    prior = selector.confirmed[0][failed]
    assert prior.reason.startswith(UNDIAGNOSED)
    before = len(solves)
    diagnosed = selector.solve(0, failed, diagnose=True)
    assert len(solves) == before  # the diagnosis, not a new solve
    assert not diagnosed.reason.startswith(UNDIAGNOSED)
    assert diagnosed.starts > prior.starts and diagnosed.iterations >= prior.iterations
    assert selector.confirmed[0][failed] is diagnosed
    assert selector.solve(0, failed, diagnose=True) is diagnosed and len(solves) == before
    vp = vps[failed]
    full = solve(vp.position, vp.approach, np.zeros(3), acceptance_deg=15.0)
    assert diagnosed.status == full.status, (diagnosed.reason, full.reason)
