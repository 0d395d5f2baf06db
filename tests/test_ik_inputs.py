"""Absurd IK inputs are normalised safely or refused: no overflow turns into a wrong verdict."""

from __future__ import annotations

import numpy as np
import pytest

from tendonplan.errors import UserInputError
from tendonplan.plan.ik import IKParams, IKSolver

TARGET = np.array([0.4, 0.1, 0.8])
APPROACH = np.array([1.0, 0.2, 0.0])


@pytest.fixture(scope="module")
def ik(paper) -> IKSolver:
    return IKSolver(paper, IKParams(compile=False, library_size=2000))


@pytest.mark.parametrize("scale", [1e300, 1e-300, 1e-320])
def test_approach_of_any_size_is_the_same_direction(ik: IKSolver, scale: float) -> None:
    unit = ik.solve(TARGET, APPROACH)
    scaled = ik.solve(TARGET, scale * APPROACH)
    assert unit.status == scaled.status == "solved"
    if scale > 1e-308:  # a subnormal approach keeps fewer digits of its direction
        np.testing.assert_allclose(scaled.q, unit.q, atol=1e-12)
    axis = ik.robot.state(scaled.q).probe_axis
    assert np.degrees(np.arccos(axis @ APPROACH / np.linalg.norm(APPROACH))) < 2.0


@pytest.mark.parametrize("target", [[1e300, 0.3, 0.8], [0.0, -1e300, 0.0], [0.0, 0.0, 1.2]])
def test_targets_beyond_the_reach_bound_are_unreachable_at_once(ik: IKSolver, target: list[float]) -> None:
    result = ik.solve(target, APPROACH)
    assert result.status == "unreachable" and result.starts == 0 and result.q is None
    assert "no point of the arm gets farther than 1.11 m" in result.reason


def test_reach_bound_holds_on_random_poses(paper) -> None:
    Q = paper.random_q(2000, np.random.default_rng(0))
    tips = np.array([paper.tip_position(q) for q in Q])
    assert np.linalg.norm(tips, axis=1).max() <= paper.reach_m
    assert np.linalg.norm(tips, axis=1).max() > 0.9 * paper.reach_m  # and it is not slack


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"force": [1e308, 0, 0]}, "beyond any sensor's load"),
    ({"force": [0, 0, np.nan]}, "force must be 3 finite numbers"),
    ({"approach": [0.0, -0.0, 0.0]}, "non-zero direction"),
    ({"approach": [np.inf, 0, 0]}, "approach must be 3 finite numbers"),
    ({"target": [0.4, np.nan, 0.8]}, "target must be 3 finite numbers"),
])
def test_malformed_inputs_raise(ik: IKSolver, kwargs: dict, message: str) -> None:
    args = {"target": TARGET, "approach": APPROACH} | kwargs
    with pytest.raises(UserInputError, match=message):
        ik.solve(**args)
