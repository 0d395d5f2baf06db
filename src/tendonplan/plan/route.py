"""One carrier stop's route: the visiting order, the transitions, the timing and the check.

Given the configurations that reach a stop's viewpoints (from the stops stage), the route

1. orders them in the joint-space metric |Δq| (an open path): nearest neighbour from up to
   MAX_STARTS starts, each improved by 2-opt (segment reversals while one shortens the path), the shortest
   kept; ties go to the lower index, so the order is deterministic;
2. joins consecutive viewpoints by the straight segment in q when the motion validator accepts it
   (limits, σmin, tensions, collisions at ≤ resolution_m of workspace travel), otherwise by an
   OMPL plan between the two backed out along their probe axes (`retreat`); a viewpoint that
   cannot be joined to the route so far is dropped with the reason, and the route goes on to
   whichever viewpoint left one OMPL query reaches first, from one tree at every one of them
   (`MotionPlanner.plan_any`, of up to ANY_BUDGETS budgets; when it reaches none, all of them
   are dropped). Asked one by one, each cost a whole budget: replaying 40 stops of the 10 m
   default job, one viewpoint's queries timed out up to 30 times in a row (README, Inspection).
   The dropped ones are chained on their own (the same way), and each such chain is bridged to
   the longest by one OMPL query of the longer budget [plan] bridge_time_limit_s, from the
   longest's last viewpoint to either end of the chain (`plan_any`, a goal tree at each).
   (Replaying 8 stops of the 10 m default job, a 3 s budget for every query visited 83
   viewpoints against 66 at 1 s, 17 of them at one stop through one join, and took 1.7x the
   time, most of it in queries that never end. On the job itself the bridges held 4 times,
   for about 21 viewpoints of 12 056: README, Inspection.)
2b. gives each dropped viewpoint a second aim when the caller can solve its IK again (`Reaim`):
   within the part of the joint space the route lies in (plan/barriers.py's `side_box`: the
   route's side of every barrier), started from the route's configurations nearest to it, and
   continues the route from its last viewpoint through those that the IK reaches there;
3. times the whole path with TOPPRA (rest to rest at every corner) with a dwell of the preset's
   dwell_s at each viewpoint; where a segment cannot be timed, the viewpoint it leads to is
   dropped with TOPPRA's reason and the route joins the ones after it again from the viewpoint
   before (as in 2, from there), up to TIMING_REPAIRS times, then ends at the last viewpoint
   before the failing segment (the 10 m default job lost 80 viewpoints at 10 stops so, 28 of
   them at one stop after its 14th segment; 8 of its 200 stops once lost all their viewpoints);
4. re-checks the trajectory with the independent checker (plan/check.py); a trajectory the
   checker rejects is not exported.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from enum import StrEnum
from itertools import pairwise
from typing import Any

import numpy as np

from tendonplan.plan.barriers import side_box
from tendonplan.plan.check import CheckReport, TrajectoryLimits, check_trajectory
from tendonplan.plan.ik_project import tip_steps
from tendonplan.plan.motion import MotionPlanner
from tendonplan.plan.timing import PathTimer, TimingResult, TimingStatus
from tendonplan.presets import Preset
from tendonplan.report.trajectory import Trajectory
from tendonplan.robot.model import Robot
from tendonplan.scene.collision import CarrierPose, CollisionWorld
from tendonplan.scene.scene import Scene


class RouteStatus(StrEnum):
    DONE = "done"
    EMPTY = "empty"  # no viewpoint left to visit
    UNTIMEABLE = "untimeable"
    CHECK_FAILED = "check-failed"


MAX_STARTS = 8  # nearest-neighbour starts, spread over the viewpoints
RETREAT_STEP_M = 0.01  # a retreat's waypoints: one per centimetre of tip travel
RETREAT_ITERATIONS = 3  # damped Newton steps per waypoint (plan/ik_project.py `tip_steps`)
RETREAT_TOL_M = 1e-4  # a waypoint's tip within this of its place on the axis line
CHAIN_TRIES = 3  # chains over the targets left out by the previous ones
BRIDGE_MIN = 2  # viewpoints of a chain that are worth a bridge's long query
# `_join_any`'s one query to the targets left gets a query's budget per target, up to this many:
# its goal trees share the time (replaying the 10 m default job, 28 goals in 1 s reached none,
# where one by one 7 of them were reached after 13 timeouts)
ANY_BUDGETS = 3
REAIM_SEEDS = 3  # the route's configurations, nearest the dropped viewpoint's tip, a re-aim starts from
TIMING_REPAIRS = 3  # times a route whose timing fails drops that viewpoint and joins the rest again

# A second IK for a dropped viewpoint: (viewpoint id, (lower, upper) joint box, starts) ->
# (the configuration that reaches it within the box, or None; why not).
Reaim = Callable[[str, tuple[np.ndarray, np.ndarray], Sequence[np.ndarray]], tuple[np.ndarray | None, str]]


def path_length(Q: np.ndarray, order: list[int]) -> float:
    return float(sum(np.linalg.norm(Q[b] - Q[a]) for a, b in pairwise(order)))


def two_opt(Q: np.ndarray, order: list[int]) -> list[int]:
    """Reverse order[i..j] while that shortens the open path (first improvement, to a local optimum)."""
    order = list(order)
    n = len(order)
    improved = True
    while improved:
        improved = False
        for i in range(1, n - 1):
            for j in range(i + 1, n):
                a, b = Q[order[i - 1]], Q[order[i]]
                before = np.linalg.norm(b - a)
                after = np.linalg.norm(Q[order[j]] - a)
                if j + 1 < n:
                    c, d = Q[order[j]], Q[order[j + 1]]
                    before += np.linalg.norm(d - c)
                    after += np.linalg.norm(d - b)
                if after < before - 1e-12:
                    order[i: j + 1] = order[i: j + 1][::-1]
                    improved = True
    return order


def nearest_neighbour(Q: np.ndarray, start: int) -> list[int]:
    left = set(range(len(Q))) - {start}
    order = [start]
    while left:
        here = Q[order[-1]]
        nxt = min(left, key=lambda k: (float(np.linalg.norm(Q[k] - here)), k))
        order.append(nxt)
        left.remove(nxt)
    return order


def visiting_order(Q: np.ndarray) -> list[int]:
    """The shortest open path found over nearest-neighbour starts, each improved by 2-opt."""
    if len(Q) <= 2:
        return list(range(len(Q)))
    best: list[int] | None = None
    starts = np.unique(np.linspace(0, len(Q) - 1, min(len(Q), MAX_STARTS)).round().astype(int))
    for start in starts.tolist():
        order = two_opt(Q, nearest_neighbour(Q, start))
        if best is None or path_length(Q, order) < path_length(Q, best) - 1e-12:
            best = order
    assert best is not None
    return best


@dataclass
class RouteResult:
    """A stop's route: the viewpoints in visiting order, those dropped and why, the trajectory."""

    status: RouteStatus
    reason: str
    visited: list[str] = field(default_factory=list)
    dropped: dict[str, str] = field(default_factory=dict)
    waypoints: np.ndarray | None = None
    trajectory: Trajectory | None = None
    check: CheckReport | None = None
    transitions: dict[str, int] = field(default_factory=dict)  # direct / planned
    timings_s: dict[str, float] = field(default_factory=dict)
    # Viewpoints the route reaches with a configuration of its own (`Reaim`): q and probe axis.
    reaimed: dict[str, dict[str, list[float]]] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"status": str(self.status), "reason": self.reason, "visited": self.visited,
                "dropped": self.dropped, "transitions": self.transitions, "reaimed": self.reaimed,
                "duration_s": None if self.trajectory is None else self.trajectory.duration_s,
                "waypoints": None if self.waypoints is None else len(self.waypoints),
                "check": None if self.check is None else self.check.to_json(),
                "timings": {k: round(v, 3) for k, v in self.timings_s.items()}}


