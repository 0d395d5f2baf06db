"""Time-optimal timing of a planned path with TOPPRA, under the limits of the motors and cables.

Path. The planner returns waypoints whose straight segments in q are valid; a spline through
them would leave the validated segments. So each segment is timed alone, from rest to rest: the
arm stops at every corner (both presets). Along a segment q(s) = q0 + s (q1 − q0), s ∈ [0, 1].

Constraints, each a toppra object with coefficients at the grid points (u = s̈, x = ṡ²):

- joint speed |q̇_i| ≤ v and acceleration |q̈_i| ≤ a (toppra's own joint constraints);
- cable speed |L̇| = |L_s| ṡ ≤ v_L, i.e. x ≤ v_L² / L_s² per cable, with L_s = J_L q_s;
- cable acceleration L̈ = L_s u + L_ss x within ±a_L, with L_ss = J_L q_ss + (∂_s J_L) q_s the
  second derivative of L along the path (the directional derivative by central differences);
- tensions: the cables must supply what the dynamics need. Written as `statics.balance_system`
  writes its rows, A(q) T = w with A = J_L (its ball-joint columns turned into torques about the
  joint's centre) and w the negated generalized forces: −Eᵀτ for ordinary coordinates and, for
  each ball joint, −R_j f_j (the moment that Pinocchio's RNEA transmits through the joint, in
  base axes), so the rest pose is not blind. RNEA is linear in q̈ and quadratic in q̇, so with
  q̇ = q_s ṡ, q̈ = q_s u + q_ss x:  w = (w(q, 0, q_s) − w₀) u + (w(q, q_s, q_ss) − w₀) x + w₀,
  w₀ = w(q, 0, 0). For each cable block (the routing's decoupled joints) the reachable w is the
  zonotope A_b · [T_min + margin, T_max − margin]^m_b, whose facets are exactly the hyperplanes
  spanned by k − 1 of its generators: an exact polytope F w ≤ g at every grid point.

TOPPRA enforces the constraints at its grid points; between them a limit can be exceeded by a
little, so it runs on limits scaled by `safety` and the samples are then checked at the full
limits by the independent checker; a trajectory that fails is not returned as timed.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin
import toppra
import toppra.algorithm
import toppra.constraint as tc

from tendonplan.config import Checked, checked, ge, gt, le
from tendonplan.report.trajectory import Trajectory
from tendonplan.robot.batch import BatchKinematics, BatchState

if TYPE_CHECKING:
    from tendonplan.robot import Robot

toppra.setup_logging("WARNING")
FD_STEP = 1e-6  # along s, for the directional derivative of J_L
FALLBACK_SCALES = (1.0, 0.9, 0.8)  # of the safety-scaled limits, tried in turn


@dataclass(frozen=True)
class TimingParams(Checked):
    """The [timing] table of a preset: motor and cable limits (inspection-domain.md), sampling."""

    joint_speed_rad_s: float = checked(1.0, gt(0.0), le(100.0))
    joint_accel_rad_s2: float = checked(2.0, gt(0.0), le(1000.0))
    cable_speed_m_s: float = checked(0.10, gt(0.0), le(100.0))
    cable_accel_m_s2: float = checked(0.5, gt(0.0), le(1000.0))
    tension_margin_n: float = checked(0.5, ge(0.0))  # every cable this far inside [T_min, T_max]
    control_rate_hz: float = checked(100.0, gt(0.0), le(100_000.0))
    grid_points: int = checked(100, ge(2), le(100_000))  # per segment
    safety: float = checked(0.98, gt(0.0), le(1.0))  # TOPPRA runs on the limits times this
    refinements: int = checked(3, ge(0), le(10))  # grid doublings when a sample breaks a limit
    dwell_s: float = checked(0.5, ge(0.0), le(3600.0))  # the arm holds still at each viewpoint


class TimingStatus(StrEnum):
    TIMED = "timed"
    INFEASIBLE = "infeasible"


@dataclass
class TimingResult:
    status: TimingStatus
    reason: str
    trajectory: Trajectory | None
    solve_ms: float
    segments: int = 0
    failed_segment: int | None = None  # the first segment (waypoint k -> k + 1) TOPPRA could not time
    # With a failed segment: the path timed up to the last hold before it (its dwell included),
    # or None when no hold comes before it; the segments are timed rest to rest, so it is what
    # timing that part alone gives
    timed_prefix: Trajectory | None = None

    @property
    def timed(self) -> bool:
        return self.status is TimingStatus.TIMED

    def to_json(self) -> dict[str, Any]:
        return {"status": str(self.status), "reason": self.reason, "solve_ms": self.solve_ms,
                "segments": self.segments,
                "duration_s": None if self.trajectory is None else self.trajectory.duration_s}


# --- the cable and dynamics terms at the grid points ----------------------------------------


@dataclass
class _Grid:
    """What the cable constraints need at the grid points of one path."""

    L_s: np.ndarray  # (N, m)
    L_ss: np.ndarray  # (N, m)
    a: np.ndarray  # (N, n) tension rows: w = a u + b x + c
    b: np.ndarray
    c: np.ndarray
    A: np.ndarray  # (N, m, n) A(q) of A T = w


class CableModel:
    """A robot's cable lengths, balance rows and RNEA, evaluated at a path's grid points (cached)."""

    def __init__(self, robot: Robot) -> None:
        if robot.cables is None:
            raise ValueError(f"robot {robot.name!r} has no cables")
        self.robot = robot
        self.kin = BatchKinematics(robot)
        self.data = robot.model.createData()
        self._cache: tuple[Any, bytes, _Grid] | None = None

    def grid(self, path: Any, gridpoints: np.ndarray) -> _Grid:
        # The path object itself is kept and compared, not its id(): a freed path's id is reused
        # by the next one, which then got the previous segment's cable data.
        grid = np.asarray(gridpoints).tobytes()
        if self._cache is None or self._cache[0] is not path or self._cache[1] != grid:
            self._cache = (path, grid, self._compute(path, gridpoints))
        return self._cache[2]

    def _compute(self, path: Any, s: np.ndarray) -> _Grid:
        q, q_s, q_ss = path(s), path(s, 1), path(s, 2)
        st = self.kin.placements(q)
        _, J_L = self.kin.cable_lengths_and_jacobian(st)
        L_s = np.einsum("nmj,nj->nm", J_L, q_s)
        J_plus = self.kin.cable_lengths_and_jacobian(self.kin.placements(q + FD_STEP * q_s))[1]
        J_minus = self.kin.cable_lengths_and_jacobian(self.kin.placements(q - FD_STEP * q_s))[1]
        dJ = (J_plus - J_minus) / (2 * FD_STEP)
        L_ss = np.einsum("nmj,nj->nm", J_L, q_ss) + np.einsum("nmj,nj->nm", dJ, q_s)
        A, _ = self.kin.balance_system(st)
        zero = np.zeros_like(q_s)
        c = self.rows(st, zero, zero)
        a = self.rows(st, zero, q_s) - c
        b = self.rows(st, q_s, q_ss) - c
        return _Grid(L_s, L_ss, a, b, c, A)

    def rows(self, st: BatchState, V: np.ndarray, Acc: np.ndarray) -> np.ndarray:
        """w (N, n): the right-hand sides of A T = w for the motions (q, q̇, q̈) (module docstring),
        with the joint frames' orientations from the batch placements `st`."""
        model, data, E = self.robot.model, self.data, self.robot.E
        U, Ud, Udd = st.q @ E.T, V @ E.T, Acc @ E.T
        tau = np.empty_like(U)
        moments = {ball.joints[0]: np.empty((len(U), 3)) for ball in self.robot.ball_joints}
        for k in range(len(U)):
            tau[k] = pin.rnea(model, data, U[k], Ud[k], Udd[k])
            for j, out in moments.items():
                out[k] = data.f[j].angular  # the moment through the joint, in its own frame
        w = -(tau @ E)
        for ball in self.robot.ball_joints:
            j = ball.joints[0]
            w[:, list(ball.coords)] = -np.einsum("nij,nj->ni", st.R[j], moments[j])
        return w


