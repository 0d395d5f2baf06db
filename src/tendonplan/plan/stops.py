"""Where the carrier stops: candidate stops ranked by capability maps, confirmed by the IK.

For every candidate stop (plan/carrier.py) and every viewpoint within the arm's reach of it, the
capability map of the stop's tilt (plan/capability.py) scores the viewpoint's probe pose in the
base frame without any IK.
Those the map calls likely (score ≥ min_score) are the stop's candidates. Selection is a greedy
cover of jacket area (on a selection grid of each unrolled jacket, plan/coverage.py, all of them
one array of cells: `CoverGrid`, plan/stops_cover.py), one stop per round:

* w_v is the area of viewpoint v's nominal footprint shared out among the footprints that overlap
  it (Σ w_v is the jacket area the viewpoints cover);
* a candidate's expected gain is Σ w_v p(v, c) over its likely viewpoints still needed, with
  p = 1 or 0 for pairs the IK has answered, else the map score times a calibration κ (the IK's
  successes over the summed scores of the pairs it tried), so a map that is optimistic near the
  racks learns to expect less;
* the best `confirm_batch` candidates are confirmed (plan/stops_confirm.py): the scene-aware IK
  (clearance rows, the acceptance cone) runs at each stop for its likely viewpoints, best score
  first, skipping those whose footprint its answers already cover; in order of expected gain,
  each is taken when the jacket area its answers add (their actual footprints) reaches
  min_gain_m2, and never looked at again otherwise. The confirmations of one round see the cover
  as it stood when the round began, so they can run at once (Dask) with the same result;
* with `one_barrier_side`, a stop's answers keep to one side of every barrier of the motion
  planner (plan/barriers.py; which side: plan/stops_confirm.py): its route can join them all, so
  the area the selection counts is area a route can visit.

The scene screen (plan/stops_screen.py, `screen_samples`): before a candidate is confirmed, the
valid samples of its map near each of its pairs are checked against the scene at the stop, and
its gain is ranked again. A first pass of the greedy tries only the pairs with a free sample
(those samples the IK's first starts); a second pass, calibrated afresh, tries the rest.

The IK budget (max_ik_calls) bounds the run: the map only says where to look, the IK decides.
Then stops whose covered area the others cover too are dropped, by an exact cover ILP (HiGHS via
scipy.optimize.milp) over the chosen stops when there are few enough, else one by one
(`prune_stops`, plan/stops_cover.py); the stops are ordered along the corridor and every reached
viewpoint is assigned to one stop.

Each viewpoint ends "reached" (a stop and q), "redundant" (not needed: the reached ones cover its
footprint), or with the reason it is not: from the map when no candidate stop's map holds a valid
configuration near it, otherwise from the IK's verdicts at the `diagnose_stops` best-scoring
candidate stops (plan/stops_reasons.py).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import TYPE_CHECKING, Any

import numpy as np

from tendonplan.config import Checked, checked, ge, gt, integer, le
from tendonplan.plan.carrier import CarrierParams, candidate_stops
from tendonplan.plan.ik import UNDIAGNOSED, IKResult, IKSolver
from tendonplan.plan.stops_confirm import (
    ConfirmMany,
    ConfirmTask,
    budget_shares,
    confirm_candidate,
    in_box,
    stop_side,
)
from tendonplan.plan.stops_cover import CoverGrid, prune_stops
from tendonplan.plan.stops_pairs import LikelyPairs, Progress, score_pairs
from tendonplan.plan.stops_screen import SampleScreen
from tendonplan.plan.targets import Viewpoint
from tendonplan.scene.collision import CarrierPose
from tendonplan.scene.scene import Scene

if TYPE_CHECKING:
    from tendonplan.plan.barriers import Barrier


class ViewpointStatus(StrEnum):
    REACHED = "reached"
    REDUNDANT = "redundant"  # not visited: reached viewpoints cover its footprint
    OUT_OF_REACH = "out-of-reach"
    COLLISION = "collision"
    SINGULAR = "singular"
    TENSION_INFEASIBLE = "tension-infeasible"
    NOT_TRIED = "not-tried"  # beyond the diagnosis budget; see the reason


class StopsStatus(StrEnum):
    PLANNED = "planned"
    NOTHING_REACHED = "nothing-reached"


@dataclass(frozen=True)
class StopsParams(Checked):
    """Stop selection: the map's likelihood threshold, the IK budget, the cover's resolution."""

    min_score: float = checked(0.02, ge(0.0), le(1.0))  # map share of valid configurations to try the IK
    # ... and a valid sample of the map within this of the tip and within the cone of the axis
    # (plan/capability.py "Sample gap"; 0: no such test). Measured on the demo job's 300
    # selection calls: every solved pair passed at 0.88 of 6 cm, and 130 of 198 pose misses failed.
    max_sample_gap_m: float = checked(0.06, ge(0.0), le(1.0))
    max_stops: int = checked(200, integer, ge(1), le(100000))
    min_gain_m2: float = checked(0.0025, ge(0.0))  # a stop must add (and promise) this much jacket area
    diagnose_stops: int = checked(2, integer, ge(0), le(100))  # IK verdicts per unreached viewpoint
    max_diagnoses: int = checked(400, integer, ge(0), le(10**7))  # viewpoints diagnosed by IK in all
    ilp_max_stops: int = checked(60, integer, ge(0), le(1000))  # exact cover ILP up to this many
    max_ik_calls: int = checked(20000, integer, ge(0), le(10**8))  # the selection's IK budget
    selection_axial_m: float = checked(0.01, gt(0.0), le(1.0))  # the cover's grid (coarser than the report's)
    selection_angle_deg: float = checked(5.0, gt(0.0), le(90.0))
    # drop the viewpoints where no probe axis in the cone lets the wrist keep its clearance, from
    # any stop (plan/wrist_clearance.py), before the IK spends its budget on them
    wrist_prefilter: bool = True
    # candidates confirmed per greedy round, together (as Dask tasks with workers); the stops do
    # not depend on the worker count, but do on this (1: one at a time, the pure lazy greedy)
    confirm_batch: int = checked(1, integer, ge(1), le(64))
    # keep each stop's answers on one side of every barrier (plan/barriers.py: the paper arm's
    # elbow at α = ±90°), so that its route can join them all (plan/stops_confirm.py)
    one_barrier_side: bool = True
    # the scene screen (plan/stops_screen.py): up to this many of the map's valid samples near a
    # pair are checked against the scene at its stop before the IK is; a pair with no free one is
    # left for a second greedy pass (0: no screen, one pass over every likely pair)
    screen_samples: int = checked(32, integer, ge(0), le(10000))
    # the reason checks (plan/reasons_check.py): unreached viewpoints of each reason that is not a
    # proof searched again by the broad search, per reason (0: none), each from check_stops stops
    check_samples: int = checked(0, integer, ge(0), le(10000))
    check_stops: int = checked(2, integer, ge(1), le(100))


@dataclass
class Stop:
    id: str
    pose: CarrierPose
    viewpoints: list[str] = field(default_factory=list)
    gain_m2: float = 0.0

    def to_json(self) -> dict[str, Any]:
        p = self.pose
        return {"id": self.id, "pose": [p.x, p.y, p.yaw, p.z, p.tilt], "viewpoints": self.viewpoints,
                "gain_m2": self.gain_m2}


@dataclass
class ViewpointOutcome:
    viewpoint: Viewpoint
    status: ViewpointStatus
    reason: str = ""
    stop: str | None = None
    q: np.ndarray | None = None
    probe_axis: np.ndarray | None = None  # actual axis (world) of a reached viewpoint
    category: str = ""  # the coverage label of its patch when it is not reached

    def to_json(self) -> dict[str, Any]:
        vp = self.viewpoint
        return {"id": vp.id, "cable": vp.cable, "position": vp.position.tolist(),
                "approach": vp.approach.tolist(), "stop": self.stop, "status": str(self.status),
                "reason": self.reason, "category": self.category,
                "q": None if self.q is None else self.q.tolist(),
                "probe_axis": None if self.probe_axis is None else self.probe_axis.tolist()}


def solve_viewpoint(ik: IKSolver, vp: Viewpoint, force_n: float, acceptance_deg: float,
                    seed: np.ndarray | None = None, diagnose: bool = False,
                    more_seeds: Sequence[np.ndarray] = (),
                    joint_box: tuple[np.ndarray, np.ndarray] | None = None) -> IKResult:
    """The stops stage's IK call for one viewpoint from the solver's current carrier pose: the
    probe pushes with force_n along the approach, within the acceptance cone (and `joint_box`)."""
    return ik.solve(vp.position, vp.approach, -force_n * vp.approach, seed=seed,
                    acceptance_deg=acceptance_deg, diagnose=diagnose, more_seeds=more_seeds,
                    joint_box=joint_box)


def diagnose_viewpoint(ik: IKSolver, vp: Viewpoint, prior: IKResult, force_n: float,
                       acceptance_deg: float) -> IKResult:
    """`IKSolver.diagnose` of a failure `solve_viewpoint(..., diagnose=False)` gave for vp from
    the solver's current carrier pose: the same target, its starts not run again."""
    return ik.diagnose(prior, vp.position, vp.approach, -force_n * vp.approach, acceptance_deg)


