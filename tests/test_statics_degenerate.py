"""Degenerate statics: the exact interval test, the LP and the batch path give one answer.

Cases: no gravity, no mass, a pure tip force, forces of 1e-300, 1e20 and 1e308 N, rank-deficient
poses (elbow at ±90°, θb = 0, the rest pose), and the base sideways or upside down. Where a
reference number is known by hand it is asserted too.
"""

from __future__ import annotations

import functools
import itertools
import math
import warnings

import numpy as np
import pinocchio as pin
import pytest

from tendonplan.errors import UserInputError
from tendonplan.robot import PaperArmParams, Robot, paper_arm_robot
from tendonplan.robot.arm import PaperArmMasses
from tendonplan.robot.batch import BatchKinematics
from tendonplan.robot.statics import TensionResult, balance_system, solve_tensions

MARGIN_ABS_N = 1e-6
# Past 1 kN of deficit the tensions are ≥ 1 kN and differ in their last digits only: compare
# relatively there (the ulp of 1e21 N is 1.3e5 N, so an absolute 1e-6 N would ask for more digits
# than a float has).
MARGIN_REL = 1e-9
RESIDUAL_N_M = 1e-9
D = math.radians


def _rot(axis: str, deg: float) -> pin.SE3:
    return pin.SE3(pin.utils.rotate(axis, D(deg)), np.zeros(3))


def _massless() -> Robot:
    return paper_arm_robot(PaperArmParams(masses=PaperArmMasses(*[0.0] * 7)))


def _zero_gravity() -> Robot:
    robot = paper_arm_robot().with_mount(pin.SE3.Identity())  # a copy: the shared robot keeps g
    robot.model.gravity = pin.Motion.Zero()
    return robot


ROBOTS = {
    "upright": paper_arm_robot,
    "massless": _massless,
    "zero-g": _zero_gravity,
    "sideways-x": lambda: paper_arm_robot().with_mount(_rot("x", 90)),
    "sideways-y": lambda: paper_arm_robot().with_mount(_rot("y", 90)),
    "inverted": lambda: paper_arm_robot().with_mount(_rot("x", 180)),
    "massless-sideways": lambda: _massless().with_mount(_rot("x", 90)),
}

BENT = [D(10), D(5), D(20)], [D(-15), D(10), D(25)]  # shoulder and wrist of the elbow poses
POSES = {
    "rest": np.zeros(7),
    "shoulder-tb0": np.radians([30, 10, 0, 40, -20, 5, 30]),
    "both-tb0": np.radians([30, 10, 0, 40, -20, 5, 0]),
    "elbow+90": np.r_[BENT[0], math.pi / 2, BENT[1]],
    "elbow-90": np.r_[BENT[0], -math.pi / 2, BENT[1]],
    "elbow-near-90": np.r_[BENT[0], math.pi / 2 - 1e-5, BENT[1]],
    "shoulder-tb1e-9": np.r_[0.0, 0.0, 1e-9, 0.0, 0.0, 0.0, 0.0],
    "ref3": np.radians([-50, 55, -25, -60, 20, -35, 50]),
}

FORCES = {
    "none": None,
    "tiny": np.array([1e-300, -1e-300, 1e-300]),
    "push": np.array([3.0, -2.0, -5.0]),
    "1e20": np.array([1e20, 0.0, 0.0]),
    "1e308": np.array([1e308, -1e308, 1e308]),
    "1e308-down": np.array([0.0, 0.0, -1e308]),
}

CASES = list(itertools.product(ROBOTS, POSES, FORCES))


@functools.cache
def _robot(name: str) -> Robot:
    return ROBOTS[name]()


@functools.cache
def _batch(name: str) -> BatchKinematics:
    return BatchKinematics(_robot(name))


def _solve(robot_name: str, pose: str, force: str) -> tuple[TensionResult, TensionResult]:
    """Exact and LP answers, with every floating-point warning an error (no overflow, no NaN)."""
    robot, q, F = _robot(robot_name), POSES[pose], FORCES[force]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return solve_tensions(robot, q, F), solve_tensions(robot, q, F, method="lp")


def _assert_margins_equal(a: float, b: float) -> None:
    assert not (math.isnan(a) or math.isnan(b))
    if math.isinf(a) or math.isinf(b):
        assert a == b == -math.inf
    else:
        assert a == pytest.approx(b, abs=MARGIN_ABS_N, rel=MARGIN_REL)


def _residual(robot: Robot, q: np.ndarray, F: np.ndarray | None, T: np.ndarray) -> float:
    J_L, rhs = balance_system(robot, robot.state(q), F)
    return float(np.abs(J_L.T @ T - rhs).max())


