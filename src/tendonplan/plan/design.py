"""The design study: which mount, probe and arm dimensions reach the whole jacket, and what each
change buys (issue 14). Designs come from plan/design_space.py.

For every design, two numbers:

- **bound**: the coverage the stops stage could at most confirm with the design's capability maps.
  Every viewpoint that some candidate stop's map scores at least `min_score` counts as reached,
  with its footprint grown by the farthest the acceptance cone can move a footprint (a reached
  viewpoint's footprint follows its tilted probe axis). The stops stage tries only the pairs the
  same maps score that high, so the bound is never below the confirmed coverage. It is a bound on
  what these maps let the stops stage find, not on what the arm can physically reach: the maps
  have no collisions, and a sampled map can miss a rare valid pose (benchmarks/capability.py).
  The stops stage's wrist prefilter ([stops] wrist_prefilter) only takes pairs away, so it is not
  run here: it would tighten the bound a lot (it proves 66 % of the rect's viewpoints out of the
  paper arm's reach), but a bent probe's roll search costs 5-8 ms a viewpoint (0.4 ms straight),
  about a minute per design at the full density.
- **confirmed**: the stops stage's coverage (scene-aware IK, selection, reasons), for the paper arm
  and the designs with the best bounds; then the chosen design's changes one at a time (the
  ablation).
- **ceiling** (confirmed designs, with the wrist prefilter on): the share of the bands that the
  grown footprints of every viewpoint the wrist proof (plan/wrist_clearance.py) leaves could
  cover. That proof fixes only the tip body, the scene and the cone, so no carrier stop and no arm
  behind the same tip body covers more: unlike the bound, it is a proof, not a map's sample. It
  is loose (a footprint grown by the whole cone is a generous cover), so a ceiling under the
  target says the tip body itself must change, and one above it says nothing.

`bound` is the whole jacket's bound at the viewpoints' full density: it ranks the designs.
`bound_sampled` and `confirmed` are shares of the **sampled rings' bands**: with
`[design] confirm_axial_step_m` = Δ > 0 the
confirmation plans viewpoint rings Δ apart along every cable (a systematic sample: a 10 m job's
IK budget would buy a few stops of the full density), and coverage is the covered share of the
jacket inside those rings' nominal footprints, the same cells for the bound and the confirmation
(so the bound stays above). With Δ = 0 the rings are the viewpoints' own and the bands are the
whole jacket less the sampling's lens gaps. `confirmed_total` is the plain covered share of the
whole jacket by the confirmation's stops.

The uncovered patches' reasons say what binds. Two of them are about the search, not the arm: a
viewpoint the IK budget never reached ("not diagnosed") and one reachable from a stop that was not
chosen; they are reported as unexplored. A reason that is not a proof is then checked on a random
sample by the broad search (plan/design_check.py): `area_by_constraint_m2` splits each checked
reason's area in the shares its sample shows (found reachable, or the stage IK's diagnosis there),
and `binding` is its largest constraint of the arm or the scene.

Tasks are plain data in, plain data out (`bound_task`, `confirm_task`), one per design, run in
this process or as Dask tasks; a worker builds the scene and its viewpoints once per study.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tendonplan.config import write_text_atomic
from tendonplan.errors import UserInputError
from tendonplan.plan.carrier import candidate_stops
from tendonplan.plan.coverage import COVERED, OUTSIDE, covered_cells
from tendonplan.plan.design_check import check_params, check_parts, check_summary, check_task
from tendonplan.plan.design_context import (
    StudyContext,
    StudySpec,
    design_of,
    design_setup,
    study_context,
)
from tendonplan.plan.design_coverage import (
    band_areas,
    band_share,
    jacket_share,
    likely_ids,
    peak_tension_n,
)
from tendonplan.plan.design_space import Design, Vary, apply_changes, change_size, design_grid
from tendonplan.plan.reasons_check import FOUND, REFUSED, CategoryCheck, area_by_constraint
from tendonplan.plan.stop_plan import plan_stops
from tendonplan.plan.stops import ViewpointOutcome, ViewpointStatus, score_pairs
from tendonplan.plan.stops_reasons import (
    ACROSS_BARRIER,
    NOT_DIAGNOSED,
    SOLVER_FAILURE,
    UNASSIGNED,
    WRIST_BLOCKED,
)
from tendonplan.presets import Preset
from tendonplan.robot import PaperArmParams, paper_arm_robot

Progress = Callable[[str, int, int], None]
# the search's or the sampling's, not the arm's
SEARCH_LABELS = (NOT_DIAGNOSED, UNASSIGNED, ACROSS_BARRIER, OUTSIDE, SOLVER_FAILURE)
# Measured on the shared 2-core machine (benchmarks/capability.py, benchmarks/stops.py): a map's
# build per sample (one of a design's six tilts, built in one pass: 2.6 s for 6 × 1e5 alone,
# 1.2e-5 a map built on its own; rounded up for two workers), the map scoring per (stop,
# viewpoint) pair, an IK call of the selection (the default 10 m `stops`: 524 s of IK for 4 013
# calls; a design confirmation: 77 s for 600 calls and 40 diagnoses) and a diagnosed one. They
# turn a sweep into the time it would take, so a too-long one is refused.
MAP_S_PER_SAMPLE = 6e-6
SCORE_S_PER_PAIR = 1.2e-6
IK_S_PER_CALL = 0.13
DIAGNOSIS_S_PER_CALL = 0.55
STAGE_OVERHEAD_S = 15.0  # the IK's build, the viewpoints, the coverage grid of one stops run
# The reason checks: a broad search that finds nothing (benchmarks/ik_misses.py: 3.5 s for about
# 90 one-start IK runs; benchmarks/design.py: 223 s for 24 viewpoints from 2 stops each, most
# unanswered), for the checkable categories a chosen design typically leaves (5 on the 10 m
# rect: not diagnosed, the map's, and three of the IK's).
CHECK_S_PER_PAIR = 4.5
CHECK_CATEGORIES = 5


def bound_task(spec: StudySpec, changes: dict[str, Any]) -> dict[str, Any]:
    """One design's coverage bound from its capability maps (module docstring), and its mass."""
    t0 = time.perf_counter()
    s = design_setup(spec, changes)
    ctx, preset, robot, maps, candidates = s.ctx, s.preset, s.robot, s.maps, s.candidates
    pairs = score_pairs(ctx.viewpoints, candidates, maps, robot.reach_m, preset.probe.acceptance_deg,
                        preset.stops.min_score, max_gap_m=preset.stops.max_sample_gap_m)
    # Only the covered cells count for a bound: covered_cells, not coverage and its reasons.
    likely = likely_ids(ctx.viewpoints, pairs)
    full = covered_cells(ctx.cables, ctx.grown, likely)
    if ctx.sampled is ctx.viewpoints:
        sampled = full
    else:  # the confirmation's own rings, so that the bound stays above its number
        sampled_pairs = score_pairs(ctx.sampled, candidates, maps, robot.reach_m,
                                    preset.probe.acceptance_deg, preset.stops.min_score,
                                    max_gap_m=preset.stops.max_sample_gap_m)
        sampled = covered_cells(ctx.cables, ctx.sampled_grown, likely_ids(ctx.sampled, sampled_pairs))
    bound, bound_per_cable = jacket_share(full)
    bound_sampled, sampled_per_cable = band_share(sampled, ctx.bands)
    return {"bound": bound, "bound_per_cable": bound_per_cable, "bound_sampled": bound_sampled,
            "bound_sampled_per_cable": sampled_per_cable,
            "possible_viewpoints": len(likely),
            "viewpoints": len(ctx.viewpoints), "candidate_stops": len(candidates),
            "mass_kg": robot.total_mass(), "reach_m": robot.reach_m,
            "seconds": time.perf_counter() - t0}


