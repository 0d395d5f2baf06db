"""Carrier poses: the corridor and the mast range refuse poses the carrier cannot take, in the
library and in every command that takes --base with a scene."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from tendonplan.cli import main
from tendonplan.robot import paper_arm_robot
from tendonplan.scene import (
    CarrierPose,
    CarrierPoseError,
    CollisionWorld,
    Corridor,
    build_scene,
    check_carrier_pose,
    load_scene,
)

# An L-shaped corridor: along x to (4, 0), then along y to (4, 3).
BENT = Corridor(((0.0, 0.0), (4.0, 0.0), (4.0, 3.0)), half_width_m=0.25, mast_min_m=0.4,
                mast_max_m=1.0)


@pytest.mark.parametrize(("x", "y", "z", "reason"), [
    (2.0, 0.0, 0.4, None),
    (2.0, 0.25, 0.4, None),            # on the edge
    (2.0, -0.2501, 0.4, "0.0001 m outside the corridor"),
    (4.2, 1.5, 1.0, None),             # on the second leg, mast at its top
    (3.0, 1.5, 0.7, "0.75 m outside the corridor"),  # in the elbow's inside, off both legs
    (-0.1, 0.0, 0.4, "0.1 m beyond the end"),       # before the start
    (4.0, 3.3, 0.4, "0.3 m beyond the end"),        # past the end
    (2.0, 0.0, 0.39, "mast height 0.39 m is outside the carrier's range 0.4..1 m"),
    (2.0, 0.0, 1.2, "mast height 1.2 m is outside"),
    (1e300, 0.0, 0.4, "1e+300 m outside the corridor"),
    (2.0, -1e300, 0.4, "1e+300 m outside the corridor"),
    (math.nan, 0.0, 0.4, "not finite"),
])
def test_corridor_band_ends_and_mast(x: float, y: float, z: float, reason: str | None) -> None:
    got = BENT.pose_violation(x, y, z)
    if reason is None:
        assert got is None
    else:
        assert got is not None and reason in got


def test_outside_distances_against_a_dense_polyline() -> None:
    """The offset the refusal states equals the distance to a densely sampled centre line."""
    rng = np.random.default_rng(0)
    line = np.concatenate([np.column_stack([np.linspace(0, 4, 4001), np.zeros(4001)]),
                           np.column_stack([np.full(3001, 4.0), np.linspace(0, 3, 3001)])])
    for x, y in rng.uniform([0.5, -1.0], [3.5, 2.5], size=(200, 2)):
        offset, past = BENT._locate(np.array([x, y]))
        assert past == 0.0
        assert offset == pytest.approx(np.min(np.linalg.norm(line - (x, y), axis=1)), abs=1e-3)


def test_tilted_pose_matches_the_domain_formula() -> None:
    """scene_T_base = Trans(x, y, z) · Rz(yaw) · Rx(tilt), written out by hand."""
    pose = CarrierPose(1.0, 0.1, 0.3, 0.6, -math.pi / 4)
    c, s = math.cos(0.3), math.sin(0.3)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    ct, st = math.cos(-math.pi / 4), math.sin(-math.pi / 4)
    rx = np.array([[1, 0, 0], [0, ct, -st], [0, st, ct]])
    np.testing.assert_allclose(pose.se3().rotation, rz @ rx, atol=1e-15)
    np.testing.assert_allclose(pose.se3().translation, [1.0, 0.1, 0.6])
    # the tilted base's +Z leans toward -y (left wall down) for a negative tilt about +x
    assert pose.se3().rotation[:, 2] @ np.array([-s, c, 0]) > 0.7


@pytest.fixture(scope="module")
def rect(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_scene("rect").write(tmp_path_factory.mktemp("rect"))


def test_library_refuses_a_pose_outside_the_corridor(rect: Path) -> None:
    scene = load_scene(rect)
    robot = paper_arm_robot()
    with pytest.raises(CarrierPoseError, match=r"4\.75 m outside the corridor"):
        check_carrier_pose(scene, CarrierPose(5.0, 5.0, 0.0))
    world = CollisionWorld.for_robot(robot, scene)
    with pytest.raises(CarrierPoseError, match="outside the corridor"):
        world.set_base(CarrierPose(5.0, 5.0, 0.0))
    with pytest.raises(CarrierPoseError, match="mast height 0 m"):
        world.set_base(CarrierPose(5.0, 0.0, 0.0, 0.0))
    with pytest.raises(CarrierPoseError):  # the IK's entry point too
        CollisionWorld.on_carrier(robot, scene, CarrierPose(5.0, 5.0, 0.0))
    with pytest.raises(CarrierPoseError):  # and a batch at many poses
        world.collides_many(np.zeros((2, 7)), [CarrierPose(5.0, 0.0, 0.0), CarrierPose(5.0, 0.3, 0.0)])
    world.set_base(CarrierPose(5.0, 0.25, 0.0, 1.0, math.pi / 2))  # edge, top, tilted: allowed
    assert world.base.tilt == pytest.approx(math.pi / 2)
    placed = world.geom.geometryObjects[world.structure_id].placement  # base_T_scene
    np.testing.assert_allclose(placed.rotation, world.base.se3().rotation.T, atol=1e-15)


IK = ["--target", "5", "0.3", "1.2", "--approach", "0", "1", "0"]


@pytest.mark.parametrize(("command", "base", "reason"), [
    ("ik", "5,5,0", "4.75 m outside the corridor"),
    ("ik", "5,0,0,1.5", "mast height 1.5 m"),
    ("check", "5,5,0", "4.75 m outside the corridor"),
    ("check", "12,0,0", "2 m beyond the end of the corridor"),
    ("check", "5,0,0,0.2", "mast height 0.2 m"),
    ("check", "5,0,0,0.5,1e300", None),  # any tilt is a pose the mast head can take
])
def test_commands_refuse_a_pose_outside_the_corridor(rect: Path, capsys: pytest.CaptureFixture[str],
                                                    command: str, base: str, reason: str | None) -> None:
    if command == "ik":
        argv = ["ik", *IK, "--scene", str(rect), f"--base={base}", "--json"]
    else:
        argv = ["scene", "check", str(rect), f"--base={base}", "--json", "--", *["0"] * 7]
    code = main(argv)
    captured = capsys.readouterr()
    if reason is None:
        assert code == 0 and json.loads(captured.out)["collision"] in (True, False)
        return
    assert code == 2 and captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("tendonplan: error: carrier pose of scene 'rect':")
    assert reason in lines[0]


def test_scene_check_default_mast_is_the_corridors(rect: Path, capsys: pytest.CaptureFixture[str],
                                                   tmp_path: Path) -> None:
    """`X,Y,YAW` puts the mast at the corridor's lowest height, so it is never refused for it."""
    high = tmp_path / "high"
    high.mkdir()
    text = rect.read_text().replace("mast_min_m = 0.4", "mast_min_m = 0.7")
    for f in rect.parent.iterdir():
        if f.name != "scene.toml" and not f.name.startswith("."):
            (high / f.name).write_bytes(f.read_bytes())
    (high / "scene.toml").write_text(text)
    outs = []
    for base in ("5,0,0", "5,0,0,0.7"):
        assert main(["scene", "check", str(high / "scene.toml"), "--base", base, "--json", "--",
                     *["0"] * 7]) == 0
        outs.append(json.loads(capsys.readouterr().out))
    assert outs[0] == outs[1]
    world = CollisionWorld.for_robot(paper_arm_robot(), load_scene(high / "scene.toml"))
    assert world.base.z == pytest.approx(0.7)  # the world starts on the corridor too
