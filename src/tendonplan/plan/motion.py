"""Collision-free, non-singular, tension-feasible motion between two configurations, with OMPL.

The only module that imports `ompl`. The planner works in the robot's actuated coordinates
(a real-vector space with the coordinate limits as bounds) and never knows which robot it plans
for: validity comes from `plan.validity` terms, and every motion OMPL asks about is checked by
`ValidityChecker.segment_valid`, registered as OMPL's MotionValidator, at states no farther apart
than `resolution_m` of workspace travel of any link point. OMPL's own motion resolution (1 % of
the space's extent) therefore decides nothing.

A query runs, in order: the start and the goal verdicts (each failure names its check); the
barriers (coordinate bands where no state holds, such as the paper arm's elbow at α = ±90°,
where the elbow cables' moment arm ∝ cos α vanishes): a start and a goal on opposite sides are
"disconnected" at once; the straight segment, returned when valid; then the OMPL planner with
the time budget, only an exact solution accepted (OMPL reports approximate ones as solved too);
then shortcutting and vertex reduction through the same motion validator, and a last check of
every returned segment. `plan_any` runs the same search from one start to several goals at once
(OMPL's GoalStates: a goal tree at each), for a route whose next viewpoint may be any of them.
"""

from __future__ import annotations

import atexit
import itertools
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import TYPE_CHECKING, Any

import numpy as np

from tendonplan.config import Checked, checked, ge, gt, le, one_of
from tendonplan.errors import UserInputError
from tendonplan.plan.barriers import Barrier, find_barriers
from tendonplan.plan.fast_collision import FastCollisionTerm
from tendonplan.plan.validity import (
    CollisionTerm,
    LimitsTerm,
    SigmaTerm,
    StateTerm,
    TensionTerm,
    ValidityChecker,
    Verdict,
)

if TYPE_CHECKING:
    from tendonplan.robot import Robot
    from tendonplan.scene.collision import CollisionWorld

PLANNERS = ("RRTConnect", "BITstar", "AORRTC", "RRTstar")


@dataclass(frozen=True)
class MotionParams(Checked):
    """The [plan] table of a preset: planner, budgets, margins, motion resolution (units in names)."""

    planner: str = checked("RRTConnect", one_of(*PLANNERS))
    time_limit_s: float = checked(1.0, gt(0.0), le(3600.0))  # OMPL's budget for one query
    # shortcut + vertex-reduction passes after a solution (a count, not seconds: the same seed
    # must give the same path on a busy machine too)
    simplify_rounds: int = checked(2, ge(0), le(1000))
    resolution_m: float = checked(0.01, gt(0.0), le(1.0))  # largest travel of any link point per check
    sigma_threshold: float = checked(0.06, ge(0.0))  # the paper's singular region: σmin < 0.06
    sigma_margin: float = checked(0.005, ge(0.0))  # kept above it (below the IK's, so IK answers start)
    tension_margin_n: float = checked(0.5, ge(0.0))  # every cable this far inside [T_min, T_max]
    range_rad: float = checked(0.0, ge(0.0), le(100.0))  # tree step; 0 = OMPL's default (20 % of extent)
    singular_weight: float = checked(1.0, ge(0.0))  # optimal planners: cost per unit length near σ limit
    barrier_samples: int = checked(400, ge(0), le(100_000))  # per probed value; 0 = no barrier search
    collision_screen: bool = True  # the distance-field screen before coal (same verdicts, faster)
    # σmin, tensions and the screen in one compiled C call per batch (plan.validity; same
    # verdicts); without a C compiler, or when false, the numpy paths
    compiled_checks: bool = True
    seed: int = checked(1, ge(1), le(2**32 - 1))  # OMPL's seed (it refuses 0)
    # routes (plan/route.py): when the straight segment between two viewpoints is refused, leave
    # and reach each along the probe axis over up to this distance, planning between; 0 = never
    retreat_m: float = checked(0.05, ge(0.0), le(0.5))
    # routes: OMPL's budget for the one query that joins another chain of a stop's viewpoints to
    # the longest (plan/route.py, "bridges"); 0 = no bridge
    bridge_time_limit_s: float = checked(3.0, ge(0.0), le(3600.0))

    @property
    def sigma_required(self) -> float:
        return self.sigma_threshold + self.sigma_margin


class MotionStatus(StrEnum):
    SOLVED = "solved"
    START_INVALID = "start-invalid"
    GOAL_INVALID = "goal-invalid"
    DISCONNECTED = "disconnected"
    TIMEOUT = "timeout"
    REJECTED = "rejected"  # a path the re-check refused (see MotionPlanner.plan)


