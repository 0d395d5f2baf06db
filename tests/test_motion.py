"""Motion planning: every returned segment passes an independent dense re-check; failures name
their check; barriers are reported at once; the same seed gives the same path; any robot."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from tendonplan.cli import main
from tendonplan.plan.barriers import Barrier, side_box
from tendonplan.plan.motion import MotionParams, MotionPlanner, MotionStatus
from tendonplan.plan.validity import LimitsTerm, TensionTerm, ValidityChecker, joint_levers
from tendonplan.robot import Robot
from tendonplan.robot.statics import balance_system
from tendonplan.scene import CarrierPose, CollisionWorld, build_scene, load_scene

# IK answers (plan/ik.py, default preset) for viewpoints of plan/targets.py from the stop (5, 0, 0)
# in `rect`: under the top tier's inner cables on both racks, and on top of the right rack's
# bottom-tier inner cable, between tiers 1 and 2.
UNDER_L3C = [-0.9678269870517063, 0.5056438892978938, -0.5902006426640252, -0.5676139760993523,
             -0.7738694351132377, 0.24696713794350267, 0.5772651303394581]
UNDER_R3C = [0.8934983030450054, 0.31649274905450303, -0.6158004377330487, 0.5676139760993447,
             0.624564991609121, 1.0195216772018878, 0.25810403910679935]
ON_R1C = [1.0404876836201402, 0.25461011160269864, -0.9733898703430558, 1.4297036673390036,
          0.8301656115245596, 0.955998533157453, -1.0471972471694801]
FINE_M = 0.0025  # the independent re-check's step: four times finer than the planner's 1 cm


def independent_check(robot: Robot, world: CollisionWorld | None, waypoints: np.ndarray,
                      params: MotionParams) -> list[str]:
    """Every segment at FINE_M of workspace travel, by other code than the planner's batch paths:
    Pinocchio FK and SVD per state, the HiGHS LP of the statics, coal's full distance check."""
    levers = joint_levers(robot)
    problems = []
    for a, b in itertools.pairwise(waypoints):
        n = max(1, math.ceil(float(np.abs(robot.E @ (b - a)) @ levers) / FINE_M))
        for s in np.linspace(0.0, 1.0, n + 1):
            q = (1 - s) * a + s * b
            state = robot.state(q)
            if not robot.within_limits(q):
                problems.append(f"limits at {q}")
            if state.sigma_min < params.sigma_required:
                problems.append(f"σmin {state.sigma_min} at {q}")
            if robot.cables is not None:
                lp = robot.tension_solver.solve_lp(*balance_system(robot, state))
                if not lp.margin_n >= params.tension_margin_n - 1e-6:
                    problems.append(f"tension margin {lp.margin_n} at {q}")
            if world is not None and world.collides(q):  # one state at a time, every pair at its margin
                problems.append(f"collision {world.check(q).pairs} at {q}")
    return problems


@pytest.fixture(scope="module")
def free_planner(paper) -> MotionPlanner:
    return MotionPlanner(paper, params=MotionParams(time_limit_s=2.0))


@pytest.fixture(scope="module")
def rect_planner(paper, tmp_path_factory: pytest.TempPathFactory) -> MotionPlanner:
    scene = load_scene(build_scene("rect").write(tmp_path_factory.mktemp("rect")))
    robot, world = CollisionWorld.on_carrier(paper, scene, CarrierPose(5.0, 0.0, 0.0))
    return MotionPlanner(robot, world, MotionParams(time_limit_s=5.0))


