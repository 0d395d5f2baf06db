"""The stops stage end to end: viewpoints, capability maps, selection, assignment, reasons, coverage.

`plan_stops(robot, scene, preset)` answers, for a tunnel scene and the cables to inspect, which
carrier stops and mounts to use, which viewpoints each serves (with the configuration that reaches
each), what fraction of every jacket is covered, and why every patch that is not is not
(plan/stops.py for the selection, plan/stops_reasons.py for the reasons).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from tendonplan.errors import UserInputError
from tendonplan.plan.barriers import Barrier
from tendonplan.plan.capability import CapabilityMap, CapabilityParams
from tendonplan.plan.capability_build import ProgressFn
from tendonplan.plan.carrier import candidate_stops
from tendonplan.plan.coverage import COVERED, Coverage, GridParams, coverage
from tendonplan.plan.ik import IKSolver
from tendonplan.plan.ik_broad import BroadSearch
from tendonplan.plan.motion import scene_free_barriers
from tendonplan.plan.reasons_check import CategoryCheck, ReasonCheckParams, area_by_constraint, check_outcomes
from tendonplan.plan.stops import (
    CoverGrid,
    LikelyPairs,
    Progress,
    Stop,
    StopSelector,
    StopsParams,
    StopsStatus,
    ViewpointOutcome,
    ViewpointStatus,
    order_along,
    prune_stops,
    score_pairs,
)
from tendonplan.plan.stops_confirm import ConfirmMany
from tendonplan.plan.stops_reasons import REDUNDANT_LABEL, SolveMany, diagnose
from tendonplan.plan.stops_screen import DEFAULT_GAP_M, SampleScreen
from tendonplan.plan.targets import Viewpoint, ViewpointParams, scene_viewpoints
from tendonplan.plan.wrist_clearance import check_viewpoints
from tendonplan.presets import Preset
from tendonplan.robot.model import Robot
from tendonplan.scene.cables import Cable
from tendonplan.scene.collision import CarrierPose, CollisionWorld
from tendonplan.scene.scene import Scene, first_point_outside


@dataclass
class StopPlan:
    """What the stops stage found: the stops, every viewpoint's outcome, the coverage."""

    status: StopsStatus
    reason: str
    stops: list[Stop]
    outcomes: list[ViewpointOutcome]
    coverage: Coverage
    timings_s: dict[str, float] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    reason_checks: list[CategoryCheck] = field(default_factory=list)  # [stops] check_samples > 0

    def summary(self) -> dict[str, Any]:
        """The top of stops.json: status, counts, coverage and timings."""
        by_status: dict[str, int] = {}
        for o in self.outcomes:
            by_status[str(o.status)] = by_status.get(str(o.status), 0) + 1
        return {
            "status": str(self.status),
            "reason": self.reason,
            "stop_count": len(self.stops),
            "viewpoint_count": len(self.outcomes),
            "viewpoints_by_status": dict(sorted(by_status.items())),
            "coverage": self.coverage_json(),
            "reason_checks": [c.to_json() for c in self.reason_checks],
            "timings": {k: round(v, 3) for k, v in self.timings_s.items()},
            "counts": self.counts,
        }

    def coverage_json(self) -> dict[str, Any]:
        """Coverage per cable and in total, the area by reason and, with reason checks, by what
        binds as their samples estimate it (plan/reasons_check.py)."""
        areas = self.coverage.area_by_label()
        out = {"total": self.coverage.total, "per_cable": self.coverage.per_cable, "area_by_reason_m2": areas}
        if self.reason_checks:
            uncovered = {k: v for k, v in areas.items() if k != COVERED}
            out["area_by_constraint_m2"] = area_by_constraint(uncovered, self.reason_checks)
        return out

    def to_json(self) -> dict[str, Any]:
        return {**self.summary(), "stops": [s.to_json() for s in self.stops],
                "viewpoints": [o.to_json() for o in self.outcomes]}


