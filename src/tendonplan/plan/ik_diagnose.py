"""The IK's diagnosis of a failure: which constraint group keeps the target out of reach.

When no start of `IKSolver.solve` (plan/ik.py) ends on a valid pose, the diagnosis solves again
with constraint groups of the same NLP (plan/ik_nlp.py) relaxed through their bounds, in the
order plan/ik.py describes; the first group whose removal lets the target be reached is the
reason, and without any, the closest pose found says how far the target is. The solver's own
re-check judges every relaxed answer.

A target the starts did not reach gets the closest-reach solve first: when that misses too (most
of the stops stage's diagnoses; the README gives the numbers), the verdict costs its
`diagnose_starts` runs, not every level's. The closest-reach solve from the same seeds is the
ladder's last step, so every verdict the full ladder calls "unreachable" is the same; a level
that would have hit where the closest-reach solve misses is not tried. With an acceptance cone
that solve holds the axis in the cone (plan/ik_nlp.py), so a target reachable inside the cone is
not called missed for the angle it keeps to the cone's axis.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import TYPE_CHECKING

import numpy as np

from tendonplan.plan.ik_verdict import _Check, _Target

if TYPE_CHECKING:
    from tendonplan.plan.ik import IKSolver


def diagnose_failure(
    ik: IKSolver, tgt: _Target, seeds: list[np.ndarray], best: _Check | None, colliding: _Check | None,
    closest_first: bool = True,
) -> tuple[str, str, _Check | None, int, int]:
    """Relax the constraints one group at a time; the first group whose removal lets the
    target be reached is the reason. `ik` is the solver that failed (its NLP runs the relaxed
    solves, its checks judge them); `best` is the first start's answer, `colliding` a valid pose
    found colliding.

    When the starts' answer missed the target, the closest-reach solve (every group relaxed)
    goes first: if it misses too, nothing less relaxed from the same starts is expected to hit,
    and the verdict is "unreachable" after `diagnose_starts` runs instead of every level's
    (`closest_first=False`: the whole ladder, benchmarks/ik_diagnose.py's baseline)."""
    runs = _Runs(ik, tgt, seeds[: ik.params.diagnose_starts])
    closest: _Check | None = None
    missed = best is None or ik._pose_verdict(best)[0] == "unreachable"
    if closest_first and colliding is None and missed:
        closest = runs.closest()
        if closest is not None and (ik._pose_verdict(closest)[0] == "unreachable" or ik._valid(closest)):
            return (*_closest_verdict(ik, closest), closest, runs.starts, runs.iterations)
        if closest is not None and ik._pose_verdict(closest)[0] == "solved":
            colliding = closest  # valid but colliding: the clearance level's witness, already found
    found = _clearance_level(ik, runs, colliding) or _relaxed_levels(ik, runs)
    if found is not None:
        return (*found[:2], found[2], runs.starts, runs.iterations)
    # Nothing reaches the target even without tensions and σ: find how close it gets.
    closest = closest or runs.closest() or best
    return (*_closest_verdict(ik, closest), closest, runs.starts, runs.iterations)


class _Runs:
    """The diagnosis's IPOPT starts from its seeds, counted (starts, iterations)."""

    def __init__(self, ik: IKSolver, tgt: _Target, seeds: list[np.ndarray]) -> None:
        self.ik, self.tgt, self.seeds = ik, tgt, seeds
        self.free = ("clearance",) if ik.collision is not None else ()
        self.starts = self.iterations = 0

    def each(self, relax: tuple[str, ...], reach: bool = False) -> Iterator[_Check]:
        """The checked answer of every seed's solve with `relax` dropped (none: no usable point)."""
        for q0 in self.seeds:
            q, its = self.ik._run(self.tgt, q0, q0, relax, reach=reach)
            self.starts, self.iterations = self.starts + 1, self.iterations + its
            if q is not None:
                yield self.ik._check(q, self.tgt)

    def closest(self) -> _Check | None:
        """The closest-reach solves (every group relaxed but an acceptance cone, which holds):
        the answer nearest the target."""
        axis = ("axis", "axis_sign") if self.tgt.acceptance_deg == 0.0 else ()
        relax = ("tension", "sigma", "statics", "position", *axis, *self.free)
        return min(self.each(relax, reach=True), key=_task_error, default=None)


def _clearance_level(ik: IKSolver, runs: _Runs, colliding: _Check | None) -> tuple[str, str, _Check] | None:
    """Without the clearance rows: a valid pose that collides says "collision" (one the starts
    found needs no solve), a valid one that does not is "solved"."""
    if ik.collision is None:
        return None
    if colliding is None:
        for check in runs.each(("clearance",)):
            if ik._pose_verdict(check)[0] != "solved":
                continue
            if not check.colliding:
                return "solved", "", check
            colliding = colliding or check
    if colliding is None:
        return None
    return (*ik._verdict(colliding, "every valid pose found collides"), colliding)


def _relaxed_levels(ik: IKSolver, runs: _Runs) -> tuple[str, str, _Check] | None:
    """The tensions relaxed, then σmin too: the first level whose answer fails only by what it
    relaxed names the reason (or an answer turns out fully valid: "solved")."""
    levels: list[tuple[str, tuple[str, ...]]] = []
    if ik.m:
        levels.append(("tension-infeasible", ("tension", *runs.free)))
    levels.append(("singular", ("tension", "sigma", *runs.free)))
    for status, relax in levels:
        for check in runs.each(relax):
            verdict, reason = ik._verdict(check)
            if verdict == status or (verdict == "tension-infeasible" and status == "singular"):
                return verdict, reason, check
            if verdict == "solved":  # the relaxed solve found a fully valid pose after all
                return "solved", "", check
    return None


def _closest_verdict(ik: IKSolver, closest: _Check | None) -> tuple[str, str]:
    if closest is None:
        return "solver-failure", "IPOPT returned no usable point from any start"
    verdict, reason = ik._verdict(closest)
    if verdict == "unreachable":
        return verdict, f"closest pose found: {reason}"
    if verdict != "solved":
        # The relaxed solves did not converge, but the closest pose reaches the target.
        return verdict, f"at the closest pose found: {reason}"
    return verdict, reason


def _task_error(c: _Check) -> float:
    return c.position_error + 0.01 * c.angle_error_deg
