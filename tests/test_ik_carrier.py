"""The IK's carrier pose is a parameter (`set_base`), and its acceptance cone an inequality."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from tendonplan.errors import UserInputError
from tendonplan.plan.ik import IKParams, IKSolver, pose_verdict
from tendonplan.plan.targets import ring
from tendonplan.robot import Robot, paper_arm_robot
from tendonplan.robot.model import STANDARD_GRAVITY
from tendonplan.scene import CarrierPose, CarrierPoseError, CollisionWorld, build_scene, load_scene

PARAMS = IKParams(compile=False, library_size=4000)
TILTED = CarrierPose(5.0, -0.2, 0.0, 0.7, -math.pi / 4)


@pytest.fixture(scope="module")
def scene_toml(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_scene("rect").write(tmp_path_factory.mktemp("rect"))


def _targets(robot: Robot, n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Probe poses of random valid configurations of the robot at its mount (world frame)."""
    ik = IKSolver(robot, PARAMS)
    rng = np.random.default_rng(seed)
    picks = rng.choice(len(ik.library), n, replace=False)
    return [(robot.state(ik.library.q[i]).tip_position, robot.state(ik.library.q[i]).probe_axis)
            for i in picks]


def test_a_moved_solver_answers_as_one_built_there(scene_toml: Path) -> None:
    """set_base(B) on a solver built at A gives what a solver built at B gives: the same verdicts
    and, to 1e-5 rad, the same answers (the NLP sees the same base-frame parameters and seeds;
    the world cropped at A first gives clearance planes equal to rounding)."""
    scene = load_scene(scene_toml)
    # A mirrored across the corridor: a tip placed with A's mount lands by the other rack.
    arm_a, world_a = CollisionWorld.on_carrier(paper_arm_robot(), scene, CarrierPose(5.0, 0.2, math.pi, 0.7))
    moved = IKSolver(arm_a, PARAMS, collision=world_a)
    moved.set_base(TILTED)
    arm_b, world_b = CollisionWorld.on_carrier(paper_arm_robot(), scene, TILTED)
    built = IKSolver(arm_b, PARAMS, collision=world_b)
    assert np.allclose(moved.robot.mount.homogeneous, TILTED.se3().homogeneous)
    robot = moved.robot
    moved.set_base(TILTED)  # where it stands: nothing is moved or rebuilt
    assert moved.robot is robot and moved.collision is not None and moved.collision.base == TILTED
    statuses = []
    for target, approach in _targets(arm_b, 6, seed=3):
        a, b = moved.solve(target, approach), built.solve(target, approach)
        statuses.append(a.status)
        assert (a.status, a.reason) == (b.status, b.reason)
        if a.q is not None:
            np.testing.assert_allclose(a.q, b.q, atol=1e-5)
    assert "solved" in statuses  # the comparison covered answers, not only verdicts
    # The tip's clearance planes are taken with the tip at the target (world): the moved
    # solver places that target in its new base frame (it once used the old mount).
    q = moved.library.q[0]
    target, approach = arm_b.state(q).tip_position, arm_b.state(q).probe_axis
    assert moved._clearance is not None and built._clearance is not None
    np.testing.assert_allclose(moved._clearance.tip_joint_at(moved.robot, target, approach, q).homogeneous,
                               built._clearance.tip_joint_at(built.robot, target, approach, q).homogeneous,
                               atol=1e-12)
    cable = next(c for c in scene.cables if c.id == "L3-C")
    near = [(a, b) for a, b in ((moved.solve(vp.position, vp.approach, acceptance_deg=15.0),
                                 built.solve(vp.position, vp.approach, acceptance_deg=15.0))
                                for vp in ring(cable, TILTED.x - cable.xyz[0, 0], sectors=8))]
    assert [a.status for a, _ in near] == [b.status for _, b in near]
    assert any(a.solved for a, _ in near)


