"""The uncovered viewpoints' reasons checked again by the broad search (plan/ik_broad.py).

Some reasons are proofs and need no check: the wrist cannot keep its clearance for any axis in
the cone (plan/wrist_clearance.py, at every stop), no candidate stop is within the arm's reach (a
distance), a viewpoint reached from a stop the selection did not keep (its answer is known), one
that neighbours cover. Every other reason is the verdict of a bounded search: the capability
map's "no valid configuration" and "unlikely" (a sampled map), the IK's diagnosis from the
best-scoring stops (collision with what, tension-infeasible, singular, out of reach), and "not
diagnosed" (past the IK budget).

For each such category, a seeded random sample of up to `samples` of its viewpoints is searched
again, each from the `stops` candidate stops within reach where its probe pose looks most
reachable (`ik_broad.stops_to_search`). A category whose sample the broad search never answers is
confirmed at that sample size; when it answers k of n, about k/n of the category's area is
reachable and the stage's search, not the arm, left it uncovered. The sample is random, not the
largest patches first, so that k/n speaks for the whole category.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.stats import beta

from tendonplan.plan.capability import CapabilityMap
from tendonplan.plan.ik_broad import BroadSearch, pair_rng, stops_to_search
from tendonplan.plan.stops import Progress, ViewpointOutcome, ViewpointStatus
from tendonplan.plan.stops_reasons import (
    ACROSS_BARRIER,
    OUT_OF_REACH,
    REDUNDANT_LABEL,
    UNASSIGNED,
    WRIST_BLOCKED,
    ik_label,
)
from tendonplan.plan.targets import Viewpoint
from tendonplan.scene.collision import CarrierPose

PROOFS = (WRIST_BLOCKED, OUT_OF_REACH, UNASSIGNED, ACROSS_BARRIER, REDUNDANT_LABEL)
FOUND = "reachable (found by the broad search)"
REFUSED = "solved by the IK, refused by the re-check"  # a disagreement to look into, not a constraint


@dataclass(frozen=True)
class ReasonCheckParams:
    """How much of each uncovered category the broad search tries again."""

    samples: int = 6  # viewpoints per category
    stops: int = 2  # candidate stops per viewpoint
    seed: int = 0

    def __post_init__(self) -> None:
        if self.samples < 0 or self.stops < 1:
            raise ValueError("a reason check needs samples >= 0 and stops >= 1")


@dataclass
class ViewpointCheck:
    """One viewpoint searched again: the stops tried, the one answered from (None: none)."""

    id: str
    stops: list[int]
    found_from: int | None = None
    found_by: str = ""
    starts: int = 0
    seconds: float = 0.0
    diagnosis: str = ""  # unanswered: the stage IK's verdict at the first stop, as a coverage label
    reason: str = ""

    def to_json(self) -> dict[str, Any]:
        return {"id": self.id, "stops": self.stops, "found_from": self.found_from,
                "found_by": self.found_by, "starts": self.starts, "seconds": self.seconds,
                "diagnosis": self.diagnosis, "reason": self.reason}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> ViewpointCheck:
        return cls(**data)


@dataclass
class CategoryCheck:
    """A category's viewpoints, the sample searched again and the ones the search answered."""

    category: str
    viewpoints: int
    checks: list[ViewpointCheck] = field(default_factory=list)

    @property
    def answered(self) -> list[str]:
        return [c.id for c in self.checks if c.found_from is not None]

    @property
    def confirmed(self) -> bool:
        """Sampled, and no sampled viewpoint answered."""
        return bool(self.checks) and not self.answered

    def to_json(self) -> dict[str, Any]:
        n, k = len(self.checks), len(self.answered)
        diagnoses = Counter(c.diagnosis for c in self.checks if c.found_from is None)
        return {"category": self.category, "viewpoints": self.viewpoints, "sampled": n, "answered": k,
                "answered_share": k / n if n else None,
                "answered_share_upper95": upper95(k, n) if n else None, "confirmed": self.confirmed,
                "diagnoses": dict(diagnoses.most_common()),
                "seconds": sum(c.seconds for c in self.checks),
                "checks": [c.to_json() for c in self.checks]}


def upper95(k: int, n: int) -> float:
    """The exact (Clopper-Pearson) one-sided 95 % upper bound of a share seen k times in n: what
    a sample of n can rule out (0 of 6 still allows 39 %)."""
    return 1.0 if k >= n else float(beta.ppf(0.95, k + 1, n - k))


def sample_to_check(categories: Mapping[str, str], params: ReasonCheckParams) -> dict[str, list[str]]:
    """Per category that is not a proof, a seeded random sample of its viewpoint ids
    (`categories`: viewpoint id -> category of every uncovered viewpoint)."""
    by_category: dict[str, list[str]] = {}
    for vid, category in sorted(categories.items()):
        if category and category not in PROOFS:
            by_category.setdefault(category, []).append(vid)
    rng = np.random.default_rng(params.seed)
    return {cat: sorted(ids[i] for i in rng.permutation(len(ids))[: params.samples])
            for cat, ids in sorted(by_category.items())}


