"""Self-collision: pair rule from the URDF, the broad phase never culls a contact, coal decides."""

from __future__ import annotations

import numpy as np
import pytest

from tendonplan.robot import PaperArmParams, paper_arm_robot
from tendonplan.robot.arm import PaperArmGeometry
from tendonplan.robot.selfcollision import (
    ADJACENT,
    SAME_BODY,
    TOUCHING,
    SelfCollision,
    segment_distances,
    self_collision,
)

FOLD = np.radians([0.0, 0.0, 0.0, 110.0, -60.0, 0.0, 60.0])  # elbow and wrist folded back, at limits


def _fat_arm():
    """The paper arm with wide platforms: a wrist folded back reaches the upper arm."""
    return paper_arm_robot(PaperArmParams(geometry=PaperArmGeometry(platform_radius_m=0.14)))


def test_paper_arm_pair_rule() -> None:
    sc = SelfCollision(paper_arm_robot())
    tested = {p.names for p in sc.pairs}
    reasons = {e.names: e.reason for e in sc.excluded}
    # Rigid bodies: {shoulder_fixed}, {shoulder_moving, upper_arm}, {intermediate, wrist_fixed},
    # {wrist_moving, probe}; the universal-joint links between them carry no geometry.
    assert reasons[("shoulder_fixed_0", "shoulder_moving_0")] == ADJACENT
    assert reasons[("upper_arm_0", "intermediate_0")] == ADJACENT
    assert reasons[("shoulder_moving_0", "upper_arm_0")] == SAME_BODY
    # The wrist shaft passes through the wrist centre, where the intermediate link ends.
    assert reasons[("intermediate_0", "wrist_moving_1")] == TOUCHING
    # A folded elbow can bring the wrist's fixed platform onto the upper arm: tested.
    assert ("upper_arm_0", "wrist_fixed_0") in tested
    assert ("upper_arm_0", "wrist_moving_0") in tested
    assert ("shoulder_fixed_0", "probe_tip_0") in tested
    assert len(sc.pairs) == 23 and len(sc.pairs) + len(sc.excluded) == 9 * 8 // 2
    assert [e.links for e in sc.touching] == [("intermediate", "wrist_moving")]


def test_rest_pose_kept_and_folded_wrist_rejected() -> None:
    fat = _fat_arm()
    q_rest = np.zeros(7)
    q_mirror = FOLD * np.array([1, 1, 1, 1, -1, 1, 1])  # wrist bent the other way: away from the arm
    hit = self_collision(fat, np.array([q_rest, FOLD, q_mirror]))
    assert hit.tolist() == [False, True, False]
    sc = SelfCollision(fat)
    assert [p.names for p in sc.colliding_pairs(FOLD)] == [("upper_arm_0", "wrist_moving_0")]
    d = dict(zip([p.names for p in sc.pairs], sc.pair_distances(FOLD), strict=True))
    assert d[("upper_arm_0", "wrist_moving_0")] < 0.0 < d[("upper_arm_0", "probe_tip_0")]
    # With the contract's default radii the same fold stays clear of the upper arm by ~5 cm.
    default = SelfCollision(paper_arm_robot())
    assert not default.check(FOLD[None])[0]
    assert 0.04 < default.pair_distances(FOLD).min() < 0.07


def test_broad_phase_never_culls_a_contact(rng) -> None:
    """check() equals the exact coal test of every pair, on samples crowded around the fold."""
    robot = paper_arm_robot(PaperArmParams(geometry=PaperArmGeometry(
        platform_radius_m=0.14, upper_arm_radius_m=0.06, shaft_radius_m=0.04, probe_radius_m=0.04)))
    sc = SelfCollision(robot)
    Q = robot.random_q(1500, rng)
    Q[:, 3] = rng.uniform(np.radians(90), np.radians(110), len(Q)) * rng.choice([-1, 1], len(Q))
    Q[:, 6] = rng.uniform(np.radians(40), np.radians(60), len(Q)) * rng.choice([-1, 1], len(Q))
    fast = sc.check(Q)
    exact = np.array([bool(sc.colliding_pairs(q)) for q in Q])
    assert np.array_equal(fast, exact)
    assert 20 < exact.sum() < len(Q) - 20  # both outcomes represented
    assert sc.stats.samples == len(Q) and sc.stats.narrow_calls < sc.stats.pair_tests / 4


def test_segment_distances_against_dense_sampling(rng) -> None:
    n = 150
    p1, q1, p2, q2 = (rng.normal(size=(n, 3)) for _ in range(4))
    q2[:30] = p2[:30] + (q1[:30] - p1[:30]) * 0.7  # parallel pairs
    q1[30:45] = p1[30:45]  # a point against a segment
    q1[45:55], q2[45:55] = p1[45:55], p2[45:55]  # two points
    d = segment_distances(p1, q1, p2, q2)
    t = np.linspace(0.0, 1.0, 201)
    a = p1[:, None] + t[None, :, None] * (q1 - p1)[:, None]
    b = p2[:, None] + t[None, :, None] * (q2 - p2)[:, None]
    brute = np.linalg.norm(a[:, :, None] - b[:, None, :], axis=3).min(axis=(1, 2))
    assert np.all(d <= brute + 1e-12)  # never above the true distance: the cull is conservative
    np.testing.assert_allclose(d, brute, atol=1e-2)  # grid step 1/200 of segments ~2 long


def test_generic_robot_panda_meshes(panda, rng) -> None:
    """Any URDF: Panda meshes (BVH) get sphere bounds; touching-at-rest pairs are named, not tested."""
    sc = SelfCollision(panda)
    assert ("panda_link0_0", "panda_link1_0") in {e.names for e in sc.excluded if e.reason == ADJACENT}
    assert {e.names for e in sc.touching} == {("panda_link5_0", "panda_link7_0"),
                                              ("panda_link5_0", "panda_hand_0")}
    Q = panda.random_q(150, rng)
    assert np.array_equal(sc.check(Q), [bool(sc.colliding_pairs(q)) for q in Q])


@pytest.mark.parametrize("n", [0, 1])
def test_empty_and_single_batches(n: int) -> None:
    assert self_collision(paper_arm_robot(), np.zeros((n, 7))).shape == (n,)