def capability_maps(robot: Robot, preset: Preset, *, params: CapabilityParams | None = None,
                    cache_dir: Path | None = None, progress: ProgressFn | None = None
                    ) -> dict[float, CapabilityMap]:
    """tilt -> the robot's capability map, for every tilt the preset's carrier allows, with the
    preset's validity (σ, tension margin, contact force) and `params` (default: the preset's
    [capability]): the cached maps loaded, the others built in one pass and cached."""
    return CapabilityMap.load_or_build_tilts(
        robot, tilts_rad=preset.carrier.tilts_rad, sigma_required=preset.ik.sigma_required,
        tension_margin_n=preset.ik.tension_margin_n, contact_force_n=preset.probe.contact_force_n,
        params=params or preset.capability, cache_dir=cache_dir, progress=progress)


def plan_stops(robot: Robot, scene: Scene, preset: Preset, *, cables: Sequence[Cable] | None = None,
               viewpoint_params: ViewpointParams | None = None, grid: GridParams | None = None,
               params: StopsParams | None = None, capability: CapabilityParams | None = None,
               cache_dir: Path | None = None, progress: Progress | None = None,
               solve_many: SolveMany | None = None, confirm_many: ConfirmMany | None = None) -> StopPlan:
    """Stops, assignments, reasons and coverage for the cables to inspect (module docstring).

    Args:
        robot: the arm (its own mount is ignored: every candidate stop places it).
        scene: the tunnel; its corridor bounds the stops.
        preset: IK, clearance, probe (force, acceptance cone) and carrier parameters.
        cables: the cables to inspect (default: every cable of the scene).
        viewpoint_params, grid: viewpoint sampling and the coverage report's grid.
        params: the selection's thresholds and budgets.
        capability, cache_dir: the capability maps' resolution and their disk cache.
        progress: called with (stage, done, total) on long steps.
        solve_many: computes the reasons' IK verdicts together, e.g. as Dask tasks
            (pipeline.py); the answers are the same as in this process.
        confirm_many: runs each selection round's confirmations (plan/stops_confirm.py)
            together, e.g. as Dask tasks; the stops are the same as in this process.
    """
    params = params or StopsParams()
    cables = list(scene.cables if cables is None else cables)
    if not cables:
        raise UserInputError(f"scene {scene.name!r} has no cables to inspect")
    _refuse_cables_outside(scene, cables)
    timings: dict[str, float] = {}
    clock = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        timings[name] = now - clock
        clock = now

    viewpoints = scene_viewpoints(cables, viewpoint_params)
    candidates = candidate_stops(scene, preset.carrier)
    lap("viewpoints_and_candidates")
    maps_progress = None if progress is None else lambda d, n: progress("capability maps", d, n)
    maps = capability_maps(robot, preset, params=capability or CapabilityParams(), cache_dir=cache_dir,
                           progress=maps_progress)
    lap("capability_maps")
    pairs = score_pairs(viewpoints, candidates, maps, robot.reach_m, preset.probe.acceptance_deg,
                        params.min_score, progress, params.max_sample_gap_m)
    lap("map_scores")
    wrist = _wrist_prefilter(robot, scene, viewpoints, pairs, preset) if params.wrist_prefilter else {}
    lap("wrist_prefilter")
    cover = CoverGrid(cables, viewpoints, GridParams(params.selection_axial_m, params.selection_angle_deg))
    arm, world = CollisionWorld.on_carrier(robot, scene, candidates[0], params=preset.clearance,
                                           whole_scene=True)  # moved over every candidate stop
    ik = IKSolver(arm, preset.ik, collision=world)
    lap("ik_build")
    screen = (SampleScreen(maps, params.max_sample_gap_m or DEFAULT_GAP_M, preset.probe.acceptance_deg,
                           params.screen_samples, robot=robot) if params.screen_samples > 0 else None)
    selector = StopSelector(viewpoints, candidates, pairs, cover, ik,
                            acceptance_deg=preset.probe.acceptance_deg,
                            contact_force_n=preset.probe.contact_force_n, params=params, progress=progress,
                            confirm_many=confirm_many, screen=screen,
                            barriers=_barriers_by_tilt(robot, candidates, preset) if params.one_barrier_side
                            else None)
    chosen = selector.run()
    greedy_calls = selector.ik_calls
    kept = prune_stops(chosen, selector, params.ilp_max_stops) if chosen else []
    lap("selection")
    stops, assigned = _assign(kept, selector, scene)
    outcomes = _outcomes(viewpoints, stops, assigned, selector)
    diagnose(outcomes, selector, params, progress, solve_many)
    lap("reasons")
    cov = _coverage(cables, viewpoints, outcomes, grid)
    lap("coverage")
    checks = _check_reasons(robot, scene, preset, maps, candidates, outcomes, params, progress)
    lap("reason_checks")
    reached = sum(o.status is ViewpointStatus.REACHED for o in outcomes)
    status = StopsStatus.PLANNED if reached else StopsStatus.NOTHING_REACHED
    reason = "" if reached else (f"no candidate stop of the {len(candidates)} reaches any of the "
                                 f"{len(viewpoints)} viewpoints; see each viewpoint's reason")
    counts = {"candidate_stops": len(candidates), "pairs_scored": pairs.scored,
              "pairs_likely": int(sum(len(v) for v in pairs.vps)), "ik_calls": selector.ik_calls,
              "ik_calls_selection": greedy_calls, "greedy_stops": len(chosen), "stops": len(stops),
              "screened_candidates": len(selector.screened), "screened_pairs_free": len(selector.starts),
              "screened_pairs_deferred": selector.deferred_pairs,
              "screen_configurations": screen.checked if screen is not None else 0,
              **{f"ik_{name}_{what}": n for name, (tried, solved) in selector.passes.items()
                 for what, n in (("tried", tried), ("solved", solved))}, **wrist}
    timings["ik_solving"] = selector.ik_s
    timings["scene_screen"] = selector.screen_s
    return StopPlan(status, reason, stops, outcomes, cov, timings, counts, checks)