@dataclass
class MotionResult:
    """A planned motion: waypoints whose straight segments in q are all valid, or why none."""

    status: MotionStatus
    reason: str
    waypoints: np.ndarray  # (K, n): first the start, last the goal; empty unless solved
    solve_ms: float
    checks: int  # states validated for this query
    planner: str
    seed: int
    raw_waypoints: int = 0  # before simplification

    @property
    def solved(self) -> bool:
        return self.status is MotionStatus.SOLVED

    @property
    def length(self) -> float:
        """Joint-space length Σ |q_{k+1} − q_k| (rad, for revolute coordinates)."""
        return float(np.linalg.norm(np.diff(self.waypoints, axis=0), axis=1).sum()) if self.solved else 0.0

    def to_json(self) -> dict[str, Any]:
        return {"status": str(self.status), "reason": self.reason,
                "waypoints": self.waypoints.tolist(), "length": self.length,
                "solve_ms": self.solve_ms, "checks": self.checks, "planner": self.planner,
                "seed": self.seed, "raw_waypoints": self.raw_waypoints}


@dataclass
class _Query:
    start: np.ndarray
    goal: np.ndarray
    seed: int
    t0: float = field(default_factory=time.perf_counter)
    checks0: int = 0


def default_terms(robot: Robot, world: CollisionWorld | None, params: MotionParams,
                  force_world: np.ndarray | None = None) -> list[StateTerm]:
    """Limits, σmin, tensions (a robot with cables), collision (with a world). σmin, the tensions
    and the collision screen come from one compiled kernel call per batch (plan.validity), so
    their order costs nothing; coal, for the pairs the screen cannot clear (about 7 µs a pair),
    is the dearest step and comes last, on the states every other check passed. The collision
    term is coal's exact verdict, behind the distance-field screen unless turned off."""
    terms: list[StateTerm] = [LimitsTerm(robot), SigmaTerm(robot, params.sigma_required)]
    if robot.cables is not None:
        terms.append(TensionTerm(robot, params.tension_margin_n, force_world))
    if world is not None:
        terms.append(FastCollisionTerm(world) if params.collision_screen else CollisionTerm(world))
    return terms


def scene_free_barriers(robot: Robot, params: MotionParams) -> list[Barrier]:
    """The barriers a MotionPlanner for `robot` (mounted at its carrier pose) finds with these
    params, without a scene: they come from the scene-free terms alone (plan/barriers.py), so the
    stops stage can keep a stop's answers on one side of them before any route is planned."""
    checker = ValidityChecker(robot, default_terms(robot, None, params), params.resolution_m,
                              compiled=params.compiled_checks)
    return find_barriers(checker, params.barrier_samples)


