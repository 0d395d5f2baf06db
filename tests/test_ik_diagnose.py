"""The IK's diagnosis of a failure: the closest-reach solve first for a missed target, the full
ladder for one the starts reached, and `IKSolver.diagnose` of a failure without its starts."""

from __future__ import annotations

import numpy as np
import pytest
from test_ik import _slack_only_target

from tendonplan.plan.ik import UNDIAGNOSED, IKResult, IKSolver
from tendonplan.plan.ik_diagnose import _relaxed_levels, _Runs, diagnose_failure
from tendonplan.plan.ik_verdict import _target_of
from tendonplan.robot import paper_arm_robot

# Within the arm's reach (1.11 m from its base) but under it, pointing up: no pose gets there.
UNDER = (np.array([0.0, 0.0, -0.5]), np.array([0.0, 0.0, 1.0]))


@pytest.fixture(scope="module")
def ik() -> IKSolver:
    return IKSolver(paper_arm_robot())


def test_a_missed_target_ends_with_the_closest_reach_solves(ik: IKSolver) -> None:
    """A target no start reaches costs the closest-reach solves alone: the verdict is
    "unreachable" at the answer nearest the target of those solves, and no less relaxed level
    (tensions, then σmin too) hits from the same seeds, so the full ladder says the same."""
    tgt = _target_of(*UNDER, None)
    seeds = ik._seeds(tgt, None)
    status, reason, check, starts, _ = diagnose_failure(ik, tgt, seeds, None, None)
    assert status == "unreachable" and reason.startswith("closest pose found: pose misses the target")
    assert starts == ik.params.diagnose_starts
    reference = _Runs(ik, tgt, seeds[: ik.params.diagnose_starts]).closest()
    assert reference is not None and check is not None
    np.testing.assert_array_equal(check.q, reference.q)
    assert check.position_error > 0.1  # far: 0.88 m when this was written
    assert _relaxed_levels(ik, _Runs(ik, tgt, seeds[: ik.params.diagnose_starts])) is None
    full = ik.solve(*UNDER)
    assert full.status == "unreachable"
    assert full.starts == ik.params.max_starts + ik.params.diagnose_starts


def test_the_closest_reach_solve_holds_the_acceptance_cone(ik: IKSolver) -> None:
    """With an acceptance cone the closest-reach solve minimises the tip's distance with the
    axis held in the cone. From poses whose probe axis is 12° off the approach, inside a 15°
    cone, it stays on the target, also where the approach itself is out of reach there (the
    solve for the exact approach misses): a solve that weighed the angle from the approach would
    give up millimetres for degrees the cone allows, and call a reachable target missed."""
    arm = ik.robot
    rng = np.random.default_rng(4)
    tol, tilt = ik.params.position_tol_m, np.radians(12.0)
    axis_out_of_reach = 0
    for q in ik.library.q[rng.choice(len(ik.library.q), 12, replace=False)]:
        state = arm.state(q)
        u = np.cross(state.probe_axis, [1.0, 0.0, 0.0])
        approach = np.cos(tilt) * state.probe_axis + np.sin(tilt) * u / np.linalg.norm(u)
        closest = _Runs(ik, _target_of(state.tip_position, approach, None, 15.0), [q]).closest()
        assert closest is not None and closest.position_error <= tol
        assert closest.angle_error_deg <= 15.0 + 1e-6
        exact = _Runs(ik, _target_of(state.tip_position, approach, None), [q]).closest()
        axis_out_of_reach += exact is not None and exact.position_error > tol
    assert axis_out_of_reach >= 2


def test_a_reachable_target_goes_on_down_the_ladder(ik: IKSolver) -> None:
    """A target the closest-reach solve reaches (a slack cable wherever the tip gets there) is
    not called unreachable: the tension level names it, after the closest-reach solves, even
    when no start's answer is given to the diagnosis."""
    arm = ik.robot
    target, approach = _slack_only_target(arm, ik)
    tgt = _target_of(target, approach, None)
    status, reason, check, starts, _ = diagnose_failure(ik, tgt, ik._seeds(tgt, None), None, None)
    assert status == "tension-infeasible", reason
    assert check is not None and check.position_error <= ik.params.position_tol_m
    assert starts > ik.params.diagnose_starts


def test_diagnose_adds_the_diagnosis_to_a_failure_without_its_starts(ik: IKSolver) -> None:
    """`IKSolver.diagnose(prior)`: the verdict `solve` gives with the diagnosis, from the
    failure `solve(diagnose=False)` gave; the prior's starts are counted, not run again (fewer
    starts than the whole solve); a solved or diagnosed result comes back as it is."""
    arm = ik.robot
    target, approach = _slack_only_target(arm, ik)
    prior = ik.solve(target, approach, diagnose=False)
    assert prior.reason.startswith(UNDIAGNOSED)
    diagnosed = ik.diagnose(prior, target, approach)
    full = ik.solve(target, approach)
    assert diagnosed.status == full.status == "tension-infeasible"
    assert not diagnosed.reason.startswith(UNDIAGNOSED) and diagnosed.tension_margin_n < 0.0
    assert prior.starts < diagnosed.starts < full.starts + prior.starts
    assert ik.diagnose(full, target, approach) is full
    q = ik.library.q[0]
    state = arm.state(q)
    solved = ik.solve(state.tip_position, state.probe_axis, diagnose=False)
    assert solved.solved and ik.diagnose(solved, state.tip_position, state.probe_axis) is solved


def test_a_diagnosis_that_finds_a_valid_pose_says_solved_and_the_pose_holds(ik: IKSolver) -> None:
    """A failure whose diagnosis finds a pose that passes every check (the starts were unlucky)
    is "solved", with that pose: it reaches the target within the tolerances by the robot's own
    FK, and `check` (the verdict any answer gets) accepts it."""
    arm = ik.robot
    state = arm.state(ik.library.q[3])
    target, approach = state.tip_position, state.probe_axis
    prior = IKResult("unreachable", f"{UNDIAGNOSED}: no start reached the target", starts=4,
                     iterations=120, solve_ms=2.0)
    res = ik.diagnose(prior, target, approach)
    assert res.status == "solved" and res.q is not None, res.reason
    assert res.starts > prior.starts  # the diagnosis ran a solve of its own
    reached = arm.state(res.q)
    assert np.linalg.norm(reached.tip_position - target) <= ik.params.position_tol_m
    assert np.degrees(np.arccos(min(1.0, reached.probe_axis @ approach))) <= ik.params.angle_tol_deg
    valid, why = ik.check(res.q, target, approach)
    assert valid, why
