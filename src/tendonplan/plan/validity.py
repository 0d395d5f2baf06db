"""State validity as composable terms, and straight segments in q checked by workspace displacement.

A state is valid when every term holds: the coordinate limits, σmin of the tip's position
Jacobian at least `sigma_min`, tensions within [T_min + margin, T_max − margin] under gravity
(the robot's mount) and an optional tip force, and no collision in the scene world at its
carrier pose. Terms see a batch of states at once (`StateBatch` computes the placements once for
all of them) and are run cheapest first; the first term a state fails names its reason.

Compiled kernel. A term may also write what it needs of one state as CasADi expressions
(`compiled_outputs`: the limits and σmin as flags, σmin by Sylvester's criterion on the tip's
Gram matrix; the tension blocks' closed-form margin; the joint poses the collision screen's C
loop places its spheres and capsules with). The checker joins them into one `StateKernel`, compiled to C once
per robot and term set (`robot.kernel.BatchFunction`), and a batch evaluates it in one call;
each term reads its columns. The expressions are the same formulas as the numpy paths (tests
hold them equal), and a term keeps its numpy path for the rows the kernel does not decide (a
tension block near rank loss) and for machines without a C compiler.

A straight segment q(s) = q0 + s (q1 − q0) is checked at states close enough that no point of
any link moves more than `resolution_m` between two of them. For a point p on a link and a
motion Δq, |Δp| ≤ Σ_j |Δu_j| ρ_j, with Δu = E Δq the URDF joint motion and ρ_j the largest distance
of any geometry beyond joint j from joint j's origin (1 for a prismatic joint); so
n = ⌈Σ_j |Δu_j| ρ_j / resolution_m⌉ steps bound every point's travel per step by the resolution.

Critical states. That bound serves the clearance, which a link cannot lose by more than its
travel; the tensions have no such bound. Where a cable block loses rank (the paper arm's elbow
cables at α = ±90°, whose moment arm ∝ cos α) no tension holds a load, and the infeasible band
about it can be narrower than a step (0.6° at a tilted stop of the 10 m `rect`, stepped over at
0.9°). A k × (k + 1) block loses rank only where all its k × k minors vanish, and a minor that
changes sign between two checked states vanishes between them, so `check_critical` finds each
such crossing (regula falsi) and checks the state there (`TensionTerm.critical_states`). The
planner runs it on the paths it returns, the routes on the joins they keep: once per path, not
in OMPL's inner loop. There, a segment across one of the planner's barriers (plan/barriers.py:
bands of a coordinate where no state holds) is refused at once (`barriers`).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import casadi as ca
import numpy as np

from tendonplan.robot.batch import BatchKinematics, BatchState, singular_values
from tendonplan.robot.joints import joint_kind
from tendonplan.robot.kernel import BatchFunction
from tendonplan.robot.shapes import chain_distance_bound, link_extents
from tendonplan.robot.symbolic import RobotExpressions, base_frame_expressions
from tendonplan.robot.tension_closed_form import tension_margin_outputs

if TYPE_CHECKING:
    from tendonplan.plan.barriers import Barrier
    from tendonplan.robot import Robot
    from tendonplan.scene.collision import CollisionWorld


FALSE_POSITIONS = 6  # regula falsi steps to a critical state: the minors are smooth
COARSE_STRIDE = 8  # segment_valid's first pass: every 8th state (8 resolutions of travel apart)


@dataclass
class StateBatch:
    """States Q (K, n) and their batched placements, computed once for every term that needs them."""

    Q: np.ndarray
    kinematics: BatchKinematics
    _placements: BatchState | None = field(default=None, repr=False)
    kernel: StateKernel | None = None
    _compiled: np.ndarray | None = field(default=None, repr=False)
    # Only the first invalid row matters (a segment's check): a term may stop at its first
    # failing row and report the rows after it invalid without deciding them.
    first_only: bool = False

    @property
    def placements(self) -> BatchState:
        if self._placements is None:
            self._placements = self.kinematics.placements(self.Q)
        return self._placements

    def compiled(self, term: object) -> np.ndarray | None:
        """The kernel's columns for `term` (K, width), or None when the kernel does not serve it."""
        if self.kernel is None or term not in self.kernel.columns:
            return None
        if self._compiled is None:
            self._compiled = self.kernel(self.Q)
        return self._compiled[:, self.kernel.columns[term]]

    def subset(self, rows: np.ndarray) -> StateBatch:
        """The batch of rows `rows`, sharing the placements and kernel values already computed."""
        st = self._placements
        compiled = None if self._compiled is None else self._compiled[rows]
        if st is None:
            return StateBatch(self.Q[rows], self.kinematics, None, self.kernel, compiled, self.first_only)
        picked = BatchState(st.q[rows], [R[rows] for R in st.R],
                            [p[rows] for p in st.p], [z[rows] for z in st.z])
        return StateBatch(self.Q[rows], self.kinematics, picked, self.kernel, compiled, self.first_only)


