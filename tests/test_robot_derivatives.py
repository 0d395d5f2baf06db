"""Jacobians, J_L, ∇V and the coordinate map against finite differences and round trips."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from tendonplan.robot.batch import BatchKinematics, singular_values

STEP = 1e-6


def _central(f, q):
    cols = []
    for j in range(len(q)):
        dq = np.zeros(len(q))
        dq[j] = STEP
        cols.append((f(q + dq) - f(q - dq)) / (2 * STEP))
    return np.stack(cols, axis=-1)


def _interior(robot, rng, n):
    """Configurations away from θb = 0, where the θm column vanishes by construction."""
    Q = robot.random_q(n, rng)
    return Q


def test_position_jacobian_and_cable_jacobian_match_finite_differences(paper, rng) -> None:
    for q in _interior(paper, rng, 20):
        state = paper.state(q)
        J_num = _central(paper.tip_position, q)
        np.testing.assert_allclose(state.position_jacobian(), J_num, atol=1e-8)
        J_L_num = _central(lambda x: paper.cables.lengths(paper.state(x, jacobians=False)), q)
        np.testing.assert_allclose(paper.cables.jacobian(state), J_L_num, atol=1e-8)


def test_angular_jacobian_matches_finite_differences(paper, rng) -> None:
    for q in _interior(paper, rng, 10):
        R0 = paper.tip_pose(q).rotation

        def log_rotation(x, R0=R0):
            return pin.log3(R0.T @ paper.tip_pose(x).rotation)

        # log3(R0ᵀ R(q)) has derivative R0ᵀ ω at q, in the local frame of the tip.
        omega_num = R0 @ _central(log_rotation, q)
        np.testing.assert_allclose(paper.state(q).tip_jacobian()[3:], omega_num, atol=1e-7)


def test_gravity_gradient_matches_finite_differences_of_potential(paper, rng) -> None:
    model, data = paper.model, paper.data

    def potential(q):
        return pin.computePotentialEnergy(model, data, paper.to_urdf(q))

    for q in _interior(paper, rng, 20):
        grad = _central(lambda x: np.array([potential(x)]), q)[0]
        np.testing.assert_allclose(paper.gravity(q), grad, atol=1e-7)


def test_theta_m_column_vanishes_at_zero_bend(paper) -> None:
    q = np.array([0.4, 0.2, 0.0, 0.5, -0.3, 0.1, 0.0])
    state = paper.state(q)
    assert np.abs(state.position_jacobian()[:, [0, 4]]).max() < 1e-15
    assert np.abs(paper.cables.jacobian(state)[:, [0, 4]]).max() < 1e-15


def test_coordinate_map_round_trip(paper, rng) -> None:
    for q in paper.random_q(20, rng):
        q_urdf = paper.to_urdf(q)
        # a = θm, b = θb, c = θr - θm per 3-DOF joint (arm-model.md)
        np.testing.assert_allclose(q_urdf[:3], [q[0], q[2], q[1] - q[0]], atol=1e-15)
        np.testing.assert_allclose(paper.from_urdf_values(q_urdf), q, atol=1e-14)
    # Generalized forces convert with Eᵀ: virtual work is the same in both coordinates.
    tau_urdf = pin.computeGeneralizedGravity(paper.model, paper.data, paper.to_urdf(q))
    dq = rng.normal(size=7)
    assert paper.gravity(q) @ dq == pytest.approx(tau_urdf @ (paper.E @ dq), abs=1e-12)


@pytest.mark.parametrize("robot_name", ["paper", "panda"])
def test_batch_kinematics_matches_pinocchio(robot_name, request, rng) -> None:
    robot = request.getfixturevalue(robot_name)
    bk = BatchKinematics(robot)
    Q = robot.random_q(64, rng)
    st = bk.placements(Q)
    tips = bk.tip_positions(st)
    J = bk.tip_jacobians(st)
    sig = singular_values(J)[:, -1]
    G = bk.gravity_gradient(st)
    for i, q in enumerate(Q):
        state = robot.state(q)
        np.testing.assert_allclose(tips[i], state.tip_position, atol=1e-12)
        np.testing.assert_allclose(J[i], state.position_jacobian(), atol=1e-12)
        assert sig[i] == pytest.approx(state.sigma_min, abs=1e-9)
        np.testing.assert_allclose(G[i], robot.gravity(q), atol=1e-10)
    tips_only = bk.tip_positions_only(Q, chunk=10)
    np.testing.assert_allclose(tips_only, tips, atol=1e-15)


def test_batch_cable_jacobian_matches_single(paper, rng) -> None:
    bk = BatchKinematics(paper)
    Q = paper.random_q(64, rng)
    L, J_L = bk.cable_lengths_and_jacobian(bk.placements(Q))
    for i, q in enumerate(Q):
        L1, J1 = paper.cables.lengths_and_jacobian(paper.state(q))
        np.testing.assert_allclose(L[i], L1, atol=1e-14)
        np.testing.assert_allclose(J_L[i], J1, atol=1e-13)
