"""The URDF export: byte-for-byte with urdf/, valid in yourdfpy, loads in Pinocchio from files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yourdfpy

from tendonplan.config import read_toml
from tendonplan.errors import ConfigError
from tendonplan.robot import PaperArmParams, Robot, export_paper_arm
from tendonplan.robot.arm import ROUTING_NAME, URDF_NAME

REPO = Path(__file__).resolve().parents[1]


def test_committed_urdf_is_a_fresh_export(tmp_path) -> None:
    export_paper_arm(PaperArmParams(), tmp_path)
    for name in (URDF_NAME, ROUTING_NAME):
        assert (tmp_path / name).read_bytes() == (REPO / "urdf" / name).read_bytes(), (
            f"urdf/{name} is stale: run `tendonplan urdf -o urdf`"
        )


def test_urdf_validates_in_yourdfpy_and_loads_in_pinocchio(paper) -> None:
    urdf = yourdfpy.URDF.load(str(REPO / "urdf" / URDF_NAME), load_meshes=False)
    assert urdf.validate()
    assert urdf.actuated_joint_names == ["shoulder_a", "shoulder_b", "shoulder_c", "elbow",
                                         "wrist_a", "wrist_b", "wrist_c"]
    masses = sum(link.inertial.mass for link in urdf.robot.links if link.inertial is not None)
    assert masses == pytest.approx(4.7)
    robot = Robot.from_urdf(REPO / "urdf" / URDF_NAME, routing=REPO / "urdf" / ROUTING_NAME)
    q = np.radians([-50, 55, -25, -60, 20, -35, 50])
    np.testing.assert_allclose(robot.tip_position(q), paper.tip_position(q), atol=1e-15)
    # yourdfpy's own FK of the same URDF agrees with Pinocchio's.
    urdf.update_cfg(dict(zip(urdf.actuated_joint_names, robot.to_urdf(q), strict=True)))
    tip = urdf.get_transform("probe_tip", "shoulder_fixed")[:3, 3]
    np.testing.assert_allclose(tip, robot.tip_position(q), atol=1e-12)


def test_urdf_limits_bound_the_paper_box(paper) -> None:
    lo, hi = paper.model.lowerPositionLimit, paper.model.upperPositionLimit
    corners = np.array(np.meshgrid(*zip(paper.lower, paper.upper, strict=True))).reshape(7, -1).T
    q_urdf = corners @ paper.E.T
    assert np.all(q_urdf >= lo - 1e-12) and np.all(q_urdf <= hi + 1e-12)


def test_collision_geometry_is_primitive_and_on_every_body(paper) -> None:
    names = {g.name for g in paper.collision_model.geometryObjects}
    assert len(names) == 9
    kinds = {type(g.geometry).__name__ for g in paper.collision_model.geometryObjects}
    assert kinds == {"Cylinder"}


def test_params_round_trip_and_reject_unknown_keys(tmp_path) -> None:
    p = PaperArmParams(upper_arm_m=0.5, tension_max_n=300.0)
    path = p.save(tmp_path / "arm.toml")
    assert PaperArmParams.load(path) == p
    assert read_toml(path)["paper_arm"]["masses"]["probe_kg"] == 0.4
    bad = tmp_path / "bad.toml"
    bad.write_text("[paper_arm]\nupper_arm_m = 0.5\nupperarm = 1\n")
    with pytest.raises(ConfigError, match=r"unknown key.*'upperarm'"):
        PaperArmParams.load(bad)
    broken = tmp_path / "broken.toml"
    broken.write_text("[paper_arm]\nupper_arm_m = = 0.5\n")
    with pytest.raises(ConfigError, match=r"broken.toml.*line 2"):
        PaperArmParams.load(broken)
    negative = tmp_path / "negative.toml"
    negative.write_text("[paper_arm]\nupper_arm_m = -0.5\n")
    with pytest.raises(ConfigError, match=r"upper_arm_m must be >= 0\.001"):
        PaperArmParams.load(negative)
    wrong_type = tmp_path / "type.toml"
    wrong_type.write_text('[paper_arm]\nupper_arm_m = "long"\n')
    with pytest.raises(ConfigError, match=r"upper_arm_m: expected a number"):
        PaperArmParams.load(wrong_type)


def test_other_dimensions_change_the_arm() -> None:
    from tendonplan.robot import paper_arm_robot

    short = paper_arm_robot(PaperArmParams(upper_arm_m=0.5))
    assert short.tip_position(np.zeros(7))[2] == pytest.approx(0.15 + 0.5 + 0.1 + 0.15 + 0.05)