def confirm_task(spec: StudySpec, changes: dict[str, Any]) -> dict[str, Any]:
    """One design's coverage confirmed by the stops stage, its stops, peak tension and reasons."""
    t0 = time.perf_counter()
    ctx = study_context(spec)
    arm, preset = design_of(spec, ctx, changes)
    robot = paper_arm_robot(arm)
    cache = None if spec.cache_dir is None else Path(spec.cache_dir)
    plan = plan_stops(robot, ctx.scene, preset, cables=ctx.cables, viewpoint_params=ctx.viewpoint_params,
                      params=preset.stops, capability=preset.capability, cache_dir=cache)
    share, share_per_cable = band_share(plan.coverage.cables, ctx.bands)
    ceiling = _wrist_ceiling(ctx, plan.outcomes) if preset.stops.wrist_prefilter else None
    unreached = [{"id": o.viewpoint.id, "cable": o.viewpoint.cable, "status": str(o.status),
                  "category": o.category, "reason": o.reason}
                 for o in plan.outcomes if o.status is not ViewpointStatus.REACHED]
    return {"confirmed": share, "confirmed_per_cable": share_per_cable,
            "confirmed_total": plan.coverage.total, "viewpoints": len(ctx.sampled),
            "ceiling": ceiling,
            "stops": len(plan.stops), "peak_tension_n": peak_tension_n(robot, plan, preset),
            "area_by_reason_m2": band_areas(plan.coverage, ctx.bands), "unreached": unreached,
            "counts": plan.counts, "seconds": time.perf_counter() - t0}


