"""The stops stage's scene screen: the map's valid samples near a pair, checked at the stop.

Oracles: the robot mounted at the stop (FK: tip within the gap, axis within the cone), a collision
world built afresh there and asked for its distances (`check`, not the screen's yes/no query).
What the screen buys the selection is held in test_stops.py.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from tendonplan.plan.capability import CapabilityMap, CapabilityParams
from tendonplan.plan.stops_screen import SampleScreen
from tendonplan.plan.targets import scene_viewpoints
from tendonplan.presets import load_preset
from tendonplan.robot import Robot, paper_arm_robot
from tendonplan.scene import CarrierPose, CollisionWorld, build_scene, load_scene

CABLE = "L3-C"
GAP_M, CONE_DEG = 0.06, 15.0
STOP = CarrierPose(2.0, 0.0, 0.0, 0.85, 0.0)  # upright on the centre line, facing along the tunnel
# and two more upright stops, beside the racks, for the pairs the screen defers
STOPS = (STOP, CarrierPose(2.0, 0.2, 0.0, 0.7, 0.0), CarrierPose(2.5, -0.2, math.pi, 1.0, 0.0))
KEEP = 3


@pytest.fixture(scope="module")
def setting(tmp_path_factory: pytest.TempPathFactory):
    scene = load_scene(build_scene("rect", length_m=4.0).write(tmp_path_factory.mktemp("rect4")))
    arm = paper_arm_robot()
    preset = load_preset("default")
    cmap = CapabilityMap.build(arm, tilt_rad=0.0, sigma_required=preset.ik.sigma_required,
                               tension_margin_n=preset.ik.tension_margin_n,
                               params=CapabilityParams(samples=300_000))
    screen = SampleScreen({0.0: cmap}, GAP_M, CONE_DEG, max_samples=32, keep=KEEP)
    world = CollisionWorld.for_robot(arm, scene, params=preset.clearance)
    every = scene_viewpoints([c for c in scene.cables if c.id == CABLE])
    screened = {}
    for stop in STOPS:
        vps = [vp for vp in every if np.linalg.norm(vp.position - [stop.x, stop.y, stop.z]) <= arm.reach_m]
        world.set_base(stop)
        screened[stop] = (vps, screen.free_samples(world, stop, vps))
    return scene, arm, preset, cmap, screen, screened


def _fresh_world(arm: Robot, scene, preset, stop: CarrierPose) -> tuple[Robot, CollisionWorld]:
    return CollisionWorld.on_carrier(arm, scene, stop, params=preset.clearance)


def test_every_free_sample_is_clear_of_the_scene_and_near_its_viewpoint(setting) -> None:
    scene, arm, preset, _, _, screened = setting
    vps, free = screened[STOP]
    mounted, world = _fresh_world(arm, scene, preset, STOP)
    assert sum(len(Q) for Q in free) >= 10  # not vacuous: L3-C is the demo's reachable cable
    assert all(len(Q) <= KEEP for Q in free)
    for vp, Q in zip(vps, free, strict=True):
        for q in Q:
            state = mounted.state(q)
            assert np.linalg.norm(state.tip_position - vp.position) <= GAP_M + 1e-6
            assert state.probe_axis @ vp.approach >= math.cos(math.radians(CONE_DEG)) - 1e-6
            report = world.check(q)
            assert not report.pairs, report.pairs


def test_a_pair_without_a_free_sample_had_only_colliding_ones(setting) -> None:
    """Every one of the (at most 32) nearest valid samples of a deferred pair collides, by the
    fresh world's distances; and such pairs exist (the screen is not vacuous)."""
    scene, arm, preset, cmap, screen, screened = setting
    blocked = 0
    for stop, (vps, free) in screened.items():
        _, world = _fresh_world(arm, scene, preset, stop)
        M = stop.se3()
        for vp, Q in zip(vps, free, strict=True):
            rows = cmap.samples.near((vp.position - M.translation) @ M.rotation, vp.approach @ M.rotation,
                                     CONE_DEG, GAP_M)[: screen.max_samples]
            if len(Q) or not len(rows):
                continue
            blocked += 1
            for q in cmap.samples.configurations(rows):
                assert world.check(q).pairs
    assert blocked >= 3


def test_a_world_at_another_stop_is_refused(setting) -> None:
    scene, arm, preset, _, screen, screened = setting
    vps = screened[STOP][0]
    world = CollisionWorld.for_robot(arm, scene, params=preset.clearance)
    world.set_base(dataclasses.replace(STOP, x=1.0))
    with pytest.raises(ValueError, match="stands at"):
        screen.free_samples(world, STOP, vps[:1])


def test_the_scene_fields_give_the_free_samples_coal_gives(setting) -> None:
    """With the robot, the screen checks the samples by the whole scene's fields and proofs
    (plan/fast_collision_scene.py), coal deciding what they cannot: the same free samples, in
    the same order, as coal on every sample, with fewer samples decided (no chunks of 8). With
    the fields built at once, and after coal has spent a little (its first stop), the same."""
    scene, arm, preset, cmap, screen, screened = setting
    world = CollisionWorld.for_robot(arm, scene, params=preset.clearance)
    for after_s in (0.0, 1e-9):
        fast = SampleScreen({0.0: cmap}, GAP_M, CONE_DEG, max_samples=32, keep=KEEP, robot=arm,
                            fields_after_s=after_s)
        for k, (stop, (vps, free)) in enumerate(screened.items()):
            world.set_base(stop)
            for by_coal, by_fields in zip(free, fast.free_samples(world, stop, vps), strict=True):
                np.testing.assert_array_equal(by_fields, by_coal)
            assert (fast._term is not None) == (k > 0 or after_s == 0.0)
        assert 0 < fast.checked <= screen.checked
        assert (fast.coal_s > 0.0) == (after_s > 0.0)
        assert fast._term is not None and fast._term.stats.by_screen > 0.5 * fast._term.stats.states