@dataclass(frozen=True)
class CompiledOutputs:
    """What a term needs of one state, as expressions in q (and its own parameters)."""

    values: ca.SX  # a column
    parameters: ca.SX = field(default_factory=lambda: ca.SX(0, 1))  # symbols, a column
    parameter_values: np.ndarray = field(default_factory=lambda: np.zeros(0))  # their values


class StateKernel:
    """The compiled outputs of several terms as one batch function of q (module docstring).

    Gravity (base frame) is a parameter, like each term's own (σ floor, tip force), so the
    library depends on neither the carrier pose nor the preset, and one build serves every stop;
    the values are the robot's and the terms' when the kernel is built (both are fixed)."""

    def __init__(self, robot: Robot, terms: Sequence[object], compile: bool = True) -> None:
        self.robot = robot
        g = ca.SX.sym("g", 3)
        expressions = base_frame_expressions(robot, g)
        self.columns: dict[object, slice] = {}
        values, parameters = [], [g]
        parameter_values = [np.asarray(robot.model.gravity.linear, float)]
        width = 0
        for term in terms:
            outputs = getattr(term, "compiled_outputs", lambda _: None)(expressions)
            if outputs is None:
                continue
            n = outputs.values.numel()
            self.columns[term] = slice(width, width + n)
            width += n
            values.append(outputs.values)
            parameters.append(outputs.parameters)
            parameter_values.append(outputs.parameter_values)
        self.function = BatchFunction(
            ca.Function("state_kernel", [expressions.q, ca.vertcat(*parameters)],
                        [ca.vertcat(*values) if values else ca.SX(0, 1)]), compile=compile)
        self._bound = self.function.bind(np.concatenate(parameter_values))

    def __call__(self, Q: np.ndarray) -> np.ndarray:
        return self._bound(Q)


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

    def compiled_outputs(self, ex: RobotExpressions) -> CompiledOutputs:
        """1 where every coordinate is within its limits (NaN is not)."""
        inside = ca.SX(1.0)
        for i, (lo, hi) in enumerate(zip(self.robot.lower, self.robot.upper, strict=True)):
            inside = inside * (ex.q[i] >= float(lo)) * (ex.q[i] <= float(hi))
        return CompiledOutputs(inside)

    def valid_many(self, batch: StateBatch) -> np.ndarray:
        flag = batch.compiled(self)
        if flag is not None:
            return flag[:, 0] == 1.0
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

    def compiled_outputs(self, ex: RobotExpressions) -> CompiledOutputs:
        """1 where σmin > minimum: `gram_exceeds` on J Jᵀ of the tip's base-frame position
        Jacobian (rotating the base changes no singular value), the floor a parameter."""
        G = ca.mtimes(ex.position_jacobian, ex.position_jacobian.T)
        floor = ca.SX.sym("sigma_floor")
        upper = [G[0, 0], G[0, 1], G[0, 2], G[1, 1], G[1, 2], G[2, 2]]
        return CompiledOutputs(gram_exceeds(upper, floor), floor, np.array([self.minimum**2]))

    def valid_many(self, batch: StateBatch) -> np.ndarray:
        flag = batch.compiled(self)
        if flag is None:
            return self.values(batch) >= self.minimum
        return flag[:, 0] == 1.0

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

    def compiled_outputs(self, ex: RobotExpressions) -> CompiledOutputs | None:
        """(margin, decided) of the closed-form tension solve (robot.tension_closed_form), with the
        tip force in the base frame a parameter; None when a block is not k × (k + 1)."""
        force = ca.SX.sym("force_base", 3)
        outputs = tension_margin_outputs(
            self.robot.tension_solver, ex.balance_jacobian,
            ex.balance_load + ca.mtimes(ex.balance_force, force))
        if outputs is None:
            return None
        force_base = (np.zeros(3) if self.force_world is None
                      else self.robot.mount.rotation.T @ self.force_world)
        return CompiledOutputs(outputs, force, force_base)

    def valid_many(self, batch: StateBatch) -> np.ndarray:
        part = batch.compiled(self)
        if part is None:
            return self.margins(batch) >= self.margin_n
        valid = part[:, 0] >= self.margin_n
        undecided = np.flatnonzero(part[:, 1] != 1.0)
        if len(undecided):  # near rank loss, large or non-finite loads: the exact numpy path
            valid[undecided] = self.margins(batch.subset(undecided)) >= self.margin_n
        return valid

    def critical_states(self, kinematics: BatchKinematics, Q: np.ndarray) -> np.ndarray:
        """States on the polyline Q (a segment's checked states, in order) where a k × k minor
        of a k × (k + 1) cable block changes sign between two rows, each located by bisection
        (module docstring, "Critical states"): (C, n), C ≥ 0."""
        minors = self._minors(kinematics, Q)
        rows, which = np.nonzero(minors[:-1] * minors[1:] < 0.0)
        out = []
        for j, i in zip(rows.tolist(), which.tolist(), strict=True):
            # Regula falsi on the bracket (a minor is smooth: nearly linear over a step).
            lo, hi, f_lo, f_hi, t = 0.0, 1.0, minors[j, i], minors[j + 1, i], 0.5
            for _ in range(FALSE_POSITIONS):
                t = lo + (hi - lo) * f_lo / (f_lo - f_hi)
                value = self._minors(kinematics, (Q[j] + t * (Q[j + 1] - Q[j]))[None])[0, i]
                if value == 0.0 or hi - lo < 1e-12:
                    break
                if (value < 0.0) == (f_lo < 0.0):
                    lo, f_lo = t, value
                else:
                    hi, f_hi = t, value
            out.append(Q[j] + t * (Q[j + 1] - Q[j]))
        return np.array(out).reshape(-1, Q.shape[1])

    def _minors(self, kinematics: BatchKinematics, Q: np.ndarray) -> np.ndarray:
        """(K, M) the k × k minors of every k × (k + 1) block of J_L (cables × coordinates) at
        each state, each minor leaving out one of the block's cables."""
        J_L = kinematics.balance_jacobian(kinematics.placements(Q))
        out = []
        for block in self.robot.tension_solver.blocks:
            cables, coords = list(block.cables), list(block.coords)
            if len(cables) != len(coords) + 1:
                continue
            A = J_L[:, cables][:, :, coords]
            out += [np.linalg.det(np.delete(A, c, axis=1)) for c in range(len(cables))]
        return np.stack(out, axis=1) if out else np.zeros((len(Q), 0))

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
        if not batch.first_only:
            return ~self.world.collides_many(batch.Q)
        valid = np.zeros(len(batch.Q), bool)
        for k, q in enumerate(batch.Q):
            if self.world.collides(q):
                break
            valid[k] = True
        return valid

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

    def __init__(self, robot: Robot, terms: Sequence[StateTerm], resolution_m: float,
                 compiled: bool | StateKernel = True) -> None:
        """`compiled`: True builds the terms' kernel, False uses the numpy paths, and a
        StateKernel (built for a superset of these terms) is shared."""
        if resolution_m <= 0.0:
            raise ValueError(f"resolution_m must be > 0, got {resolution_m}")
        self.robot = robot
        self.terms = list(terms)
        self.kinematics = BatchKinematics(robot)
        # Without a C compiler the numpy paths are faster than CasADi's interpreter: use them.
        kernel = StateKernel(robot, self.terms) if compiled is True else compiled or None
        self.kernel = kernel if kernel is not None and kernel.function.compiled and kernel.columns else None
        self.resolution_m = resolution_m
        self.lever_m = joint_levers(robot)
        self.states_checked = 0
        # bands of one coordinate no valid motion crosses (plan/barriers.py), set by the planner
        self.barriers: list[Barrier] = []

    def first_invalid(self, Q: np.ndarray) -> tuple[int, StateTerm] | None:
        """The first (in row order) state of Q (K, n) failing a term, and the term; None if all pass."""
        Q = np.atleast_2d(np.asarray(Q, dtype=float))
        self.states_checked += len(Q)
        batch = StateBatch(Q, self.kinematics, kernel=self.kernel, first_only=True)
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
        batch = StateBatch(Q, self.kinematics, kernel=self.kernel)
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
        crossed = self._crossed(q0, q1)
        if crossed is not None:  # the state where it does
            q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
            i = crossed.index
            at = q0 + (crossed.middle - q0[i]) / (q1[i] - q0[i]) * (q1 - q0)
            why = f"the segment crosses a barrier: {crossed.reason(q0, q1)}"
            return Verdict(False, crossed.term, why, at)
        Q = self.segment_states(q0, q1)
        found = self.first_invalid(Q)
        if found is None:
            return Verdict(True)
        k, term = found
        return Verdict(False, term.name, term.explain(Q[k]), Q[k])

    def _crossed(self, q0: np.ndarray, q1: np.ndarray) -> Barrier | None:
        return next((b for b in self.barriers if b.separates(q0, q1)), None)

    def check_critical(self, waypoints: np.ndarray) -> Verdict:
        """The critical states of every segment of a path, checked (module docstring, "Critical
        states"): the first failure, or a valid verdict."""
        W = np.atleast_2d(np.asarray(waypoints, float))
        if len(W) < 2:
            return Verdict(True)
        # One polyline of every segment's states: a waypoint closes one and opens the next, and
        # a state next to itself shows no change of sign.
        Q = np.vstack([self.segment_states(a, b) for a, b in itertools.pairwise(W)])
        for term in self.terms:
            if not isinstance(term, TensionTerm):
                continue
            critical = term.critical_states(self.kinematics, Q)
            found = self.first_invalid(critical) if len(critical) else None
            if found is not None:
                k, failed = found
                return Verdict(False, failed.name, f"{failed.explain(critical[k])} (where a cable "
                               f"block loses rank between two checked states)", critical[k])
        return Verdict(True)

    def straight_valid(self, q0: np.ndarray, q1: np.ndarray) -> bool:
        """A straight segment taken as it is, outside OMPL's loop: `segment_valid` and its
        critical states (`check_critical`)."""
        return self.segment_valid(q0, q1) and self.check_critical(np.array([q0, q1])).valid

    def segment_valid(self, q0: np.ndarray, q1: np.ndarray) -> bool:
        """check_segment's verdict without the explanation (the planner's inner loop).

        Every COARSE_STRIDE-th state first, then the others: most invalid motions the planner
        tries enter a region several centimetres wide (measured on rect: 80 % of the states it
        checked lay on invalid segments, their first failure a median 18 % along), so the coarse
        pass refutes them at an eighth of the cost; a valid verdict still checks every state."""
        if self._crossed(q0, q1) is not None:
            return False
        Q = self.segment_states(q0, q1)
        if len(Q) <= 2 * COARSE_STRIDE:
            return self.first_invalid(Q) is None
        coarse = np.zeros(len(Q), bool)
        coarse[::COARSE_STRIDE] = True
        return self.first_invalid(Q[coarse]) is None and self.first_invalid(Q[~coarse]) is None


def gram_exceeds(upper: Sequence[ca.SX], floor: ca.SX) -> ca.SX:
    """1 where λmin(G) > floor for a symmetric 3 × 3 G given by its upper triangle (00 01 02 11
    12 22), else 0: Sylvester's criterion on G − floor·I, whose leading principal minors are all
    positive exactly when it is positive definite. So σmin > √floor with no eigen-solve; a floor
    ≤ 0 holds everywhere (σmin ≥ 0)."""
    a, b, c, d, e, f = upper
    a, d, f = a - floor, d - floor, f - floor
    minor2 = a * d - b * b
    minor3 = a * (d * f - e * e) - b * (b * f - c * e) + c * (b * e - c * d)
    return ca.if_else(floor <= 0.0, 1.0, (a > 0.0) * (minor2 > 0.0) * (minor3 > 0.0))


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