def _wrist_ceiling(ctx: StudyContext, outcomes: list[ViewpointOutcome]) -> float:
    """The bands' share the grown footprints of the viewpoints not proved blocked by the wrist
    cover (module docstring: ceiling)."""
    blocked = {o.viewpoint.id for o in outcomes if o.category == WRIST_BLOCKED}
    left = [vp.id for vp in ctx.sampled if vp.id not in blocked]
    return band_share(covered_cells(ctx.cables, ctx.sampled_grown, left), ctx.bands)[0]


# ----------------------------------------------------------------------------------------------
# The study


class ResultStore:
    """Finished tasks of a study on disk (one JSON per task), so an interrupted study resumes."""

    def __init__(self, folder: Path | None) -> None:
        self.folder = folder

    def _path(self, key: str) -> Path | None:
        return None if self.folder is None else self.folder / f"{key}.json"

    def get(self, key: str) -> dict[str, Any] | None:
        path = self._path(key)
        if path is None or not path.is_file():
            return None
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError):
            return None  # a torn file: do the task again

    def put(self, key: str, data: dict[str, Any]) -> None:
        path = self._path(key)
        if path is not None:
            write_text_atomic(path, json.dumps(data))


def _task_key(stage: str, spec: StudySpec, changes: dict[str, Any], extra: Any = None) -> str:
    """A task's name in the store: its stage, the study (and what its files hold, so a result of an
    edited preset or scene is not taken for the new one's), the design's changes and the task's
    extra argument."""
    parts = [stage, spec.key(), study_context(spec).inputs, sorted((k, repr(v)) for k, v in changes.items())]
    text = json.dumps(parts + ([] if extra is None else [repr(extra)]))
    return f"{stage}_{hashlib.sha256(text.encode()).hexdigest()[:20]}"


Task = Callable[[StudySpec, dict[str, Any]], dict[str, Any]]


@dataclass(frozen=True)
class Stage:
    """Tasks of one kind for a list of designs' changes: `name` keys the store, `label` (default:
    the name) is what progress reports. With `extras`, task i is `task(spec, changes[i],
    extras[i])` (e.g. the viewpoints a reason check searches)."""

    name: str
    task: Callable[..., dict[str, Any]]
    changes: list[dict[str, Any]]
    label: str = ""
    extras: list[Any] | None = None

    def args(self, i: int) -> tuple[Any, ...]:
        return (self.changes[i],) if self.extras is None else (self.changes[i], self.extras[i])


def _run_tasks(stage: str, task: Task, spec: StudySpec, changes: list[dict[str, Any]], client: Any,
               store: ResultStore, progress: Progress | None, label: str = "") -> list[dict[str, Any]]:
    """`task` for each design's changes (`_run_stages` with one stage)."""
    return _run_stages([Stage(stage, task, changes, label)], spec, client, store, progress)[0]


