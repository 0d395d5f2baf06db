"""The stops stage's inputs on the built-in `rect` with the default preset, for the IK benchmarks
that replay its calls (ik_project.py, ik_diagnose.py)."""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tendonplan.plan.carrier import candidate_stops
from tendonplan.plan.stop_plan import capability_maps
from tendonplan.plan.stops import score_pairs
from tendonplan.plan.targets import Viewpoint, scene_viewpoints
from tendonplan.presets import Preset, load_preset
from tendonplan.robot import Robot, paper_arm_robot
from tendonplan.scene import CarrierPose, Scene, build_scene, load_scene


@dataclass
class StopsJob:
    scene: Scene
    preset: Preset
    robot: Robot
    maps: dict[float, Any]
    candidates: list[CarrierPose]
    viewpoints: list[Viewpoint]
    pairs: Any  # plan.stops._Pairs: the likely (stop, viewpoint) pairs by the maps


def stops_job(length_m: float) -> StopsJob:
    """A `length_m` rect, every cable: maps (cached on disk), candidates, viewpoints, likely pairs."""
    scene = load_scene(build_scene("rect", length_m=length_m).write(Path(tempfile.mkdtemp())))
    preset = load_preset("default")
    robot = paper_arm_robot()
    maps = capability_maps(robot, preset)
    candidates = list(candidate_stops(scene, preset.carrier))
    viewpoints = scene_viewpoints(scene.cables)
    pairs = score_pairs(viewpoints, candidates, maps, robot.reach_m, preset.probe.acceptance_deg,
                        preset.stops.min_score, max_gap_m=preset.stops.max_sample_gap_m)
    return StopsJob(scene, preset, robot, maps, candidates, viewpoints, pairs)
