"""Collision world: hand-computed distances, the built-in acceptance poses, mesh vs scan, self-collision."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin
import pytest
import trimesh
from conftest import PANDA_URDF, SHARE

from tendonplan.cli import main
from tendonplan.robot import Robot, paper_arm_robot
from tendonplan.scene.cables import TUBE_SIDES, Cable
from tendonplan.scene.collision import CarrierPose, ClearanceParams, CollisionWorld
from tendonplan.scene.scene import Corridor, Scene, load_scene, write_scan_scene
from tendonplan.scene.tunnel import build_scene

Q_ACCEPT = np.array([0, 0, 0, 0.5, 0, 0, 0.0])


@pytest.fixture(scope="module")
def scenes(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("rect")
    mesh_toml = build_scene("rect").write(root / "mesh")
    scan_toml = write_scan_scene(load_scene(mesh_toml), root / "scan")
    return mesh_toml, scan_toml


def _wide(scene: Scene) -> Scene:
    """The scene with a corridor across the whole tunnel floor: geometry tests put the base
    where no carrier can stand (into the racks), which the real corridor refuses."""
    return replace(scene, corridor=replace(scene.corridor, half_width_m=1.2))


@pytest.fixture(scope="module")
def worlds(scenes: tuple[Path, Path]) -> tuple[CollisionWorld, CollisionWorld]:
    robot = paper_arm_robot()
    return tuple(CollisionWorld.for_robot(robot, _wide(load_scene(p))) for p in scenes)  # type: ignore[return-value]


def _empty_scene() -> Scene:
    far = trimesh.creation.box((1, 1, 1))
    far.apply_translation((100, 0, 0))
    cable = Cable("far", ((100, 5, 0), (101, 5, 0)), 0.06)
    return Scene("empty", Path("none"), "mesh", (cable,), Corridor(((0, 0), (1, 0))), mesh=far)


def _two_sphere_robot() -> tuple[pin.Model, pin.GeometryModel]:
    """Link `body` (sphere r 0.05) slides along base x; link `probe` (sphere r 0.01) 0.5 m above
    it slides along base y."""
    model = pin.Model()
    j1 = model.addJoint(0, pin.JointModelPX(), pin.SE3.Identity(), "slide_x")
    model.addJointFrame(j1)
    body = model.addBodyFrame("body", j1, pin.SE3.Identity(), -1)
    j2 = model.addJoint(j1, pin.JointModelPY(), pin.SE3(np.eye(3), np.array([0, 0, 0.5])), "slide_y")
    model.addJointFrame(j2)
    probe = model.addBodyFrame("probe", j2, pin.SE3.Identity(), -1)
    model.lowerPositionLimit[:] = -2
    model.upperPositionLimit[:] = 2
    geom = pin.GeometryModel()
    geom.addGeometryObject(pin.GeometryObject("body_0", j1, body, pin.SE3.Identity(), coal.Sphere(0.05)))
    geom.addGeometryObject(pin.GeometryObject("probe_0", j2, probe, pin.SE3.Identity(), coal.Sphere(0.01)))
    return model, geom


def _slab_scene() -> Scene:
    """Floor slab with its top at z = 0, one straight cable r 0.06 along x at y 0.3, z 0.9."""
    slab = trimesh.creation.box((4, 4, 0.2))
    slab.apply_translation((0, 0, -0.1))
    cable = Cable("C1", ((-2, 0.3, 0.9), (2, 0.3, 0.9)), 0.06)
    return Scene("slab", Path("slab"), "mesh", (cable,), Corridor(((-2, 0), (2, 0))), mesh=slab)


def test_distances_match_hand_computed_values() -> None:
    model, geom = _two_sphere_robot()
    world = CollisionWorld(model, geom, _slab_scene(), probe_link="probe")
    world.set_base(CarrierPose(0.0, 0.0, 0.0, 0.4))
    res = world.check(np.array([0.1, 0.0]))
    # body sphere centre 0.4 above the slab top: 0.4 - 0.05
    assert res.clearances["body"].distance_m == pytest.approx(0.35, abs=1e-9)
    assert res.clearances["body"].nearest == "structure"
    # probe at z 0.9, y 0: axis 0.3 away, minus jacket 0.06 and sphere 0.01; the 16-gon tube
    # is circumscribed, so the measured gap is at most its facet excess smaller.
    facet = 0.06 * (1 / math.cos(math.pi / TUBE_SIDES) - 1)
    probe = res.clearances["probe"]
    assert probe.nearest == "cable C1"
    assert 0.23 - facet - 1e-9 <= probe.distance_m <= 0.23 + 1e-9
    assert not res.collision


@pytest.mark.parametrize(("gap", "probe_hits", "body_hits"), [
    (0.035, False, True),   # probe beyond the 0.03 standoff; a body link there breaks 0.05
    (0.025, True, True),    # inside the standoff
    # 0.5 mm inside the checker's 0.024 (standoff less the 6 mm tolerance): the world keeps that
    # margin against its 16-sided tubes, which hold the round jacket; it used to give the facet
    # (1.2 mm here) back and call this free, where the independent checker says collision
    (0.0235, True, True),
    (0.06, False, False),   # beyond the clearance: both free
])
def test_probe_may_come_to_the_standoff_other_links_keep_the_clearance(
        gap: float, probe_hits: bool, body_hits: bool) -> None:
    model, geom = _two_sphere_robot()
    world = CollisionWorld(model, geom, _slab_scene(), probe_link="probe")
    world.set_base(CarrierPose(0.0, 0.0, 0.0, 0.4))
    y = 0.3 - 0.06 - 0.01 - gap  # probe surface `gap` from the jacket
    assert world.collides(np.array([0.0, y])) is probe_hits
    # the same gap for the body link: raise the base so the body sphere (r 0.05) is at the cable
    world.set_base(CarrierPose(0.0, 0.0, 0.0, 0.9))
    assert world.collides(np.array([0.0, -1.0])) is False  # probe away, body at y 0: 0.19 gap
    world.set_base(CarrierPose(0.0, 0.3 - 0.06 - 0.05 - gap, 0.0, 0.9))
    assert world.collides(np.array([0.0, -1.0])) is body_hits


def test_carrier_yaw_turns_the_base() -> None:
    model, geom = _two_sphere_robot()
    world = CollisionWorld(model, geom, _slab_scene(), probe_link="probe")
    # yaw 90°: the slide along base x runs along scene y, so the body reaches the cable
    world.set_base(CarrierPose(0.0, 0.0, math.pi / 2, 0.9))
    assert not world.collides(np.array([0.0, -1.0]))
    assert world.collides(np.array([0.3, -1.0]))
    assert CarrierPose.parse("1,2,90", deg=True) == CarrierPose(1.0, 2.0, math.pi / 2, 0.4)
    assert CarrierPose.parse("1,2,0,0.8").z == 0.8
    assert CarrierPose.parse("1,2,0,0.8,-90", deg=True).tilt == pytest.approx(-math.pi / 2)


def test_acceptance_poses_mesh_and_scan(worlds: tuple[CollisionWorld, CollisionWorld]) -> None:
    for world in worlds:
        world.set_base(CarrierPose(5.0, 0.0, 0.0))
        free = world.check(Q_ACCEPT)
        assert not free.collision and not world.collides(Q_ACCEPT)
        assert free.min_clearance_m > 0.25  # the racks reach to |y| = 0.45, the arm to 0.19
        world.set_base(CarrierPose(5.0, 1.05, 0.0))
        hit = world.check(Q_ACCEPT)
        assert hit.collision and world.collides(Q_ACCEPT)
        # the arm rises through the left rack's nearest phase (y 1.05) of the bottom tier
        assert ("upper_arm", "cable L1-A") in hit.pairs
        assert hit.min_clearance_m < 0.0


def test_mesh_and_scan_agree_on_a_set_of_poses(worlds: tuple[CollisionWorld, CollisionWorld]) -> None:
    mesh, scan = worlds
    poses = [
        (CarrierPose(5.0, 0.0, 0.0), [0, 0, 0, 0.5, 0, 0, 0]),
        (CarrierPose(2.0, 0.1, 0.3), [0.3, 0, 0.4, 0.8, 0, 0, 0.2]),
        (CarrierPose(5.5, 0.3, 0.0), [0, 0, 0, 0.5, 0, 0, 0]),  # near the left brackets, free
        (CarrierPose(5.5, 0.5, 0.0), [0, 0, 0, 0.5, 0, 0, 0]),  # into the brackets
        (CarrierPose(7.0, -0.2, 1.0, 0.6), [-0.5, 0.2, 0.9, -1.2, 0.3, 0, 0.5]),
        (CarrierPose(3.0, 0.0, 0.0), [1.0, 0, 1.0, 0.3, 0, 0, 0]),  # toward the joint sleeve
    ]
    for pose, q in poses:
        mesh.set_base(pose)
        scan.set_base(pose)
        a, b = mesh.check(np.array(q)), scan.check(np.array(q))
        assert a.collision == b.collision, (pose, q, a.min_clearance_m, b.min_clearance_m)
        if not a.collision:  # (penetration depths differ: a scan is a shell, a mesh a solid)
            # voxel boxes (0.02 m) stand proud of the surface by up to one voxel, plus noise
            assert b.min_clearance_m <= a.min_clearance_m + 0.01
            assert a.min_clearance_m - b.min_clearance_m < 0.03


def test_batch_equals_single_and_cropping_culls(worlds: tuple[CollisionWorld, CollisionWorld]) -> None:
    world = worlds[0]
    robot = paper_arm_robot()
    Q = robot.random_q(300, np.random.default_rng(3))
    bases = [CarrierPose(5.0, 0.0, 0.0)] * 150 + [CarrierPose(5.0, 0.6, 0.0)] * 150
    batch = world.collides_many(Q, bases)
    single = []
    for q, b in zip(Q, bases, strict=True):
        if b != world.base:
            world.set_base(b)
        single.append(world.collides(q))
    assert batch.tolist() == single
    assert 0 < batch.sum() < len(batch)
    # a stop keeps only what the arm can reach: a fraction of the tunnel's triangles
    world.set_base(CarrierPose(5.0, 0.0, 0.0))
    kept = world.geom.geometryObjects[world.structure_id].geometry.num_tris
    assert kept < 0.5 * len(world._structure.faces)


def test_a_kept_crop_gives_the_verdicts_of_a_fresh_one(scenes: tuple[Path, Path],
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    """set_base keeps its last crops by centre up to CROP_CACHE_BYTES (set here to hold about
    three): after the world has stood at more positions than that (so the first crop was
    dropped) and come back, and at a pose whose crop is kept (another yaw and tilt at a visited
    position), its verdicts and clearances are a fresh world's, on mesh and scan."""
    from tendonplan.scene import collision

    robot = paper_arm_robot()
    Q = robot.random_q(60, np.random.default_rng(5))
    for path in scenes:
        scene = _wide(load_scene(path))
        world = CollisionWorld.for_robot(robot, scene)
        first = CarrierPose(5.0, 0.0, 0.0)
        world.set_base(first)
        source = world._structure
        _, size = source._crops[next(reversed(source._crops))]  # the crop at `first`
        monkeypatch.setattr(collision, "CROP_CACHE_BYTES", 3.5 * size)
        for k in range(6):  # the first crop is dropped
            world.set_base(CarrierPose(1.0 + 0.5 * k, 0.2, 0.0))
        assert 2 <= len(source._crops) <= 4
        assert source._crop_bytes == sum(b for _, b in source._crops.values()) <= 3.5 * size
        for pose, kept in ((first, False), (CarrierPose(3.5, 0.2, math.pi / 2, 0.4, math.pi / 4), True)):
            assert ((pose.x, pose.y, pose.z) in {key[:3] for key in source._crops}) == kept
            world.set_base(pose)
            fresh = CollisionWorld.for_robot(robot, scene)
            fresh.set_base(pose)
            assert world.collides_many(Q).tolist() == fresh.collides_many(Q).tolist()
            assert world.check(Q[0]).min_clearance_m == fresh.check(Q[0]).min_clearance_m
        assert 0 < world.collides_many(Q).sum() < len(Q)
        monkeypatch.undo()


