"""Mounted bases, against an independent computation written out here.

A mount world_T_base whose rotation is not its own transpose (a quarter turn, a tilt, a yaw
after a tilt) tells R from Rᵀ: the oracle is a fresh Pinocchio model of the URDF without any
mount, its FK placed by world_T_base by hand, gravity rotated by base_R_world = world_R_baseᵀ,
and V(q) = Σ m g z_world differentiated numerically. Then the README's blind-statics example.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from tendonplan.analysis.mounts import parse_mount
from tendonplan.robot import PaperArmParams, Robot, paper_arm_robot
from tendonplan.robot.arm import TIP_FRAME, paper_arm_urdf
from tendonplan.robot.batch import BatchKinematics
from tendonplan.robot.statics import balance_system, solve_tensions
from tendonplan.robot.symbolic import robot_expressions

G = 9.81
D = math.radians


def _se3(R: np.ndarray, t: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> pin.SE3:
    return pin.SE3(R, np.array(t, float))


def _rx(deg: float) -> np.ndarray:
    c, s = math.cos(D(deg)), math.sin(D(deg))
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(deg: float) -> np.ndarray:
    c, s = math.cos(D(deg)), math.sin(D(deg))
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(deg: float) -> np.ndarray:
    c, s = math.cos(D(deg)), math.sin(D(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# Each with gravity in the base frame worked out by hand where it is a plain axis.
MOUNTS = {
    "sideways-x": (_se3(_rx(90)), (0.0, -G, 0.0)),  # base +y points up
    "sideways-y": (_se3(_ry(90)), (G, 0.0, 0.0)),  # base +x points down
    "tilt-x-30": (_se3(_rx(30), (0.3, -0.2, 1.5)), (0.0, -G * 0.5, -G * math.sqrt(3) / 2)),
    "yaw-40-tilt-30": (_se3(_rz(40) @ _rx(30), (-1.0, 0.4, 0.8)), None),
    "cli-sideways": (parse_mount("sideways"), (0.0, G, 0.0)),  # Rx(-90°): base +y points down
}
POSES = [
    np.zeros(7),
    np.radians([30, -20, 40, 90, -45, 10, 35]),
    np.radians([-50, 55, -25, -60, 20, -35, 50]),
    np.radians([12, -33, 51, 17, -58, 44, -29]),
]


@pytest.fixture(scope="module")
def oracle() -> pin.Model:
    """The paper arm's URDF in Pinocchio, with no mount (base frame = its world)."""
    return pin.buildModelFromXML(paper_arm_urdf(PaperArmParams()))


def _q_urdf(q: np.ndarray) -> np.ndarray:
    """arm-model.md: per 3-DOF joint the URDF values (θm, θb, θr - θm); the elbow is α."""
    m1, r1, b1, a, m2, r2, b2 = q
    return np.array([m1, b1, r1 - m1, a, m2, b2, r2 - m2])


def _fk(model: pin.Model, q: np.ndarray) -> pin.Data:
    data = model.createData()
    pin.forwardKinematics(model, data, _q_urdf(q))
    pin.updateFramePlacements(model, data)
    return data


def _tip_world(model: pin.Model, M: pin.SE3, q: np.ndarray) -> pin.SE3:
    return M * _fk(model, q).oMf[model.getFrameId(TIP_FRAME)]


def _potential(model: pin.Model, M: pin.SE3, q: np.ndarray) -> float:
    """V = Σ m_k g z_world(c_k): each body's centre placed in the world by hand."""
    data = _fk(model, q)
    return sum(model.inertias[j].mass * G * (M * data.oMi[j]).act(model.inertias[j].lever)[2]
               for j in range(model.njoints))