def test_gravity_follows_the_tilt_into_the_nlp() -> None:
    """At a tilted mount every solved answer passes the independent re-check, which uses the
    tilted robot's own gravity: had the NLP kept the upright gravity, its tensions would not
    balance the load."""
    base = paper_arm_robot()
    ik = IKSolver(base, PARAMS)
    ik.set_base(CarrierPose(0.0, 0.0, 0.0, 0.7, math.pi / 2))
    tilted = ik.robot
    assert np.allclose(tilted.model.gravity.linear, [0.0, -STANDARD_GRAVITY, 0.0], atol=1e-9)
    solved = 0
    for target, approach in _targets(tilted, 8, seed=5):
        res = ik.solve(target, approach)
        if res.solved:
            solved += 1
            verdict = pose_verdict(tilted, res.q, res.tensions, target, approach, params=PARAMS)
            assert verdict == ("solved", "")
            # Upright, the same answer is judged under another load: its tensions do not balance it.
            upright = base.with_mount(CarrierPose(0.0, 0.0, 0.0, 0.7).se3())
            there = upright.state(res.q)
            status, reason = pose_verdict(upright, res.q, res.tensions, there.tip_position, there.probe_axis,
                                          params=PARAMS)
            assert status == "tension-infeasible", reason
    assert solved >= 6


def test_a_pose_outside_the_corridor_leaves_the_solver_where_it_was(scene_toml: Path) -> None:
    scene = load_scene(scene_toml)
    arm, world = CollisionWorld.on_carrier(paper_arm_robot(), scene, TILTED)
    ik = IKSolver(arm, PARAMS, collision=world)
    with pytest.raises(CarrierPoseError, match="outside the corridor"):
        ik.set_base(CarrierPose(5.0, 5.0, 0.0))
    assert ik.collision is not None and ik.collision.base == TILTED
    assert np.allclose(ik.robot.mount.homogeneous, TILTED.se3().homogeneous)


def _turned(axis: np.ndarray, angle_deg: float) -> np.ndarray:
    """`axis` turned by angle_deg about a perpendicular."""
    side = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    side /= np.linalg.norm(side)
    a = math.radians(angle_deg)
    return math.cos(a) * axis + math.sin(a) * side


def test_the_cone_is_one_inequality_and_the_answer_stays_inside_it() -> None:
    """Approaches 12° off a valid pose's axis: with a 15° cone the IK answers inside the cone
    (and the independent re-check with the same cone agrees); the exact approach is judged at
    the IK's own 2° tolerance, so the same answer is refused there."""
    robot = paper_arm_robot()
    ik = IKSolver(robot, PARAMS)
    inside = tilted = 0
    for target, axis in _targets(robot, 8, seed=11):
        approach = _turned(axis, 12.0)
        res = ik.solve(target, approach, acceptance_deg=15.0)
        if not res.solved:
            continue
        inside += 1
        assert res.angle_error_deg <= 15.0 + 1e-3
        assert pose_verdict(robot, res.q, None, target, approach, params=PARAMS,
                            acceptance_deg=15.0) == ("solved", "")
        if res.angle_error_deg > PARAMS.angle_tol_deg:
            tilted += 1
            status, reason = pose_verdict(robot, res.q, None, target, approach, params=PARAMS)
            assert status == "unreachable" and "2°" in reason
    assert inside >= 6  # a valid pose lies inside every one of these cones
    assert tilted >= 6  # and the answers use it: the exact approach's equalities would hold z to 2°


def test_the_cone_opens_what_the_exact_approach_cannot_reach() -> None:
    """An approach tilted 12° from a sampled valid pose: within the cone an answer exists (the
    sampled pose itself), and the cone reaches targets the exact approach does not (measured:
    10 of 10 against 4 of 10)."""
    robot = paper_arm_robot()
    ik = IKSolver(robot, PARAMS)
    exact = cone = 0
    for target, axis in _targets(robot, 10, seed=13):
        approach = _turned(axis, 12.0)
        exact += ik.solve(target, approach).solved
        cone += ik.solve(target, approach, acceptance_deg=15.0).solved
    assert cone >= 8 and cone > exact


