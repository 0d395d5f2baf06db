"""State validity as composable terms, and straight segments in q checked by workspace displacement.

A state is valid when every term holds: the coordinate limits, σmin of the tip's position
Jacobian at least `sigma_min`, tensions within [T_min + margin, T_max − margin] under gravity
(the robot's mount) and an optional tip force, and no collision in the scene world at its
carrier pose. Terms see a batch of states at once (`StateBatch` computes the placements once for
all of them) and are run cheapest first; the first term a state fails names its reason.

A straight segment q(s) = q0 + s (q1 − q0) is checked at states close enough that no point of
any link moves more than `resolution_m` between two of them. For a point p on a link and a
motion Δq, |Δp| ≤ Σ_j |Δu_j| ρ_j, with Δu = E Δq the URDF joint motion and ρ_j the largest distance
of any geometry beyond joint j from joint j's origin (1 for a prismatic joint); so
n = ⌈Σ_j |Δu_j| ρ_j / resolution_m⌉ steps bound every point's travel per step by the resolution.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np

from tendonplan.robot.batch import BatchKinematics, BatchState, singular_values
from tendonplan.robot.joints import joint_kind
from tendonplan.robot.shapes import chain_distance_bound, link_extents

if TYPE_CHECKING:
    from tendonplan.robot import Robot
    from tendonplan.scene.collision import CollisionWorld


@dataclass
class StateBatch:
    """States Q (K, n) and their batched placements, computed once for every term that needs them."""

    Q: np.ndarray
    kinematics: BatchKinematics
    _placements: BatchState | None = field(default=None, repr=False)

    @property
    def placements(self) -> BatchState:
        if self._placements is None:
            self._placements = self.kinematics.placements(self.Q)
        return self._placements

    def subset(self, rows: np.ndarray) -> StateBatch:
        """The batch of rows `rows`, sharing the placements already computed (no new FK)."""
        st = self._placements
        if st is None:
            return StateBatch(self.Q[rows], self.kinematics)
        picked = BatchState(st.q[rows], [R[rows] for R in st.R],
                            [p[rows] for p in st.p], [z[rows] for z in st.z])
        return StateBatch(self.Q[rows], self.kinematics, picked)


class StateTerm(Protocol):
    """One validity check over a batch of states."""

    name: str  # "limits" | "sigma" | "tension" | "collision"

    def valid_many(self, batch: StateBatch) -> np.ndarray:
        """(K,) bool: which states of the batch pass."""
        ...

    def explain(self, q: np.ndarray) -> str:
        """Why state q fails this term (called only for a state that does)."""
        ...


class LimitsTerm:
    name = "limits"

    def __init__(self, robot: Robot) -> None:
        self.robot = robot

    def valid_many(self, batch: StateBatch) -> np.ndarray:
        Q = batch.Q
        return np.all((Q >= self.robot.lower) & (Q <= self.robot.upper), axis=1)

    def explain(self, q: np.ndarray) -> str:
        return "outside the limits: " + "; ".join(map(str, self.robot.limit_violations(q)))


class SigmaTerm:
    """σmin of the 3×n tip position Jacobian at least `minimum` (away from the singular region)."""

    name = "sigma"

    def __init__(self, robot: Robot, minimum: float) -> None:
        self.robot = robot
        self.minimum = minimum

    def values(self, batch: StateBatch) -> np.ndarray:
        return singular_values(batch.kinematics.tip_jacobians(batch.placements))[:, -1]

    def valid_many(self, batch: StateBatch) -> np.ndarray:
        return self.values(batch) >= self.minimum

    def explain(self, q: np.ndarray) -> str:
        return f"singular: σmin {self.robot.sigma_min(q):.4f} < {self.minimum:.4f} required"


class TensionTerm:
    """Tensions that hold gravity (and a constant tip force) within the limits less a margin."""

    name = "tension"

    def __init__(self, robot: Robot, margin_n: float = 0.0, force_world: np.ndarray | None = None) -> None:
        if robot.cables is None:
            raise ValueError(f"robot {robot.name!r} has no cables: no tension term")
        self.robot = robot
        self.margin_n = margin_n
        self.force_world = None if force_world is None else np.asarray(force_world, float)

    def margins(self, batch: StateBatch) -> np.ndarray:
        J_L, rhs = batch.kinematics.balance_system(batch.placements, self.force_world)
        _, margin, _ = self.robot.tension_solver.solve_batch(J_L, rhs)
        return margin

    def valid_many(self, batch: StateBatch) -> np.ndarray:
        return self.margins(batch) >= self.margin_n

    def explain(self, q: np.ndarray) -> str:
        from tendonplan.robot.statics import solve_tensions

        result = solve_tensions(self.robot, q, force_world=self.force_world)
        if result.feasible:
            return (f"tension margin {result.margin_n:.3g} N < {self.margin_n:g} N required "
                    f"(tensions {np.min(result.tensions):.1f}..{np.max(result.tensions):.1f} N)")
        return f"tension-infeasible: {result.reason}"


class CollisionTerm:
    """No pair of the collision world closer than its margin (coal, one state at a time)."""

    name = "collision"

    def __init__(self, world: CollisionWorld) -> None:
        self.world = world

    def valid_many(self, batch: StateBatch) -> np.ndarray:
        return ~self.world.collides_many(batch.Q)

    def explain(self, q: np.ndarray) -> str:
        result = self.world.check(q)
        pairs = ", ".join(f"{a} with {b}" for a, b in result.pairs[:3])
        return f"collision: {pairs} (min clearance {result.min_clearance_m:.4f} m)"


@dataclass(frozen=True)
class Verdict:
    """A state's or a segment's validity; `term` and `reason` name the first failure."""

    valid: bool
    term: str = ""
    reason: str = ""
    q: np.ndarray | None = None  # the first failing state


class ValidityChecker:
    """Composes terms over batches; counts the states it has checked."""

    def __init__(self, robot: Robot, terms: Sequence[StateTerm], resolution_m: float) -> None:
        if resolution_m <= 0.0:
            raise ValueError(f"resolution_m must be > 0, got {resolution_m}")
        self.robot = robot
        self.terms = list(terms)
        self.kinematics = BatchKinematics(robot)
        self.resolution_m = resolution_m
        self.lever_m = joint_levers(robot)
        self.states_checked = 0

    def first_invalid(self, Q: np.ndarray) -> tuple[int, StateTerm] | None:
        """The first (in row order) state of Q (K, n) failing a term, and the term; None if all pass."""
        Q = np.atleast_2d(np.asarray(Q, dtype=float))
        self.states_checked += len(Q)
        batch = StateBatch(Q, self.kinematics)
        alive = np.arange(len(Q))
        worst: tuple[int, StateTerm] | None = None
        for term in self.terms:
            sub = batch if len(alive) == len(Q) else batch.subset(alive)
            ok = term.valid_many(sub)
            if not ok.all():
                k = int(alive[np.argmin(ok)])
                if worst is None or k < worst[0]:
                    worst = (k, term)
                # Later terms only matter for the states before the first failure so far.
                alive = alive[ok & (alive < worst[0])]
                if len(alive) == 0:
                    break
        return worst

    def valid_mask(self, Q: np.ndarray) -> np.ndarray:
        """(K,) bool: which states of Q (K, n) pass every term (each term sees only the states
        the cheaper ones passed)."""
        Q = np.atleast_2d(np.asarray(Q, dtype=float))
        self.states_checked += len(Q)
        batch = StateBatch(Q, self.kinematics)
        alive = np.arange(len(Q))
        for term in self.terms:
            if len(alive) == 0:
                break
            alive = alive[term.valid_many(batch if len(alive) == len(Q) else batch.subset(alive))]
        mask = np.zeros(len(Q), dtype=bool)
        mask[alive] = True
        return mask

    def check_state(self, q: np.ndarray) -> Verdict:
        found = self.first_invalid(np.asarray(q, dtype=float)[None])
        if found is None:
            return Verdict(True)
        _, term = found
        return Verdict(False, term.name, term.explain(q), np.asarray(q, dtype=float))

    def is_valid(self, q: np.ndarray) -> bool:
        return self.first_invalid(np.asarray(q, dtype=float)[None]) is None

    def steps(self, q0: np.ndarray, q1: np.ndarray) -> int:
        """Segments of q0 → q1 such that no link point moves more than resolution_m in one."""
        du = np.abs(self.robot.E @ (np.asarray(q1, float) - np.asarray(q0, float)))
        return max(1, math.ceil(float(du @ self.lever_m) / self.resolution_m))

    def segment_states(self, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
        """The states checked along q0 → q1, ends included, (steps + 1, n)."""
        s = np.linspace(0.0, 1.0, self.steps(q0, q1) + 1)[:, None]
        return (1.0 - s) * np.asarray(q0, float) + s * np.asarray(q1, float)

    def check_segment(self, q0: np.ndarray, q1: np.ndarray) -> Verdict:
        Q = self.segment_states(q0, q1)
        found = self.first_invalid(Q)
        if found is None:
            return Verdict(True)
        k, term = found
        return Verdict(False, term.name, term.explain(Q[k]), Q[k])

    def segment_valid(self, q0: np.ndarray, q1: np.ndarray) -> bool:
        """check_segment's verdict without the explanation (the planner's inner loop)."""
        return self.first_invalid(self.segment_states(q0, q1)) is None


def joint_levers(robot: Robot) -> np.ndarray:
    """ρ_j per URDF joint (module docstring): the farthest any geometry beyond joint j lies from
    its origin (m), or 1 for a prismatic joint (a unit of its motion moves every point by 1)."""
    model = robot.model
    extent = link_extents(model, robot.collision_model)
    levers = np.zeros(model.nq)
    for j in range(1, model.njoints):
        idx = model.joints[j].idx_q
        if joint_kind(model.joints[j])[0] == "prismatic":
            levers[idx] = 1.0
            continue
        levers[idx] = max(chain_distance_bound(model, j, k) + extent[k]
                          for k in range(j, model.njoints) if j in model.supports[k])
    return levers
