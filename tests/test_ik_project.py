"""The IK's Newton projection of given starts (plan/ik_project.py) and how the IK uses it.

Oracles: the robot's FK for the tip, the first-order minimum-norm step for how far q moves,
`pose_verdict` for the pose, and a collision world built afresh at the stop for the scene.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from tendonplan.plan.ik import IKParams, IKSolver, pose_verdict
from tendonplan.plan.ik_project import TOL_FACTOR, project_tip
from tendonplan.robot import paper_arm_robot
from tendonplan.scene import CarrierPose, CollisionWorld, build_scene, load_scene

PARAMS = IKParams(compile=False, library_size=4000)
CONE_DEG = 15.0
STOP = CarrierPose(2.0, 0.2, 0.0, 0.7, 0.0)  # upright beside the left rack


@pytest.fixture(scope="module")
def scene_toml(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_scene("rect", length_m=4.0).write(tmp_path_factory.mktemp("rect4"))


def test_the_projection_lands_on_the_target_with_about_the_least_motion() -> None:
    """From a configuration 0.03 rad off a known solution in every coordinate the tip lands
    within TOL_FACTOR of the tolerance (FK), and q moves no farther than to that solution (the
    minimum-norm step moves least among the steps that close the error, to first order)."""
    arm = paper_arm_robot()
    library = IKSolver(arm, PARAMS).library.q
    rng = np.random.default_rng(5)
    for q_star in library[rng.choice(len(library), 8, replace=False)]:
        q0 = np.clip(q_star + rng.uniform(-0.03, 0.03, arm.nq), arm.lower, arm.upper)
        target = arm.tip_position(q_star)
        q = project_tip(arm, q0, target, arm.lower, arm.upper, PARAMS.position_tol_m)
        assert q is not None
        assert np.linalg.norm(arm.tip_position(q) - target) <= TOL_FACTOR * PARAMS.position_tol_m
        assert np.all((q >= arm.lower) & (q <= arm.upper))
        assert np.linalg.norm(q - q0) <= 1.05 * np.linalg.norm(q_star - q0)


def test_a_projected_start_is_the_answer_without_ipopt_and_passes_the_verdict() -> None:
    """A start near a valid pose, projected and accepted, costs no IPOPT start and passes
    `pose_verdict` in the cone; with the projection off the same call runs IPOPT."""
    arm = paper_arm_robot()
    ik = IKSolver(arm, PARAMS)
    off = IKSolver(arm, dataclasses.replace(PARAMS, projected_starts=0))
    library = IKSolver(arm, dataclasses.replace(PARAMS, library_seed=1)).library.q
    rng = np.random.default_rng(8)
    projected = 0
    for q_star in library[rng.choice(len(library), 8, replace=False)]:
        state = arm.state(q_star)
        target, approach = state.tip_position, state.probe_axis
        start = np.clip(q_star + rng.uniform(-0.02, 0.02, arm.nq), arm.lower, arm.upper)
        res = ik.solve(target, approach, more_seeds=[start], acceptance_deg=CONE_DEG)
        assert res.solved
        if res.starts == 0:
            projected += 1
            verdict = pose_verdict(arm, res.q, res.tensions, target, approach, params=PARAMS,
                                   acceptance_deg=CONE_DEG)
            assert verdict[0] == "solved", verdict
            assert off.solve(target, approach, more_seeds=[start], acceptance_deg=CONE_DEG).starts >= 1
    assert projected >= 5  # the projection answered most of them


def test_a_projected_pose_that_collides_is_not_the_answer(scene_toml: Path) -> None:
    """Starts that are valid for their own tip pose but collide at the stop: the projection
    lands on them unchanged, the scene check refuses them, and whatever the IK answers after
    IPOPT is clear of the scene in a world built afresh."""
    scene = load_scene(scene_toml)
    arm, world = CollisionWorld.on_carrier(paper_arm_robot(), scene, STOP)
    ik = IKSolver(arm, PARAMS, collision=world)
    library = ik.library.q
    hits = library[world.collides_many(library)][:4]
    assert len(hits) == 4
    _, fresh = CollisionWorld.on_carrier(paper_arm_robot(), scene, STOP)
    for q_bad in hits:
        state = arm.state(q_bad)
        res = ik.solve(state.tip_position, state.probe_axis, more_seeds=[q_bad], acceptance_deg=CONE_DEG)
        assert res.starts >= 1 or not res.solved  # never the projected colliding start
        if res.solved:
            assert not fresh.check(res.q).pairs and not np.allclose(res.q, q_bad, atol=1e-9)


@pytest.mark.parametrize("failing", ["singular", "tension-infeasible", "cone"])
def test_a_projected_start_that_fails_the_pose_verdict_is_not_the_answer(failing: str) -> None:
    """Starts already on their own tip whose pose fails one verdict alone (σmin, tensions, or the
    probe axis turned 90° from the approach, outside the 15° cone): the projection returns them
    unchanged, and the IK's pose check must refuse them, with no scene to do it instead."""
    arm = paper_arm_robot()
    ik = IKSolver(arm, PARAMS)
    starts = []
    for q in arm.random_q(4000, np.random.default_rng(2)):
        state = arm.state(q)
        approach = state.probe_axis if failing != "cone" else np.cross(state.probe_axis, [0.0, 0.0, 1.0])
        if np.linalg.norm(approach) < 0.5:
            continue
        status, _ = pose_verdict(arm, q, None, state.tip_position, approach, params=PARAMS,
                                 acceptance_deg=CONE_DEG)
        wanted = "unreachable" if failing == "cone" else failing
        if status == wanted and (failing == "cone" or pose_verdict(
                arm, q, None, state.tip_position, state.probe_axis, params=PARAMS,
                acceptance_deg=CONE_DEG)[0] == failing):
            starts.append((q, state.tip_position, approach))
        if len(starts) == 3:
            break
    assert len(starts) == 3
    for q, target, approach in starts:
        assert np.allclose(project_tip(arm, q, target, arm.lower, arm.upper, PARAMS.position_tol_m), q)
        res = ik.solve(target, approach, more_seeds=[q], acceptance_deg=CONE_DEG)
        assert res.starts >= 1 or not res.solved  # never the projected start itself
        if res.solved:
            assert pose_verdict(arm, res.q, res.tensions, target, approach, params=PARAMS,
                                acceptance_deg=CONE_DEG)[0] == "solved"
