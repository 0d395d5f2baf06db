"""Why a viewpoint is not reached: the wrist's clearance, the capability maps, then the IK's own
diagnosis.

A viewpoint where no probe axis in the cone lets the parts fixed to the tip keep their clearance
(plan/wrist_clearance.py, a proof that holds for every stop) is a collision, and the IK is not
asked. A viewpoint that no candidate stop's map calls likely is out of reach (no stop within the
arm's reach), or has no valid configuration near it in any map (limits, σmin, tensions at every
tilt), or is unlikely (the best map score is below the selection threshold). Otherwise the
scene-aware IK is run from the `diagnose_stops` best-scoring candidate stops (the answers of the
selection are reused) and the verdict closest to success names the binding constraint: a
collision, and with what; tension-infeasible; singular; out of reach. Past `max_diagnoses`
viewpoints, the nearest diagnosed viewpoint on the same side of the same cable (within INHERIT_M)
lends its verdict, said so in the reason; the rest are "not diagnosed".

The category is the coverage label of the viewpoint's patch; the reason is the detail.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from tendonplan.plan.ik import UNDIAGNOSED, IKResult
from tendonplan.plan.stops import Progress, StopsParams, ViewpointOutcome, ViewpointStatus
from tendonplan.plan.stops_confirm import in_box
from tendonplan.scene.collision import STRUCTURE

if TYPE_CHECKING:
    from tendonplan.plan.stops import StopSelector

REDUNDANT_LABEL = "not needed (neighbours cover it)"
OUT_OF_REACH = "out of reach of every stop"
NO_VALID = "no valid configuration (capability map)"
UNLIKELY = "unlikely (capability map)"
NOT_DIAGNOSED = "not diagnosed"
UNASSIGNED = "reachable, no chosen stop"
ACROSS_BARRIER = "reachable only across a barrier from a stop's answers"
WRIST_BLOCKED = "collision: the wrist cannot keep its clearance"
SOLVER_FAILURE = "solver failure"  # IPOPT gave no usable point: the search's, not the arm's
INHERIT_M = 0.3
# Verdicts closest to success first: a collision means limits, σ and tensions could all be met.
_RANK = {"collision": 0, "tension-infeasible": 1, "singular": 2, "unreachable": 3, "solver-failure": 4}
_STATUS = {"collision": ViewpointStatus.COLLISION, "tension-infeasible": ViewpointStatus.TENSION_INFEASIBLE,
           "singular": ViewpointStatus.SINGULAR, "unreachable": ViewpointStatus.OUT_OF_REACH,
           "solver-failure": ViewpointStatus.NOT_TRIED}


def collision_label(reason: str) -> str:
    """The obstacle class of an IK collision reason ("collides: link / other, ...")."""
    others = [pair.split(" / ", 1)[1] for pair in reason.split(": ", 1)[-1].split(" (")[0].split(", ")
              if " / " in pair]
    if any(o == STRUCTURE for o in others):
        return "collision with the structure"
    if any(o.startswith("cable ") for o in others):
        return "collision with a cable"
    return "self-collision"


def ik_label(res: IKResult) -> str:
    """The coverage label of an IK failure: the obstacle class of a collision, or the status."""
    if res.status == "collision":
        return collision_label(res.reason)
    if res.status == "unreachable":
        return "out of reach (IK)"
    return res.status if res.status in ("tension-infeasible", "singular") else SOLVER_FAILURE


def _likely_by_viewpoint(sel: StopSelector) -> dict[int, list[tuple[float, int]]]:
    """Per viewpoint, (score, candidate) of the stops whose map calls it likely, best first."""
    v = np.concatenate(sel.pairs.vps) if sel.pairs.vps else np.zeros(0, dtype=int)
    s = np.concatenate(sel.pairs.scores) if sel.pairs.scores else np.zeros(0)
    c = np.repeat(np.arange(len(sel.pairs.vps)), [len(x) for x in sel.pairs.vps])
    order = np.lexsort((c, -s, v))
    out: dict[int, list[tuple[float, int]]] = {}
    for vi, si, ci in zip(v[order], s[order], c[order], strict=True):
        out.setdefault(int(vi), []).append((float(si), int(ci)))
    return out


def _from_map(o: ViewpointOutcome, v: int, sel: StopSelector, params: StopsParams) -> None:
    o.status = ViewpointStatus.OUT_OF_REACH
    near = int(sel.pairs.within_reach[v])
    if near == 0:
        o.category = OUT_OF_REACH
        o.reason = (f"no candidate stop within the arm's reach ({sel.ik.robot.reach_m:.3g} m) of it: "
                    "the corridor is too far")
    elif sel.pairs.best_score[v] == 0.0:
        o.category = NO_VALID
        o.reason = (f"none of the {near} candidate stops within reach has a valid configuration (within "
                    "limits, non-singular, tension-feasible) near this probe pose in its capability map")
    else:
        o.category = UNLIKELY
        o.reason = (f"the best capability-map score over {near} candidate stops is "
                    f"{sel.pairs.best_score[v]:.3g} < min_score {params.min_score:g}")


def _from_ik(o: ViewpointOutcome, v: int, likely: list[tuple[float, int]], sel: StopSelector,
             params: StopsParams) -> None:
    verdicts = []
    for _, c in likely[: max(1, params.diagnose_stops)]:
        verdicts.append((sel.solve(c, v, diagnose=True), c))
    solved = [(r, c) for r, c in verdicts if r.solved]
    beside = [(r, c) for r, c in solved if in_box(sel.side(c), r.q)]
    if solved and not beside:
        o.status, o.category = ViewpointStatus.NOT_TRIED, ACROSS_BARRIER
        o.reason = (f"reached from candidate stop {_pose_text(sel, solved[0][1])} only across a barrier "
                    "from that stop's other answers (plan/barriers.py), which no motion crosses")
        return
    solved = beside
    if solved:
        o.status, o.category = ViewpointStatus.NOT_TRIED, UNASSIGNED
        o.reason = (f"reached from candidate stop {_pose_text(sel, solved[0][1])}, which the selection "
                    "did not keep (its gain was below min_gain_m2 or max_stops was reached)")
        return
    res, c = min(verdicts, key=lambda rc: _RANK.get(rc[0].status, 9))
    o.status, o.category = _STATUS.get(res.status, ViewpointStatus.NOT_TRIED), ik_label(res)
    o.reason = (f"from the {len(verdicts)} best-scoring of {len(likely)} likely candidate stops, "
                f"closest to success at {_pose_text(sel, c)}: {res.status}: {res.reason}")


def _pose_text(sel: StopSelector, c: int) -> str:
    p = sel.candidates[c]
    return (f"({p.x:.3g}, {p.y:.3g}, yaw {np.degrees(p.yaw):.0f}°, mast {p.z:.2f} m, "
            f"tilt {np.degrees(p.tilt):.0f}°)")


# Solves (candidate, viewpoint) pairs with the IK's diagnosis, anywhere (a Dask cluster): the
# answers must be the ones `StopSelector.solve(c, v, diagnose=True)` gives in this process.
SolveMany = Callable[["StopSelector", list[tuple[int, int]]], list[IKResult]]


def diagnose(outcomes: Sequence[ViewpointOutcome], sel: StopSelector, params: StopsParams,
             progress: Progress | None = None, solve_many: SolveMany | None = None) -> None:
    """Give every unreached, needed viewpoint (status NOT_TRIED on entry) its status and reason.

    The IK's verdicts are independent per pair: with `solve_many` they are computed together
    (elsewhere) first, then read here as the in-process solves would have given them."""
    todo = [v for v, o in enumerate(outcomes) if o.status is ViewpointStatus.NOT_TRIED]
    likely = _likely_by_viewpoint(sel)
    # The largest patches first, so a budget spends itself where the area is.
    todo.sort(key=lambda v: -sel.cover.weight[v])
    if solve_many is not None:
        _solve_ahead(sel, todo, likely, params, solve_many)
    done: list[int] = []
    for k, v in enumerate(todo):
        o = outcomes[v]
        if v in sel.pairs.rejected:
            o.status, o.category = ViewpointStatus.COLLISION, WRIST_BLOCKED
            o.reason = sel.pairs.rejected[v]
        elif v not in likely:
            _from_map(o, v, sel, params)
        elif len(done) < params.max_diagnoses:
            _from_ik(o, v, likely[v], sel, params)
            done.append(v)
        if progress is not None and (k % 20 == 0 or k + 1 == len(todo)):
            progress("reasons for unreached viewpoints", k + 1, len(todo))
    _inherit([outcomes[v] for v in todo if not outcomes[v].category], [outcomes[v] for v in done])


def _solve_ahead(sel: StopSelector, todo: list[int], likely: dict[int, list[tuple[float, int]]],
                 params: StopsParams, solve_many: SolveMany) -> None:
    """The diagnosed verdicts `_from_ik` will ask for, computed at once and cached in `sel`."""
    budgeted = [v for v in todo if v in likely][: params.max_diagnoses]
    pairs = [(c, v) for v in budgeted for _, c in likely[v][: max(1, params.diagnose_stops)]]
    pairs = [(c, v) for c, v in pairs if not _diagnosed(sel, c, v)]
    for (c, v), res in zip(pairs, solve_many(sel, pairs), strict=True):
        sel.store(c, v, res)


def _diagnosed(sel: StopSelector, c: int, v: int) -> bool:
    res = sel.confirmed.get(c, {}).get(v)
    return res is not None and not res.reason.startswith(UNDIAGNOSED)


def _inherit(rest: Sequence[ViewpointOutcome], diagnosed: Sequence[ViewpointOutcome]) -> None:
    """Past the budget: the verdict of the nearest diagnosed viewpoint on the same side."""
    for o in rest:
        vp = o.viewpoint
        same = [d for d in diagnosed if d.viewpoint.cable == vp.cable and d.viewpoint.sector == vp.sector
                and abs(d.viewpoint.s_m - vp.s_m) <= INHERIT_M]
        if not same:
            o.status, o.category = ViewpointStatus.NOT_TRIED, NOT_DIAGNOSED
            o.reason = "not diagnosed: past the max_diagnoses budget, no diagnosed neighbour on its side"
            continue
        d = min(same, key=lambda d: abs(d.viewpoint.s_m - vp.s_m))
        o.status, o.category = d.status, d.category
        o.reason = f"as {d.viewpoint.id}, the nearest diagnosed viewpoint on its side: {d.reason}"
