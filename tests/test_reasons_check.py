"""The broad search (plan/ik_broad.py) and the reason checks built on it (plan/reasons_check.py):
an answer it gives is valid by a re-check it does not share, a pose nothing reaches stays
unanswered after every seed, the answers do not depend on how the viewpoints are split, and the
sample skips the reasons that are proofs."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from tendonplan.plan.capability import CapabilityParams
from tendonplan.plan.carrier import CarrierParams, candidate_stops
from tendonplan.plan.ik import IKSolver, _batch_verdict, pose_verdict
from tendonplan.plan.ik_broad import BroadParams, BroadSearch, pair_rng, stops_to_search
from tendonplan.plan.reasons_check import (
    FOUND,
    PROOFS,
    ReasonCheckParams,
    ViewpointCheck,
    area_by_constraint,
    check_viewpoints,
    sample_to_check,
    summarise,
    upper95,
)
from tendonplan.plan.stop_plan import capability_maps
from tendonplan.plan.stops import score_pairs
from tendonplan.plan.stops_reasons import NO_VALID, NOT_DIAGNOSED, OUT_OF_REACH, WRIST_BLOCKED, ik_label
from tendonplan.plan.targets import Viewpoint, scene_viewpoints
from tendonplan.presets import Preset
from tendonplan.robot import paper_arm_robot
from tendonplan.robot.batch import BatchKinematics
from tendonplan.scene import CollisionWorld, build_scene, load_scene

CABLE = "L3-C"  # the right rack's top-tier inner cable, reachable from upright stops
GAP_M = Preset().stops.max_sample_gap_m
SMALL = BroadParams(witness=4, library=6, random=2, dense=2, random_draws=500, perturb_per_seed=5)


@pytest.fixture(scope="module")
def case(tmp_path_factory: pytest.TempPathFactory):
    scene = load_scene(build_scene("rect", length_m=4.0).write(tmp_path_factory.mktemp("rect4")))
    carrier = CarrierParams(mast_steps=2, tilts_deg=(0.0, 90.0), yaw_step_deg=180.0, stop_step_m=1.0,
                            lateral_steps=1)
    preset = dataclasses.replace(Preset(), carrier=carrier, capability=CapabilityParams(samples=100_000))
    robot = paper_arm_robot()
    maps = capability_maps(robot, preset, cache_dir=tmp_path_factory.mktemp("maps"))
    candidates = candidate_stops(scene, preset.carrier)
    viewpoints = scene_viewpoints([c for c in scene.cables if c.id == CABLE])
    return scene, preset, robot, maps, candidates, viewpoints


@pytest.fixture(scope="module")
def reached(case):
    """A (candidate, viewpoint) pair the stage's own IK solves, found among the best map scores."""
    scene, preset, robot, maps, candidates, viewpoints = case
    pairs = score_pairs(viewpoints, candidates, maps, robot.reach_m, preset.probe.acceptance_deg,
                        preset.stops.min_score, max_gap_m=preset.stops.max_sample_gap_m)
    ranked = sorted(((s, c, int(v)) for c, (vs, ss) in enumerate(zip(pairs.vps, pairs.scores, strict=True))
                     for v, s in zip(vs, ss, strict=True)), reverse=True)
    arm, world = CollisionWorld.on_carrier(robot, scene, candidates[0], params=preset.clearance)
    ik = IKSolver(arm, preset.ik, collision=world)
    for _, c, v in ranked[:40]:
        ik.set_base(candidates[c])
        vp = viewpoints[v]
        res = ik.solve(vp.position, vp.approach, acceptance_deg=preset.probe.acceptance_deg, diagnose=False)
        if res.solved:
            return c, v
    pytest.fail("no pair among the 40 best-scored is solved by the stage's IK")


def test_an_answer_of_the_broad_search_is_valid_on_a_fresh_robot_and_world(case, reached) -> None:
    scene, preset, robot, maps, candidates, viewpoints = case
    c, v = reached
    search = BroadSearch(robot, scene, preset, maps, candidates[-1], SMALL)
    vp = viewpoints[v]
    answer = search.search(vp, candidates[c], pair_rng(0, vp.id, c))
    assert answer.found and answer.q is not None and answer.starts >= 1
    # A fresh robot and world at that stop: FK, limits, σmin, statics, the cone, and coal.
    arm, world = CollisionWorld.on_carrier(paper_arm_robot(), scene, candidates[c], params=preset.clearance)
    status, reason = pose_verdict(arm, answer.q, None, vp.position, vp.approach, np.zeros(3), preset.ik,
                                  preset.probe.acceptance_deg)
    assert status == "solved", reason
    assert not world.collides(answer.q)