def zonotope_facets(generators: np.ndarray, centre: np.ndarray, count: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """F (count, k), g (count,) with {w : F w ≤ g} = centre + Σ_i [−1, 1] generators[:, i].

    The facet normals of a zonotope in R^k are the normals of the hyperplanes spanned by k − 1 of
    its generators; where the generators span less than R^k, the basis of the missing directions
    joins them, so the flat zonotope's in-plane facets and its equalities appear too. Rows
    beyond the facets found are 0 ≤ 1.
    """
    k = generators.shape[0]
    F, g = np.zeros((count, k)), np.ones(count)
    scale = max(float(np.abs(generators).max()), 1e-300)
    G = generators / scale
    u, sv, _ = np.linalg.svd(G, full_matrices=True)
    rank = int((sv > 1e-9 * max(sv.max(initial=0.0), 1e-300)).sum())
    spanning = np.column_stack([G, u[:, rank:]])
    row = 0
    for subset in itertools.combinations(range(spanning.shape[1]), k - 1):
        n = _normal(spanning[:, list(subset)], k)
        if n is None:
            continue
        support = float(np.abs(n @ G).sum()) * scale + float(n @ centre)
        low = -float(np.abs(n @ G).sum()) * scale + float(n @ centre)
        F[row], g[row], F[row + 1], g[row + 1] = n, support, -n, -low
        row += 2
    return F, g


def zonotope_facets_batch(G: np.ndarray, centre: np.ndarray, count: int
                          ) -> tuple[np.ndarray, np.ndarray]:
    """zonotope_facets for N zonotopes at once, G (N, k, m), centre (N, k): the normals of k − 1
    generators in closed form for k ≤ 3 (1; the perpendicular; the cross product), vectorised;
    a grid point where some normal vanishes (a flat zonotope) and any other k go one by one."""
    N, k, m = G.shape
    if k > 3:
        return _one_by_one(G, centre, count)
    subsets = list(itertools.combinations(range(m), k - 1))
    if k == 1:
        normals = np.ones((N, 1, 1))
    elif k == 2:
        normals = np.stack([np.stack([-G[:, 1, i], G[:, 0, i]], axis=-1) for (i,) in subsets], axis=1)
    else:
        normals = np.stack([np.cross(G[:, :, i], G[:, :, j]) for i, j in subsets], axis=1)
    size = np.linalg.norm(normals, axis=2, keepdims=True)
    scale = np.abs(G).max(axis=(1, 2))[:, None, None] ** (k - 1)
    flat = (size < 1e-9 * np.maximum(scale, 1e-300)).any(axis=(1, 2))
    n = normals / np.where(size > 0, size, 1.0)
    reach = np.abs(np.einsum("npk,nkm->npm", n, G)).sum(axis=2)  # (N, P)
    mid = np.einsum("npk,nk->np", n, centre)
    P = n.shape[1]
    F, g = np.zeros((N, count, k)), np.ones((N, count))
    F[:, 0:2 * P:2], g[:, 0:2 * P:2] = n, mid + reach
    F[:, 1:2 * P:2], g[:, 1:2 * P:2] = -n, reach - mid
    if flat.any():
        F[flat], g[flat] = _one_by_one(G[flat], centre[flat], count)
    return F, g


def _one_by_one(G: np.ndarray, centre: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    pairs = [zonotope_facets(Gi, ci, count) for Gi, ci in zip(G, centre, strict=True)]
    return np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs])