def test_the_whole_scene_gives_the_verdicts_and_clearances_of_the_crops(
        scenes: tuple[Path, Path]) -> None:
    """A world holding the whole scene (`whole_scene`), moved over poses along the tunnel, one
    tilted: every verdict is the cropping world's, and so is each link's clearance (to coal's
    1e-6 m) where it is positive and within the report range (a penetration depth is coal's
    estimate, which may differ), on mesh and scan; and it builds its scene objects once."""
    from tendonplan.scene import collision

    robot = paper_arm_robot()
    Q = robot.random_q(150, np.random.default_rng(8))
    poses = (CarrierPose(1.0, 0.0, 0.0), CarrierPose(5.0, 0.5, 0.3, 0.7),
             CarrierPose(8.5, -0.4, 2.0, 0.9, 0.8))
    for path in scenes:
        scene = _wide(load_scene(path))
        whole = CollisionWorld.for_robot(robot, scene, whole_scene=True)
        objects = [whole.geom.geometryObjects[k].geometry for k in (whole.structure_id, whole.cables_id)]
        cropped = CollisionWorld.for_robot(robot, scene)
        colliding = 0
        for pose in poses:
            whole.set_base(pose)
            cropped.set_base(pose)
            hits = whole.collides_many(Q)
            assert hits.tolist() == cropped.collides_many(Q).tolist()
            colliding += int(hits.sum())
            for q in Q[::10]:
                a, b = whole.check(q), cropped.check(q)
                assert a.pairs == b.pairs
                for link, clearance in a.clearances.items():
                    if 0.0 < clearance.distance_m < collision.REPORT_RANGE_M:  # exact in both
                        assert clearance.distance_m == pytest.approx(b.clearances[link].distance_m, abs=1e-6)
        assert 0 < colliding < len(Q) * len(poses)
        now = [whole.geom.geometryObjects[k].geometry for k in (whole.structure_id, whole.cables_id)]
        assert all(a is b for a, b in zip(now, objects, strict=True))


