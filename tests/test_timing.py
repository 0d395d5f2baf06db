"""Timing: the tension rows against the statics, the zonotope against an LP, every limit met at
the samples and at least one active (time-optimal, not slow), the Panda through the same code."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog

from tendonplan.plan.timing import (
    CableModel,
    PathTimer,
    TimingParams,
    implied_accelerations,
    zonotope_facets,
    zonotope_facets_batch,
)
from tendonplan.robot import Robot
from tendonplan.robot.batch import BatchKinematics
from tendonplan.robot.statics import balance_system

# A valid polyline of the paper arm (a planner answer around the stretched-arm singularity).
WAYPOINTS = np.radians([[11.5, 17.2, 17.2, -34.4, 20.0, 0.0, 0.0],
                        [30.0, 17.2, -17.2, 10.0, 10.0, 10.0, 0.0],
                        [30.0, 17.2, -17.2, 34.4, 0.0, 10.0, 0.0]])


@pytest.fixture(scope="module")
def timed(paper):
    result = PathTimer(paper).time(WAYPOINTS)
    assert result.timed, result.reason
    return result.trajectory


def test_static_rows_are_the_statics_rows(paper) -> None:
    """At rest, the RNEA rows equal balance_system's right-hand side, θb = 0 included."""
    kin, model = BatchKinematics(paper), CableModel(paper)
    Q = paper.random_q(40, np.random.default_rng(0))
    Q[:5, 2] = 0.0  # the blind pose of the coordinate form: θb1 = 0
    st = kin.placements(Q)
    _, rhs = kin.balance_system(st)
    np.testing.assert_allclose(model.rows(st, 0 * Q, 0 * Q), rhs, atol=1e-9)


def test_dynamic_rows_are_linear_in_acceleration_and_quadratic_in_speed(paper) -> None:
    model, kin = CableModel(paper), BatchKinematics(paper)
    rng = np.random.default_rng(1)
    Q, V, A = paper.random_q(5, rng), rng.normal(size=(5, 7)), rng.normal(size=(5, 7))
    st = kin.placements(Q)
    w0, z = model.rows(st, 0 * Q, 0 * Q), 0 * Q
    np.testing.assert_allclose(model.rows(st, z, 2 * A) - w0, 2 * (model.rows(st, z, A) - w0), atol=1e-9)
    np.testing.assert_allclose(model.rows(st, 2 * V, z) - w0, 4 * (model.rows(st, V, z) - w0), atol=1e-9)


@pytest.mark.parametrize("k, m", [(1, 2), (2, 3), (3, 4), (3, 6), (4, 5)])
def test_zonotope_facets_are_exactly_the_reachable_loads(k: int, m: int) -> None:
    """{w : F w ≤ g} equals {A T : T in the box}: membership of random loads against an LP."""
    rng = np.random.default_rng(k * 10 + m)
    A = rng.normal(size=(k, m))
    lo, hi = 5.0, 600.0
    F, g = zonotope_facets(A * (hi - lo) / 2, A.sum(axis=1) * (hi + lo) / 2, 2 * 60)
    Fb, gb = zonotope_facets_batch((A * (hi - lo) / 2)[None], (A.sum(axis=1) * (hi + lo) / 2)[None], 120)
    Fb, gb = Fb[0], gb[0]
    inside = 0
    spread = hi - lo  # tensions up to 40 % outside the box: loads on both sides of the facets
    for T in rng.uniform(lo - 0.4 * spread, hi + 0.4 * spread, size=(300, m)):
        w = A @ T
        lp = linprog(np.zeros(m), A_eq=A, b_eq=w, bounds=[(lo, hi)] * m, method="highs")
        polytope = bool(np.all(F @ w <= g + 1e-7 * np.abs(g).max()))
        assert polytope == (lp.status == 0), (w, lp.status)
        assert polytope == bool(np.all(Fb @ w <= gb + 1e-7 * np.abs(gb).max()))  # the batch form
        inside += polytope
    assert 30 < inside < 270  # both answers were asked often


