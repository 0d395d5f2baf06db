"""The CasADi expressions agree with Pinocchio to 1e-10 on random configurations."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest
from conftest import PANDA_URDF, SHARE

from tendonplan.errors import RobotModelError
from tendonplan.robot import Robot, paper_arm_robot
from tendonplan.robot.statics import balance_system
from tendonplan.robot.symbolic import SymbolicModel, base_frame_expressions, robot_expressions

TOL = 1e-10


def _random_se3(rng: np.random.Generator) -> pin.SE3:
    return pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(scale=0.3, size=3))


def _random_tree(rng: np.random.Generator) -> pin.Model:
    """A branching tree of aligned and unaligned revolute and prismatic joints, fixed frames."""
    model = pin.Model()
    makers = [
        lambda: pin.JointModelRevoluteUnaligned(*(rng.normal(size=3))),
        lambda: pin.JointModelPrismaticUnaligned(*(rng.normal(size=3))),
        pin.JointModelRX,
        pin.JointModelRY,
        pin.JointModelRZ,
        pin.JointModelPX,
        pin.JointModelPY,
        pin.JointModelPZ,
    ]
    for i in range(9):
        parent = 0 if i == 0 else int(rng.integers(max(0, i - 2), i + 1))
        joint = makers[i % len(makers)]()
        jid = model.addJoint(parent, joint, _random_se3(rng), f"j{i}")
        inertia = pin.Inertia(rng.uniform(0.1, 2.0), rng.normal(scale=0.2, size=3), np.eye(3) * 0.01)
        model.appendBodyToJoint(jid, inertia, pin.SE3.Identity())
        model.addFrame(pin.Frame(f"link{i}", jid, 0, _random_se3(rng), pin.FrameType.BODY))
        model.addFrame(
            pin.Frame(
                f"fixed{i}",
                jid,
                model.getFrameId(f"link{i}"),
                _random_se3(rng),
                pin.FrameType.FIXED_JOINT,
            )
        )
    model.gravity = pin.Motion(np.r_[rng.normal(size=3), 0.0, 0.0, 0.0])
    return model


def _panda() -> pin.Model:
    return pin.buildModelFromUrdf(str(PANDA_URDF))


def _cases() -> list[tuple[str, pin.Model, np.ndarray]]:
    rng = np.random.default_rng(1)
    tree = _random_tree(rng)
    panda = _panda()
    return [
        ("tree-identity", tree, np.eye(tree.nq)),
        ("tree-coupled", tree, rng.normal(size=(tree.nq, 5))),
        ("panda", panda, np.eye(panda.nq)),
    ]


@pytest.mark.parametrize(("name", "model", "E"), _cases(), ids=lambda c: c if isinstance(c, str) else "")
def test_against_pinocchio(name: str, model: pin.Model, E: np.ndarray) -> None:
    sym = SymbolicModel(model, E)
    data = model.createData()
    rng = np.random.default_rng(2)
    frames = [f.name for f in model.frames][1:]
    anchors = [(frames[k], rng.normal(size=3)) for k in rng.integers(0, len(frames), size=5)]
    cables = [anchors[:2], anchors[1:5]]
    outputs: dict[str, ca.SX] = {"grad_V": sym.gravity(), "points": sym.points(anchors)}
    outputs["L"] = sym.cable_lengths(cables)
    outputs["J_L"] = ca.jacobian(outputs["L"], sym.q)
    for f in frames:
        R, p = sym.frame_pose(f)
        outputs[f"R_{f}"], outputs[f"p_{f}"] = R, p
        outputs[f"J6_{f}"] = sym.frame_jacobian(f)
    outputs["J3_point"] = sym.position_jacobian(*anchors[0])
    fn = sym.function("all", outputs)
    for _ in range(10):
        q = rng.uniform(-2.0, 2.0, size=sym.nq)
        qu = E @ q
        out = {k: np.array(v) for k, v in zip(outputs, fn(q), strict=True)}
        pin.forwardKinematics(model, data, qu)
        pin.updateFramePlacements(model, data)
        pin.computeJointJacobians(model, data, qu)

        def point_jacobian(frame: str, xyz: np.ndarray) -> np.ndarray:
            fid = model.getFrameId(frame)
            J = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
            r = data.oMf[fid].rotation @ xyz
            return (J[:3] - pin.skew(r) @ J[3:]) @ E

        for f in frames:
            fid = model.getFrameId(f)
            np.testing.assert_allclose(out[f"R_{f}"], data.oMf[fid].rotation, atol=TOL)
            np.testing.assert_allclose(out[f"p_{f}"].ravel(), data.oMf[fid].translation, atol=TOL)
            J6 = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED) @ E
            np.testing.assert_allclose(out[f"J6_{f}"], J6, atol=TOL)
        pts = np.array([data.oMf[model.getFrameId(f)] * xyz for f, xyz in anchors]).T
        np.testing.assert_allclose(out["points"], pts, atol=TOL)
        np.testing.assert_allclose(out["J3_point"], point_jacobian(*anchors[0]), atol=TOL)
        g = pin.computeGeneralizedGravity(model, data, qu)
        np.testing.assert_allclose(out["grad_V"].ravel(), E.T @ g, atol=TOL)
        for c, cable in enumerate(cables):
            P = np.array([data.oMf[model.getFrameId(f)] * xyz for f, xyz in cable])
            seg = np.diff(P, axis=0)
            norms = np.linalg.norm(seg, axis=1)
            assert out["L"][c, 0] == pytest.approx(norms.sum(), abs=TOL)
            JL = sum(
                (seg[k] / norms[k]) @ (point_jacobian(*cable[k + 1]) - point_jacobian(*cable[k]))
                for k in range(len(seg))
            )
            np.testing.assert_allclose(out["J_L"][c], JL, atol=TOL)


def _check_robot(robot: Robot, configurations: np.ndarray) -> None:
    fn = robot_expressions(robot).functions()
    for q in configurations:
        state = robot.state(q)
        p, R, J, L, JL, g = (np.array(v) for v in fn(q))
        np.testing.assert_allclose(p.ravel(), state.tip_position, atol=TOL)
        np.testing.assert_allclose(R, state.world_T_tip.rotation, atol=TOL)
        np.testing.assert_allclose(J, state.position_jacobian(), atol=TOL)
        np.testing.assert_allclose(g.ravel(), robot.gravity(q), atol=TOL)
        if robot.cables is None:
            assert L.size == 0 and JL.size == 0
        else:
            L_ref, JL_ref = robot.cables.lengths_and_jacobian(state)
            np.testing.assert_allclose(L.ravel(), L_ref, atol=TOL)
            np.testing.assert_allclose(JL, JL_ref, atol=TOL)


def test_panda_robot_with_mount() -> None:
    mount = pin.SE3(pin.rpy.rpyToMatrix(0.3, -0.2, 1.0), np.array([0.5, -1.0, 0.2]))
    robot = Robot.from_urdf(
        PANDA_URDF,
        package_dirs=[str(SHARE)],
        tip_frame="panda_hand_tcp",
        locked_joints={"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0},
        mount=mount,
    )
    _check_robot(robot, robot.random_q(10, np.random.default_rng(3)))


def test_paper_arm_against_robot_and_reference() -> None:
    robot = paper_arm_robot()
    _check_robot(robot, robot.random_q(10, np.random.default_rng(4)))
    fn = robot_expressions(robot).functions()
    q = np.radians([30, -20, 40, 90, -45, 10, 35])
    p, _, J, L, _, g = (np.array(v).ravel() for v in fn(q))
    np.testing.assert_allclose(p, [0.416555, -0.027075, 0.647093], atol=1e-6)
    L_ref = [0.134966, 0.157369, 0.186858, 0.185491, 0.15, 0.05, 0.147515, 0.179857, 0.184196]
    np.testing.assert_allclose(L[:9], L_ref, atol=1e-6)
    np.testing.assert_allclose(g, [1.42629, -1.42629, -11.64947, -2.38506, 0.21762, 0, -1.46804], atol=1e-5)
    sigma = np.linalg.svd(J.reshape(3, 7), compute_uv=False)[-1]
    assert sigma == pytest.approx(0.315294, abs=1e-6)


def test_rejects_unknown_frame_and_joint() -> None:
    sym = SymbolicModel(_panda())
    with pytest.raises(RobotModelError, match="nope"):
        sym.frame_pose("nope")
    model = pin.Model()
    model.addJoint(0, pin.JointModelSpherical(), pin.SE3.Identity(), "ball")
    with pytest.raises(RobotModelError):
        SymbolicModel(model)


def test_balance_rows_equal_statics_balance_system() -> None:
    """The NLP's statics rows are `balance_system`'s, ball joints included, at θb = 0 too."""
    mount = pin.SE3(pin.rpy.rpyToMatrix(0.2, -0.4, 0.9), np.array([5.0, 0.3, 0.4]))
    rng = np.random.default_rng(5)
    for robot in (paper_arm_robot(), paper_arm_robot().with_mount(mount)):
        ex = robot_expressions(robot)
        fn, kinematics = ex.balance_function(), ex.functions()
        for k in range(12):
            q = robot.random_q(1, rng)[0]
            if k % 2 == 0:
                q[2] = 0.0  # shoulder θb = 0: θm1 and θr1 turn about the same axis
            if k % 3 == 0:
                q[6] = 0.0  # wrist θb = 0
            F = rng.normal(scale=5.0, size=3)
            A, rhs = (np.array(v) for v in fn(q, F))
            A_ref, rhs_ref = balance_system(robot, robot.state(q), F)
            np.testing.assert_allclose(A, A_ref, atol=TOL)
            np.testing.assert_allclose(rhs.ravel(), rhs_ref, atol=TOL)
            if k % 2 == 0:
                # The coordinate rows go blind there, the torque rows do not.
                J_L = np.array(kinematics(q)[4])
                assert np.linalg.matrix_rank(J_L[:4, :3], tol=1e-9) == 2
                assert np.linalg.matrix_rank(A[:4, :3], tol=1e-9) == 3


def test_base_frame_rows_with_gravity_as_a_parameter() -> None:
    """One set of base-frame expressions, gravity a symbol, gives `balance_system` of the robot
    mounted anywhere: the carrier pose only turns the tip force and gravity into the base frame."""
    base = paper_arm_robot()
    g = ca.SX.sym("g", 3)
    ex = base_frame_expressions(base, g)
    F_sym = ca.SX.sym("F", 3)
    fn = ca.Function("rows", [ex.q, g, F_sym],
                     [ex.balance_jacobian, ex.balance_load + ca.mtimes(ex.balance_force, F_sym),
                      ex.tip_position])
    rng = np.random.default_rng(8)
    for tilt in (0.0, np.pi / 4, -np.pi / 2, np.pi):
        mount = pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, 0.7) @ pin.rpy.rpyToMatrix(tilt, 0.0, 0.0),
                        np.array([3.0, -0.2, 0.6]))
        robot = base.with_mount(mount)
        for _ in range(4):
            q = robot.random_q(1, rng)[0]
            F = rng.normal(scale=5.0, size=3)  # world
            A, rhs, tip = (np.array(v) for v in fn(q, robot.model.gravity.linear, mount.rotation.T @ F))
            A_ref, rhs_ref = balance_system(robot, robot.state(q), F)
            np.testing.assert_allclose(A, A_ref, atol=TOL)
            np.testing.assert_allclose(rhs.ravel(), rhs_ref, atol=TOL)
            np.testing.assert_allclose(mount.act(tip.ravel()), robot.state(q).tip_position, atol=TOL)
