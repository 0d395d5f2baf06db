"""Tension feasibility: exact interval path against the LP path, equilibrium residuals."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from tendonplan.robot.batch import BatchKinematics
from tendonplan.robot.routing import TensionLimits
from tendonplan.robot.statics import (
    TensionSolver,
    balance_system,
    line_max_margin,
    null_vectors,
    solve_tensions,
)

SIDEWAYS = pin.SE3(pin.utils.rpyToMatrix(np.pi / 2, 0.0, 0.0), np.zeros(3))


def _q_system(robot, state, force=None):
    """J_L and -∇V + Jᵀ F in paper coordinates: the model page's form of the statics."""
    rhs = -robot.gravity(state.q)
    if force is not None:
        rhs = rhs + state.position_jacobian().T @ force
    return robot.cables.jacobian(state), rhs


def _residual(robot, q, T, force=None):
    """|J_Lᵀ T + ∇V - Jᵀ F| in paper coordinates."""
    J_L, rhs = _q_system(robot, robot.state(q), force)
    return np.abs(J_L.T @ T - rhs).max()


def test_exact_and_lp_paths_agree_and_balance(paper, rng) -> None:
    n_feasible = 0
    for q in paper.random_q(150, rng):
        exact = solve_tensions(paper, q)
        lp = solve_tensions(paper, q, method="lp")
        assert exact.feasible == lp.feasible
        if exact.tensions is not None and np.isfinite(lp.margin_n):
            assert exact.margin_n == pytest.approx(lp.margin_n, abs=1e-6)
        if exact.feasible:
            n_feasible += 1
            T = exact.tensions
            lim = paper.tension
            assert T.min() >= lim.min_n - 1e-9 and T.max() <= lim.max_n + 1e-9
            # |J_Lᵀ T + ∇V - Jᵀ F| with F = 0
            assert _residual(paper, q, T) < 1e-9
            assert _residual(paper, q, lp.tensions) < 1e-7
    # arm-model.md: with the defaults about a quarter of uniform samples are infeasible.
    assert 0.6 < n_feasible / 150 < 0.9


def test_residual_with_external_force(paper) -> None:
    q = np.radians([-50, 55, -25, -60, 20, -35, 50])
    force = np.array([1.0, -2.0, -5.0])
    result = solve_tensions(paper, q, force)
    assert result.feasible
    assert _residual(paper, q, result.tensions, force) < 1e-9
    assert result.residual < 1e-9


def test_max_margin_is_optimal_on_the_line(paper, rng) -> None:
    """No point of the one-dimensional solution set has a larger margin than the one returned."""
    lim = paper.tension
    for q in paper.random_q(20, rng):
        J_L, rhs = balance_system(paper, paper.state(q))
        result = paper.tension_solver.solve(J_L, rhs)
        if result.tensions is None:
            continue
        block = paper.tension_solver.blocks[0]
        A = J_L[block.cables][:, block.coords].T
        n = np.linalg.svd(A)[2][-1]
        T0 = result.tensions[block.cables]
        for lam in np.linspace(-50, 50, 201):
            T = T0 + lam * n
            margin = np.minimum(T - lim.min_n, lim.max_n - T).min()
            block_margin = np.minimum(T0 - lim.min_n, lim.max_n - T0).min()
            assert margin <= block_margin + 1e-9


def test_elbow_at_ninety_degrees_cannot_hold_gravity(paper) -> None:
    q = np.radians([30, -20, 40, 90, -45, 10, 35])
    result = solve_tensions(paper, q)
    assert not result.feasible and result.tensions is None
    assert "alpha" in result.reason


def test_slack_cable_is_reported(paper) -> None:
    lim = paper.tension
    tight = TensionSolver(paper.cables.structure, TensionLimits(lim.min_n, 60.0, lim.stiffness_n_per_m),
                          paper.coordinate_names)
    q = np.radians([-50, 55, -25, -60, 20, -35, 50])
    result = tight.solve(*balance_system(paper, paper.state(q)))
    assert not result.feasible
    assert "cable" in result.reason and result.margin_n < 0


def test_batch_matches_single(paper, rng) -> None:
    bk = BatchKinematics(paper)
    Q = paper.random_q(200, rng)
    feasible, margin, _ = paper.tension_solver.solve_batch(*bk.balance_system(bk.placements(Q)))
    for i, q in enumerate(Q):
        single = solve_tensions(paper, q)
        assert feasible[i] == single.feasible
        if single.tensions is not None:
            assert margin[i] == pytest.approx(single.margin_n, rel=1e-9, abs=1e-9)