def test_a_flat_zonotope_keeps_its_equalities() -> None:
    """The elbow at α = 90°: both cables' moment arms vanish, so only w = 0 is reachable."""
    F, g = zonotope_facets(np.zeros((1, 2)), np.zeros(1), 4)
    assert np.all(F @ np.zeros(1) <= g) and not np.all(F @ np.array([1e-6]) <= g)
    G = np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 1.0], [0.0, 0.0, 0.0]])  # in the plane z = 0
    F, g = zonotope_facets(G, np.zeros(3), 2 * 15)
    assert np.all(F @ np.array([1.9, 1.9, 0.0]) <= g + 1e-12)
    assert not np.all(F @ np.array([0.0, 0.0, 1e-6]) <= g)
    assert not np.all(F @ np.array([2.1, 0.0, 0.0]) <= g)


def test_every_limit_holds_at_the_samples_and_one_is_active(paper, timed) -> None:
    p, traj = TimingParams(), timed
    dq, t = traj.dq, traj.t_s
    ddq = np.gradient(dq, t, axis=0)
    assert np.abs(dq).max() <= p.joint_speed_rad_s * (1 + 1e-9)
    assert np.abs(ddq).max() <= p.joint_accel_rad_s2 * 1.01  # finite differences at 100 Hz
    assert np.abs(traj.cable_speeds_m_s).max() <= p.cable_speed_m_s
    ddL = np.gradient(traj.cable_speeds_m_s, t, axis=0)
    assert np.abs(ddL).max() <= p.cable_accel_m_s2 * 1.02
    limits = paper.tension
    assert traj.tensions_n.min() >= limits.min_n and traj.tensions_n.max() <= limits.max_n
    # time-optimal: along every segment some limit is reached (the joint limits, scaled by safety)
    usage = max(np.abs(dq).max() / p.joint_speed_rad_s, np.abs(ddq).max() / p.joint_accel_rad_s2,
                np.abs(traj.cable_speeds_m_s).max() / p.cable_speed_m_s)
    assert usage > 0.97 * p.safety
    np.testing.assert_allclose(traj.q[0], WAYPOINTS[0], atol=1e-12)
    np.testing.assert_allclose(traj.q[-1], WAYPOINTS[-1], atol=1e-9)
    assert np.abs(traj.dq[[0, -1]]).max() < 1e-9  # from rest, to rest


def test_exported_lengths_speeds_and_tensions_are_consistent(paper, timed) -> None:
    """L is the geometric length (against the cable model), L̇ equals finite differences of L over
    time, the tensions hold the dynamics (residual of A T = w) and Lcmd = L − T/k."""
    traj = timed
    for i in range(0, len(traj.t_s), 37):
        np.testing.assert_allclose(traj.cable_lengths_m[i], paper.cables.lengths(paper.state(traj.q[i])),
                                   atol=1e-12)
    dL = np.gradient(traj.cable_lengths_m, traj.t_s, axis=0)
    np.testing.assert_allclose(dL[1:-1], traj.cable_speeds_m_s[1:-1], atol=2e-4)
    kin, model = BatchKinematics(paper), CableModel(paper)
    st = kin.placements(traj.q)
    A, _ = kin.balance_system(st)
    # the tensions hold the dynamics at the accelerations the samples imply (central differences)
    w = model.rows(st, traj.dq, implied_accelerations(traj.t_s, traj.dq))
    assert np.abs(np.einsum("nmj,nm->nj", A, traj.tensions_n) - w).max() < 1e-6
    np.testing.assert_allclose(traj.motor_lengths_m,
                               traj.cable_lengths_m - traj.tensions_n / paper.tension.stiffness_n_per_m)


def test_cable_speed_limit_binds_when_it_is_the_tightest(paper) -> None:
    """With slow cables, the cable speed (not the joints) sets the pace, and is met."""
    params = TimingParams(cable_speed_m_s=0.01)
    traj = PathTimer(paper, params).time(WAYPOINTS).trajectory
    peak = np.abs(traj.cable_speeds_m_s).max()
    assert 0.97 * params.safety * 0.01 < peak <= 0.01
    assert np.abs(traj.dq).max() < 0.9 * params.joint_speed_rad_s