def retreat(planner: MotionPlanner, q: np.ndarray, distance_m: float) -> list[np.ndarray]:
    """Configurations that back the probe tip out along its own axis from q, up to distance_m
    (`_retreat_step` per centimetre). Each is joined to the one before by a segment the motion
    validator accepts; the list ends before the first that is not (or that misses the line), so
    it may be empty. When the straight segment from q to the last one is valid too, that one
    alone is returned (the timing stops the arm at every corner)."""
    arm, checker = planner.robot, planner.checker
    start = arm.tip_pose(q)
    out: list[np.ndarray] = []
    here = np.asarray(q, float)
    for k in range(1, round(distance_m / RETREAT_STEP_M) + 1):
        target = start.translation - k * RETREAT_STEP_M * start.rotation[:, 2]
        nxt = tip_steps(arm, here, target, start.rotation, arm.lower, arm.upper, RETREAT_ITERATIONS)
        if (np.linalg.norm(arm.tip_position(nxt) - target) > RETREAT_TOL_M
                or not checker.segment_valid(here, nxt)):
            break
        out.append(nxt)
        here = nxt
    if len(out) > 1 and checker.segment_valid(np.asarray(q, float), out[-1]):
        return out[-1:]
    return out


class Retreats:
    """`retreat` of each configuration at most once per route: a viewpoint is reached by one
    transition and left by the next, a target that cannot be joined is tried again from the
    same place, and a route may try several chains over the same targets."""

    def __init__(self, planner: MotionPlanner) -> None:
        self.planner = planner
        self._found: dict[bytes, list[np.ndarray]] = {}

    def __call__(self, q: np.ndarray) -> list[np.ndarray]:
        distance = self.planner.params.retreat_m
        if distance <= 0.0:
            return []
        key = np.asarray(q, float).tobytes()
        if key not in self._found:
            self._found[key] = retreat(self.planner, q, distance)
        return self._found[key]