def _barriers_by_tilt(robot: Robot, candidates: Sequence[CarrierPose], preset: Preset
                      ) -> dict[float, list[Barrier]]:
    """The routes' motion planner's barriers (plan/barriers.py) at each tilt of the candidates:
    they depend on gravity in the base frame, which the tilt alone sets (Rz(yaw) keeps the
    vertical)."""
    upright = CarrierPose(0.0, 0.0, 0.0, 0.0, 0.0)
    return {tilt: scene_free_barriers(robot.with_mount(replace(upright, tilt=tilt).se3()), preset.plan)
            for tilt in sorted({p.tilt for p in candidates})}


def _check_reasons(robot: Robot, scene: Scene, preset: Preset, maps: dict[float, CapabilityMap],
                   candidates: Sequence[CarrierPose], outcomes: Sequence[ViewpointOutcome],
                   params: StopsParams, progress: Progress | None) -> list[CategoryCheck]:
    """The broad search on `check_samples` unreached viewpoints of each reason that is not a proof."""
    if params.check_samples == 0 or not candidates:
        return []
    search = BroadSearch(robot, scene, preset, maps, candidates[0])
    check = ReasonCheckParams(params.check_samples, params.check_stops, preset.capability.seed)
    return check_outcomes(outcomes, search, candidates, maps, robot.reach_m, params.max_sample_gap_m, check,
                          progress)


def _wrist_prefilter(robot: Robot, scene: Scene, viewpoints: Sequence[Viewpoint], pairs: LikelyPairs,
                     preset: Preset) -> dict[str, int]:
    """Take out of every stop's likely pairs the viewpoints where no probe axis in the cone lets
    the parts fixed to the tip keep their clearance (plan/wrist_clearance.py): the test depends on
    the viewpoint alone, so it runs once per viewpoint that some stop calls likely."""
    likely = np.unique(np.concatenate(pairs.vps)) if pairs.vps else np.zeros(0, dtype=int)
    test = check_viewpoints(robot, scene, [viewpoints[v] for v in likely], preset)
    rejected = {int(v): verdict.reason(test.cone_deg)
                for v, verdict in zip(likely, test.verdicts, strict=True) if not verdict.passed}
    dropped = pairs.drop(rejected)
    return {"wrist_tested": len(likely), "wrist_rejected": len(rejected), "pairs_dropped_wrist": dropped}


