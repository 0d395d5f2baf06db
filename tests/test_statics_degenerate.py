"""Degenerate statics: the exact interval test, the LP and the batch path give one answer."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tendonplan.robot import PaperArmParams, Robot, paper_arm_robot
from tendonplan.robot.arm import PaperArmMasses
from tendonplan.robot.statics import balance_system, solve_tensions

POSES = {
    "rest": np.zeros(7),
    "shoulder-tb0": np.radians([30, 10, 0, 40, -20, 5, 30]),
    "ref3": np.radians([-50, 55, -25, -60, 20, -35, 50]),
}


def _massless() -> Robot:
    return paper_arm_robot(PaperArmParams(masses=PaperArmMasses(*[0.0] * 7)))


def _unloaded_margin(robot: Robot, q: np.ndarray) -> float:
    """Max margin with no load, by hand: each block's tensions are λ n (n its null vector, all
    entries of one sign), best where λ n_min - T_min = T_max - λ n_max."""
    J_L, lim = balance_system(robot, robot.state(q))[0], robot.tension
    margins = []
    for block in robot.tension_solver.blocks:
        n = np.linalg.svd(J_L[block.cables][:, block.coords].T)[2][-1]
        n = n * np.sign(n[0])
        assert n.min() > 0.0  # pretension alone holds the block
        lam = (lim.min_n + lim.max_n) / (n.min() + n.max())
        margins.append(lam * n.min() - lim.min_n)
    return min(margins)


@pytest.mark.parametrize("pose", POSES)
def test_massless_arm_has_no_load_and_the_pretension_margin(pose: str) -> None:
    """No mass, no force: the load is exactly zero (Pinocchio's 0/0 centre of a massless
    subtree must not leak into it as NaN) and the margin is the pretension's alone."""
    robot = _massless()
    _, rhs = balance_system(robot, robot.state(POSES[pose]))
    assert np.array_equal(rhs, np.zeros(7))
    exact, lp = solve_tensions(robot, POSES[pose]), solve_tensions(robot, POSES[pose], method="lp")
    assert exact.feasible and lp.feasible
    assert exact.margin_n == pytest.approx(_unloaded_margin(robot, POSES[pose]), abs=1e-9)
    assert lp.margin_n == pytest.approx(exact.margin_n, abs=1e-6)
    if pose == "rest":
        assert exact.margin_n == pytest.approx(297.5, abs=1e-9)
        assert not math.isnan(lp.margin_n)