def _join(planner: MotionPlanner, a: np.ndarray, b: np.ndarray, seed: int,
          retreats: Callable[[np.ndarray], list[np.ndarray]] | None = None
          ) -> tuple[np.ndarray | None, str, str]:
    """Waypoints from a to b (a excluded), how ('direct' or 'planned'), or None and why not.

    The straight segment when it is valid; else an OMPL plan between the two viewpoints each
    backed out along the probe axis (`retreat`, [plan] retreat_m). A viewpoint sits in a pocket
    beside its jacket: measured at the demo's stops, half the short random motions from one
    bring the probe within its standoff, and OMPL's trees from there stayed at 4 vertices after
    1 s. The retreats' segments are valid, so they join nothing that was not joined before."""
    checker = planner.checker
    if checker.straight_valid(a, b):
        return np.array([b]), "direct", ""
    retreats = retreats or Retreats(planner)
    leave, reach = retreats(a), retreats(b)
    start, goal = (leave[-1] if leave else a), (reach[-1] if reach else b)
    result = planner.plan(start, goal, seed=seed, straight_refused=not (leave or reach))
    if not result.solved:
        return None, "", (f"no valid transition from the previous viewpoint: "
                          f"{result.status}: {result.reason}")
    path, why = _through_retreats(planner, a, leave, result.waypoints, reach, b)
    return path, ("planned" if path is not None else ""), why