@pytest.mark.parametrize("bad", [-1.0, 90.0, math.nan])
def test_an_acceptance_outside_0_90_is_refused(bad: float) -> None:
    ik = IKSolver(paper_arm_robot(), PARAMS)
    with pytest.raises(Exception, match="acceptance_deg must be in"):
        ik.solve([0.3, 0.0, 0.5], [1.0, 0.0, 0.0], acceptance_deg=bad)


def test_more_seeds_start_before_the_library() -> None:
    """`solve(more_seeds=...)`: a valid configuration at its own probe pose, given as a further
    seed, is the first start: the answer comes from one start and stays by it (within what the
    tension-margin term moves it), where the library's seeds lead elsewhere. The stops stage hands
    its scene-screened samples over this way."""
    arm = paper_arm_robot()
    ik = IKSolver(arm, dataclasses.replace(PARAMS, projected_starts=0))  # IPOPT's own first start
    others = IKSolver(arm, IKParams(compile=False, library_size=4000, library_seed=1)).library.q
    rng = np.random.default_rng(11)
    closer = 0
    for q_star in others[rng.choice(len(others), 6, replace=False)]:
        state = arm.state(q_star)
        target, approach = state.tip_position, state.probe_axis
        given = ik.solve(target, approach, more_seeds=[q_star])
        plain = ik.solve(target, approach)
        assert given.solved and given.starts == 1 and plain.solved
        assert np.abs(given.q - q_star).max() < 0.1
        closer += np.linalg.norm(given.q - q_star) < np.linalg.norm(plain.q - q_star)
    assert closer >= 5


def test_a_joint_box_holds_the_answer_and_its_starts() -> None:
    """`solve(joint_box=...)`: a library configuration's own probe pose, solved in a box of
    ±0.05 rad around it, is solved inside that box; in boxes that leave out its side of the
    first coordinate (by 0.1 and 0.2 rad) every answer, solved or not, lies in the box and is
    measured where it lies, and one pose is still solved there, by another arm posture (the arm
    is redundant for a probe pose); with that coordinate pinned to the box's edge one pose is
    solved with it exactly there. A box outside the limits is refused."""
    arm = paper_arm_robot()
    ik = IKSolver(arm, PARAMS)
    rng = np.random.default_rng(3)
    elsewhere = held = 0
    for q_star in ik.library.q[rng.choice(len(ik.library.q), 4, replace=False)]:
        state = arm.state(q_star)
        target, approach = state.tip_position, state.probe_axis
        lower, upper = np.maximum(q_star - 0.05, arm.lower), np.minimum(q_star + 0.05, arm.upper)
        near = ik.solve(target, approach, joint_box=(lower, upper))
        assert near.solved and np.all((near.q >= lower) & (near.q <= upper))
        for shift in (0.1, 0.2):
            box_lower = arm.lower.copy()
            box_lower[0] = min(q_star[0] + shift, arm.upper[0])
            away = ik.solve(target, approach, joint_box=(box_lower, arm.upper), diagnose=False)
            assert away.q is not None and np.all(away.q >= box_lower)
            reached = arm.state(away.q).tip_position
            assert away.position_error == pytest.approx(np.linalg.norm(reached - target), abs=1e-9)
            elsewhere += away.solved
            # The first coordinate pinned off the library's value: a solve is possible only if
            # IPOPT itself holds the bound (an answer found elsewhere and clipped back misses).
            pinned_lower, pinned_upper = arm.lower.copy(), arm.upper.copy()
            pinned_lower[0] = pinned_upper[0] = box_lower[0]
            pinned = ik.solve(target, approach, joint_box=(pinned_lower, pinned_upper), diagnose=False)
            assert pinned.q is not None and pinned.q[0] == box_lower[0]
            held += pinned.solved
    assert elsewhere >= 1
    assert held >= 1  # measured: 1 of these 8 with the bound, 0 with the bound left out of the NLP
    with pytest.raises(UserInputError, match="joint_box"):
        ik.solve(target, approach, joint_box=(arm.lower - 0.1, arm.upper))
    with pytest.raises(UserInputError, match="joint_box"):
        ik.solve(target, approach, joint_box=(arm.upper, arm.lower))