def test_the_stops_searched_first_are_the_ones_the_stage_scores_best(case, reached) -> None:
    """stops_to_search against the stops stage's own scoring (score_pairs, every candidate): the
    stops are within reach, the first has the best score with the sample gap, the order follows it."""
    _, preset, robot, maps, candidates, viewpoints = case
    _, v = reached
    vp = viewpoints[v]
    stops = stops_to_search(vp, candidates, maps, robot.reach_m, preset.probe.acceptance_deg, GAP_M, 3)
    pairs = score_pairs([vp], candidates, maps, robot.reach_m, preset.probe.acceptance_deg, 0.0,
                        max_gap_m=GAP_M)
    score = {c: float(s[0]) if len(s) else 0.0 for c, s in enumerate(pairs.scores)}
    assert len(stops) == 3
    for c in stops:
        assert np.linalg.norm(vp.position - candidates[c].se3().translation) <= robot.reach_m
    assert score[stops[0]] == max(score.values()) > 0
    assert [score[c] for c in stops] == sorted((score[c] for c in stops), reverse=True)


def test_the_stage_verdict_is_rechecked_at_its_own_stop(case, reached) -> None:
    """After a search at another stop, the stage IK's answer at the reached pair's stop is
    accepted: the re-check stands where the answer was found, not where the search last was."""
    scene, preset, robot, maps, candidates, viewpoints = case
    c, v = reached
    search = BroadSearch(robot, scene, preset, maps, candidates[0], SMALL)
    far = max(range(len(candidates)), key=lambda k: abs(candidates[k].x - candidates[c].x))
    search.search(viewpoints[v], candidates[far], pair_rng(0, viewpoints[v].id, far))
    res = search.diagnose(viewpoints[v], candidates[c])
    assert res.solved and search.accepted(viewpoints[v], res)


def test_a_probe_turned_against_its_cable_is_not_answered_after_every_seed(case) -> None:
    """The viewpoint with its approach reversed: the probe would point away from the jacket it is
    3 cm from, so its own body would pass through the cable. No seed of any source gives an
    answer, and every seed was tried."""
    scene, preset, robot, maps, candidates, viewpoints = case
    vp = viewpoints[0]
    reversed_vp = dataclasses.replace(vp, id="reversed", approach=-vp.approach)
    stops = stops_to_search(reversed_vp, candidates, maps, robot.reach_m, preset.probe.acceptance_deg,
                            GAP_M, 1)
    assert stops
    search = BroadSearch(robot, scene, preset, maps, candidates[0], SMALL)
    answer = search.search(reversed_vp, candidates[stops[0]], pair_rng(0, reversed_vp.id, stops[0]))
    assert not answer.found and answer.q is None
    seeds = search.seed_sources(reversed_vp, candidates[stops[0]], pair_rng(0, reversed_vp.id, stops[0]))
    assert answer.starts == sum(len(s) for s in seeds.values()) > SMALL.library
    # As a reason check: unanswered, with the verdict the stage's own IK gives at that stop.
    (check,) = check_viewpoints(search, [reversed_vp], candidates, maps, robot.reach_m, GAP_M,
                                ReasonCheckParams(samples=1, stops=1))
    assert check.found_from is None and check.stops == stops
    arm, world = CollisionWorld.on_carrier(robot, scene, candidates[stops[0]], params=preset.clearance)
    stage = IKSolver(arm, preset.ik, collision=world).solve(
        reversed_vp.position, reversed_vp.approach, acceptance_deg=preset.probe.acceptance_deg)
    assert not stage.solved
    assert (check.diagnosis, check.reason) == (ik_label(stage), f"{stage.status}: {stage.reason}")


def test_the_answers_do_not_depend_on_how_the_viewpoints_are_split(case, reached) -> None:
    scene, preset, robot, maps, candidates, viewpoints = case
    _, v = reached
    params = ReasonCheckParams(samples=2, stops=2, seed=3)
    search = BroadSearch(robot, scene, preset, maps, candidates[0], SMALL)
    pair = [viewpoints[v - 1], viewpoints[v]]
    both = check_viewpoints(search, pair, candidates, maps, robot.reach_m, GAP_M, params)
    fresh = BroadSearch(robot, scene, preset, maps, candidates[-1], SMALL)
    alone = check_viewpoints(fresh, [viewpoints[v]], candidates, maps, robot.reach_m, GAP_M, params)
    assert both[1].found_from is not None
    assert [(c.stops, c.found_from, c.found_by, c.starts) for c in both[1:]] == [
        (c.stops, c.found_from, c.found_by, c.starts) for c in alone]