class MotionPlanner:
    """One robot (mounted at its carrier pose) and one collision world; many queries.

    `world`, when given, must be at the carrier pose where `robot` is mounted (as
    `CollisionWorld.on_carrier` builds both). `terms` replaces the default checks (for example
    to plan without σmin or tensions, to measure what they cost).
    """

    def __init__(self, robot: Robot, world: CollisionWorld | None = None,
                 params: MotionParams | None = None, *, force_world: np.ndarray | None = None,
                 terms: Sequence[StateTerm] | None = None) -> None:
        if world is not None and not robot.mount.isApprox(world.base.se3(), 1e-9):
            raise UserInputError("the robot's mount and the collision world's carrier pose differ; "
                                 "build both with CollisionWorld.on_carrier")
        self.robot = robot
        self.world = world
        self.params = params or MotionParams()
        chosen = list(terms) if terms is not None else default_terms(robot, world, self.params,
                                                                     force_world)
        self.checker = ValidityChecker(robot, chosen, self.params.resolution_m,
                                       compiled=self.params.compiled_checks)
        self.barriers: list[Barrier] = find_barriers(self.checker, self.params.barrier_samples)
        self.checker.barriers = self.barriers  # no segment crosses one (plan/validity.py)
        self._ompl = _OmplSetup(robot, self.checker, self.params)

    def plan(self, q_start: Any, q_goal: Any, seed: int | None = None,
             straight_refused: bool = False, time_limit_s: float | None = None) -> MotionResult:
        """A motion from q_start to q_goal (robot coordinates); malformed input raises UserInputError.

        The straight segment is tried first, unless the caller has just seen this checker refuse
        it (`straight_refused`), so that no segment is checked twice. OMPL gets `time_limit_s`,
        by default the preset's [plan] time_limit_s."""
        query = self._query(q_start, q_goal, seed)
        for name, q, status in (("start", query.start, MotionStatus.START_INVALID),
                                ("goal", query.goal, MotionStatus.GOAL_INVALID)):
            verdict = self.checker.check_state(q)
            if not verdict.valid:
                return self._result(query, status, f"{name} invalid ({verdict.term}): {verdict.reason}")
        for barrier in self.barriers:
            if barrier.separates(query.start, query.goal):
                return self._result(query, MotionStatus.DISCONNECTED, barrier.reason(query.start, query.goal))
        if not straight_refused and self.checker.straight_valid(query.start, query.goal):
            return self._result(query, MotionStatus.SOLVED, "", np.array([query.start, query.goal]), 2)
        return self._search(query, [query.goal], time_limit_s)[1]

    def plan_any(self, q_start: Any, goals: Sequence[Any], seed: int | None = None,
                 time_limit_s: float | None = None) -> tuple[int | None, MotionResult]:
        """A motion from q_start to whichever of `goals` OMPL reaches first, in one query of one
        budget: (the goal's index, the motion), or (None, why none). One tree grows from the
        start and goal trees from the goals (OMPL's GoalStates; RRTConnect roots them at the
        goals in turn as its goal trees grow), so a start that no goal joins costs one budget,
        not one per goal. Goals that fail their state check or lie across a
        barrier from the start are left out before the search; no straight segment is tried."""
        query = self._query(q_start, None, seed)
        verdict = self.checker.check_state(query.start)
        if not verdict.valid:
            return None, self._result(query, MotionStatus.START_INVALID,
                                      f"start invalid ({verdict.term}): {verdict.reason}")
        kept: list[int] = []
        for k, g in enumerate(goals):
            q = self.robot.check_q(g, f"goal {k}")
            if (self.checker.check_state(q).valid
                    and not any(b.separates(query.start, q) for b in self.barriers)):
                kept.append(k)
        if not kept:
            return None, self._result(query, MotionStatus.DISCONNECTED,
                                      f"none of the {len(goals)} goals is valid on the start's "
                                      "side of every barrier")
        index, result = self._search(query, [np.asarray(goals[k], float) for k in kept], time_limit_s)
        return (None if index is None else kept[index]), result

    def _query(self, q_start: Any, q_goal: Any | None, seed: int | None) -> _Query:
        """The query's ends and seed, checked (UserInputError); q_goal None for several goals."""
        start = self.robot.check_q(q_start, "start")
        goal = np.zeros(0) if q_goal is None else self.robot.check_q(q_goal, "goal")
        query = _Query(start, goal, self.params.seed if seed is None else seed,
                       checks0=self.checker.states_checked)
        if not 1 <= query.seed < 2**32:
            raise UserInputError(f"seed must be in 1..{2**32 - 1} (OMPL refuses 0), got {query.seed}")
        return query

    def _search(self, query: _Query, goals: list[np.ndarray], time_limit_s: float | None
                ) -> tuple[int | None, MotionResult]:
        """OMPL from the query's start to any of `goals`, then the re-check: (goal index, result)."""
        raw = self._ompl.solve(query.start, goals, query.seed,
                               self.params.time_limit_s if time_limit_s is None else time_limit_s)
        if raw is None:
            spent = time.perf_counter() - query.t0
            ends = "" if len(goals) == 1 else f" to any of {len(goals)} goals"
            return None, self._result(query, MotionStatus.TIMEOUT,
                                      f"no exact solution{ends} in {spent:.3f} s ({self.params.planner}, "
                                      f"{self.checker.states_checked - query.checks0} states checked, "
                                      f"{self._ompl.vertices} tree vertices)")
        index, waypoints, raw_count = raw
        refused = self._recheck(waypoints)
        if not refused.valid:
            return None, self._result(query, MotionStatus.REJECTED, f"the path found fails the re-check: "
                                      f"{refused.term}: {refused.reason}")
        return index, self._result(query, MotionStatus.SOLVED, "", waypoints, raw_count)

    def check_path(self, waypoints: np.ndarray) -> Verdict:
        """The first failure along the straight segments of a path, or a valid verdict."""
        for a, b in itertools.pairwise(waypoints):
            verdict = self.checker.check_segment(a, b)
            if not verdict.valid:
                return verdict
        return Verdict(True)

    def _recheck(self, waypoints: np.ndarray) -> Verdict:
        """Every segment of the path OMPL returned, through this checker: those the validator
        accepted for these exact two states this query are not checked twice; any other is.
        The shortcuts cut validated segments at new states, and a sub-segment is checked at
        states of its own: between a parent's states a term without a bound on its change (the
        tensions) can fail (seen on the 10 m `rect`: a shortcut across the elbow's band at
        α = -90°, 0.6° wide, stepped over at 0.9° by its parent). Then the critical states of
        every segment (`ValidityChecker.check_critical`)."""
        for a, b in itertools.pairwise(waypoints):
            if self._ompl.validated(a, b):
                continue
            verdict = self.checker.check_segment(a, b)
            if not verdict.valid:
                return verdict
        return self.checker.check_critical(waypoints)

    def _result(self, query: _Query, status: MotionStatus, reason: str,
                waypoints: np.ndarray | None = None, raw_count: int = 0) -> MotionResult:
        return MotionResult(status, reason,
                            np.zeros((0, self.robot.nq)) if waypoints is None else waypoints,
                            1e3 * (time.perf_counter() - query.t0),
                            self.checker.states_checked - query.checks0, self.params.planner,
                            query.seed, raw_count)