def test_degenerate_block_falls_back_to_lp(paper) -> None:
    """At θb = 0 the paper-coordinate shoulder block loses rank (2-D null space) and the exact
    path hands it to the LP; the ball-joint rows keep it full rank (closed form). Both agree."""
    q = np.array([0.3, 0.2, 0.0, 0.6, 0.1, -0.2, 0.4])
    solver, block = paper.tension_solver, paper.tension_solver.blocks[0]
    J_q, rhs_q = _q_system(paper, paper.state(q))
    assert np.linalg.matrix_rank(J_q[block.cables][:, block.coords], tol=1e-9) == 2
    fallback, lp_q = solver.solve(J_q, rhs_q), solver.solve_lp(J_q, rhs_q)
    assert fallback.feasible == lp_q.feasible
    assert fallback.margin_n == pytest.approx(lp_q.margin_n, abs=1e-6)
    assert fallback.residual < 1e-9
    J_L, _ = balance_system(paper, paper.state(q))
    assert np.linalg.matrix_rank(J_L[block.cables][:, block.coords], tol=1e-9) == 3
    result, lp = solve_tensions(paper, q), solve_tensions(paper, q, method="lp")
    assert result.feasible == lp.feasible
    assert result.margin_n == pytest.approx(lp.margin_n, abs=1e-6)
    assert result.residual < 1e-9


def test_ball_joint_rows_have_the_same_solutions_as_paper_coordinates(paper, rng) -> None:
    """Away from θb = 0 the torque rows and the q rows admit the same tensions."""
    force = np.array([2.0, -1.0, -4.0])
    for q in paper.random_q(100, rng):
        state = paper.state(q)
        ours = paper.tension_solver.solve(*balance_system(paper, state, force))
        page = paper.tension_solver.solve(*_q_system(paper, state, force))
        assert ours.feasible == page.feasible
        if ours.tensions is not None and page.tensions is not None:
            np.testing.assert_allclose(ours.tensions, page.tensions, atol=1e-6)
            assert _residual(paper, q, ours.tensions, force) < 1e-9


def test_zero_bend_balances_every_torque(paper) -> None:
    """At θb1 = 0 the q rows miss a torque; the ball rows keep the answer continuous."""
    side = paper.with_mount(SIDEWAYS)
    at_zero = solve_tensions(side, np.zeros(7))
    nearby = solve_tensions(side, np.array([0.0, 0.0, 1e-6, 0.0, 0.0, 0.0, 0.0]))
    np.testing.assert_allclose(at_zero.tensions, nearby.tensions, atol=1e-3)
    assert at_zero.margin_n == pytest.approx(nearby.margin_n, abs=1e-3)
    # The paper-coordinate form would call the four shoulder cables equal (302.5 N): it is blind
    # to the gravity torque about the shoulder's tilt axis there.
    blind = side.tension_solver.solve(*_q_system(side, side.state(np.zeros(7))))
    assert np.ptp(blind.tensions[:4]) < 1e-9 and np.ptp(at_zero.tensions[:4]) > 100.0


def _special_rows(robot, rng, n):
    Q = robot.random_q(n, rng)
    Q[:5, 3] = np.pi / 2  # elbow cables without moment arm
    Q[5:10, 2] = 0.0  # shoulder at zero bend
    Q[10:15, 6] = 0.0  # wrist at zero bend
    return Q


@pytest.mark.parametrize("mount", [None, SIDEWAYS])
def test_batch_balance_system_and_tension_test_equal_single(paper, rng, mount) -> None:
    robot = paper if mount is None else paper.with_mount(mount)
    bk = BatchKinematics(robot)
    force = np.array([3.0, -2.0, -4.9])
    Q = _special_rows(robot, rng, 300)
    J_L, rhs = bk.balance_system(bk.placements(Q), force)
    feasible, margin, _ = robot.tension_solver.solve_batch(J_L, rhs)
    assert 0.3 < feasible.mean() < 0.95
    for i, q in enumerate(Q):
        J1, r1 = balance_system(robot, robot.state(q), force)
        np.testing.assert_allclose(J_L[i], J1, atol=1e-12)
        np.testing.assert_allclose(rhs[i], r1, atol=1e-10)
        lp = robot.tension_solver.solve_lp(J1, r1)
        assert feasible[i] == lp.feasible
        if np.isfinite(lp.margin_n):
            assert margin[i] == pytest.approx(lp.margin_n, rel=1e-7, abs=1e-6)


def test_null_vectors_and_closed_form_margin(rng) -> None:
    for k in (1, 2, 3):
        A = rng.normal(size=(200, k, k + 1))
        n = null_vectors(A)
        assert np.abs(np.einsum("nij,nj->ni", A, n)).max() < 1e-12
        np.testing.assert_allclose(np.einsum("ni,ni->n", n, n), np.linalg.det(A @ A.transpose(0, 2, 1)))
    Tp, nvec = rng.uniform(-100, 700, size=(500, 4)), rng.normal(size=(500, 4))
    lam, margin = line_max_margin(Tp, nvec, 5.0, 600.0)

    def f(x: np.ndarray) -> np.ndarray:  # the margin along the line, a concave function of λ
        T = Tp + x[:, None] * nvec
        return np.minimum(T - 5.0, 600.0 - T).min(axis=1)

    np.testing.assert_allclose(f(lam), margin, atol=1e-9)
    # Concave, so a local maximum is the global one: no step either way does better.
    for step in (1e-6, 1e-3, 1.0, 100.0):
        assert np.all(f(lam + step) <= margin + 1e-9) and np.all(f(lam - step) <= margin + 1e-9)