def test_the_sample_skips_the_proofs_and_is_seeded() -> None:
    listed = [NO_VALID] * 10 + [NOT_DIAGNOSED] * 3 + [WRIST_BLOCKED] * 5 + [OUT_OF_REACH] * 4
    categories = {f"v{i:02d}": cat for i, cat in enumerate([*listed, "collision with a cable"])}
    sample = sample_to_check(categories, ReasonCheckParams(samples=4, seed=1))
    assert set(sample) == {NO_VALID, NOT_DIAGNOSED, "collision with a cable"}
    assert not set(sample) & set(PROOFS)
    assert [len(sample[k]) for k in (NO_VALID, NOT_DIAGNOSED, "collision with a cable")] == [4, 3, 1]
    assert all(categories[i] == cat for cat, ids in sample.items() for i in ids)
    assert sample == sample_to_check(categories, ReasonCheckParams(samples=4, seed=1))
    draws = {tuple(sample_to_check(categories, ReasonCheckParams(samples=4, seed=s))[NO_VALID])
             for s in range(8)}
    assert len(draws) > 1  # a random sample, not the first ids
    found = sample[NOT_DIAGNOSED][0]
    checks = [ViewpointCheck(i, [0], found_from=0 if i == found else None)
              for ids in sample.values() for i in ids]
    summary = summarise(categories, sample, checks)
    assert [(c.category, c.viewpoints, len(c.checks)) for c in summary] == [
        (NO_VALID, 10, 4), (NOT_DIAGNOSED, 3, 3), ("collision with a cable", 1, 1)]
    assert [c.confirmed for c in summary] == [True, False, True]
    assert summary[1].to_json()["answered_share"] == pytest.approx(1 / 3)
    for c in summary[0].checks:
        c.diagnosis = "out of reach (IK)"
    for c in summary[1].checks[1:]:
        c.diagnosis = "collision with a cable"
    areas = {NO_VALID: 1.2, NOT_DIAGNOSED: 0.9, WRIST_BLOCKED: 0.5}  # the cable's check left no diagnosis
    split = area_by_constraint(areas, summary)
    assert split == pytest.approx({"out of reach (IK)": 1.2, FOUND: 0.3, "collision with a cable": 0.6,
                                   WRIST_BLOCKED: 0.5})
    assert sum(split.values()) == pytest.approx(sum(areas.values()), rel=1e-15)


def test_the_upper_bound_of_a_share_is_the_exact_one_sided_95_percent_bound() -> None:
    """k = 0 has a closed form, 1 - 0.05^(1/n); k > 0 is where P(X <= k | p) = 0.05."""
    for n in (1, 6, 20):
        assert upper95(0, n) == pytest.approx(1 - 0.05 ** (1 / n), rel=1e-9)
    p = upper95(2, 10)
    tail = sum(math.comb(10, j) * p**j * (1 - p) ** (10 - j) for j in range(3))
    assert tail == pytest.approx(0.05, rel=1e-7)
    assert upper95(5, 5) == 1.0


def test_the_broad_search_finds_a_panda_pose_made_from_one_of_its_free_configurations(
        case, panda, tmp_path_factory: pytest.TempPathFactory) -> None:
    """The robot is data: a Panda at a stop of the same scene, its target the tip pose of a valid,
    collision-free configuration (so an answer exists); the search finds one, valid on a fresh
    world by the same re-check."""
    scene, preset, _, _, candidates, _ = case
    maps = capability_maps(panda, preset, cache_dir=tmp_path_factory.mktemp("panda_maps"))
    pose = candidates[len(candidates) // 2]
    search = BroadSearch(panda, scene, preset, maps, pose, SMALL)
    free = search.valid_free(search.ik.robot.random_q(400, np.random.default_rng(5)))
    assert len(free)
    v = _batch_verdict(search.ik.robot, BatchKinematics(search.ik.robot), free[:1])
    target = Viewpoint("made", 0.0, 0, v.tips[0], v.axes[0], id="made")
    answer = search.search(target, pose, pair_rng(0, target.id, 0))
    assert answer.found and answer.q is not None
    arm, world = CollisionWorld.on_carrier(panda, scene, pose, params=preset.clearance)
    status, reason = pose_verdict(arm, answer.q, None, target.position, target.approach, np.zeros(3),
                                  preset.ik, preset.probe.acceptance_deg)
    assert status == "solved", reason
    assert not world.collides(answer.q)