def check_viewpoints(search: BroadSearch, viewpoints: Sequence[Viewpoint], candidates: Sequence[CarrierPose],
                     maps: Mapping[float, CapabilityMap], reach_m: float, max_gap_m: float,
                     params: ReasonCheckParams, progress: Progress | None = None) -> list[ViewpointCheck]:
    """The broad search for each viewpoint from its `params.stops` most promising stops, until
    one answers. Each pair's random seeds depend on the pair alone (`pair_rng`), so the answers
    are the same however the viewpoints are split between processes. A viewpoint none answers
    gets the stage IK's diagnosis at its first stop: what binds there, for the category's
    breakdown (a "no valid configuration" of the map is then out of reach, or tension-infeasible,
    or singular)."""
    out = []
    for vp in viewpoints:
        stops = stops_to_search(vp, candidates, maps, reach_m, search.acceptance_deg, max_gap_m, params.stops)
        check = ViewpointCheck(vp.id, stops)
        t0 = time.perf_counter()
        for c in stops:
            answer = search.search(vp, candidates[c], pair_rng(params.seed, vp.id, c))
            check.starts += answer.starts
            if answer.found:
                check.found_from, check.found_by = c, answer.found_by
                break
        if check.found_from is None and stops:
            res = search.diagnose(vp, candidates[stops[0]])
            if search.accepted(vp, res):  # the stage's own starts did better than the broad ones
                check.found_from, check.found_by = stops[0], "stage"
            else:
                check.diagnosis = REFUSED if res.solved else ik_label(res)
                check.reason = f"{res.status}: {res.reason}"
        elif not stops:
            check.diagnosis = OUT_OF_REACH
        check.seconds = time.perf_counter() - t0
        out.append(check)
        if progress is not None:
            progress("reason checks (broad search)", len(out), len(viewpoints))
    return out


def check_outcomes(outcomes: Sequence[ViewpointOutcome], search: BroadSearch,
                   candidates: Sequence[CarrierPose], maps: Mapping[float, CapabilityMap], reach_m: float,
                   max_gap_m: float, params: ReasonCheckParams,
                   progress: Progress | None = None) -> list[CategoryCheck]:
    """The reason checks of a stops plan: its unreached viewpoints' categories sampled, searched
    again, summarised."""
    categories = {o.viewpoint.id: o.category for o in outcomes if o.status is not ViewpointStatus.REACHED}
    sample = sample_to_check(categories, params)
    by_id = {o.viewpoint.id: o.viewpoint for o in outcomes}
    ids = [i for group in sample.values() for i in group]
    checks = check_viewpoints(search, [by_id[i] for i in ids], candidates, maps, reach_m, max_gap_m, params,
                              progress)
    return summarise(categories, sample, checks)


def summarise(categories: Mapping[str, str], sample: Mapping[str, list[str]],
              checks: Sequence[ViewpointCheck]) -> list[CategoryCheck]:
    """Every checked category with its count and its sample's checks, the largest first."""
    by_id = {c.id: c for c in checks}
    counts: dict[str, int] = {}
    for category in categories.values():
        counts[category] = counts.get(category, 0) + 1
    out = [CategoryCheck(cat, counts[cat], [by_id[i] for i in ids]) for cat, ids in sample.items()]
    return sorted(out, key=lambda c: (-c.viewpoints, c.category))


def describe(check: Mapping[str, Any]) -> str:
    """One line of a category check's JSON (`CategoryCheck.to_json`)."""
    n, k = check["sampled"], check["answered"]
    verdict = ("confirmed: none answered" if check["confirmed"]
               else f"NOT confirmed: {k} of {n} answered, so about {100 * k / n:.0f} % of it is reachable")
    bound = f"(at most {100 * check['answered_share_upper95']:.0f} % reachable, 95 % confidence)"
    why = ", ".join(f"{label} {count}" for label, count in check["diagnoses"].items())
    return (f"{check['category']} ({check['viewpoints']} viewpoints): the broad search tried {n} again, "
            f"{verdict} {bound}" + (f"; the IK's diagnosis of the rest: {why}" if why else ""))


def area_by_constraint(areas: Mapping[str, float], checks: Sequence[CategoryCheck]) -> dict[str, float]:
    """The uncovered area by what binds, estimated: each checked category's area (m²) split in
    the shares its random sample shows (answered: FOUND; otherwise the stage IK's diagnosis),
    every other category's area as it is (a proof, or unchecked). A stratified estimate, one
    stratum a category, so it adds up to the same total."""
    by_category = {c.category: c for c in checks}
    out: Counter[str] = Counter()
    for category, area in areas.items():
        check = by_category.get(category)
        if check is None or not check.checks:
            out[category] += area
            continue
        for c in check.checks:
            out[FOUND if c.found_from is not None else c.diagnosis or category] += area / len(check.checks)
    return dict(out.most_common())