def _run_stages(stages: list[Stage], spec: StudySpec, client: Any, store: ResultStore,
                progress: Progress | None) -> list[list[dict[str, Any]]]:
    """Each stage's results, one per changes: from the store (by stage and changes), else in this
    process or on the cluster, every stage's tasks submitted together, so that a long task of one
    stage fills the workers another leaves idle. The stages go in the given order (put the long
    tasks first), each stage's tasks in `each_arm_first` order."""
    carrier = study_context(spec).preset.carrier
    keys = [[_task_key(st.name, spec, *st.args(i)) for i in range(len(st.changes))] for st in stages]
    results: list[dict[str, dict[str, Any]]] = [{} for _ in stages]
    todo: list[tuple[int, int]] = []  # (stage, index of its first design with that key)
    for s, (st, stage_keys) in enumerate(zip(stages, keys, strict=True)):
        first = {key: stage_keys.index(key) for key in stage_keys}  # a design given twice runs once
        for key in first:
            if (hit := store.get(key)) is not None:
                results[s][key] = hit
        waiting = [i for key, i in first.items() if key not in results[s]]
        arms = [repr(apply_changes(spec.arm, carrier, st.changes[i])[0]) for i in waiting]
        todo += [(s, i) for i in each_arm_first(waiting, arms)]
    totals = [len(set(k)) for k in keys]

    def finished(s: int, i: int, result: dict[str, Any]) -> None:
        store.put(keys[s][i], result)
        results[s][keys[s][i]] = result
        if progress is not None:
            progress(stages[s].label or stages[s].name, len(results[s]), totals[s])

    if client is None:
        for s, i in todo:
            finished(s, i, stages[s].task(spec, *stages[s].args(i)))
    else:
        from distributed import as_completed

        futures = {client.submit(stages[s].task, spec, *stages[s].args(i), pure=False): (s, i)
                   for s, i in todo}
        for future in as_completed(futures):
            finished(*futures[future], future.result())
    return [[results[s][key] for key in stage_keys] for s, stage_keys in enumerate(keys)]


def each_arm_first(todo: list[int], arms: list[str]) -> list[int]:
    """The designs `todo` (with their arms) reordered: the first design of each arm, then the
    second of each, and so on, each group in its given order. Designs with the same arm build the
    same capability maps (the carrier options do not change them), and two workers that started
    them together would both build them; in this order the later ones find them in the cache.
    (A cluster starts tasks in the order they are submitted.)"""
    rank = [arms[:k].count(arm) for k, arm in enumerate(arms)]
    return [i for _, i in sorted(zip(rank, todo, strict=True))]


def estimate_s(spec: StudySpec, designs: int, confirms: int, workers: int) -> tuple[float, str]:
    """How long a study would take at most (s), and how the number comes about (every map built,
    every confirmation using its whole IK budget)."""
    ctx = study_context(spec)
    preset = ctx.preset
    tilts = len(preset.carrier.tilts_rad)
    candidates = len(candidate_stops(ctx.scene, preset.carrier))
    pairs = candidates * _viewpoints_in_reach(ctx)
    bound = tilts * preset.capability.samples * MAP_S_PER_SAMPLE + pairs * SCORE_S_PER_PAIR
    stops = preset.stops
    confirm = (STAGE_OVERHEAD_S + stops.max_ik_calls * IK_S_PER_CALL
               + stops.max_diagnoses * stops.diagnose_stops * DIAGNOSIS_S_PER_CALL)
    checks = (preset.design.check_samples * CHECK_CATEGORIES * preset.design.check_stops
              * CHECK_S_PER_PAIR)
    total = (designs * bound + confirms * confirm + checks) / max(1, workers)
    how = (f"{designs} bounds × {bound:.0f} s ({tilts} maps of {preset.capability.samples} samples, "
           f"{pairs} pairs) + {confirms} confirmations × up to {confirm:.0f} s (max_ik_calls "
           f"{stops.max_ik_calls}) + reason checks {checks:.0f} s, on {workers} worker(s)")
    return total, how


def _viewpoints_in_reach(ctx: StudyContext) -> int:
    """Viewpoints within the paper arm's reach of a stop, on average: the tunnel's cables within a
    reach-long stretch of corridor."""
    length = max(1e-9, float(ctx.scene.corridor.length_m))
    reach = paper_arm_robot(PaperArmParams()).reach_m
    return math.ceil(len(ctx.viewpoints) * min(1.0, 2.0 * reach / length))


