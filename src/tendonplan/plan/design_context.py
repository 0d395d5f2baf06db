"""A design study as plain data (`StudySpec`) and what a process rebuilds from it once
(`study_context`): the scene, the preset, the cables, the viewpoints at the full density and the
confirmation's sampled rings with their bands (plan/design.py's module docstring). Every task of
a study (bound, confirmation, reason check) starts here, in this process or on a Dask worker.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tendonplan.plan.capability import CapabilityMap
from tendonplan.plan.carrier import candidate_stops
from tendonplan.plan.coverage import covered_cells
from tendonplan.plan.design_coverage import grown_footprint
from tendonplan.plan.design_space import apply_changes
from tendonplan.plan.ik_verdict import angle_limit_deg
from tendonplan.plan.stop_plan import capability_maps
from tendonplan.plan.targets import Viewpoint, ViewpointParams, scene_viewpoints
from tendonplan.presets import Preset, load_preset
from tendonplan.robot import PaperArmParams, Robot, paper_arm_robot
from tendonplan.scene.collision import CarrierPose


@dataclass(frozen=True)
class StudySpec:
    """What a design study is, as plain data a worker rebuilds it from."""

    scene: str  # absolute path of scene.toml
    preset: str  # name or path
    seed: int
    arm: PaperArmParams  # the design everything is changed from (the paper arm by default)
    cables: tuple[str, ...] | None = None
    cache_dir: str | None = None  # the capability maps' cache (default: the user's cache)

    def key(self) -> str:
        text = json.dumps(dataclasses.asdict(self), sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:20]


@dataclass(frozen=True)
class StudyContext:
    scene: Any
    preset: Preset
    cables: list[Any]
    viewpoints: list[Viewpoint]  # the full density: the bound that ranks designs
    grown: list[Viewpoint]  # the same, footprints grown by the cone's largest shift
    sampled: list[Viewpoint]  # the confirmation's rings
    sampled_grown: list[Viewpoint]
    bands: dict[str, np.ndarray]  # per cable, the cells inside the sampled rings' nominal footprints
    viewpoint_params: ViewpointParams
    inputs: str  # pipeline.inputs_digest: what the preset and the scene's files hold


@functools.lru_cache(maxsize=2)
def study_context(spec: StudySpec) -> StudyContext:
    """Scene, preset, cables and viewpoints of a study, once per process."""
    from tendonplan.pipeline import inputs_digest
    from tendonplan.scene.scene import load_scene

    preset = study_preset(spec)
    scene = load_scene(spec.scene)
    cables = list(scene.cables) if spec.cables is None else [c for c in scene.cables if c.id in spec.cables]
    cone_deg = angle_limit_deg(preset.ik, preset.probe.acceptance_deg)
    viewpoints = scene_viewpoints(cables)
    step = preset.design.confirm_axial_step_m
    vp_params = ViewpointParams(axial_step_m=step) if step > 0 else ViewpointParams()
    sampled = scene_viewpoints(cables, vp_params) if step > 0 else viewpoints
    nominal = covered_cells(cables, sampled, [vp.id for vp in sampled])
    bands = {cid: c.covered for cid, c in nominal.items()}
    grown = [grown_footprint(vp, cone_deg) for vp in viewpoints]
    sampled_grown = [grown_footprint(vp, cone_deg) for vp in sampled] if step > 0 else grown
    return StudyContext(scene, preset, cables, viewpoints, grown, sampled, sampled_grown, bands, vp_params,
                    inputs_digest(scene, preset))


def study_preset(spec: StudySpec) -> Preset:
    """The preset with the study's seed and the [design] table's map resolution in [capability]."""
    preset = load_preset(spec.preset)
    return dataclasses.replace(
        preset, ik=dataclasses.replace(preset.ik, library_seed=spec.seed),
        capability=dataclasses.replace(preset.capability, seed=spec.seed,
                                       samples=preset.design.map_samples))


def design_of(spec: StudySpec, ctx: StudyContext, changes: dict[str, Any]) -> tuple[PaperArmParams, Preset]:
    arm, carrier = apply_changes(spec.arm, ctx.preset.carrier, changes)
    return arm, dataclasses.replace(ctx.preset, carrier=carrier)


def design_maps(robot: Any, preset: Preset, spec: StudySpec) -> dict[float, CapabilityMap]:
    return capability_maps(robot, preset, cache_dir=None if spec.cache_dir is None else Path(spec.cache_dir))


@dataclass(frozen=True)
class DesignSetup:
    """What a bound or a reason check of one design stands on: its preset, robot, capability maps
    (one per tilt) and candidate stops, with the study's context."""

    ctx: StudyContext
    preset: Preset
    robot: Robot
    maps: dict[float, CapabilityMap]
    candidates: list[CarrierPose]


def design_setup(spec: StudySpec, changes: dict[str, Any]) -> DesignSetup:
    ctx = study_context(spec)
    arm, preset = design_of(spec, ctx, changes)
    robot = paper_arm_robot(arm)
    return DesignSetup(ctx, preset, robot, design_maps(robot, preset, spec),
                       candidate_stops(ctx.scene, preset.carrier))