class StopSelector:
    """The lazy greedy cover of jacket area by stops, with the IK confirming each stop."""

    def __init__(self, viewpoints: Sequence[Viewpoint], candidates: Sequence[CarrierPose], pairs: LikelyPairs,
                 cover: CoverGrid, ik: IKSolver, *, acceptance_deg: float, contact_force_n: float,
                 params: StopsParams, progress: Progress | None = None,
                 confirm_many: ConfirmMany | None = None, screen: SampleScreen | None = None,
                 barriers: Mapping[float, Sequence[Barrier]] | None = None) -> None:
        """`barriers`, by carrier tilt: each stop's answers stay on one side of them
        (plan/stops_confirm.py); None or an empty list, no such constraint."""
        self.vps, self.candidates, self.pairs, self.cover, self.ik = viewpoints, candidates, pairs, cover, ik
        self.barriers = dict(barriers or {})
        self.sides: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # candidate -> its joint box
        self.acceptance_deg, self.force_n, self.params, self.progress = (
            acceptance_deg, contact_force_n, params, progress)
        self.confirm_many = confirm_many
        self.screen = screen
        self.screened: set[int] = set()  # candidates whose remaining pairs the screen has seen
        self.starts: dict[tuple[int, int], np.ndarray] = {}  # (stop, viewpoint) -> free samples (k, n)
        self.screen_s = 0.0
        self.passes: dict[str, list[int]] = {}  # pass -> [IK calls, solved] of its confirmations
        self.covered = np.zeros(cover.area.size, dtype=bool)
        self.reached: dict[int, int] = {}  # viewpoint -> chosen candidate that reached it first
        self.confirmed: dict[int, dict[int, IKResult]] = {}  # stop -> viewpoint -> the IK's answer
        self.axes: dict[tuple[int, int], np.ndarray] = {}  # (stop, viewpoint) -> probe axis (world)
        self._cells: dict[tuple[int, int], np.ndarray] = {}
        self.ik_calls = 0
        self.ik_s = 0.0
        self.tries = self.successes = 0  # the selection's IK calls and how many reached
        self.tried_score = 0.0  # Σ map score of the pairs tried
        self.budget_spent = False
        # The expected gains of the last call, per pair and per candidate, and what they were
        # computed from: (screened_only, state). `state` counts the changes of the cover, the
        # answers and the calibration; the screen only changes the candidate it screens.
        self._state = 0
        self._gains_of: tuple[bool, int] | None = None
        self._pair_gain = self._gain = self._need = np.zeros(0)

    # --- the IK at one stop -------------------------------------------------------------------

    def solve(self, c: int, v: int, seed: np.ndarray | None = None, diagnose: bool = False) -> IKResult:
        """The scene-aware IK for viewpoint v from candidate stop c (cached per pair). The
        selection only needs to know whether it is reached; `diagnose` asks the IK why not (for
        a failure it has, only the diagnosis runs: `IKSolver.diagnose`)."""
        cached = self.confirmed.get(c, {}).get(v)
        if cached is not None and not (diagnose and cached.reason.startswith(UNDIAGNOSED)):
            return cached
        self.ik.set_base(self.candidates[c])
        t0 = time.perf_counter()
        if cached is None:
            res = solve_viewpoint(self.ik, self.vps[v], self.force_n, self.acceptance_deg, seed, diagnose)
        else:  # the selection's failure: its starts ran, only the diagnosis is missing
            res = diagnose_viewpoint(self.ik, self.vps[v], cached, self.force_n, self.acceptance_deg)
        self.ik_s += time.perf_counter() - t0
        self.store(c, v, res)
        return res

    def store(self, c: int, v: int, res: IKResult, axis: np.ndarray | None = None) -> None:
        """Keep the IK's answer for (c, v), wherever it was computed (with its probe axis, if
        known)."""
        self.ik_calls += 1
        self._state += 1
        self.confirmed.setdefault(c, {})[v] = res
        if res.solved:
            assert res.q is not None
            if axis is None:
                here = self.ik.collision is not None and self.ik.collision.base == self.candidates[c]
                arm = self.ik.robot if here else self.ik.robot.with_mount(self.candidates[c].se3())
                axis = arm.state(res.q).probe_axis
            self.axes[c, v] = axis

    def _remaining(self, c: int) -> list[int]:
        """c's likely viewpoints, best score first, not tried at c, not reached, whose nominal
        footprint is not yet covered."""
        tried = self.confirmed.get(c, {})
        return [int(v) for v in self.pairs.vps[c]
                if int(v) not in tried and int(v) not in self.reached
                and not self.covered[self.cover.nominal[int(v)]].all()]

    def _confirm(self, cs: list[int], screened_only: bool = False) -> None:
        """Confirm the candidates `cs` together (plan/stops_confirm.py), sharing the budget left:
        their remaining pairs, or only those the scene screen passed."""
        covered = np.packbits(self.covered)
        shares = budget_shares(self.params.max_ik_calls - self.ik_calls, len(cs))
        tasks = []
        for c, share in zip(cs, shares, strict=True):
            solved = [r for r in self.confirmed.get(c, {}).values() if r.solved]
            todo = [v for v in self._remaining(c)
                    if not (screened_only and self._deferred[self._pair_index[c, v]])]
            box = self.side(c) or self._likely_side(c, todo)
            todo = [v for v in todo if not self._across_only(c, v, box)]
            empty = np.zeros((0, len(self.ik.robot.lower)))
            starts = tuple(self.starts.get((c, v), empty) for v in todo)
            tasks.append(ConfirmTask(c, self.candidates[c], todo, solved[-1].q if solved else None,
                                     covered, self.covered.size, share, starts, self._barriers(c), box))
        t0 = time.perf_counter()
        if self.confirm_many is None:
            answers = [confirm_candidate(self.ik, self.vps, self.cover, task, self.force_n,
                                         self.acceptance_deg) for task in tasks]
        else:
            answers = self.confirm_many(self, tasks)
        self.ik_s += time.perf_counter() - t0
        for task, found in zip(tasks, answers, strict=True):
            for v, res, axis in found:
                self.store(task.candidate, v, res, axis)
                self.tries += 1
                self.successes += res.solved
                self.tried_score += float(self._score(task.candidate, v))
            first = next((res.q for _, res, _ in found if res.solved), None)
            if task.candidate not in self.sides and first is not None and task.barriers:
                self.sides[task.candidate] = stop_side(task.barriers, first, *self._limits())
        if self.progress is not None:
            self.progress("IK at candidate stops", self.ik_calls, self.params.max_ik_calls)

    def _limits(self) -> tuple[np.ndarray, np.ndarray]:
        return self.ik.robot.lower, self.ik.robot.upper

    def _barriers(self, c: int) -> tuple[Barrier, ...]:
        return tuple(self.barriers.get(self.candidates[c].tilt, ()))

    def _likely_side(self, c: int, todo: list[int]) -> tuple[np.ndarray, np.ndarray] | None:
        """For a stop with no answer yet: the side of its barriers where the screened free samples
        of its pairs `todo` serve the most footprint area (Σ w_v over the pairs with one there), or
        None (no barriers, no samples: its first answer will decide)."""
        barriers = self._barriers(c)
        if not barriers:
            return None
        area: dict[tuple[bool, ...], float] = {}
        where: dict[tuple[bool, ...], np.ndarray] = {}
        for v in todo:
            Q = self.starts.get((c, v), ())
            for key, q in {tuple(bool(q[b.index] > b.middle) for b in barriers): q for q in Q}.items():
                area[key] = area.get(key, 0.0) + float(self.cover.weight[v])
                where.setdefault(key, q)
        if not area:
            return None
        best = max(sorted(area), key=area.__getitem__)  # ties: the first side in order
        return stop_side(barriers, where[best], *self._limits())

    def _across_only(self, c: int, v: int, box: tuple[np.ndarray, np.ndarray] | None) -> bool:
        """Whether every screened free sample of (c, v) lies outside c's side `box`: the pair is
        then not tried at c, and expected to add nothing there (`_pair_gains`)."""
        Q = self.starts.get((c, v))
        if box is None or Q is None or not len(Q) or any(in_box(box, q) for q in Q):
            return False
        k = self._pair_index[c, v]
        if not self._across[k]:
            self._across[k] = True
            self._state += 1
        return True

    def side(self, c: int) -> tuple[np.ndarray, np.ndarray] | None:
        """The joint box stop c's answers keep to, set by its first confirmation that reached
        anything (None: no barriers, or no answer yet); the reasons' diagnoses never set it."""
        return self.sides.get(c)

    @property
    def deferred_pairs(self) -> int:
        """Pairs the screen found no free sample for."""
        return int(self._deferred.sum())

    def _screen(self, c: int) -> None:
        """Check the map's samples near c's remaining pairs at c (plan/stops_screen.py): a pair
        with free ones keeps them as IK starts, one without is deferred."""
        assert self.screen is not None
        t0 = time.perf_counter()
        pose, todo = self.candidates[c], self._remaining(c)
        if todo:
            self.ik.set_base(pose)
            assert self.ik.collision is not None
            free = self.screen.free_samples(self.ik.collision, pose, [self.vps[v] for v in todo])
            for v, Q in zip(todo, free, strict=True):
                if len(Q):
                    self.starts[c, v] = Q
                else:
                    self._deferred[self._pair_index[c, v]] = True
        self.screened.add(c)
        if self._gains_of is not None and self._gains_of[0]:  # only c's gain has changed
            self._update_gain(c)
        self.screen_s += time.perf_counter() - t0

    def _score(self, c: int, v: int) -> float:
        k = np.searchsorted(self._sorted_vps[c], v)
        return float(self._sorted_scores[c][k])

    def _expected_gains(self, screened_only: bool = False) -> np.ndarray:
        """Per candidate, the jacket area its confirmation is expected to add: Σ w_v p(v, c) over
        its likely viewpoints still needed, p = 1 (answered), 0 (failed) or the map score times
        the calibration κ = IK successes / Σ score of the pairs tried (a copy: the caller may
        change it). Kept between calls while nothing they depend on changes."""
        if self._gains_of != (screened_only, self._state):
            self._gains_of = (screened_only, self._state)
            self._need = self.cover.needed(self.covered)
            self._need[list(self.reached)] = False
            self._pair_gain = self._pair_gains(slice(None), screened_only, self._tried_pairs())
            self._gain = np.bincount(self._flat_c, self._pair_gain, minlength=len(self.candidates))
        return self._gain.copy()

    def _pair_gains(self, rows: slice, screened_only: bool, tried: dict[tuple[int, int], bool]) -> np.ndarray:
        """w_v need_v p(v, c) of the flat pairs `rows` (`_expected_gains`), `tried` holding the
        answered pairs among them."""
        kappa = (self.successes + 1.0) / (self.tried_score + 2.0)
        p = np.minimum(1.0, kappa * self._flat_s[rows])
        if screened_only:
            p[self._deferred[rows]] = 0.0  # left for the second pass
        p[self._across[rows]] = 0.0  # its free samples lie across the stop's barrier
        start = rows.start or 0
        for pair, ok in tried.items():
            p[self._pair_index[pair] - start] = 1.0 if ok else 0.0
        v = self._flat_v[rows]
        return self.cover.weight[v] * self._need[v] * p

    def _update_gain(self, c: int) -> None:
        """Recompute candidate c's expected gain alone, bit for bit as the whole computation
        would: np.bincount adds a bin's terms in order, as it does over every pair at once."""
        rows = slice(int(self._first_pair[c]), int(self._first_pair[c + 1]))
        tried = {(c, v): r.solved for v, r in self.confirmed.get(c, {}).items() if (c, v) in self._pair_index}
        self._pair_gain[rows] = self._pair_gains(rows, True, tried)
        self._gain[c] = np.bincount(np.zeros(rows.stop - rows.start, np.intp), self._pair_gain[rows],
                                    minlength=1)[0]

    def _tried_pairs(self) -> dict[tuple[int, int], bool]:
        return {(c, v): r.solved for c, done in self.confirmed.items() for v, r in done.items()
                if (c, v) in self._pair_index}

    def _index_pairs(self) -> None:
        sizes = [len(v) for v in self.pairs.vps]
        self._flat_c = np.repeat(np.arange(len(sizes)), sizes)
        self._first_pair = np.concatenate([[0], np.cumsum(sizes)]).astype(np.intp)  # c's pairs: [c, c + 1)
        self._flat_v = np.concatenate(self.pairs.vps).astype(int) if sizes else np.zeros(0, dtype=int)
        self._flat_s = np.concatenate(self.pairs.scores) if sizes else np.zeros(0)
        self._deferred = np.zeros(len(self._flat_s), dtype=bool)  # pairs the screen left for last
        self._across = np.zeros(len(self._flat_s), dtype=bool)  # free samples only across the stop's side
        self._pair_index = {(int(c), int(v)): k for k, (c, v) in enumerate(zip(self._flat_c, self._flat_v,
                                                                                 strict=True))}
        order = [np.argsort(v) for v in self.pairs.vps]
        self._sorted_vps = [v[o] for v, o in zip(self.pairs.vps, order, strict=True)]
        self._sorted_scores = [s[o] for s, o in zip(self.pairs.scores, order, strict=True)]

    def actual_cells(self, c: int, v: int) -> np.ndarray:
        """The cells of v's footprint where the probe axis of its answer from c meets the jacket."""
        cells = self._cells.get((c, v))
        if cells is None:
            cells = self._cells[c, v] = self.cover.cells(self.vps[v], self.axes[c, v])
        return cells

    def _true_gain(self, c: int) -> tuple[float, list[int]]:
        """Jacket area c's reached viewpoints add to the cover now, and those viewpoints."""
        add = np.zeros_like(self.covered)
        used = []
        for v, res in self.confirmed.get(c, {}).items():
            if not res.solved or v in self.reached:
                continue
            cells = self.actual_cells(c, v)
            new = cells[~(self.covered[cells] | add[cells])]
            if new.size:
                add[new] = True
                used.append(v)
        return float(self.cover.area[add].sum()), used

    # --- the greedy cover ---------------------------------------------------------------------

    def run(self) -> list[tuple[int, float, list[int]]]:
        """Chosen candidates in the order taken, each with its gain (m²) and new viewpoints.

        Each round confirms the candidate with the largest expected gain (`_expected_gains`) and
        takes it if its true gain reaches min_gain_m2; a pass ends when no candidate is expected
        to add that much, at max_stops, or when the IK budget is spent. With the scene screen the
        first pass tries only the pairs the screen passed; a second pass, calibrated afresh, then
        tries what is left (every pair without a screen), at chosen stops and new ones alike."""
        self._index_pairs()
        chosen: list[tuple[int, float, list[int]]] = []
        if self.screen is not None:
            self._greedy(chosen, screened_only=True)
            self.passes["screened"] = [self.tries, self.successes]
            self.tries = self.successes = 0  # the pairs left over succeed far less often
            self.tried_score = 0.0
            self._state += 1
        self._greedy(chosen, screened_only=False)
        self.passes["rest"] = [self.tries, self.successes]
        self.budget_spent = self.ik_calls >= self.params.max_ik_calls
        return chosen

    def _greedy(self, chosen: list[tuple[int, float, list[int]]], screened_only: bool) -> None:
        """One pass of the lazy greedy cover (run), appending to `chosen`."""
        total_area = float(self.cover.area.sum())
        looked: set[int] = set()
        while self.ik_calls < self.params.max_ik_calls:
            expected = self._expected_gains(screened_only)
            expected[list(looked)] = 0.0  # a stop confirmed and left out stays out of this pass
            if len(chosen) >= self.params.max_stops:  # only the chosen ones may still add
                keep = np.zeros(len(expected), dtype=bool)
                keep[[c for c, _, _ in chosen]] = True
                expected[~keep] = 0.0
            best = np.argsort(-expected, kind="stable")[: self.params.confirm_batch]
            cs = [int(c) for c in best if expected[c] >= self.params.min_gain_m2]
            if not cs:
                return
            fresh = [c for c in cs if c not in self.screened] if screened_only else []
            if fresh:  # their gains may fall once screened: rank again (a lazy greedy step)
                for c in fresh:
                    self._screen(c)
                continue
            looked.update(cs)
            self._confirm(cs, screened_only)
            for c in cs:  # in order of expected gain, each against the cover the earlier ones left
                self._take(c, chosen)
            self._report(chosen, total_area)

    def _take(self, c: int, chosen: list[tuple[int, float, list[int]]]) -> None:
        """Choose c (or add to its entry if it is chosen) if the area its answers add reaches
        min_gain_m2 (any area, for a stop already chosen)."""
        gain, used = self._true_gain(c)
        k = next((k for k, entry in enumerate(chosen) if entry[0] == c), None)
        if k is not None and gain > 0.0:
            chosen[k] = (c, chosen[k][1] + gain, chosen[k][2] + used)
        elif k is None and gain >= self.params.min_gain_m2 and len(chosen) < self.params.max_stops:
            chosen.append((c, gain, used))
        else:
            return
        for v in used:
            self.reached[v] = c
            self.covered[self.actual_cells(c, v)] = True
        self._state += 1

    def _report(self, chosen: list[tuple[int, float, list[int]]], total_area: float) -> None:
        if self.progress is not None:
            self.progress(f"stops chosen {len(chosen)}, jacket covered "
                          f"{100 * self.cover.area[self.covered].sum() / total_area:.1f}%",
                          self.ik_calls, self.params.max_ik_calls)