@dataclass
class StudyResult:
    """design.json's content, and the chosen design's parameters for the files beside it."""

    data: dict[str, Any]
    chosen: Design | None
    paper: Design
    preset: Preset


def run_study(spec: StudySpec, varies: list[Vary], *, workers: int = 1, client: Any = None,
              store: ResultStore | None = None, progress: Progress | None = None,
              budget_s: float | None = None) -> StudyResult:
    """Screen every design by its bound, confirm the paper arm and the best bounds, choose, ablate."""
    t0 = time.perf_counter()
    store = store or ResultStore(None)
    ctx = study_context(spec)
    params = ctx.preset.design
    paper = Design(spec.arm, ctx.preset.carrier, {})
    designs = design_grid(spec.arm, ctx.preset.carrier, varies)
    # The paper arm, the best bounds, and the chosen design's changes one at a time.
    singles = len(varies) if params.ablation and len(varies) > 1 else 0
    confirms = 1 + min(params.confirm_best, len(designs)) + singles
    need_s, how = estimate_s(spec, len(designs) + 1, confirms, workers)
    budget = params.budget_s if budget_s is None else budget_s
    if need_s > budget:
        raise UserInputError(f"the sweep would take about {need_s / 60:.1f} min ({how}); the budget is "
                             f"{budget:g} s ([design] budget_s or --budget-s): vary fewer values, or "
                             "raise the budget")
    sizes = [change_size(d, varies, spec.arm, ctx.preset.carrier) for d in designs]
    # The paper arm's confirmation needs no bound: it starts first, beside the bounds.
    bound_stage = Stage("bound", bound_task, [{}] + [d.changes for d in designs])
    (paper_confirm,), bounds = _run_stages([Stage("confirm", confirm_task, [{}]), bound_stage], spec,
                                           client, store, progress)
    paper_bound, bounds = bounds[0], bounds[1:]
    ranked = sorted(range(len(designs)), key=lambda i: (-bounds[i]["bound"], sizes[i], i))
    best = [i for i in ranked if designs[i].changes][:params.confirm_best]
    confirmed = _run_tasks("confirm", confirm_task, spec, [designs[i].changes for i in best],
                           client, store, progress)
    by_design = dict(zip(best, confirmed, strict=True))
    for i, d in enumerate(designs):  # a grid point equal to the paper arm is the paper arm
        if not d.changes:
            by_design[i] = paper_confirm
    chosen = _choose(by_design, sizes, params.target_coverage)
    ablation = _ablation(spec, designs[chosen], paper_confirm, by_design[chosen], client, store,
                         progress) if chosen is not None and params.ablation else []
    rows = [_row(d, bounds[i], by_design.get(i), sizes[i]) for i, d in enumerate(designs)]
    final = by_design[chosen] if chosen is not None else paper_confirm
    checks = _check_reasons(spec, designs[chosen].changes if chosen is not None else {}, final, client,
                            store, progress)
    data = {
        "varies": [v.to_json() for v in varies], "designs": rows, "chosen": chosen,
        "paper_arm": _row(paper, paper_bound, paper_confirm, 0.0),
        "target_coverage": params.target_coverage,
        "reached_target": chosen is not None and by_design[chosen]["confirmed"] >= params.target_coverage,
        "ablation": ablation,
        "uncovered": _uncovered(final, checks),
        "estimate_s": need_s, "seconds": time.perf_counter() - t0,
    }
    return StudyResult(data, designs[chosen] if chosen is not None else None, paper, ctx.preset)


def _choose(confirmed: dict[int, dict[str, Any]], sizes: list[float], target: float) -> int | None:
    """Among the confirmed designs: the smallest change that reaches the target, else the best
    confirmed coverage (the smaller change on a tie)."""
    if not confirmed:
        return None
    reaching = [i for i, r in confirmed.items() if r["confirmed"] >= target]
    if reaching:
        return min(reaching, key=lambda i: (sizes[i], -confirmed[i]["confirmed"], i))
    return min(confirmed, key=lambda i: (-round(confirmed[i]["confirmed"], 6), sizes[i], i))