@pytest.mark.parametrize(("robot_name", "pose", "force"), CASES)
def test_exact_and_lp_agree(robot_name: str, pose: str, force: str) -> None:
    exact, lp = _solve(robot_name, pose, force)
    assert exact.feasible == lp.feasible
    _assert_margins_equal(exact.margin_n, lp.margin_n)
    lim = _robot(robot_name).tension
    for res in (exact, lp):
        if res.feasible:
            assert res.margin_n >= 0.0 and res.reason == ""
            assert lim.min_n <= res.tensions.min() and res.tensions.max() <= lim.max_n
            r = _residual(_robot(robot_name), POSES[pose], FORCES[force], res.tensions)
            assert r < RESIDUAL_N_M
        else:
            assert res.margin_n < 0.0 and res.reason


@pytest.mark.parametrize(("robot_name", "pose", "force"), CASES)
def test_batch_agrees_with_single(robot_name: str, pose: str, force: str) -> None:
    robot, bk, q, F = _robot(robot_name), _batch(robot_name), POSES[pose], FORCES[force]
    exact, _ = _solve(robot_name, pose, force)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        J_L, rhs = bk.balance_system(bk.placements(q[None]), F)
        feasible, margin, T = robot.tension_solver.solve_batch(J_L, rhs)
    assert bool(feasible[0]) == exact.feasible
    _assert_margins_equal(float(margin[0]), exact.margin_n)
    if exact.feasible:
        assert np.abs(J_L[0].T @ T[0] - rhs[0]).max() < RESIDUAL_N_M


# --- reference values ------------------------------------------------------------------------


def _unloaded_margin(robot: Robot, q: np.ndarray) -> float:
    """Max margin with no load, by hand: each block's tensions are λ n (n its null vector, all
    entries of one sign), best where λ n_min - T_min = T_max - λ n_max; a block with no moment
    arm at all leaves its cables at mid-range, margin (T_max - T_min) / 2."""
    J_L, lim = balance_system(robot, robot.state(q))[0], robot.tension
    margins = []
    for block in robot.tension_solver.blocks:
        A = J_L[block.cables][:, block.coords].T
        if np.abs(A).max() < 1e-12:
            margins.append((lim.max_n - lim.min_n) / 2)
            continue
        n = np.linalg.svd(A)[2][-1]
        n = n * np.sign(n[0])
        assert n.min() > 0.0  # pretension alone holds the block
        lam = (lim.min_n + lim.max_n) / (n.min() + n.max())
        margins.append(lam * n.min() - lim.min_n)
    return min(margins)


@pytest.mark.parametrize("pose", POSES)
def test_massless_arm_has_no_load_and_the_pretension_margin(pose: str) -> None:
    """No mass, no force: the load is exactly zero (Pinocchio's 0/0 centre of a massless
    subtree must not leak into it as NaN) and the margin is the pretension's alone: 297.5 N,
    mid-range, where the cables are symmetric (the rest pose), less where they are not."""
    robot = _robot("massless")
    _, rhs = balance_system(robot, robot.state(POSES[pose]))
    assert np.array_equal(rhs, np.zeros(7))
    exact, lp = _solve("massless", pose, "none")
    assert exact.feasible and lp.feasible
    assert exact.margin_n == pytest.approx(_unloaded_margin(robot, POSES[pose]), abs=1e-9)
    if pose == "rest":
        assert exact.margin_n == pytest.approx(297.5, abs=1e-9)
        np.testing.assert_allclose(exact.tensions, 302.5, atol=1e-9)


def test_tiny_elbow_moment_arm_still_binds_the_tensions() -> None:
    """At α = 90° - 1e-9 rad the elbow cables' moment arms are 3e-11 and 1e-10 m, yet they fix
    T5 / T6 = L5 / L6 = (k1 + k2) / (k2 - k1) = 3: with no load the best is T6 = 151.25 N,
    T5 = 453.75 N, margin 146.25 N. HiGHS drops matrix entries below 1e-9, so the LP saw no
    elbow row and answered 230.2 N until its rows were scaled to unit norm."""
    robot = _robot("massless")
    q = np.r_[BENT[0], math.pi / 2 - 1e-9, BENT[1]]
    J_L, rhs = balance_system(robot, robot.state(q))
    exact, lp = robot.tension_solver.solve(J_L, rhs), robot.tension_solver.solve_lp(J_L, rhs)
    # One system, two solvers: they agree to rounding. The moment arm itself carries a relative
    # rounding error of about 1e-6 (a 3e-11 m difference of 0.01 m terms), hence 146.25 to 1e-3.
    assert exact.margin_n == pytest.approx(lp.margin_n, abs=1e-9)
    assert exact.margin_n == pytest.approx(146.25, abs=1e-3)
    np.testing.assert_allclose(exact.tensions[4:6], [453.75, 151.25], atol=1e-3)
    # Exactly at 90° the moment arm (1e-18 m) is below RANK_ATOL: no elbow row, mid-range.
    at_90 = solve_tensions(robot, np.r_[BENT[0], math.pi / 2, BENT[1]])
    np.testing.assert_allclose(at_90.tensions[4:6], 302.5, atol=1e-9)