def order_along(poses: Sequence[CarrierPose], scene: Scene) -> list[int]:
    """Indices of the poses by arc length along the corridor's centre line (then y, z, yaw, tilt)."""
    xy = np.asarray(scene.corridor.centerline, dtype=float)
    seg = np.diff(xy, axis=0)
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(seg, axis=1))])

    def arc(p: CarrierPose) -> float:
        q = np.array([p.x, p.y])
        t = np.clip(((q - xy[:-1]) * seg).sum(axis=1) / np.maximum((seg * seg).sum(axis=1), 1e-300), 0, 1)
        d = np.linalg.norm(xy[:-1] + t[:, None] * seg - q, axis=1)
        k = int(np.argmin(d))
        return float(cum[k] + t[k] * math.sqrt((seg[k] ** 2).sum()))

    return sorted(range(len(poses)), key=lambda i: (round(arc(poses[i]), 9), poses[i].y, poses[i].z,
                                                   poses[i].yaw, poses[i].tilt))


__all__ = ["CarrierParams", "CoverGrid", "LikelyPairs", "Progress", "Stop", "StopSelector", "StopsParams",
           "StopsStatus", "ViewpointOutcome", "ViewpointStatus", "candidate_stops", "order_along",
           "prune_stops", "score_pairs"]