def test_paper_arm_links_adjacency_and_probe(worlds: tuple[CollisionWorld, CollisionWorld]) -> None:
    world = worlds[0]
    assert world.probe_link == "probe_tip"
    # the wrist shaft starts at the wrist joint centre, where the intermediate link ends
    assert world.touching == [("intermediate", "wrist_moving")]
    assert ("upper_arm", "wrist_fixed") in world.self_pairs


def test_self_collision_of_a_folded_pose() -> None:
    robot = paper_arm_robot()
    world = CollisionWorld.for_robot(robot, _empty_scene())
    folded = np.radians([0, 0, 0, 150, 0, 0, 60])  # elbow past its 110° limit, onto the upper arm
    res = world.check(folded)
    assert res.collision and ("upper_arm", "wrist_fixed") in res.pairs
    # within its limits the paper arm cannot fold onto itself
    Q = robot.random_q(3000, np.random.default_rng(0))
    assert not world.collides_many(Q).any()


def _panda() -> Robot:
    """The Panda with its fingers open (2 cm each), so they are geometry of their own."""
    return Robot.from_urdf(PANDA_URDF, package_dirs=[SHARE], tip_frame="panda_hand_tcp",
                           locked_joints={"panda_finger_joint1": 0.02, "panda_finger_joint2": 0.02})