class _OmplSetup:
    """The OMPL space, its validity and motion checkers, built once; a planner per query."""

    def __init__(self, robot: Robot, checker: ValidityChecker, params: MotionParams) -> None:
        from ompl import base as ob
        from ompl import util as ou

        # Errors only: OMPL's info lines, and its warning that a combined objective has no
        # cost-to-go heuristic (the binding takes no Python one), are not the user's business.
        ou.setLogLevel(ou.LogLevel.LOG_ERROR)
        _quiet_teardown()
        self.ob, self.ou = ob, ou
        self.params = params
        self.n = robot.nq
        self.space = ob.RealVectorStateSpace(self.n)
        bounds = ob.RealVectorBounds(self.n)
        for i, (lo, hi) in enumerate(zip(robot.lower, robot.upper, strict=True)):
            bounds.setLow(i, float(lo))
            bounds.setHigh(i, float(hi))
        self.space.setBounds(bounds)
        self.si = ob.SpaceInformation(self.space)
        self.si.setStateValidityChecker(lambda s: checker.is_valid(self.array(s)))
        self.validator = _make_motion_validator(ob, self.si, checker, self.array)
        self.si.setMotionValidator(self.validator)
        self.si.setup()
        self.objective = _objective(ob, self.si, robot, checker, params)
        self.vertices = 0

    def array(self, state: Any) -> np.ndarray:
        return np.fromiter((state[i] for i in range(self.n)), dtype=float, count=self.n)

    def validated(self, a: np.ndarray, b: np.ndarray) -> bool:
        """Whether the motion validator accepted the motion between a and b during this query
        (either way: the states checked are the same segment's at the same resolution)."""
        verdicts = self.validator.verdicts
        return verdicts.get(_motion_key(a, b)) is True or verdicts.get(_motion_key(b, a)) is True

    def _state(self, q: np.ndarray) -> Any:
        s = self.si.allocState()
        for i, v in enumerate(q):
            s[i] = float(v)
        return s

    def solve(self, start: np.ndarray, goals: list[np.ndarray], seed: int, time_limit_s: float
              ) -> tuple[int, np.ndarray, int] | None:
        """(the goal reached, the simplified path, its state count before) or None. One goal is
        OMPL's GoalState, several its GoalStates: the planner roots a goal tree at each."""
        from ompl import geometric as og

        ob, ou = self.ob, self.ou
        # A fresh seed sequence, planner and simplifier per query: the same seed, the same path.
        level = ou.getLogLevel()
        ou.setLogLevel(ou.LogLevel.LOG_NONE)  # re-seeding after the first sample is warned about
        ou.RNG.setSeed(seed)
        ou.setLogLevel(level)
        self.validator.verdicts.clear()  # a new query: nothing asked yet
        pdef = ob.ProblemDefinition(self.si)
        if len(goals) == 1:
            pdef.setStartAndGoalStates(self._state(start), self._state(goals[0]))
        else:
            pdef.addStartState(self._state(start))
            goal_states = ob.GoalStates(self.si)
            for g in goals:
                goal_states.addState(self._state(g))
            pdef.setGoal(goal_states)
        if self.objective is not None:
            pdef.setOptimizationObjective(self.objective)
        planner = getattr(og, self.params.planner)(self.si)
        if self.params.range_rad > 0.0:
            planner.setRange(self.params.range_rad)
        planner.setProblemDefinition(pdef)
        planner.setup()
        planner.solve(time_limit_s)
        data = ob.PlannerData(self.si)
        planner.getPlannerData(data)
        self.vertices = data.numVertices()
        if not pdef.hasExactSolution():  # an approximate path is a failure here
            return None
        path = pdef.getSolutionPath()
        raw = path.getStateCount()
        self._simplify(og, path)
        Q = np.array([self.array(path.getState(i)) for i in range(path.getStateCount())])
        reached = int(np.argmin([np.linalg.norm(Q[-1] - g) for g in goals]))
        Q[0], Q[-1] = start, goals[reached]  # exactly the query's ends (OMPL copies them, to the last bit)
        return reached, Q, raw

    def _simplify(self, og: Any, path: Any) -> None:
        """Drop vertices, then shortcut, a pass at a time until nothing changes or the rounds are
        spent; every change passes the motion validator. Dropping first leaves the shortcuts
        fewer, longer segments to try: on 64 rect pairs 2 passes in this order gave a tip path
        0.3 % shorter than 5 in the other, in half the time (benchmarks/planning.py pairs)."""
        simplifier = og.PathSimplifier(self.si)
        for _ in range(self.params.simplify_rounds):
            changed = simplifier.reduceVertices(path)
            changed = simplifier.ropeShortcutPath(path) or changed
            if not changed or path.getStateCount() <= 2:
                break


