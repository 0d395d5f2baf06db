"""Barriers: bands of one coordinate where no valid state was found, which no motion can cross.

The paper arm's elbow cables have a moment arm ∝ cos α: near α = ±90° no tension in the limits
holds the elbow against gravity, whatever the other coordinates, so the elbow's range splits into
bands and a start and a goal in different bands cannot be joined. Such bands are found, for any
robot, by probing each coordinate on a grid: at each value, `samples` states with that coordinate
fixed and the others uniform in their limits go through the cheap terms (limits, σmin,
tensions; not the scene). A run of values where none of them holds, with held values on both
sides, is a barrier, confirmed at its middle with ten times the samples. This is a sampled
verdict, and the reason says so: a passage narrower than the probing could see is possible, so
`MotionParams.barrier_samples = 0` turns the search off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tendonplan.plan.validity import CollisionTerm, StateBatch, ValidityChecker

GRID_STEP_RAD = math.radians(5.0)  # the probing step of a revolute coordinate
GRID_STEPS = 24  # per range for other coordinates
CONFIRM = 10  # times the samples at a barrier's middle


@dataclass(frozen=True)
class Barrier:
    """Coordinate `index` in [low, high] holds no valid state (`samples` tried at each probe)."""

    index: int
    name: str
    low: float
    high: float
    samples: int
    term: str  # the check every probed state failed first, most often

    @property
    def middle(self) -> float:
        return 0.5 * (self.low + self.high)

    def separates(self, a: np.ndarray, b: np.ndarray) -> bool:
        return (a[self.index] - self.middle) * (b[self.index] - self.middle) < 0.0

    def reason(self, a: np.ndarray, b: np.ndarray) -> str:
        deg = math.degrees
        band = (f"{deg(self.low):.1f}°" if self.low == self.high else
                f"{deg(self.low):.1f}..{deg(self.high):.1f}°")
        return (f"{self.name} = {band} separates the start "
                f"({self.name} = {deg(a[self.index]):.1f}°) from the goal ({deg(b[self.index]):.1f}°): "
                f"none of {self.samples} sampled states there passes the {self.term} check")


def find_barriers(checker: ValidityChecker, samples: int, seed: int = 0) -> list[Barrier]:
    """The barriers of the checker's robot under its scene-free terms (module docstring)."""
    if samples <= 0:
        return []
    terms = [t for t in checker.terms if not isinstance(t, CollisionTerm)]
    # The checker's own compiled kernel serves these terms (it holds their outputs already).
    probe = ValidityChecker(checker.robot, terms, checker.resolution_m,
                            compiled=checker.kernel or False)
    robot = checker.robot
    rng = np.random.default_rng(seed)
    found = []
    for i, (lo, hi) in enumerate(zip(robot.lower, robot.upper, strict=True)):
        steps = max(GRID_STEPS, math.ceil((hi - lo) / GRID_STEP_RAD))
        values = np.linspace(lo, hi, steps + 1)[1:-1]
        held = np.array([_fraction_held(probe, i, v, samples, rng)[0] > 0 for v in values])
        for first, last in _blocked_runs(held):
            middle = 0.5 * (values[first] + values[last])
            fraction, term = _fraction_held(probe, i, middle, CONFIRM * samples, rng)
            if fraction == 0.0:
                found.append(Barrier(i, robot.coordinate_names[i], float(values[first]),
                                     float(values[last]), CONFIRM * samples, term))
    return found


def _fraction_held(probe: ValidityChecker, index: int, value: float, samples: int,
                   rng: np.random.Generator) -> tuple[float, str]:
    """The fraction of random states with coordinate `index` = value that pass, and the term
    that rejects most of the others."""
    Q = probe.robot.random_q(samples, rng)
    Q[:, index] = value
    failing: dict[str, int] = {}
    alive = np.ones(samples, dtype=bool)
    batch = StateBatch(Q, probe.kinematics, kernel=probe.kernel)
    for term in probe.terms:
        ok = term.valid_many(batch)
        failing[term.name] = int((alive & ~ok).sum())
        alive &= ok
    worst = max(failing, key=failing.__getitem__) if failing else ""
    return float(alive.mean()), worst


def _blocked_runs(held: np.ndarray) -> list[tuple[int, int]]:
    """Runs of False with True on both sides: (first, last) indices."""
    runs, start = [], None
    for k, ok in enumerate(held):
        if not ok and start is None:
            start = k
        elif ok and start is not None:
            if start > 0:
                runs.append((start, k - 1))
            start = None
    return runs


def side_box(barriers: list[Barrier], q: np.ndarray, lower: np.ndarray, upper: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """The sub-box of [lower, upper] on q's side of every barrier: the part of the joint space a
    motion from q could reach at all (a coordinate inside a barrier's band keeps its limits)."""
    lower, upper = np.array(lower, float), np.array(upper, float)
    for b in barriers:
        if q[b.index] > b.high:
            lower[b.index] = max(lower[b.index], b.high)
        elif q[b.index] < b.low:
            upper[b.index] = min(upper[b.index], b.low)
    return lower, upper