def _join_any(planner: MotionPlanner, a: np.ndarray, goals: list[np.ndarray], seed: int,
              retreats: Callable[[np.ndarray], list[np.ndarray]], budget_s: float | None = None
              ) -> tuple[int | None, np.ndarray | None, str, str]:
    """`_join` from a to whichever of `goals` comes first: (its index, waypoints, how, "") or
    (None, None, "", why not). The first goal in order that the straight segment joins; else one
    OMPL query from a's retreat to every goal's retreat at once (`plan_any`), of `budget_s`
    (default: ANY_BUDGETS queries' budgets at most)."""
    for j, b in enumerate(goals):
        if planner.checker.straight_valid(a, b):
            return j, np.array([b]), "direct", ""
    leave, reaches = retreats(a), [retreats(b) for b in goals]
    ends = [reach[-1] if reach else b for reach, b in zip(reaches, goals, strict=True)]
    if budget_s is None:
        budget_s = planner.params.time_limit_s * min(len(goals), ANY_BUDGETS)
    j, result = planner.plan_any(leave[-1] if leave else a, ends, seed=seed, time_limit_s=budget_s)
    if j is None:
        return None, None, "", (f"no valid transition from the previous viewpoint to it or any of the "
                                f"{len(goals)} left: {result.status}: {result.reason}")
    path, why = _through_retreats(planner, a, leave, result.waypoints, reaches[j], goals[j])
    return (j, path, "planned", "") if path is not None else (None, None, "", why)


def _through_retreats(planner: MotionPlanner, a: np.ndarray, leave: list[np.ndarray],
                      planned: np.ndarray, reach: list[np.ndarray], b: np.ndarray
                      ) -> tuple[np.ndarray | None, str]:
    """a's retreat, the planned motion between the retreats' ends, b's retreat backwards (a
    excluded); or None and why, when a retreat's own segments hold a critical state (the
    planned motion's segments are re-checked by the planner)."""
    for side in ([a, *leave], [*reach[::-1], b]):
        refused = planner.checker.check_critical(np.array(side)) if len(side) > 1 else None
        if refused is not None and not refused.valid:
            return None, f"no valid transition from the previous viewpoint: {refused.reason}"
    return np.array([*leave, *planned[1:], *reach[-2::-1], *([b] if reach else [])]), ""


Chain = tuple[list[np.ndarray], list[int], list[str], dict[str, str], dict[str, int]]


def _chain(planner: MotionPlanner, targets: list[tuple[str, np.ndarray]], seed: int,
           retreats: Retreats, after: Chain | None = None) -> Chain:
    """Visit the targets in `visiting_order`, each joined to the last one visited; a target that
    cannot be joined is dropped with the reason, and the chain goes on to the first of the rest
    `_join_any` reaches, the rest then in `_order_from` that one (module docstring, 2).
    (waypoints, hold indices, visited, dropped, counts)
    With `after`, the targets continue that chain from its last viewpoint instead (nearest
    neighbour from there, then 2-opt with that end held)."""
    Q = np.array([q for _, q in targets])
    if after is None:
        order = visiting_order(Q)
        points, holds, visited = [Q[order[0]]], [0], [targets[order[0]][0]]
        dropped: dict[str, str] = {}
        counts = {"direct": 0, "planned": 0}
        order = order[1:]
    else:
        points, holds, visited = list(after[0]), list(after[1]), list(after[2])
        dropped, counts = dict(after[3]), dict(after[4])
        order = _order_from(points[-1], Q, list(range(len(Q))))
    while order:
        k = order.pop(0)
        path, how, why = _join(planner, points[-1], Q[k], seed, retreats)
        if path is None:
            dropped[targets[k][0]] = why
            if not order:
                break
            j, path, how, why = _join_any(planner, points[-1], [Q[i] for i in order], seed, retreats)
            if path is None or j is None:
                dropped |= {targets[i][0]: why for i in order}
                break
            k = order.pop(j)
            order = _order_from(Q[k], Q, order)
        counts[how] += 1
        points.extend(path)
        holds.append(len(points) - 1)
        visited.append(targets[k][0])
    return points, holds, visited, dropped, counts


def _order_from(here: np.ndarray, Q: np.ndarray, rows: list[int]) -> list[int]:
    """`rows` of Q in the order an open path from `here` visits them: nearest neighbour from
    here, then 2-opt with that end held."""
    ends = np.vstack([here, Q[rows]])
    return [rows[k - 1] for k in two_opt(ends, nearest_neighbour(ends, 0))[1:]]