_QUIET: list[bool] = []


def _quiet_teardown() -> None:
    """OMPL 2's nanobind bindings report reference "leaks" on stderr at interpreter teardown,
    dozens of lines on the user's terminal (from a Dask worker too; the CLI's own process leaves
    with os._exit). In any process that plans, fd 2 goes to /dev/null after everything else at
    exit has run (registered once)."""
    if _QUIET:
        return
    _QUIET.append(True)

    def mute() -> None:
        sys.stderr.flush()
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 2)
        os.close(devnull)

    atexit.register(mute)


def _motion_key(a: np.ndarray, b: np.ndarray) -> bytes:
    return np.asarray(a, float).tobytes() + np.asarray(b, float).tobytes()


def _make_motion_validator(ob: Any, si: Any, checker: ValidityChecker, array: Any) -> Any:
    class SegmentValidator(ob.MotionValidator):
        """Every motion OMPL asks about, checked at `resolution_m` of workspace travel. Verdicts
        are kept for the query (`verdicts`, cleared by each solve): the simplifier asks again
        about many motions it or the planner asked about (measured on 60 rect pairs: 37 % of
        the motions, 45 % of the states), and the checker's verdict on the same two states is
        the same."""

        def __init__(self, si: Any) -> None:
            super().__init__(si)
            self.verdicts: dict[bytes, bool] = {}

        def checkMotion(self, s1: Any, s2: Any, *last_valid: Any) -> bool:
            a, b = array(s1), array(s2)
            key = _motion_key(a, b)
            verdict = self.verdicts.get(key)
            if verdict is None:
                verdict = self.verdicts[key] = checker.segment_valid(a, b)
            return verdict

    return SegmentValidator(si)


def _objective(ob: Any, si: Any, robot: Robot, checker: ValidityChecker, params: MotionParams) -> Any:
    """Path length plus a penalty for length spent near the singular region (optimal planners)."""
    if params.planner == "RRTConnect" or params.singular_weight <= 0.0:
        return None
    sigma = next((t for t in checker.terms if isinstance(t, SigmaTerm)), None)
    length = ob.PathLengthOptimizationObjective(si)
    if sigma is None:
        return length
    floor, weight = params.sigma_required, params.singular_weight

    class SingularPenalty(ob.StateCostIntegralObjective):
        """Cost 1 + w·(σ_ref/σ − 1)⁺ per unit length, σ_ref = 3 × the required σmin."""

        def __init__(self, si: Any) -> None:
            super().__init__(si, True)

        def stateCost(self, s: Any) -> Any:
            q = np.fromiter((s[i] for i in range(robot.nq)), dtype=float, count=robot.nq)
            value = robot.sigma_min(q)
            return ob.Cost(weight * max(3.0 * floor / max(value, 1e-9) - 1.0, 0.0))

    combined = ob.MultiOptimizationObjective(si)
    combined.addObjective(length, 1.0)
    combined.addObjective(SingularPenalty(si), 1.0)
    return combined