def _valid_pairs(planner: MotionPlanner, n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    Q = planner.robot.random_q(4000, rng)
    ok = list(Q[planner.checker.valid_mask(Q)])
    pairs = [(a, b) for a, b in zip(ok[0::2], ok[1::2], strict=False)
             if not any(bar.separates(a, b) for bar in planner.barriers)]
    assert len(pairs) >= n
    return pairs[:n]


def test_free_space_paths_pass_the_dense_check(free_planner: MotionPlanner) -> None:
    solved = 0
    for a, b in _valid_pairs(free_planner, 3, seed=3):
        result = free_planner.plan(a, b)
        assert result.status is MotionStatus.SOLVED, result.reason
        np.testing.assert_array_equal(result.waypoints[0], a)
        np.testing.assert_array_equal(result.waypoints[-1], b)
        assert independent_check(free_planner.robot, None, result.waypoints, free_planner.params) == []
        solved += 1
    assert solved == 3


def test_between_rack_tiers_and_across_the_tunnel(rect_planner: MotionPlanner) -> None:
    # From under the top tier's cable (between tiers 2 and 3) to on top of the bottom tier's
    # (between tiers 1 and 2), then across the tunnel, where the straight motion hits the rack.
    for a, b, straight in [(UNDER_R3C, ON_R1C, True), (UNDER_L3C, UNDER_R3C, False)]:
        result = rect_planner.plan(a, b)
        assert result.status is MotionStatus.SOLVED, result.reason
        assert rect_planner.checker.segment_valid(np.array(a), np.array(b)) is straight
        assert (len(result.waypoints) == 2) is straight
        problems = independent_check(rect_planner.robot, rect_planner.world, result.waypoints,
                                     rect_planner.params)
        assert problems == []


def test_a_singular_middle_is_never_one_segment(free_planner: MotionPlanner) -> None:
    """Both ends valid, the straight segment through the stretched arm (α = 0) singular."""
    a = np.array([0.2, 0.3, 0.3, -0.6, 0.0, 0.0, 0.0])
    b = np.array([0.2, 0.3, 0.3, 0.6, 0.0, 0.0, 0.0])
    assert free_planner.checker.is_valid(a) and free_planner.checker.is_valid(b)
    mid = free_planner.checker.check_segment(a, b)
    assert not mid.valid and mid.term == "sigma"
    result = free_planner.plan(a, b)
    assert result.status is MotionStatus.SOLVED and len(result.waypoints) > 2
    assert independent_check(free_planner.robot, None, result.waypoints, free_planner.params) == []


def test_the_last_check_of_a_path_catches_a_segment_the_validator_never_accepted(
        free_planner: MotionPlanner, monkeypatch: pytest.MonkeyPatch) -> None:
    """The re-check of a returned path skips only the segments the motion validator accepted in
    that query and refuses any other that fails (a planted singular one); a plan whose path it
    refuses is REJECTED with that reason, not an exception."""
    a = np.array([0.2, 0.3, 0.3, -0.6, 0.0, 0.0, 0.0])
    b = np.array([0.2, 0.3, 0.3, 0.6, 0.0, 0.0, 0.0])
    result = free_planner.plan(a, b)
    assert result.solved and len(result.waypoints) > 2
    checker = free_planner.checker
    segments = list(zip(result.waypoints[:-1], result.waypoints[1:], strict=True))
    # A shortcut's new sub-segments (OMPL copies interpolated states in) were never asked about.
    fresh = [(x, y) for x, y in segments if not free_planner._ompl.validated(x, y)]
    assert len(fresh) < len(segments)
    before = checker.states_checked
    assert free_planner._recheck(result.waypoints).valid
    assert checker.states_checked - before == sum(len(checker.segment_states(x, y)) for x, y in fresh)
    refused = free_planner._recheck(np.array([a, b]))
    assert not refused.valid and refused.term == "sigma"
    monkeypatch.setattr(free_planner._ompl, "solve", lambda *args: (0, np.array([a, b]), 2))
    planted = free_planner.plan(a, b)
    assert planted.status is MotionStatus.REJECTED and "singular" in planted.reason
    assert len(planted.waypoints) == 0


# A segment of a route planned at a tilted stop of the 10 m rect (x 3.75, y -0.25, mast 1.0 m,
# tilt 90°): the elbow goes from -32° to -103°, through α = -90°, where its cables have no moment
# arm. The band where no tension holds the arm is 0.6° wide there, and the 1 cm checks step 0.9°.
TILTED = CarrierPose(3.75, -0.25, 0.0, 1.0, math.pi / 2)
ACROSS_ELBOW = (np.array([0.15088111174418503, 0.35434709959767446, -0.7269639698907715,
                          -0.5626806857375648, -0.686261727943049, -0.4975794289930513,
                          -0.5561466930902453]),
                np.array([0.13619711202310167, 0.09196542380080686, -0.7385701116515673,
                          -1.8042653295251392, -0.5669330940810515, -0.6296315370787413,
                          -0.5464951894138177]))


def test_a_segment_that_steps_over_the_elbow_band_fails_at_its_critical_state(paper) -> None:
    """Sampled at 1 cm the segment passes the tensions (no barrier known to the checker); its
    critical state, where the elbow block's minors change sign, is α = -90° to 1e-9 rad, and
    there no tension holds the arm (the exact statics of robot/statics.py say so too). A segment
    that stays on one side has none."""
    from tendonplan.robot.statics import solve_tensions

    arm = paper.with_mount(TILTED.se3())
    term = TensionTerm(arm)
    checker = ValidityChecker(arm, [LimitsTerm(arm), term], 0.01)
    a, b = ACROSS_ELBOW
    assert checker.segment_valid(a, b) and checker.check_segment(a, b).valid
    refused = checker.check_critical(np.array([a, b]))
    assert not refused.valid and refused.term == "tension" and "no moment arm" in refused.reason
    assert refused.q is not None and abs(refused.q[3] + math.pi / 2) < 1e-9
    assert not solve_tensions(arm, refused.q).feasible
    side = a + 0.5 * (b - a)  # α ≈ -67°: the first half stays above the band
    assert side[3] > -math.pi / 2
    assert len(term.critical_states(checker.kinematics, checker.segment_states(a, side))) == 0
    assert checker.check_critical(np.array([a, side])).valid


def test_a_route_refuses_a_join_whose_retreat_crosses_a_critical_state(paper) -> None:
    """A join that needs OMPL backs out of both viewpoints (route._join's retreats). Here the
    retreat from the first crosses the elbow band (α -80° -> -95°) and the plan from its end is
    one valid straight segment, so only the check of the retreats' own segments can refuse the
    join: the planner's re-check covers the plan, and the barrier test is off (it would refuse
    the retreat first, as it does in the planner)."""
    from tendonplan.plan.route import _join

    planner = MotionPlanner(paper.with_mount(TILTED.se3()), params=MotionParams(time_limit_s=1.0))
    planner.checker.barriers = []
    a, b = ACROSS_ELBOW

    def at(alpha_deg: float) -> np.ndarray:
        return a + (math.radians(alpha_deg) - a[3]) / (b[3] - a[3]) * (b - a)

    first, back, second = at(-80.0), at(-95.0), at(-100.0)
    assert all(planner.checker.is_valid(q) for q in (first, back, second))
    assert planner.plan(back, second, seed=1, straight_refused=False).solved
    path, how, why = _join(planner, first, second, 1, lambda q: [back] if q is first else [])
    assert path is None and how == ""
    assert "no moment arm" in why and "between two checked states" in why
    assert _join(planner, back, second, 1, lambda q: [])[1] == "direct"  # the same side: joined


def _bridging_planner(paper, bridge_s: float, terms: list | None = None) -> MotionPlanner:
    """OMPL's budget too short for any plan (1e-4 s), the bridge's `bridge_s`; no retreats."""
    return MotionPlanner(paper, params=MotionParams(time_limit_s=1e-4, bridge_time_limit_s=bridge_s,
                                                    retreat_m=0.0), terms=terms)


def _two_chains(paper, planner: MotionPlanner) -> tuple[list, list]:
    """Two pairs of viewpoints, each pair joined straight, whose straight segments between the
    pairs are all refused (a singular or slack middle, found by search) on one barrier side."""
    checker, rng = planner.checker, np.random.default_rng(12)
    step = np.full(7, 0.02)
    for _ in range(2000):
        a, b = paper.random_q(2, rng)
        pairs = [(x, y) for x in (a, a + step) for y in (b, b + step)]
        if (all(checker.is_valid(q) for q in (a, a + step, b, b + step))
                and checker.segment_valid(a, a + step) and checker.segment_valid(b, b + step)
                and not any(bar.separates(a, b) for bar in planner.barriers)
                and not any(checker.check_segment(x, y).valid for x, y in pairs)):
            return [("a0", a), ("a1", a + step)], [("b0", b), ("b1", b + step)]
    pytest.fail("no two pairs with a refused middle in 2000 draws")


def test_a_chain_left_out_is_bridged_by_one_longer_query(paper) -> None:
    """Two chains of two viewpoints each, joined straight within, whose straight segments between
    them are refused. With OMPL's budget too short for any plan nothing joins them, but one
    query of bridge_time_limit_s does: the bridged chain's holds are its viewpoints'
    configurations in order, every segment of it is valid, and without the bridge's budget the
    first chain is kept as it was."""
    from tendonplan.plan.route import Retreats, _bridged, _chain

    planner = _bridging_planner(paper, 2.0)
    first, second = _two_chains(paper, planner)
    retreats = Retreats(planner)
    chains = [_chain(planner, first, 1, retreats), _chain(planner, second, 1, retreats)]
    assert [len(c[2]) for c in chains] == [2, 2]
    assert _chain(planner, first + second, 1, retreats)[3]  # the short budget alone drops some
    points, holds, visited, dropped, counts = _bridged(planner, chains, 1, retreats)
    assert dropped == {}  # each chain visited all its own
    assert sorted(visited) == ["a0", "a1", "b0", "b1"] and counts["bridged"] == 1
    given = dict(first + second)
    assert all(np.array_equal(points[h], given[vid]) for h, vid in zip(holds, visited, strict=True))
    assert planner.check_path(np.array(points)).valid
    assert _bridged(_bridging_planner(paper, 0.0), chains, 1, retreats) is chains[0]


class _RefusedNear:
    """A state term that refuses a box of ±`half_rad` about one configuration."""

    name = "limits"

    def __init__(self, q: np.ndarray, half_rad: float) -> None:
        self.q, self.half_rad = q, half_rad

    def valid_many(self, batch) -> np.ndarray:
        return np.abs(batch.Q - self.q).max(axis=1) > self.half_rad

    def explain(self, q: np.ndarray) -> str:
        return "in the refused box"


def test_a_bridge_reaches_the_far_end_of_a_chain_when_the_near_end_is_shut(paper) -> None:
    """The bridge asks for either end of the other chain in one query: with the nearer end shut
    to the bridge's planner (a term refusing a box about it, as a pocket would), OMPL reaches the
    far end and the other chain is travelled from there, backwards."""
    from tendonplan.plan.route import Retreats, _bridged, _chain

    planner = _bridging_planner(paper, 2.0)
    first, second = _two_chains(paper, planner)
    retreats = Retreats(planner)
    chains = [_chain(planner, first, 1, retreats), _chain(planner, second, 1, retreats)]
    end = chains[0][0][-1]
    near, far = sorted(chains[1][2], key=lambda vid: float(np.linalg.norm(dict(second)[vid] - end)))
    shut = _bridging_planner(paper, 2.0, [*planner.checker.terms, _RefusedNear(dict(second)[near], 0.01)])
    points, holds, visited, _, counts = _bridged(shut, chains, 1, Retreats(shut))
    assert visited[2:] == [far, near] and counts["bridged"] == 1
    bridge = np.array(points[holds[1]:holds[2] + 1])  # the last of the first chain to the far end
    assert shut.check_path(bridge).valid and planner.check_path(np.array(points)).valid


def test_the_planner_never_returns_a_straight_segment_across_a_critical_state(paper) -> None:
    """With the barriers off, ACROSS_ELBOW's straight segment passes `segment_valid` (its 1 cm
    states step over the band) but not `straight_valid`, so `plan` does not return it; whatever
    OMPL finds instead is re-checked at its critical states (here: rejected, or a timeout)."""
    planner = MotionPlanner(paper.with_mount(TILTED.se3()), params=MotionParams(time_limit_s=0.2))
    planner.barriers, planner.checker.barriers = [], []
    a, b = ACROSS_ELBOW
    assert planner.checker.segment_valid(a, b) and not planner.checker.straight_valid(a, b)
    result = planner.plan(a, b)
    assert not (result.solved and len(result.waypoints) == 2)
    if result.solved:
        assert planner.checker.check_critical(result.waypoints).valid
    else:
        assert result.status in (MotionStatus.REJECTED, MotionStatus.TIMEOUT), result.reason


def test_a_segment_across_a_barrier_is_refused_before_any_state(paper) -> None:
    """With the planner's barriers (the elbow at ±90° for the paper arm) the checker refuses a
    segment across one at once, whatever its samples say; the planner gives them to it."""
    arm = paper.with_mount(TILTED.se3())
    checker = ValidityChecker(arm, [LimitsTerm(arm), TensionTerm(arm)], 0.01)
    checker.barriers = [Barrier(3, "alpha", -math.pi / 2, -math.pi / 2, 400, "tension")]
    a, b = ACROSS_ELBOW
    before = checker.states_checked
    assert not checker.segment_valid(a, b)
    verdict = checker.check_segment(a, b)
    assert not verdict.valid and "crosses a barrier" in verdict.reason and "alpha = -90.0°" in verdict.reason
    assert checker.states_checked == before
    planner = MotionPlanner(paper, params=MotionParams(time_limit_s=0.5))
    assert planner.checker.barriers == planner.barriers and any(x.index == 3 for x in planner.barriers)


def test_a_tension_infeasible_middle_is_never_one_segment(free_planner: MotionPlanner) -> None:
    checker = free_planner.checker
    rng = np.random.default_rng(11)
    for _ in range(2000):  # bounded search for a pair whose straight segment fails on tension
        a, b = checker.robot.random_q(2, rng)
        if checker.is_valid(a) and checker.is_valid(b) and not any(
                bar.separates(a, b) for bar in free_planner.barriers):
            verdict = checker.check_segment(a, b)
            if not verdict.valid and verdict.term == "tension":
                break
    else:
        pytest.fail("no pair with a tension-infeasible middle in 2000 draws")
    result = free_planner.plan(a, b)
    assert result.status is MotionStatus.SOLVED and len(result.waypoints) > 2
    assert independent_check(free_planner.robot, None, result.waypoints, free_planner.params) == []


@pytest.mark.parametrize(("start", "status", "term"), [
    ([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], MotionStatus.START_INVALID, "singular: σmin 0.0000"),
    ([0.3, 0.4, -0.5, math.pi / 2, 0.2, 0.1, 0.3], MotionStatus.START_INVALID, "tension-infeasible"),
    ([0.3, 0.4, -0.5, 2.5, 0.2, 0.1, 0.3], MotionStatus.START_INVALID, "alpha = 2.5 rad is outside"),
])
def test_invalid_ends_are_refused_with_their_check(free_planner: MotionPlanner, start: list[float],
                                                   status: MotionStatus, term: str) -> None:
    goal = _valid_pairs(free_planner, 1, seed=5)[0][0]
    result = free_planner.plan(start, goal)
    assert result.status is status and term in result.reason and result.checks <= 2
    back = free_planner.plan(goal, start)
    assert back.status is MotionStatus.GOAL_INVALID and term in back.reason


def test_the_elbow_barrier_is_reported_at_once(free_planner: MotionPlanner) -> None:
    """α = ±90° holds no state under gravity (moment arm ∝ cos α): a start and a goal on either
    side are disconnected, with no search."""
    assert {round(math.degrees(b.middle)) for b in free_planner.barriers} == {-90, 90}
    assert all(b.name == "alpha" and b.term == "tension" for b in free_planner.barriers)
    a = np.array([0.3, 0.4, -0.5, 1.2, 0.2, 0.1, 0.3])
    b = np.array([0.3, 0.4, -0.5, 1.8, 0.2, 0.1, 0.3])
    assert free_planner.checker.is_valid(a) and free_planner.checker.is_valid(b)
    result = free_planner.plan(a, b)
    assert result.status is MotionStatus.DISCONNECTED and result.solve_ms < 1000
    assert "alpha = 90.0° separates the start" in result.reason
    # the segment is refused at the barrier, and the barrier is real: its states fail the
    # tension check near 90°
    verdict = free_planner.checker.check_segment(a, b)
    assert verdict.term == "tension" and verdict.q is not None and abs(math.degrees(verdict.q[3]) - 90) < 1e-9
    states = free_planner.checker.segment_states(a, b)
    found = free_planner.checker.first_invalid(states)
    assert found is not None and found[1].name == "tension"
    assert abs(math.degrees(states[found[0]][3]) - 90) < 10


def test_the_side_box_is_the_part_of_the_limits_a_motion_from_q_reaches(free_planner: MotionPlanner) -> None:
    """`side_box`: from α = 1.2 rad (between the barriers at ±90°) the box is the band between
    them, from α = 1.8 rad the band above +90°; the other coordinates keep their limits, and
    every valid state a valid straight segment joins q to lies in q's box."""
    arm = free_planner.robot
    low, high = sorted(free_planner.barriers, key=lambda b: b.middle)
    for alpha, (lo, hi) in ((1.2, (low.high, high.low)), (1.8, (high.high, arm.upper[3]))):
        q = np.array([0.3, 0.4, -0.5, alpha, 0.2, 0.1, 0.3])
        lower, upper = side_box(free_planner.barriers, q, arm.lower, arm.upper)
        assert (lower[3], upper[3]) == (lo, hi) and lower[3] < q[3] < upper[3]
        others = np.arange(7) != 3
        np.testing.assert_array_equal(lower[others], arm.lower[others])
        np.testing.assert_array_equal(upper[others], arm.upper[others])
        Q = arm.random_q(400, np.random.default_rng(int(10 * alpha)))
        Q = Q[free_planner.checker.valid_mask(Q)]
        joined = [g for g in Q[:40] if free_planner.checker.segment_valid(q, g)]
        assert joined and all(np.all((g >= lower) & (g <= upper)) for g in joined)


def test_same_seed_same_path_and_a_timeout_says_what_it_did(paper) -> None:
    planner = MotionPlanner(paper, params=MotionParams(simplify_rounds=0, barrier_samples=0))
    a = np.array([0.2, 0.3, 0.3, -0.6, 0.0, 0.0, 0.0])
    b = np.array([0.2, 0.3, 0.3, 0.6, 0.0, 0.0, 0.0])
    first, again, other = planner.plan(a, b, seed=7), planner.plan(a, b, seed=7), planner.plan(a, b, seed=8)
    np.testing.assert_array_equal(first.waypoints, again.waypoints)
    assert first.waypoints.shape != other.waypoints.shape or not np.array_equal(first.waypoints,
                                                                                 other.waypoints)
    hopeless = MotionPlanner(paper, params=MotionParams(time_limit_s=0.05, barrier_samples=0))
    c = np.array([0.3, 0.4, -0.5, 1.2, 0.2, 0.1, 0.3])
    d = np.array([0.3, 0.4, -0.5, 1.8, 0.2, 0.1, 0.3])  # across the barrier: no path exists
    result = hopeless.plan(c, d)
    assert result.status is MotionStatus.TIMEOUT
    assert "no exact solution in" in result.reason and "states checked" in result.reason


def test_segment_resolution_bounds_every_point_travel(paper) -> None:
    """Between two checked states no geometry point moves more than the resolution."""
    checker = ValidityChecker(paper, [LimitsTerm(paper)], resolution_m=0.01)
    rng = np.random.default_rng(2)
    frames = [f for f in range(paper.model.nframes)]
    for a, b in paper.random_q(40, rng).reshape(20, 2, 7):
        Q = checker.segment_states(a, b)
        for frame in frames:
            p = np.array([paper.state(q, jacobians=False).placement(frame).translation for q in Q])
            assert np.linalg.norm(np.diff(p, axis=0), axis=1).max() <= 0.01 + 1e-12


def test_panda_plans_through_the_same_code(panda: Robot) -> None:
    planner = MotionPlanner(panda, params=MotionParams(time_limit_s=2.0))
    assert not any(t.name == "tension" for t in planner.checker.terms)
    for a, b in _valid_pairs(planner, 3, seed=1):
        result = planner.plan(a, b)
        assert result.status is MotionStatus.SOLVED, result.reason
        assert independent_check(panda, None, result.waypoints, planner.params) == []


def test_cli_plan_json(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["plan", "--json", "--deg", "--start", "11.5", "17.2", "17.2", "-34.4", "0", "0", "0",
            "--goal", "11.5", "17.2", "17.2", "34.4", "0", "0", "0", "--seed", "3"]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["status"] == "solved" and out["seed"] == 3 and out["preset"] == "default"
    assert len(out["waypoints"]) > 2 and out["length"] > math.radians(68.8)
    np.testing.assert_allclose(out["waypoints"][0], np.radians([11.5, 17.2, 17.2, -34.4, 0, 0, 0]))
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out)["waypoints"] == out["waypoints"]


@pytest.mark.parametrize(("extra", "message"), [
    (["--start", "0", "0", "--goal", *["0"] * 7], "--start: expected 7 values, got 2"),
    (["--start", *["0"] * 6, "nan", "--goal", *["0"] * 7], "--start[6]"),
    (["--start", *["0"] * 3, "3", *["0"] * 3, "--goal", *["0"] * 7], "alpha = 3 rad is outside"),
    (["--start", *["0"] * 7, "--goal", *["0"] * 7, "--time-limit", "0"], "--time-limit"),
    (["--start", *["0"] * 7, "--goal", *["0"] * 7, "--base", "5,0,0"], "give --scene too"),
    (["--start", *["0"] * 7, "--goal", *["0"] * 7, "--preset", "nonesuch"], "unknown preset"),
    (["--start", *["0"] * 7, "--goal", *["0"] * 7, "--seed", "0"], "seed must be in 1.."),
])
def test_cli_plan_bad_input(capsys: pytest.CaptureFixture[str], extra: list[str], message: str) -> None:
    try:
        code = main(["plan", *extra])
    except SystemExit as exc:
        code = int(exc.code)
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and message in err, err


def test_presets_differ_only_in_plan() -> None:
    from tendonplan.presets import PRESET_DIR, load_preset

    default = load_preset("default")
    for name in ("fast", "thorough"):
        preset = load_preset(PRESET_DIR / f"{name}.toml")
        assert preset.ik == default.ik and preset.clearance == default.clearance
        assert preset.plan != default.plan
    assert load_preset("thorough").plan.planner == "BITstar"
    assert Path(PRESET_DIR / "fast.toml").is_file()


def test_ctrl_c_stops_a_long_plan_at_once(tmp_path: Path) -> None:
    """SIGINT inside OMPL's search (a Python validity callback under C++) stops the command with
    130 and one line; OMPL's teardown noise stays off the terminal."""
    import signal
    import subprocess
    import sys
    import time

    preset = tmp_path / "slow.toml"
    preset.write_text("[plan]\nplanner = \"BITstar\"\ntime_limit_s = 60.0\nbarrier_samples = 0\n")
    across = ["0.3", "0.4", "-0.5", "{}", "0.2", "0.1", "0.3"]  # across the elbow barrier
    argv = [sys.executable, "-m", "tendonplan", "plan", "--json", "--preset", str(preset),
            "--start", *[a.format("1.2") for a in across], "--goal", *[a.format("1.8") for a in across]]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(6.0)  # imports, the planner's set-up, then well into the search
    assert proc.poll() is None
    sent = time.monotonic()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 130 and time.monotonic() - sent < 5.0
    assert out == "" and err.strip() == "tendonplan: interrupted"


def test_the_motion_validator_keeps_each_verdict_for_the_query(free_planner: MotionPlanner) -> None:
    """Asked again about the same two states, the validator answers from its verdicts without
    checking (the count does not move), and the answer is the checker's, invalid ones included;
    a new query starts with none kept."""
    a = np.array([0.2, 0.3, 0.3, -0.6, 0.0, 0.0, 0.0])
    b = np.array([0.2, 0.3, 0.3, 0.6, 0.0, 0.0, 0.0])  # the straight motion is singular
    c = a + np.array([0.0, 0.0, 0.0, 0.05, 0.0, 0.0, 0.0])  # a short valid one
    setup, checker = free_planner._ompl, free_planner.checker
    setup.validator.verdicts.clear()
    states = [setup._state(q) for q in (a, b, c)]
    for (s1, s2), expected in (((0, 1), False), ((0, 2), True)):
        assert checker.segment_valid((a, b, c)[s1], (a, b, c)[s2]) is expected
        first = setup.validator.checkMotion(states[s1], states[s2])
        counted = checker.states_checked
        again = setup.validator.checkMotion(states[s1], states[s2])
        assert first is again is expected and checker.states_checked == counted
    from tendonplan.plan.motion import _motion_key

    planted = _motion_key(c, np.zeros(7))
    setup.validator.verdicts[planted] = True  # a stale (and false) verdict from "another query"
    assert free_planner.plan(a, b).solved  # through OMPL: the query starts with none kept
    assert planted not in setup.validator.verdicts


ELBOW_BELOW = np.array([0.3, 0.4, -0.5, 1.2, 0.2, 0.1, 0.3])  # α = 1.2 rad: under the +90° barrier
ELBOW_ABOVE = np.array([0.3, 0.4, -0.5, 1.8, 0.2, 0.1, 0.3])  # the same arm above it


def _refused_goals(planner: MotionPlanner, a: np.ndarray, n: int, seed: int) -> list[np.ndarray]:
    """n valid states on a's side of every barrier whose straight segment from a is refused."""
    rng, found = np.random.default_rng(seed), []
    for q in planner.robot.random_q(4000, rng):
        if (planner.checker.is_valid(q) and not any(bar.separates(a, q) for bar in planner.barriers)
                and not planner.checker.check_segment(a, q).valid):
            found.append(q)
            if len(found) == n:
                return found
    pytest.fail(f"fewer than {n} refused goals in 4000 draws")


def test_one_query_reaches_whichever_goal_it_can(free_planner: MotionPlanner) -> None:
    """`plan_any` leaves out a goal across the elbow barrier and an invalid one before the
    search, then plans to one of the others: the path starts at the start and ends exactly at
    the goal it names, and an independent dense check passes it. With no goal left it says so
    at once; with no barrier known, goals no path reaches make one timeout of one budget."""
    a = ELBOW_BELOW
    reachable = _refused_goals(free_planner, a, 2, seed=3)
    goals = [ELBOW_ABOVE, np.zeros(7), *reachable]
    index, result = free_planner.plan_any(a, goals, seed=1)
    assert result.solved and index in (2, 3), result.reason
    np.testing.assert_array_equal(result.waypoints[0], a)
    np.testing.assert_array_equal(result.waypoints[-1], goals[index])
    assert len(result.waypoints) > 2  # not the refused straight segment
    assert independent_check(free_planner.robot, None, result.waypoints, free_planner.params) == []
    none, why = free_planner.plan_any(a, goals[:2])
    assert none is None and why.status is MotionStatus.DISCONNECTED and "none of the 2 goals" in why.reason
    blind = MotionPlanner(free_planner.robot, params=MotionParams(time_limit_s=0.05, barrier_samples=0))
    above = [ELBOW_ABOVE, ELBOW_ABOVE + np.array([0, 0, 0, 0.05, 0, 0, 0])]
    none, why = blind.plan_any(a, above)
    assert none is None and why.status is MotionStatus.TIMEOUT
    assert "no exact solution to any of 2 goals in" in why.reason and why.solve_ms < 1000


def test_after_a_failed_join_the_chain_takes_the_nearest_target_it_can_reach(free_planner) -> None:
    """A chain from ELBOW_BELOW whose next target in order lies across the elbow barrier: that
    one is dropped with the barrier's reason, and the chain goes on to the targets on its own
    side, every hold at its target's configuration and every segment valid."""
    from tendonplan.plan.route import Retreats, _chain, _order_from

    a = ELBOW_BELOW
    rng, near = np.random.default_rng(4), []
    while len(near) < 2:  # targets a straight segment joins to a, farther than the one across
        q = a + rng.uniform(-0.5, 0.5, 7) * (np.arange(7) != 3)
        if 0.65 < np.linalg.norm(q - a) < 0.9 and free_planner.checker.straight_valid(a, q):
            near.append(q)
    targets = [("across", ELBOW_ABOVE), ("n0", near[0]), ("n1", near[1])]
    Q = np.array([q for _, q in targets])
    assert _order_from(a, Q, [0, 1, 2])[0] == 0  # the one across comes first
    start = ([a], [0], ["a"], {}, {"direct": 0, "planned": 0})
    points, holds, visited, dropped, _ = _chain(free_planner, targets, 1, Retreats(free_planner), start)
    assert sorted(visited) == ["a", "n0", "n1"] and list(dropped) == ["across"]
    assert "alpha = 90.0° separates" in dropped["across"]
    given = dict([("a", a), *targets])
    assert all(np.array_equal(points[h], given[vid]) for h, vid in zip(holds, visited, strict=True))
    assert free_planner.check_path(np.array(points)).valid


def test_after_a_failed_join_one_query_plans_to_a_target_the_straight_segment_misses(
        free_planner: MotionPlanner) -> None:
    """As above, with a target on ELBOW_BELOW's side whose straight segment is refused: the one
    query to the targets left (`plan_any`, through the retreats) joins it as a planned
    transition, its hold at its configuration, every segment valid and passing the independent
    dense re-check."""
    from tendonplan.plan.route import Retreats, _chain, _order_from

    a = ELBOW_BELOW
    goal = next(q for q in _refused_goals(free_planner, a, 12, seed=8)
                if np.linalg.norm(q - a) > np.linalg.norm(ELBOW_ABOVE - a))
    targets = [("across", ELBOW_ABOVE), ("g", goal)]
    assert _order_from(a, np.array([ELBOW_ABOVE, goal]), [0, 1])[0] == 0
    start = ([a], [0], ["a"], {}, {"direct": 0, "planned": 0})
    points, holds, visited, dropped, counts = _chain(free_planner, targets, 1, Retreats(free_planner), start)
    assert visited == ["a", "g"] and list(dropped) == ["across"] and counts["planned"] == 1
    np.testing.assert_array_equal(points[holds[1]], goal)
    assert free_planner.check_path(np.array(points)).valid
    assert independent_check(free_planner.robot, None, np.array(points), free_planner.params) == []


def test_targets_no_join_reaches_cost_one_query_after_the_first(paper) -> None:
    """With no barrier known, four targets above the elbow band time out from below it. The
    chain asks OMPL twice, not four times: the first target alone, then the three left at
    once (`plan_any`), and drops all four with their reasons."""
    from tendonplan.plan.route import Retreats, _chain

    planner = MotionPlanner(paper, params=MotionParams(time_limit_s=0.05, barrier_samples=0, retreat_m=0.0))
    solves = []
    solve = planner._ompl.solve
    planner._ompl.solve = lambda *args: solves.append(len(args[1])) or solve(*args)  # a counting spy
    above = [ELBOW_ABOVE + np.array([0, 0, 0, 0.03 * k, 0, 0, 0]) for k in range(4)]
    assert all(planner.checker.is_valid(q) for q in above)
    targets = [(f"x{k}", q) for k, q in enumerate(above)]
    start = ([ELBOW_BELOW], [0], ["a"], {}, {"direct": 0, "planned": 0})
    _, _, visited, dropped, _ = _chain(planner, targets, 1, Retreats(planner), start)
    assert visited == ["a"] and sorted(dropped) == ["x0", "x1", "x2", "x3"]
    assert solves == [1, 3]
    assert sum("any of the 3 left" in why for why in dropped.values()) == 3
    assert all("timeout" in why for why in dropped.values())