def _best_chain(planner: MotionPlanner, targets: list[tuple[str, np.ndarray]], seed: int,
                retreats: Retreats) -> Chain:
    """The chain that visits the most targets: when a chain drops more than it visits (the
    targets lie in parts of the space no valid motion joins, e.g. across an elbow barrier), the
    dropped ones are chained on their own, up to CHAIN_TRIES times. A target the best chain
    leaves out is dropped as lying elsewhere if another chain visited it, else with the reason
    its first chain gave."""
    chains = [_chain(planner, targets, seed, retreats)]
    rest = [t for t in targets if t[0] in chains[0][3]]
    while len(chains) < CHAIN_TRIES and len(rest) > max(len(c[2]) for c in chains):
        chains.append(_chain(planner, rest, seed, retreats))
        rest = [t for t in rest if t[0] in chains[-1][3]]
    best = _bridged(planner, chains, seed, retreats)
    elsewhere = {vid for c in chains for vid in c[2]} - set(best[2])
    why_not = chains[0][3]
    dropped = {vid: ("in another part of the configuration space than the route's viewpoints"
                     if vid in elsewhere else why_not[vid])
               for vid, _ in targets if vid not in best[2]}
    return (*best[:3], dropped, best[4])


def _bridged(planner: MotionPlanner, chains: list[Chain], seed: int, retreats: Retreats) -> Chain:
    """The longest chain (the first of the longest) continued through each other chain of at
    least BRIDGE_MIN viewpoints, longest first, that one query of [plan] bridge_time_limit_s
    joins from its last viewpoint to either end of the other, the nearer first (module
    docstring, 2)."""
    ranked = sorted(chains, key=lambda c: -len(c[2]))  # stable: the first of the longest first
    best, budget = ranked[0], planner.params.bridge_time_limit_s
    if budget <= 0.0:
        return best
    for other in ranked[1:]:
        if len(other[2]) < BRIDGE_MIN:
            continue
        end = best[0][-1]
        ways = sorted([other, _reversed(other)], key=lambda c: float(np.linalg.norm(c[0][0] - end)))
        j, path, _, _ = _join_any(planner, end, [c[0][0] for c in ways], seed, retreats, budget)
        if path is not None and j is not None:
            best = _joined(best, path, ways[j])
    return best


def _reversed(chain: Chain) -> Chain:
    """The same chain travelled backwards (every segment of it is valid both ways)."""
    points, holds, visited, dropped, counts = chain
    last = len(points) - 1
    return points[::-1], [last - h for h in holds[::-1]], visited[::-1], dropped, counts


def _joined(first: Chain, path: np.ndarray, then: Chain) -> Chain:
    """`first`, the bridge `path` (ending at `then`'s first viewpoint), then the rest of `then`."""
    points = [*first[0], *path, *then[0][1:]]
    at = len(first[0]) + len(path) - 1  # `then`'s first viewpoint
    holds = [*first[1], *(at + h for h in then[1])]
    visited = [*first[2], *then[2]]
    dropped = {vid: why for vid, why in first[3].items() if vid not in then[2]}
    counts = {k: first[4].get(k, 0) + then[4].get(k, 0) for k in dict.fromkeys([*first[4], *then[4]])}
    counts["bridged"] = counts.get("bridged", 0) + 1
    return points, holds, visited, dropped, counts