def _central(f, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    cols = [(np.asarray(f(q + h * e)) - np.asarray(f(q - h * e))) / (2 * h) for e in np.eye(len(q))]
    return np.stack(cols, axis=-1)


@pytest.fixture(scope="module", params=list(MOUNTS))
def mounted(request: pytest.FixtureRequest) -> tuple[str, Robot]:
    return request.param, paper_arm_robot().with_mount(MOUNTS[request.param][0])


def test_rotations_are_not_their_own_transposes() -> None:
    """Otherwise the tests below could not tell R from Rᵀ."""
    for M, _ in MOUNTS.values():
        assert np.abs(M.rotation - M.rotation.T).max() > 0.5


def test_gravity_in_the_base_frame(mounted: tuple[str, Robot]) -> None:
    name, robot = mounted
    M, by_hand = MOUNTS[name]
    g_base = robot.model.gravity.linear
    np.testing.assert_allclose(g_base, M.rotation.T @ [0.0, 0.0, -G], atol=1e-12)
    if by_hand is not None:
        np.testing.assert_allclose(g_base, by_hand, atol=1e-12)
    # world_R_base g_base is straight down, whatever the mount
    np.testing.assert_allclose(M.rotation @ g_base, [0.0, 0.0, -G], atol=1e-12)


def test_probe_pose_in_the_world(mounted: tuple[str, Robot], oracle: pin.Model) -> None:
    name, robot = mounted
    M = MOUNTS[name][0]
    bk = BatchKinematics(robot)
    batch_tips = bk.tip_positions(bk.placements(np.array(POSES)))
    ex = robot_expressions(robot)  # the IK's NLP places the tip through these
    f = ca.Function("tip", [ex.q], [ex.tip_position])
    for i, q in enumerate(POSES):
        ref = _tip_world(oracle, M, q)
        st = robot.state(q)
        np.testing.assert_allclose(st.tip_position, ref.translation, atol=1e-12)
        np.testing.assert_allclose(st.probe_axis, ref.rotation[:, 2], atol=1e-12)
        np.testing.assert_allclose(batch_tips[i], ref.translation, atol=1e-12)
        np.testing.assert_allclose(np.array(f(q)).ravel(), ref.translation, atol=1e-12)
        J_ref = _central(lambda x: _tip_world(oracle, M, x).translation, q)
        np.testing.assert_allclose(st.position_jacobian(), J_ref, atol=1e-8)


def test_gravity_gradient_is_the_derivative_of_the_world_potential(
    mounted: tuple[str, Robot], oracle: pin.Model
) -> None:
    name, robot = mounted
    M = MOUNTS[name][0]
    bk = BatchKinematics(robot)
    batch = bk.gravity_gradient(bk.placements(np.array(POSES)))
    for i, q in enumerate(POSES):
        ref = _central(lambda x: _potential(oracle, M, x), q)
        assert np.abs(ref).max() > 0.1  # loaded: a zero gradient would pass any rotation
        np.testing.assert_allclose(robot.gravity(q), ref, atol=1e-7)
        np.testing.assert_allclose(batch[i], ref, atol=1e-7)


def test_tip_force_enters_the_statics_in_the_base_frame(
    mounted: tuple[str, Robot], oracle: pin.Model
) -> None:
    """The rows a world force adds: Jᵀ F for the elbow, and at each ball joint the world torque
    (tip - centre) × F about its centre, expressed in the base frame (base_R_world τ)."""
    name, robot = mounted
    M = MOUNTS[name][0]
    F = np.array([3.0, -7.0, 2.0])
    bk = BatchKinematics(robot)
    ex = robot_expressions(robot)  # the IK's NLP statics rows: J_Lᵀ T = load + force · F
    nlp_rhs = ca.Function("rhs", [ex.q], [ex.balance_load + ca.mtimes(ex.balance_force, ca.DM(F))])
    _, batch_zero = bk.balance_system(bk.placements(np.array(POSES)))
    _, batch_force = bk.balance_system(bk.placements(np.array(POSES)), F)
    for i, q in enumerate(POSES):
        added = balance_system(robot, robot.state(q), F)[1] - balance_system(robot, robot.state(q))[1]
        data, tip = _fk(oracle, q), _tip_world(oracle, M, q).translation
        J_ref = _central(lambda x: _tip_world(oracle, M, x).translation, q)
        assert added[3] == pytest.approx(J_ref[:, 3] @ F, abs=1e-7)
        for cols, joint in (([0, 1, 2], 1), ([4, 5, 6], 5)):
            centre = (M * data.oMi[joint]).translation
            np.testing.assert_allclose(added[cols], M.rotation.T @ np.cross(tip - centre, F), atol=1e-12)
        np.testing.assert_allclose(batch_force[i] - batch_zero[i], added, atol=1e-10)
        rhs = balance_system(robot, robot.state(q), F)[1]
        np.testing.assert_allclose(np.array(nlp_rhs(q)).ravel(), rhs, atol=1e-10)


# --- README: the blind virtual-work form -------------------------------------------------------


def test_readme_blind_statics_example() -> None:
    """README, "Statics": base sideways (`--mount sideways`) at the rest pose, the paper-coordinate
    form J_Lᵀ T = -∇V calls four equal 302.5 N shoulder tensions feasible, blind to the gravity
    torque about the shoulder's tilt axis (its θm row reads 0 = 0 at θb = 0); 1e-6 rad away, where
    it sees, the shoulder needs 40.04 N to 564.96 N, and the ball-joint rows give that at q = 0."""
    robot = paper_arm_robot().with_mount(parse_mount("sideways"))
    rest, near = np.zeros(7), np.array([0.0, 0.0, 1e-6, 0.0, 0.0, 0.0, 0.0])

    def naive(q: np.ndarray):
        return robot.tension_solver.solve(robot.cables.jacobian(robot.state(q)), -robot.gravity(q))

    blind = naive(rest)
    assert blind.feasible
    np.testing.assert_allclose(blind.tensions[:4], 302.5, atol=1e-9)
    seen = naive(near)
    assert seen.tensions[:4].min() == pytest.approx(40.04, abs=0.01)
    assert seen.tensions[:4].max() == pytest.approx(564.96, abs=0.01)
    right = solve_tensions(robot, rest)
    np.testing.assert_allclose(right.tensions[:4], [302.5, 40.0422, 302.5, 564.9578], atol=1e-4)
    np.testing.assert_allclose(right.tensions[:4], seen.tensions[:4], atol=1e-3)
    # The margins: the blind form's 264.05 N against the 35.04 N that is really there.
    assert blind.margin_n == pytest.approx(264.048, abs=1e-3)
    assert right.margin_n == pytest.approx(35.042, abs=1e-3)
