"""The robot stages are data-driven: a Panda from example-robot-data passes through them."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from conftest import PANDA_URDF, SHARE

from tendonplan.errors import RobotModelError, UserInputError
from tendonplan.robot import Robot
from tendonplan.robot.routing import Anchor, CableSpec, RobotSpec, Routing


def test_panda_coordinates_limits_and_fk(panda, rng) -> None:
    assert panda.nq == 7
    assert panda.coordinate_names[0] == "panda_joint1"
    np.testing.assert_allclose(panda.upper[3], -0.0698, atol=1e-4)
    full, _, _ = pin.buildModelsFromUrdf(str(PANDA_URDF), package_dirs=[str(SHARE)])
    data = full.createData()
    tcp = full.getFrameId("panda_hand_tcp")
    for q in panda.random_q(10, rng):
        q_full = np.concatenate([q, [0.0, 0.0]])
        pin.framesForwardKinematics(full, data, q_full)
        np.testing.assert_allclose(panda.tip_position(q), data.oMf[tcp].translation, atol=1e-12)
        assert panda.sigma_min(q) > 0


def test_panda_with_a_cable_routing_gets_tensions(rng) -> None:
    """Any URDF plus a routing file has cable lengths, J_L and the tension test."""
    cables = [CableSpec(f"c{i}", [Anchor("panda_link0", (0.1 * np.cos(a), 0.1 * np.sin(a), 0.2)),
                                  Anchor("panda_link2", (0.05 * np.cos(a), 0.0, 0.05 * np.sin(a)))])
              for i, a in enumerate(np.linspace(0, 2 * np.pi, 4, endpoint=False))]
    routing = Routing(robot=RobotSpec(tip_frame="panda_hand_tcp"), cables=cables)
    robot = Robot.from_urdf(PANDA_URDF, routing=routing, package_dirs=[SHARE],
                            locked_joints={"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0})
    assert robot.cables.structure[:, :2].all() and not robot.cables.structure[:, 2:].any()
    q = robot.random_q(1, rng)[0]
    from tendonplan.robot.statics import solve_tensions

    result = solve_tensions(robot, q)
    # Joints 3..7 have no cable: gravity on them cannot be held, and the reason says so.
    assert not result.feasible and "panda_joint3" in result.reason


def test_bad_robot_input_is_a_user_error(tmp_path) -> None:
    with pytest.raises(RobotModelError, match="URDF file not found"):
        Robot.from_urdf(tmp_path / "missing.urdf")
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'/><joint name='j' type='revolute'>")
    with pytest.raises(RobotModelError, match="cannot load URDF"):
        Robot.from_urdf(bad)
    with pytest.raises(RobotModelError, match="tip frame 'nope'"):
        Robot.from_urdf(PANDA_URDF, package_dirs=[SHARE], tip_frame="nope")


def test_check_q_names_the_problem(panda) -> None:
    with pytest.raises(UserInputError, match="expected 7 coordinates"):
        panda.check_q([0.0, 1.0])
    with pytest.raises(UserInputError, match="panda_joint2 is nan"):
        panda.check_q([0.0, np.nan, 0, 0, 0, 0, 0])
