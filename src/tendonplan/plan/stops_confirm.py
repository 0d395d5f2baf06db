"""Confirming candidate stops with the scene IK: one function for this process and for Dask.

A greedy round of the stop selection (plan/stops.py) confirms the `confirm_batch` candidates with
the largest expected gains. Each confirmation runs the IK at its stop for the stop's remaining
likely viewpoints, best score first, each seeded from the last answer at that stop, skipping a
viewpoint whose footprint that stop's answers already cover, within its share of the IK budget;
a viewpoint's scene-screened samples (plan/stops_screen.py) are its next starts.

With the task's barriers (the motion planner's, plan/barriers.py), every answer keeps to one side
of each barrier: the side of the stop's answers so far, else the side where its screened free
samples serve the most footprint area (`StopSelector._likely_side`), else its first answer's.
Only the starts on that side are tried, and a viewpoint whose free samples all lie across is not
tried at that stop (the selector leaves it out of the task). A route joins no two configurations
across a barrier, so an answer beyond one would be dropped by the route after the selection had
counted its area.
A confirmation sees only the cover as it stood when the round began, so the candidates of one
round are independent: `confirm_candidate` gives the same answers wherever it runs, and the
stops chosen do not depend on how many workers confirm them.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from tendonplan.plan.barriers import side_box

if TYPE_CHECKING:
    from tendonplan.plan.barriers import Barrier
    from tendonplan.plan.ik import IKResult, IKSolver
    from tendonplan.plan.stops import CoverGrid, StopSelector
    from tendonplan.plan.targets import Viewpoint
    from tendonplan.scene.collision import CarrierPose


@dataclass(frozen=True)
class ConfirmTask:
    """One candidate's confirmation, as plain data (a Dask task's argument)."""

    candidate: int
    pose: CarrierPose
    todo: list[int]  # viewpoint indices, best score first
    seed: np.ndarray | None  # the last configuration that reached a viewpoint from this stop
    covered: np.ndarray  # the cover when the round began, np.packbits of the selection grid
    cells: int  # cells of the selection grid (unpacking needs the count)
    budget: int  # IK calls this confirmation may spend
    starts: tuple[np.ndarray, ...] = ()  # per todo entry, more IK starts (k, n) (k may be 0)
    barriers: tuple[Barrier, ...] = ()  # the stop's answers stay on the seed's side of these
    # the joint box the answers keep to (the stop's side of the barriers), or None: the seed's
    # side, or without a seed the first answer's
    box: tuple[np.ndarray, np.ndarray] | None = None


Answer = tuple[int, "IKResult", "np.ndarray | None"]  # viewpoint, the IK's answer, probe axis (world)
ConfirmMany = Callable[["StopSelector", list[ConfirmTask]], list[list[Answer]]]


def confirm_candidate(ik: IKSolver, viewpoints: Sequence[Viewpoint], cover: CoverGrid, task: ConfirmTask,
                      force_n: float, acceptance_deg: float) -> list[Answer]:
    """The IK's answers at the task's stop (module docstring), in the order they were computed."""
    from tendonplan.plan.stops import solve_viewpoint

    ik.set_base(task.pose)
    covered = np.unpackbits(task.covered, count=task.cells).astype(bool)
    seed, answers = task.seed, []
    box = task.box
    if box is None and seed is not None:
        box = stop_side(task.barriers, seed, ik.robot.lower, ik.robot.upper)
    for k, v in enumerate(task.todo):
        if len(answers) >= task.budget:
            break
        if covered[cover.nominal[v]].all():
            continue
        more = [q for q in (task.starts[k] if task.starts else ()) if in_box(box, q)]
        res = solve_viewpoint(ik, viewpoints[v], force_n, acceptance_deg, seed, more_seeds=more,
                              joint_box=box)
        axis = None
        if res.solved:
            assert res.q is not None
            axis = ik.robot.state(res.q).probe_axis  # the solver's robot is mounted at the stop
            seed = res.q
            box = box or stop_side(task.barriers, seed, ik.robot.lower, ik.robot.upper)
            covered[cover.cells(viewpoints[v], axis)] = True
        answers.append((v, res, axis))
    return answers


def stop_side(barriers: Sequence[Barrier], q: np.ndarray, lower: np.ndarray, upper: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray] | None:
    """The joint box on q's side of every barrier (`side_box`), or None without barriers."""
    return side_box(list(barriers), q, lower, upper) if barriers else None


def in_box(box: tuple[np.ndarray, np.ndarray] | None, q: np.ndarray) -> bool:
    return box is None or bool(np.all((q >= box[0]) & (q <= box[1])))


def budget_shares(budget: int, count: int) -> list[int]:
    """`budget` IK calls split over `count` confirmations, the first ones taking the remainder."""
    base, extra = divmod(max(budget, 0), count)
    return [base + (k < extra) for k in range(count)]