def _reaimed_chain(planner: MotionPlanner, targets: list[tuple[str, np.ndarray]], chain: Chain, seed: int,
                   retreats: Retreats, reaim: Reaim) -> tuple[Chain, dict[str, np.ndarray]]:
    """The chain continued through its dropped targets aimed a second time (module docstring,
    2b); and the new configurations it visits."""
    arm = planner.robot
    given = dict(targets)
    route_q = [given[vid] for vid in chain[2]]
    box = side_box(planner.barriers, route_q[0], arm.lower, arm.upper)
    tips = np.array([arm.tip_position(q) for q in route_q])
    points, holds, visited, _, counts = chain
    dropped = dict(chain[3])
    new: list[tuple[str, np.ndarray]] = []
    for vid, why in chain[3].items():
        near = np.argsort(np.linalg.norm(tips - arm.tip_position(given[vid]), axis=1), kind="stable")
        q, failure = reaim(vid, box, [route_q[i] for i in near[:REAIM_SEEDS]])
        if q is None:
            dropped[vid] = f"{why}; aimed again on the route's side: {failure}"
        elif np.allclose(q, given[vid]):
            dropped[vid] = f"{why}; aimed again on the route's side: the same configuration"
        else:
            new.append((vid, np.asarray(q, float)))
    if not new:
        return (points, holds, visited, dropped, counts), {}
    first = {vid: dropped.pop(vid) for vid, _ in new}
    points, holds, visited, dropped, counts = _chain(planner, new, seed, retreats,
                                                     (points, holds, visited, dropped, counts))
    for vid, why in first.items():
        if vid in dropped:
            dropped[vid] = f"{why}; aimed again on the route's side, still: {dropped[vid]}"
    return (points, holds, visited, dropped, counts), {vid: q for vid, q in new if vid in visited}


def _time_route(timer: PathTimer, chain: Chain,
                rejoin: Callable[[Chain, list[tuple[str, np.ndarray]]], Chain] | None = None
                ) -> tuple[Chain, TimingResult]:
    """TOPPRA over the chain's path (module docstring, 3). Each segment is timed on its own, rest
    to rest, so a path cut before the segment that failed keeps the timing of its first part
    (`TimingResult.timed_prefix`), not timed again. With `rejoin` (the chain continued from a cut
    chain through the given targets), the viewpoint the failing segment leads to is dropped and
    the ones after it are joined again from the cut, up to TIMING_REPAIRS times."""
    repairs = 0
    while True:
        points, holds, visited, dropped, counts = chain
        W = np.array(points)
        timed = timer.time(W if len(W) > 1 else np.vstack([W, W]), holds=holds)  # one viewpoint: a dwell
        k = timed.failed_segment
        if timed.timed or k is None or timed.timed_prefix is None:
            return chain, timed
        keep = sum(h <= k for h in holds)  # the viewpoints before the segment (holds[0] = 0)
        rest = [(vid, points[h]) for vid, h in zip(visited[keep + 1:], holds[keep + 1:], strict=True)]
        prefix = (points[:holds[keep - 1] + 1], holds[:keep], visited[:keep])
        if rejoin is None or not rest or repairs == TIMING_REPAIRS:
            why = f"the route's timing ends before it, after {visited[keep - 1]}: {timed.reason}"
            cut = (*prefix, dict(dropped) | {vid: why for vid in visited[keep:]}, counts)
            return cut, replace(timed, status=TimingStatus.TIMED, reason="", trajectory=timed.timed_prefix,
                                segments=holds[keep - 1], failed_segment=None, timed_prefix=None)
        why = f"the route's timing fails on the way to it from {visited[keep - 1]}: {timed.reason}"
        chain = rejoin((*prefix, dict(dropped) | {visited[keep]: why}, counts), rest)
        repairs += 1