def test_tensions_bind_when_the_box_is_tight(paper) -> None:
    """Shrink the box until the dynamics matter: the timing slows down to keep the tensions in it,
    and at the samples the exact statics of the dynamic load stay feasible."""
    fast = PathTimer(paper).time(WAYPOINTS).trajectory
    tight = TimingParams(tension_margin_n=1.0, joint_speed_rad_s=10.0, joint_accel_rad_s2=50.0,
                         cable_speed_m_s=10.0, cable_accel_m_s2=50.0)
    result = PathTimer(paper, tight).time(WAYPOINTS)
    assert result.timed
    traj = result.trajectory
    assert traj.duration_s < fast.duration_s  # the looser joint limits are used
    assert np.isfinite(traj.tensions_n).all()
    lo, hi = paper.tension.min_n, paper.tension.max_n
    assert traj.tensions_n.min() >= lo - 1e-6 and traj.tensions_n.max() <= hi + 1e-6


def test_panda_without_cables(panda: Robot) -> None:
    W = np.array([[0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8], [0.5, -0.2, 0.3, -1.5, 0.2, 1.8, 0.5]])
    result = PathTimer(panda).time(W)
    assert result.timed and result.trajectory.n_cables == 0
    assert np.abs(result.trajectory.dq).max() <= 1.0 + 1e-9


def test_a_state_no_tension_holds_is_infeasible(paper) -> None:
    """Through α = 90° the elbow has no moment arm: no timing exists, and it says which segment."""
    W = np.array([[0.3, 0.4, -0.5, 1.2, 0.2, 0.1, 0.3], [0.3, 0.4, -0.5, 1.8, 0.2, 0.1, 0.3]])
    result = PathTimer(paper).time(W)
    assert not result.timed and result.reason.startswith("segment 0:")
    q90 = np.array([0.3, 0.4, -0.5, np.pi / 2, 0.2, 0.1, 0.3])
    assert not paper.tension_solver.solve_lp(*balance_system(paper, paper.state(q90))).feasible


def test_cable_grid_is_never_another_paths(paper) -> None:
    """The grid cache compares the path itself: a freed path's id, reused by the next, once gave
    the next segment the previous one's cable data."""
    import toppra

    model, grid = CableModel(paper), np.linspace(0.0, 1.0, 11)
    for k in range(20):  # new paths in a loop: CPython hands freed ids out again
        path = toppra.SplineInterpolator([0.0, 1.0], np.vstack([WAYPOINTS[0], WAYPOINTS[1] * (1 + 0.01 * k)]))
        fresh = CableModel(paper).grid(path, grid)
        np.testing.assert_array_equal(model.grid(path, grid).L_s, fresh.L_s)


def test_the_sample_check_alone_keeps_a_limit_breaking_timing_from_being_timed(paper) -> None:
    """With no tension margin TOPPRA rides the box at its grid points and overshoots between them.
    The timer's own sample check (not the independent checker) must refuse that: with the check
    switched off the same timing comes back 'timed' with infeasible samples."""
    params = TimingParams(grid_points=6, safety=1.0, tension_margin_n=0.0, joint_speed_rad_s=10.0,
                          joint_accel_rad_s2=50.0, cable_speed_m_s=10.0, cable_accel_m_s2=50.0)
    W = WAYPOINTS[:2]
    checked = PathTimer(paper, params).time(W)
    assert not checked.timed and "break a limit between the grid points" in checked.reason
    assert "grids up to 48 intervals" in checked.reason
    blind = PathTimer(paper, params)
    blind._within_limits = lambda seg: True  # the layer under test, removed
    traj = blind.time(W).trajectory
    kin = BatchKinematics(paper)
    st = kin.placements(traj.q)
    A, _ = kin.balance_system(st)
    w = CableModel(paper).rows(st, traj.dq, implied_accelerations(traj.t_s, traj.dq))
    feasible, margin, _ = paper.tension_solver.solve_batch(A, w)
    assert not feasible.all() and margin.min() < -1.0