def _normal(vectors: np.ndarray, k: int) -> np.ndarray | None:
    """The unit normal of the hyperplane the k − 1 columns span, None if they span less."""
    if k == 1:
        return np.ones(1)
    u, sv, _ = np.linalg.svd(vectors, full_matrices=True)
    if sv[-1] < 1e-9 * max(sv[0], 1e-300):
        return None
    return u[:, -1]


def facet_count(k: int, m: int) -> int:
    """Rows zonotope_facets returns for k rows and m generators (the most it can find, ±)."""
    return 2 * math.comb(m + k, k - 1)


# --- the toppra constraints ---------------------------------------------------------------


class CableSpeedLimit(tc.LinearConstraint):
    """|dL_i/dt| = |L_s,i| ṡ ≤ max_m_s per cable (m/s): an upper bound on x = ṡ²."""

    def __init__(self, model: CableModel, max_m_s: float) -> None:
        super().__init__()
        self.model, self.max_m_s = model, max_m_s
        self.dof = model.robot.nq

    def compute_constraint_params(self, path: Any, gridpoints: np.ndarray, *args: Any, **kw: Any):
        L_s = self.model.grid(path, gridpoints).L_s
        peak = np.max(np.abs(L_s), axis=1)
        xmax = np.where(peak > 0, self.max_m_s**2 / np.maximum(peak, 1e-300) ** 2, np.inf)
        xbound = np.column_stack([np.zeros_like(xmax), np.minimum(xmax, 1e12)])
        return None, None, None, None, None, None, xbound