def plan_route(robot: Robot, scene: Scene, pose: CarrierPose, preset: Preset,
               targets: list[tuple[str, np.ndarray]], metadata: dict[str, Any],
               seed: int = 1, reaim: Reaim | None = None) -> RouteResult:
    """The route through `targets` (viewpoint id, q) at one stop (module docstring).

    Args:
        robot: the arm, unmounted (the stop's pose places it).
        scene, pose: the tunnel and the carrier pose of the stop.
        preset: [plan] (transitions), [timing] (limits, dwell), [clearance].
        targets: each viewpoint's id and the configuration that reaches it from this stop.
        metadata: what made the trajectory (robot record, scene, preset), for its JSON.
        seed: OMPL's seed for the planned transitions (the same seed, the same route).
        reaim: a second IK for the viewpoints the route drops (module docstring, 2b), or None.
    """
    clock = time.perf_counter()
    timings: dict[str, float] = {}
    if not targets:
        return RouteResult(RouteStatus.EMPTY, "no viewpoint assigned to this stop")
    arm, world = CollisionWorld.on_carrier(robot, scene, pose, params=preset.clearance)
    planner = MotionPlanner(arm, world, preset.plan)
    retreats = Retreats(planner)
    chain = _best_chain(planner, targets, seed, retreats)
    timings["transitions"] = time.perf_counter() - clock
    reaimed: dict[str, np.ndarray] = {}
    if reaim is not None and chain[3] and chain[2]:
        chain, reaimed = _reaimed_chain(planner, targets, chain, seed, retreats, reaim)
        timings["reaim"] = time.perf_counter() - clock - sum(timings.values())
    chain, timed = _time_route(PathTimer(arm, preset.timing), chain,
                               lambda cut, rest: _chain(planner, rest, seed, retreats, cut))
    points, _, visited, dropped, counts = chain
    W = np.array(points)
    reaimed = {vid: q for vid, q in reaimed.items() if vid in visited}
    timings["timing"] = time.perf_counter() - clock - sum(timings.values())
    route = RouteResult(RouteStatus.DONE, "", visited, dropped, W, None, None, counts, timings,
                        {vid: {"q": q.tolist(), "probe_axis": arm.state(q).probe_axis.tolist()}
                         for vid, q in reaimed.items()})
    if not timed.timed or timed.trajectory is None:
        route.status, route.reason = RouteStatus.UNTIMEABLE, timed.reason
        return route
    traj = timed.trajectory
    traj.metadata = metadata | {"base": asdict(pose), "viewpoints": visited}
    limits = TrajectoryLimits.from_metadata(traj.metadata, "route")
    report = check_trajectory(robot, scene, pose, traj, limits, preset.clearance)
    timings["check"] = time.perf_counter() - clock - sum(timings.values())
    route.trajectory, route.check = traj, report
    if not report.ok:
        route.status = RouteStatus.CHECK_FAILED
        route.reason = "the independent checker rejects the trajectory: " + "; ".join(
            f"{v.term} at t = {v.t_s:.3f} s ({v.detail})" for v in report.violations[:3])
    return route


def trajectory_metadata(robot_record: dict[str, Any], scene: str | None, base: dict[str, Any] | None,
                        source: str, preset_name: str, preset: Preset, robot: Robot) -> dict[str, Any]:
    """What made a trajectory, for its JSON: the robot record, scene and carrier pose, the preset's
    tables and the limits the checker holds it to."""
    t = preset.timing
    tension = robot.tension
    return {
        "robot": robot_record, "scene": scene, "base": base,
        "plan": source, "preset": preset_name,
        "timing": asdict(t), "clearance": asdict(preset.clearance),
        "limits": {
            "joint_speed_rad_s": t.joint_speed_rad_s, "joint_accel_rad_s2": t.joint_accel_rad_s2,
            "cable_speed_m_s": t.cable_speed_m_s, "cable_accel_m_s2": t.cable_accel_m_s2,
            "tension_min_n": tension.min_n if tension else None,
            "tension_max_n": tension.max_n if tension else None,
            "sigma_min": preset.plan.sigma_required, "tension_margin_n": t.tension_margin_n,
        },
        "tip_force_n": None,  # in transit the probe touches nothing
        "cable_stiffness_n_per_m": tension.stiffness_n_per_m if tension else None,
        "coordinate_names": robot.coordinate_names,
        "cable_names": robot.cables.names if robot.cables else [],
    }
