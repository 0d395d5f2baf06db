"""The chosen design's uncovered reasons checked by the broad search (plan/reasons_check.py), as
study tasks of `CHECK_CHUNK` viewpoints each: in this process or on Dask workers, resumable like
the bounds and confirmations (plan/design.py).

The checked viewpoints are the confirmation's (its sampled rings), searched from the same
candidate stops, with the same maps and preset, as the design's stops stage.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any

from tendonplan.plan.design_context import StudySpec, design_setup
from tendonplan.plan.ik_broad import BroadSearch
from tendonplan.plan.reasons_check import (
    CategoryCheck,
    ReasonCheckParams,
    ViewpointCheck,
    check_viewpoints,
    sample_to_check,
    summarise,
)
from tendonplan.presets import Preset

CHECK_CHUNK = 4  # viewpoints per task: fixed, so a resumed study finds its tasks whatever the workers


def check_params(preset: Preset, seed: int) -> ReasonCheckParams:
    return ReasonCheckParams(preset.design.check_samples, preset.design.check_stops, seed)


def check_task(spec: StudySpec, changes: dict[str, Any], ids: list[str]) -> dict[str, Any]:
    """The broad search for these viewpoints of the confirmation's rings, for one design."""
    t0 = time.perf_counter()
    s = design_setup(spec, changes)
    by_id = {vp.id: vp for vp in s.ctx.sampled}
    search = BroadSearch(s.robot, s.ctx.scene, s.preset, s.maps, s.candidates[0])
    checks = check_viewpoints(search, [by_id[i] for i in ids], s.candidates, s.maps, s.robot.reach_m,
                              s.preset.stops.max_sample_gap_m, check_params(s.preset, spec.seed))
    return {"checks": [c.to_json() for c in checks], "seconds": time.perf_counter() - t0}


def check_parts(categories: Mapping[str, str], params: ReasonCheckParams) -> tuple[dict[str, list[str]],
                                                                                     list[list[str]]]:
    """The sample per category and its viewpoints in tasks of CHECK_CHUNK."""
    sample = sample_to_check(categories, params) if params.samples > 0 else {}
    ids = [i for group in sample.values() for i in group]
    return sample, [ids[k:k + CHECK_CHUNK] for k in range(0, len(ids), CHECK_CHUNK)]


def check_summary(categories: Mapping[str, str], sample: Mapping[str, list[str]],
                  results: Sequence[Mapping[str, Any]]) -> list[CategoryCheck]:
    checks = [ViewpointCheck.from_json(c) for r in results for c in r["checks"]]
    return summarise(categories, sample, checks)