def _ablation(spec: StudySpec, chosen: Design, paper: dict[str, Any], full: dict[str, Any], client: Any,
              store: ResultStore, progress: Progress | None) -> list[dict[str, Any]]:
    """The paper arm, each of the chosen design's changes alone, then all of them: confirmed."""
    singles = [{name: value} for name, value in chosen.changes.items()]
    if len(singles) < 2:  # one change: the chosen design is its own ablation
        singles = []
    alone = _run_tasks("confirm", confirm_task, spec, singles, client, store, progress, "ablation")
    steps = [{"step": "paper arm", "changes": {}, "confirmed": paper["confirmed"], "stops": paper["stops"]}]
    for change, result in zip(singles, alone, strict=True):
        steps.append({"step": "only " + Design(spec.arm, chosen.carrier, change).label(),
                      "changes": _jsonable(change), "confirmed": result["confirmed"],
                      "stops": result["stops"]})
    steps.append({"step": "all: " + chosen.label(), "changes": _jsonable(chosen.changes),
                  "confirmed": full["confirmed"], "stops": full["stops"]})
    return steps


def _jsonable(changes: dict[str, Any]) -> dict[str, Any]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in changes.items()}


def _row(design: Design, bound: dict[str, Any], confirm: dict[str, Any] | None,
         size: float) -> dict[str, Any]:
    """One design in design.json."""
    return {
        "parameters": _jsonable(design.changes), "label": design.label(), "change": size,
        "bound": bound["bound"], "bound_per_cable": bound["bound_per_cable"],
        "bound_sampled": bound["bound_sampled"], "bound_sampled_per_cable": bound["bound_sampled_per_cable"],
        "confirmed": None if confirm is None else confirm["confirmed"],
        "confirmed_total": None if confirm is None else confirm["confirmed_total"],
        "confirmed_per_cable": None if confirm is None else confirm["confirmed_per_cable"],
        "ceiling": None if confirm is None else confirm.get("ceiling"),
        "stops": None if confirm is None else confirm["stops"],
        "mass_kg": bound["mass_kg"], "reach_m": bound["reach_m"],
        "peak_tension_n": None if confirm is None else confirm["peak_tension_n"],
        "bound_s": bound["seconds"], "confirm_s": None if confirm is None else confirm["seconds"],
    }


def _check_reasons(spec: StudySpec, changes: dict[str, Any], confirm: dict[str, Any], client: Any,
                   store: ResultStore, progress: Progress | None) -> list[CategoryCheck]:
    """The broad search on a sample of each uncovered category that is not a proof
    (plan/design_check.py); none with `[design] check_samples = 0`."""
    categories = {v["id"]: v["category"] for v in confirm["unreached"]}
    sample, parts = check_parts(categories, check_params(study_context(spec).preset, spec.seed))
    stage = Stage("check", check_task, [changes] * len(parts), "reason checks", parts)
    return check_summary(categories, sample, _run_stages([stage], spec, client, store, progress)[0])


def _uncovered(confirm: dict[str, Any], checks: list[CategoryCheck]) -> dict[str, Any]:
    """The chosen design's uncovered jacket inside the confirmation's bands: area by reason, the
    same area by what binds as the reason checks estimate it, the constraint that binds most
    (module docstring), the area the search (not the arm) left (`reachable_m2`: reached from a
    stop not chosen or across a barrier from a stop's answers, or found by the broad search) or
    never explored, the checks, every viewpoint."""
    areas = {k: v for k, v in confirm["area_by_reason_m2"].items() if k != COVERED and v > 0}
    constraints = area_by_constraint(areas, checks)
    physical = {k: v for k, v in constraints.items() if k not in (*SEARCH_LABELS, FOUND, REFUSED)}
    return {"area_by_reason_m2": areas, "area_by_constraint_m2": constraints,
            "binding": max(physical, key=physical.get) if physical else None,
            "reachable_m2": sum(constraints.get(k, 0.0) for k in (FOUND, UNASSIGNED, ACROSS_BARRIER)),
            "unexplored_m2": sum(v for k, v in areas.items() if k in SEARCH_LABELS),
            "reason_checks": [c.to_json() for c in checks], "viewpoints": confirm["unreached"]}
