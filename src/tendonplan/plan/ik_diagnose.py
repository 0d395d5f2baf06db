"""The IK's diagnosis of a failure: which constraint group keeps the target out of reach.

When no start of `IKSolver.solve` (plan/ik.py) ends on a valid pose, the diagnosis solves again
with constraint groups of the same NLP (plan/ik_nlp.py) relaxed through their bounds, in the
order plan/ik.py describes; the first group whose removal lets the target be reached is the
reason, and without any, the closest pose found says how far the target is. The solver's own
re-check judges every relaxed answer.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from tendonplan.plan.ik_verdict import _Check, _Target

if TYPE_CHECKING:
    from tendonplan.plan.ik import IKSolver


def diagnose_failure(
    ik: IKSolver, tgt: _Target, seeds: list[np.ndarray], best: _Check | None, colliding: _Check | None
) -> tuple[str, str, _Check | None, int, int]:
    """Relax the constraints one group at a time; the first group whose removal lets the
    target be reached is the reason. `ik` is the solver that failed (its NLP runs the relaxed
    solves, its checks judge them); `colliding` is a valid pose found colliding."""
    starts = iterations = 0
    if ik.collision is not None:
        # Without the clearance rows: a valid pose that collides says "collision".
        for q0 in seeds[: ik.params.diagnose_starts if colliding is None else 0]:
            q, its = ik._run(tgt, q0, q0, ("clearance",))
            starts, iterations = starts + 1, iterations + its
            check = ik._check(q, tgt) if q is not None else None
            if check is None or ik._pose_verdict(check)[0] != "solved":
                continue
            if not check.colliding:
                return "solved", "", check, starts, iterations
            colliding = colliding or check
        if colliding is not None:
            status, reason = ik._verdict(colliding, "every valid pose found collides")
            return status, reason, colliding, starts, iterations
    free = ("clearance",) if ik.collision is not None else ()
    levels: list[tuple[str, tuple[str, ...]]] = []
    if ik.m:
        levels.append(("tension-infeasible", ("tension", *free)))
    levels.append(("singular", ("tension", "sigma", *free)))
    for status, relax in levels:
        for q0 in seeds[: ik.params.diagnose_starts]:
            q, its = ik._run(tgt, q0, q0, relax)
            starts, iterations = starts + 1, iterations + its
            if q is None:
                continue
            check = ik._check(q, tgt)
            verdict, reason = ik._verdict(check)
            if verdict == status or (verdict == "tension-infeasible" and status == "singular"):
                return verdict, reason, check, starts, iterations
            if verdict == "solved":  # the relaxed solve found a fully valid pose after all
                return "solved", "", check, starts, iterations
    # Nothing reaches the target even without tensions and σ: find how close it gets.
    closest: _Check | None = None
    for q0 in seeds[: ik.params.diagnose_starts]:
        q, its = ik._run(
            tgt,
            q0,
            q0,
            ("tension", "sigma", "statics", "position", "axis", "axis_sign", *free),
            reach=True,
        )
        starts, iterations = starts + 1, iterations + its
        if q is not None:
            check = ik._check(q, tgt)
            if closest is None or _task_error(check) < _task_error(closest):
                closest = check
    closest = closest or best
    if closest is None:
        return "solver-failure", "IPOPT returned no usable point from any start", None, starts, iterations
    verdict, reason = ik._verdict(closest)
    if verdict == "unreachable":
        reason = f"closest pose found: {reason}"
    elif verdict != "solved":
        # The relaxed solves did not converge, but the closest pose reaches the target.
        reason = f"at the closest pose found: {reason}"
    return verdict, reason, closest, starts, iterations


def _task_error(c: _Check) -> float:
    return c.position_error + 0.01 * c.angle_error_deg
