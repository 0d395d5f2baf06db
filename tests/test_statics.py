"""Tension feasibility: exact interval path against the LP path, equilibrium residuals."""

from __future__ import annotations

import numpy as np
import pytest

from tendonplan.robot.batch import BatchKinematics
from tendonplan.robot.routing import TensionLimits
from tendonplan.robot.statics import TensionSolver, load_rhs, solve_tensions


def _residual(robot, q, T, force=None):
    state = robot.state(q)
    J_L = robot.cables.jacobian(state)
    return np.abs(J_L.T @ T - load_rhs(robot, state, force)).max()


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
        state = paper.state(q)
        J_L = paper.cables.jacobian(state)
        rhs = load_rhs(paper, state)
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
    state = paper.state(q)
    result = tight.solve(paper.cables.jacobian(state), load_rhs(paper, state))
    assert not result.feasible
    assert "cable" in result.reason and result.margin_n < 0


def test_batch_matches_single(paper, rng) -> None:
    bk = BatchKinematics(paper)
    Q = paper.random_q(200, rng)
    st = bk.placements(Q)
    _, J_L = bk.cable_lengths_and_jacobian(st)
    feasible, margin, _ = paper.tension_solver.solve_batch(J_L, -bk.gravity_gradient(st))
    for i, q in enumerate(Q):
        single = solve_tensions(paper, q)
        assert feasible[i] == single.feasible
        if single.tensions is not None:
            assert margin[i] == pytest.approx(single.margin_n, rel=1e-9, abs=1e-9)


def test_degenerate_block_falls_back_to_lp(paper) -> None:
    """At θb = 0 the shoulder block loses rank (2-D null space): the LP must still balance it."""
    q = np.array([0.3, 0.2, 0.0, 0.6, 0.1, -0.2, 0.4])
    result = solve_tensions(paper, q)
    lp = solve_tensions(paper, q, method="lp")
    assert result.feasible == lp.feasible
    assert result.residual < 1e-9