@pytest.mark.parametrize("pose", POSES)
@pytest.mark.parametrize("force", ["none", "push"])
def test_zero_gravity_is_the_massless_arm(pose: str, force: str) -> None:
    """Masses without gravity load the arm exactly as no masses do (an independent oracle)."""
    a, _ = _solve("zero-g", pose, force)
    b, _ = _solve("massless", pose, force)
    assert a.feasible == b.feasible
    _assert_margins_equal(a.margin_n, b.margin_n)
    if a.feasible:
        np.testing.assert_allclose(a.tensions, b.tensions, atol=1e-9)


@pytest.mark.parametrize(("robot_name", "pose"), list(itertools.product(ROBOTS, POSES)))
def test_tiny_force_is_no_force(robot_name: str, pose: str) -> None:
    tiny, _ = _solve(robot_name, pose, "tiny")
    none, _ = _solve(robot_name, pose, "none")
    assert tiny.feasible == none.feasible
    _assert_margins_equal(tiny.margin_n, none.margin_n)


def test_huge_force_along_the_straight_arm_loads_no_joint() -> None:
    """At rest, upright, a 1e308 N push along the arm's axis has no moment about any joint (the
    links carry it): feasible at mid-range. Tilted by 1e-9 rad the same push has a 1e299 N·m
    moment: infeasible by about 1e300 N, as a finite number."""
    exact, lp = _solve("upright", "rest", "1e308-down")
    assert exact.feasible and lp.feasible
    assert exact.margin_n == pytest.approx(297.5, abs=1e-9)
    tilted, lp = _solve("upright", "shoulder-tb1e-9", "1e308-down")
    assert not tilted.feasible and -1e301 < tilted.margin_n < -1e299
    assert tilted.margin_n == pytest.approx(lp.margin_n, rel=MARGIN_REL)


@pytest.mark.parametrize("robot_name", ["upright", "sideways-x", "massless"])
def test_force_past_the_float_range_is_infeasible_with_a_reason(robot_name: str) -> None:
    """A 1e308 N sideways force needs tensions of 1e309 N: beyond the float range, so -inf and
    a reason that says so, never NaN (which compares False and once read as "feasible")."""
    exact, lp = _solve(robot_name, "ref3", "1e308")
    for res in (exact, lp):
        assert not res.feasible and res.margin_n == -math.inf and res.tensions is None
        assert "float range" in res.reason


@pytest.mark.parametrize("force", [[math.nan, 0, 0], [0, math.inf, 0], [1.0, 2.0]])
def test_malformed_force_is_refused(force: list[float]) -> None:
    with pytest.raises(UserInputError, match="force"):
        solve_tensions(paper_arm_robot(), np.zeros(7), np.array(force))


def test_nan_system_is_infeasible_never_feasible() -> None:
    """A NaN in the statics (e.g. a NaN mass) gives no verdict but infeasible, on every path."""
    robot = paper_arm_robot()
    J_L, rhs = balance_system(robot, robot.state(POSES["ref3"]))
    rhs[2] = math.nan
    solver = robot.tension_solver
    for res in (solver.solve(J_L, rhs), solver.solve_lp(J_L, rhs)):
        assert not res.feasible and res.margin_n == -math.inf and "not numbers" in res.reason
    J_bad = J_L.copy()
    J_bad[0, 0] = math.inf
    feasible, margin, _ = solver.solve_batch(np.stack([J_L, J_bad]), np.stack([rhs, rhs * 0]))
    assert not feasible.any() and np.all(margin == -math.inf)


@pytest.mark.parametrize("robot_name", ["upright", "sideways-x", "inverted"])
@pytest.mark.parametrize("pose", ["elbow+90", "elbow-90"])
def test_elbow_at_ninety_degrees_holds_no_gravity(robot_name: str, pose: str) -> None:
    exact, lp = _solve(robot_name, pose, "none")
    assert not exact.feasible and not lp.feasible
    assert exact.margin_n == lp.margin_n == -math.inf
    assert "alpha" in exact.reason and "no moment arm" in exact.reason


def test_sideways_rest_pose_reference_margin() -> None:
    """Base sideways at q = 0 (θb = 0 at both joints): feasible with a 35.04 N margin, the same
    about either horizontal axis by symmetry, and continuous with θb1 = 1e-9."""
    x, _ = _solve("sideways-x", "rest", "none")
    y, _ = _solve("sideways-y", "rest", "none")
    near, _ = _solve("sideways-x", "shoulder-tb1e-9", "none")
    assert x.margin_n == pytest.approx(35.042, abs=1e-3)
    assert y.margin_n == pytest.approx(x.margin_n, abs=1e-9)
    assert near.margin_n == pytest.approx(x.margin_n, abs=1e-6)