def test_any_urdf_panda_in_the_tunnel(scenes: tuple[Path, Path]) -> None:
    panda = _panda()
    world = CollisionWorld.for_robot(panda, _empty_scene())
    assert world.probe_link == "panda_hand"
    assert ("panda_hand", "panda_leftfinger") not in world.self_pairs
    folded = np.array([1.87, -0.3, 1.91, -3.04, -0.78, 0.28, 0.88])  # elbow fully folded
    pairs = world.check(folded).pairs
    assert ("panda_link2", "panda_hand") in pairs
    tunnel = CollisionWorld.for_robot(panda, _wide(load_scene(scenes[0])),
                                      params=ClearanceParams(clearance_m=0.02))
    tunnel.set_base(CarrierPose(5.0, 0.0, 0.0))
    ready = np.array([0, -0.785, 0, -2.356, 0, 1.571, 0.785])
    assert not tunnel.collides(ready)
    tunnel.set_base(CarrierPose(5.0, 1.05, 0.0))
    assert tunnel.collides(ready)


def test_cli_check_json(scenes: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    mesh, scan = scenes
    assert main(["scene", "check", str(mesh), "--base", "5,0,0", "--json", "--",
                 *map(str, Q_ACCEPT)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["collision"] is False and out["pairs"] == []
    assert list(out["clearances"]) == ["shoulder_fixed", "shoulder_moving", "upper_arm",
                                       "intermediate", "wrist_fixed", "wrist_moving", "probe_tip"]
    assert out["clearances"]["probe_tip"]["required_m"] == 0.05  # nearest is the structure
    # Against the left rack: where the arm would collide and no carrier can stand; the verdict
    # is a refusal, never "collision-free" or "collides".
    for toml, name in ((mesh, "rect"), (scan, "rect-scan")):
        assert main(["scene", "check", str(toml), "--base", "5,1.05,0", "--deg", "--json", "--",
                     "0", "0", "0", str(math.degrees(0.5)), "0", "0", "0"]) == 2
        captured = capsys.readouterr()
        assert captured.out == ""
        assert captured.err.strip() == (f"tendonplan: error: carrier pose of scene {name!r}: carrier at "
                                        "(5, 1.05) is 0.8 m outside the corridor (half width 0.25 m "
                                        "about its centre line)")


def test_cli_check_bad_input(scenes: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    toml = str(scenes[0])
    assert main(["scene", "check", toml, "--base", "5,0", "--", *["0"] * 7]) == 2
    assert "X,Y,YAW" in capsys.readouterr().err
    assert main(["scene", "check", toml, "--base", "5,0,0", "--", *["0"] * 6]) == 2
    assert "expected 7 values" in capsys.readouterr().err
    assert main(["scene", "check", toml, "--base", "5,0,0", "--clearance", "-1", "--",
                 *["0"] * 7]) == 2
    assert "clearance_m" in capsys.readouterr().err
    assert main(["scene", "check", toml, "--base", "5,0,0", "--probe-link", "nope", "--",
                 *["0"] * 7]) == 2
    assert "probe link 'nope'" in capsys.readouterr().err