class CableAccelerationLimit(tc.LinearConstraint):
    """|d²L_i/dt²| = |L_s,i u + L_ss,i x| ≤ max_m_s2 per cable (m/s²)."""

    def __init__(self, model: CableModel, max_m_s2: float) -> None:
        super().__init__()
        self.model, self.max_m_s2 = model, max_m_s2
        self.dof = model.robot.nq
        self.identical = True

    def compute_constraint_params(self, path: Any, gridpoints: np.ndarray, *args: Any, **kw: Any):
        grid = self.model.grid(path, gridpoints)
        m = grid.L_s.shape[1]
        F = np.vstack([np.eye(m), -np.eye(m)])
        g = np.full(2 * m, self.max_m_s2)
        return grid.L_s, grid.L_ss, np.zeros_like(grid.L_s), F, g, None, None


class CableTensionLimit(tc.LinearConstraint):
    """The dynamics' generalized forces w(q, q̇, q̈) (N·m) within what tensions in
    [T_min + margin, T_max − margin] produce: the exact zonotope of each cable block."""

    def __init__(self, model: CableModel, margin_n: float) -> None:
        super().__init__()
        self.model, self.margin_n = model, margin_n
        self.dof = model.robot.nq
        solver = model.robot.tension_solver
        limits = solver.limits
        self.mid = 0.5 * (limits.min_n + limits.max_n)
        self.half = 0.5 * (limits.max_n - limits.min_n) - margin_n
        if self.half <= 0:
            raise ValueError(f"tension margin {margin_n} N leaves no tension range")
        self.blocks = solver.blocks
        self.uncabled = solver.uncabled
        self.rows = [facet_count(len(b.coords), len(b.cables)) for b in self.blocks]

    def compute_constraint_params(self, path: Any, gridpoints: np.ndarray, *args: Any, **kw: Any):
        grid = self.model.grid(path, gridpoints)
        F, g = self.polytopes(grid.A)
        return grid.a, grid.b, grid.c, F, g, None, None

    def polytopes(self, A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """F (N, rows, n), g (N, rows): F w ≤ g block by block, for A = A(q) (N, m, n)."""
        N, _, n = A.shape
        F_parts, g_parts = [], []
        for block, count in zip(self.blocks, self.rows, strict=True):
            A_b = np.swapaxes(A[:, block.cables][:, :, block.coords], 1, 2)  # (N, k, m_b)
            Fb, gb = zonotope_facets_batch(self.half * A_b, self.mid * A_b.sum(axis=2), count)
            full = np.zeros((N, count, n))
            full[:, :, block.coords] = Fb
            F_parts.append(full)
            g_parts.append(gb)
        for j in self.uncabled:  # no cable acts there: the coordinate must carry no load
            e = np.zeros((N, 2, n))
            e[:, 0, j], e[:, 1, j] = 1.0, -1.0
            F_parts.append(e)
            g_parts.append(np.zeros((N, 2)))
        return np.concatenate(F_parts, axis=1), np.concatenate(g_parts, axis=1)


# --- timing a path --------------------------------------------------------------------------


def timing_constraints(robot: Robot, params: TimingParams, model: CableModel | None,
                       scale: float = 1.0) -> list[Any]:
    """Every limit of the arm as toppra constraints, the bounds multiplied by `scale`."""
    n = robot.nq
    constraints: list[Any] = [
        tc.JointVelocityConstraint(np.full(n, scale * params.joint_speed_rad_s)),
        tc.JointAccelerationConstraint(np.full(n, scale * params.joint_accel_rad_s2)),
    ]
    if model is not None:
        constraints += [CableSpeedLimit(model, scale * params.cable_speed_m_s),
                        CableAccelerationLimit(model, scale * params.cable_accel_m_s2),
                        # tighter limits keep the tensions farther inside the box as well
                        CableTensionLimit(model, params.tension_margin_n / scale)]
    return constraints


@dataclass
class _Segment:
    t_s: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray


@dataclass
class PathTimer:
    """TOPPRA over every limit of one robot; built once, reused for every path."""

    robot: Robot
    params: TimingParams = field(default_factory=TimingParams)

    def __post_init__(self) -> None:
        self.cables = CableModel(self.robot) if self.robot.cables is not None else None
        # The limits TOPPRA runs on: the preset's safety first, then tighter where a segment's
        # samples still break a full limit on the finest grid.
        self.constraint_sets = [timing_constraints(self.robot, self.params, self.cables, scale)
                                for scale in (self.params.safety * f for f in FALLBACK_SCALES)]
        self.kin = BatchKinematics(self.robot)

    def time(self, waypoints: np.ndarray, holds: Sequence[int] = ()) -> TimingResult:
        """Time the path through `waypoints` (K ≥ 2, robot coordinates), stopping at each corner;
        at the waypoints whose indices are in `holds` the arm rests for the preset's dwell_s
        (a viewpoint: the sensor reads), sampled at the control rate."""
        t0 = time.perf_counter()
        W = np.asarray(waypoints, dtype=float)
        hold_at = set(holds)
        segments: list[_Segment] = [self._hold(W[0])] if 0 in hold_at else []
        held = len(segments)  # the segments up to the last hold so far
        for k, (a, b) in enumerate(itertools.pairwise(W)):
            if not np.array_equal(a, b):
                seg = self._segment(a, b)
                if isinstance(seg, str):
                    prefix = self._trajectory(segments[:held], W[0]) if held else None
                    return TimingResult(TimingStatus.INFEASIBLE, f"segment {k}: {seg}", None, _ms(t0),
                                        len(W) - 1, k, prefix)
                segments.append(seg)
            if k + 1 in hold_at:
                segments.append(self._hold(b))
                held = len(segments)
        traj = self._trajectory(segments, W[0])
        return TimingResult(TimingStatus.TIMED, "", traj, _ms(t0), len(W) - 1)

    def _segment(self, a: np.ndarray, b: np.ndarray) -> _Segment | str:
        """TOPPRA on one straight segment, or why not. The constraints hold at the grid points
        only: where a sample between them breaks a full limit, the segment is timed again on a
        grid twice as fine, then on tighter limits."""
        path = toppra.SplineInterpolator([0.0, 1.0], np.vstack([a, b]))
        for k, constraints in enumerate(self.constraint_sets):
            intervals = self.params.grid_points
            for _ in range(self.params.refinements + 1 if k == 0 else 1):
                grid = np.linspace(0.0, 1.0, intervals + 1)
                algo = toppra.algorithm.TOPPRA(constraints, path, gridpoints=grid,
                                               parametrizer="ParametrizeConstAccel")
                traj = algo.compute_trajectory(0.0, 0.0)
                if traj is None:
                    return ("TOPPRA finds no parameterization within the limits (a state along it "
                            "no tension in the box holds at rest)")
                dt = 1.0 / self.params.control_rate_hz
                t = np.append(np.arange(0.0, traj.duration, dt), traj.duration)
                seg = _Segment(t, traj(t), traj(t, 1), traj(t, 2))
                if self._within_limits(seg):
                    return seg
                intervals *= 2
        finest = self.params.grid_points * 2**self.params.refinements
        return (f"its samples break a limit between the grid points on grids up to {finest} "
                f"intervals and on limits down to {FALLBACK_SCALES[-1]:g} × the safety")

    def _hold(self, q: np.ndarray) -> _Segment:
        """dwell_s at rest at q, at the control rate (its first sample is the arrival's)."""
        n = max(1, math.ceil(self.params.dwell_s * self.params.control_rate_hz - 1e-9))
        t = np.linspace(0.0, self.params.dwell_s, n + 1)
        zeros = np.zeros((n + 1, len(q)))
        return _Segment(t, np.repeat(q[None], n + 1, axis=0), zeros, zeros.copy())

    def _within_limits(self, seg: _Segment) -> bool:
        """The samples' joint and cable speeds and tensions at the full limits (the timing's own
        test; the independent checker judges the exported trajectory)."""
        p = self.params
        if np.abs(seg.dq).max() > p.joint_speed_rad_s or np.abs(seg.ddq).max() > p.joint_accel_rad_s2:
            return False
        if self.cables is None:
            return True
        st = self.kin.placements(seg.q)
        _, J_L = self.kin.cable_lengths_and_jacobian(st)
        if np.abs(np.einsum("nmj,nj->nm", J_L, seg.dq)).max() > p.cable_speed_m_s:
            return False
        A, _ = self.kin.balance_system(st)
        solve = self.robot.tension_solver.solve_batch
        exact, _, _ = solve(A, self.cables.rows(st, seg.dq, seg.ddq))
        implied, _, _ = solve(A, self.cables.rows(st, seg.dq, implied_accelerations(seg.t_s, seg.dq)))
        return bool(exact.all() and implied.all())

    def _trajectory(self, segments: Sequence[_Segment], start: np.ndarray) -> Trajectory:
        if not segments:  # start == goal: one sample at rest
            z = np.zeros((1, self.robot.nq))
            segments = [_Segment(np.zeros(1), start[None], z, z)]
        offset, parts = 0.0, []
        for k, seg in enumerate(segments):
            keep = slice(1, None) if k else slice(None)  # a corner's sample once, at rest
            parts.append((seg.t_s[keep] + offset, seg.q[keep], seg.dq[keep], seg.ddq[keep]))
            offset += float(seg.t_s[-1])
        t, q, dq, ddq = (np.concatenate(x) for x in zip(*parts, strict=True))
        return self._samples(t, q, dq, ddq)

    def _samples(self, t: np.ndarray, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> Trajectory:
        m = 0 if self.robot.cables is None else len(self.robot.cables)
        empty = np.zeros((len(t), m))
        if self.cables is None:
            return Trajectory(t, q, dq, empty, empty, empty, empty, {})
        st = self.kin.placements(q)
        L, J_L = self.kin.cable_lengths_and_jacobian(st)
        dL = np.einsum("nmj,nj->nm", J_L, dq)
        A, _ = self.kin.balance_system(st)
        # The tensions hold the dynamics at the accelerations the samples imply, so whoever
        # differentiates the exported q̇ (a controller, the checker) finds them in equilibrium.
        w = self.cables.rows(st, dq, implied_accelerations(t, dq))
        _, _, T = self.robot.tension_solver.solve_batch(A, w)  # the max-margin distribution
        k = self.robot.tension.stiffness_n_per_m
        return Trajectory(t, q, dq, L, dL, T, L - T / k, {})


def implied_accelerations(t: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """q̈ at the samples as their q̇ implies it: central differences, one-sided at the ends."""
    if len(t) < 2:
        return np.zeros_like(dq)
    return np.gradient(dq, t, axis=0, edge_order=1)


def _ms(t0: float) -> float:
    return 1e3 * (time.perf_counter() - t0)