def _refuse_cables_outside(scene: Scene, cables: Sequence[Cable]) -> None:
    """A cable whose centre line leaves the scene's bounds is in another frame or another tunnel
    (`load_scene` only warns): its stops would be planned against obstacles that are not there."""
    lo, hi = scene.bounds
    for c in cables:
        k = first_point_outside(scene, c)
        if k is not None:
            raise UserInputError(
                f"scene {scene.name!r}: cable {c.id!r} leaves the scanned volume at point {k} "
                f"{np.round(c.xyz[k], 3).tolist()} (bounds {np.round(lo, 3).tolist()} .. "
                f"{np.round(hi, 3).tolist()}); check that the cables file is in the scan's frame")


def _assign(kept: list[int], sel: StopSelector,
            scene: Scene) -> tuple[list[Stop], dict[int, int]]:
    """Stops in corridor order; each reached viewpoint to the first stop whose answer adds
    jacket area (viewpoint -> the candidate it is reached from)."""
    order = order_along([sel.candidates[c] for c in kept], scene)
    covered = np.zeros_like(sel.covered)
    stops: list[Stop] = []
    assigned: dict[int, int] = {}
    for rank, i in enumerate(order):
        c = kept[i]
        stop = Stop(f"stop{rank + 1:03d}", sel.candidates[c])
        solved = [v for v, r in sel.confirmed[c].items() if r.solved and v not in assigned]
        for v in sorted(solved, key=lambda v: sel.vps[v].id):
            cells = sel.actual_cells(c, v)
            new = ~covered[cells]
            if new.any():
                covered[cells] = True
                assigned[v] = c
                stop.viewpoints.append(sel.vps[v].id)
                stop.gain_m2 += float(sel.cover.area[cells[new]].sum())
        stops.append(stop)
    stops = [s for s in stops if s.viewpoints]
    for rank, stop in enumerate(stops):  # numbered along the corridor, without gaps
        stop.id = f"stop{rank + 1:03d}"
    return stops, assigned


def _outcomes(viewpoints: Sequence[Viewpoint], stops: list[Stop], assigned: dict[int, int],
              sel: StopSelector) -> list[ViewpointOutcome]:
    stop_of = {vid: s.id for s in stops for vid in s.viewpoints}
    covered = np.zeros_like(sel.covered)
    for v, c in assigned.items():
        covered[sel.actual_cells(c, v)] = True
    out = []
    for v, vp in enumerate(viewpoints):
        if v in assigned:
            c = assigned[v]
            out.append(ViewpointOutcome(vp, ViewpointStatus.REACHED, "", stop_of[vp.id],
                                        sel.confirmed[c][v].q, sel.axes[c, v]))
        elif covered[sel.cover.nominal[v]].all():
            out.append(ViewpointOutcome(vp, ViewpointStatus.REDUNDANT,
                                        "not needed: the reached viewpoints' footprints cover its own",
                                        category=REDUNDANT_LABEL))
        else:
            out.append(ViewpointOutcome(vp, ViewpointStatus.NOT_TRIED, ""))
    return out


def _coverage(cables: Sequence[Cable], viewpoints: Sequence[Viewpoint], outcomes: Sequence[ViewpointOutcome],
              grid: GridParams | None) -> Coverage:
    reached = {o.viewpoint.id for o in outcomes if o.status is ViewpointStatus.REACHED}
    axes = {o.viewpoint.id: o.probe_axis for o in outcomes
            if o.status is ViewpointStatus.REACHED and o.probe_axis is not None}
    reasons = {o.viewpoint.id: o.category for o in outcomes if o.status is not ViewpointStatus.REACHED}
    return coverage(cables, viewpoints, reached, probe_axes=axes, reasons=reasons, grid=grid)
