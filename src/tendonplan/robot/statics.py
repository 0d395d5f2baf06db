"""Cable statics: is there a tension vector T_min ≤ T ≤ T_max that holds the arm, and which one.

Virtual work in the actuated coordinates (arm-model.md, "Statics"):

    J_Lᵀ(q) T = -∇V(q) + Jᵀ(q) F                                         (1)

At a ball joint hidden in three coordinates (robot.joints.find_ball_joints; the paper arm's
shoulder and wrist) the coordinate directions lose rank where two axes line up (θb = 0), and (1)
then misses one torque balance. Its three rows are therefore written as the torques about the
ball's centre c along the base axes: cable rows r × u, gravity M (c_com - c) × g, tip r_tip × F.
Wherever the coordinates are regular both forms have the same solutions T; at θb = 0 only this one
asks the cables for every torque they must hold.

A cable that wraps a sheave (routing.py, `wraps`) has the constant entry sign · r in its coordinate's
column of J_L, and that column is a virtual-work row of (1): r (T_a - T_b) for a pair wound in
opposite senses, whatever the pose. Such a coordinate is never one of a ball's (refused at load), so
the torque rows about a ball's centre, where a rigid turn of the subtree leaves the arc unchanged,
rightly carry nothing of it; the routing's structure puts the cable in that coordinate's block.

The cables split into blocks that share no coordinate (from the routing's structure). A block whose
equations leave a one-dimensional null space, T = T_p + λ n, is solved exactly. For a full-rank
k×(k+1) block the null vector is the generalized cross product n_i = (-1)^i det(A without column i)
(|n|² = det(A Aᵀ), Cauchy–Binet) and T_p = Aᵀ (A Aᵀ)⁻¹ b, with no SVD. Each cable's margin along
the line is a tent w - s_i |λ - c_i| (w = (T_max - T_min)/2, s_i = |n_i|, c_i the λ that puts it
mid-range), so the max-margin point is where the binding pair of tents cross:
t* = w - max_ij |c_i - c_j| s_i s_j / (s_i + s_j). Rows not safely of full rank, or with a cable the
null motion leaves unchanged, take an SVD path that searches all crossings of rising and falling
margin pieces; blocks with larger null spaces take a linear programme (HiGHS), which is also the
general path `solve_lp`. The distribution returned is the max-margin one: the tensions as far from
both limits as (1) allows.

Degenerate input gets the same answer on every path: a massless subtree has no weight (not
Pinocchio's 0/0 centre), loads above LOAD_SCALE are solved in scaled units (so 1e20 N is a finite
deficit, not HiGHS's "infinite"), a load past the float range is infeasible with that reason, and
a NaN system is infeasible, never silently "feasible".
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.optimize import linprog

from tendonplan.errors import RobotModelError, UserInputError
from tendonplan.robot.batch import cross, split_magnitude, triple, unscale
from tendonplan.robot.routing import TensionLimits

if TYPE_CHECKING:
    import pinocchio as pin

    from tendonplan.robot.model import KinematicState, Robot

RANK_RTOL = 1e-9  # relative singular-value cut for the rank of a block of (1)
RANK_ATOL = 1e-12  # m: a moment arm below this holds no torque (e.g. the elbow cables at α = ±90°)
CONSISTENCY_TOL = 1e-9  # N·m: residual of (1) above which a block has no solution at all
RANK_SAFETY = 10.0  # the closed-form path needs a σmin lower bound this far above the rank cut
FLAT_RTOL = 1e-9  # a null-vector entry below this (relative) is a cable the null motion leaves alone
# N·m: a block whose load is larger is solved in units where it is this large. T, the load and the
# limits scale together (the problem is homogeneous), so the answer is the same, but the closed
# form cannot overflow, HiGHS stays below 1e20 (which it reads as infinite) and CONSISTENCY_TOL
# becomes relative to the load.
LOAD_SCALE = 1e3


@dataclass(frozen=True)
class TensionResult:
    """Outcome of the tension test: feasibility, the max-margin tensions and the numbers behind it."""

    feasible: bool
    tensions: np.ndarray | None  # (m,) N, max-margin distribution; None when (1) has no solution
    margin_n: float  # min over cables of the distance to the nearer limit; < 0 when infeasible
    residual: float  # |J_Lᵀ T - rhs|, N·m
    reason: str = ""


@dataclass(frozen=True)
class _Block:
    cables: np.ndarray
    coords: np.ndarray


def _blocks(structure: np.ndarray) -> list[_Block]:
    """Connected components of the cable–coordinate incidence graph."""
    m = structure.shape[0]
    cable_block = -np.ones(m, int)
    blocks = []
    for start in range(m):
        if cable_block[start] >= 0:
            continue
        cables, coords = {start}, set()
        frontier = [start]
        while frontier:
            c = frontier.pop()
            for j in np.flatnonzero(structure[c]):
                if j not in coords:
                    coords.add(int(j))
                    for other in np.flatnonzero(structure[:, j]):
                        if int(other) not in cables:
                            cables.add(int(other))
                            frontier.append(int(other))
        cable_block[list(cables)] = len(blocks)
        blocks.append(_Block(np.array(sorted(cables)), np.array(sorted(coords), dtype=int)))
    return blocks


def _max_margin_on_line(Tp: np.ndarray, nvec: np.ndarray, tmin: float, tmax: float
                        ) -> tuple[np.ndarray, np.ndarray]:
    """max over λ of min_i min(Tp_i + λ n_i - tmin, tmax - Tp_i - λ n_i), batched.

    Tp, nvec: (N, m). Returns (λ*, margin*) each (N,). The optimum of this concave piecewise-linear
    function is at a crossing of a rising piece (slope |n_i|) and a falling one (slope -|n_j|);
    unlike `line_max_margin` it allows n_i = 0 (a cable whose margin is flat along the line).
    """
    # Orient each cable's pieces: rise_i(λ) = a_i + |n_i| λ, fall_i(λ) = b_i - |n_i| λ.
    sign = np.where(nvec >= 0.0, 1.0, -1.0)
    s = np.abs(nvec)
    low = Tp - tmin  # T_i - tmin at λ = 0
    high = tmax - Tp
    rise_a = np.where(sign > 0, low, high)
    fall_b = np.where(sign > 0, high, low)
    # Crossing of rise_i and fall_j: a_i + s_i λ = b_j - s_j λ.
    denom = s[:, :, None] + s[:, None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = (fall_b[:, None, :] - rise_a[:, :, None]) / denom
    lam = np.where(denom > 0.0, lam, 0.0).reshape(len(Tp), -1)
    # Evaluate the min of all pieces at every candidate (N, K, m).
    rise = rise_a[:, None, :] + s[:, None, :] * lam[:, :, None]
    fall = fall_b[:, None, :] - s[:, None, :] * lam[:, :, None]
    value = np.minimum(rise, fall).min(axis=2)
    best = np.argmax(value, axis=1)
    rows = np.arange(len(Tp))
    return lam[rows, best], value[rows, best]


def _det(cols: list[np.ndarray]) -> np.ndarray:
    """Determinants (N,) of the square matrices whose columns are `cols` (each (N, k))."""
    k = len(cols)
    if k == 1:
        return cols[0][:, 0]
    if k == 2:
        return cols[0][:, 0] * cols[1][:, 1] - cols[0][:, 1] * cols[1][:, 0]
    if k == 3:
        return triple(cols[0], cols[1], cols[2])
    return np.linalg.det(np.stack(cols, axis=2))


def null_vectors(A: np.ndarray) -> np.ndarray:
    """Generalized cross product n (N, k+1) of A (N, k, k+1): A n = 0, |n|² = det(A Aᵀ)."""
    k = A.shape[1]
    cols = [A[:, :, i] for i in range(k + 1)]
    return np.stack([(-1.0) ** i * _det(cols[:i] + cols[i + 1 :]) for i in range(k + 1)], axis=1)


@functools.lru_cache(maxsize=16)
def _pairs(m: int) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs i < j of m cables (cached: building them costs more than a small solve)."""
    return np.triu_indices(m, 1)


def line_max_margin(Tp: np.ndarray, nvec: np.ndarray, tmin: float, tmax: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """max over λ of min_i min(T_i - tmin, tmax - T_i), T = Tp + λ n, all n_i ≠ 0; (λ*, margin*)."""
    w, mid = 0.5 * (tmax - tmin), 0.5 * (tmax + tmin)
    s = np.abs(nvec)
    c = (mid - Tp) / nvec
    i, j = _pairs(Tp.shape[1])
    ss = s[:, i] + s[:, j]
    deficit = np.abs(c[:, i] - c[:, j]) * s[:, i] * s[:, j] / ss
    best = np.argmax(deficit, axis=1)
    rows = np.arange(len(Tp))
    bi, bj = i[best], j[best]
    lam = (s[rows, bi] * c[rows, bi] + s[rows, bj] * c[rows, bj]) / ss[rows, best]
    return lam, w - deficit[rows, best]


class TensionSolver:
    """Tension feasibility and max-margin distribution for one robot's cable structure and limits."""

    def __init__(self, structure: np.ndarray, limits: TensionLimits,
                 coordinate_names: list[str] | None = None) -> None:
        self.structure = np.asarray(structure, dtype=bool)
        self.limits = limits
        self.coordinate_names = coordinate_names or [f"q{j}" for j in range(self.structure.shape[1])]
        self.blocks = _blocks(self.structure)
        # Blocks of equal shape are solved as one stack (the two 3-DOF joints of the paper arm).
        shapes: dict[tuple[int, int], list[_Block]] = {}
        for block in self.blocks:
            shapes.setdefault((len(block.coords), len(block.cables)), []).append(block)
        self._groups = [(np.stack([b.cables for b in group]), np.stack([b.coords for b in group]))
                        for group in shapes.values()]
        self.uncabled = np.flatnonzero(~self.structure.any(axis=0))

    @property
    def n_cables(self) -> int:
        return self.structure.shape[0]

    # --- exact path, batched ----------------------------------------------------------------

    def solve_batch(self, J_L: np.ndarray, rhs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For N configurations: feasible (N,), margin_n (N,), tensions (N, m) (NaN if no solution).

        J_L is (N, m, n), rhs is (N, n), as from `balance_system`. Blocks with a one-dimensional
        null space are exact; rows where a block has a larger one take the LP for that block.
        """
        N = J_L.shape[0]
        tmin, tmax = self.limits.min_n, self.limits.max_n
        T = np.full((N, self.n_cables), np.nan)
        margin = np.full(N, np.inf)
        # Fast path: every load finite and at most LOAD_SCALE (a NaN fails the comparison), and
        # J_L finite (its entries are metres: the sum cannot overflow, NaN and inf survive it).
        plain = float(np.abs(rhs).max(initial=0.0)) <= LOAD_SCALE and math.isfinite(J_L.sum())
        solve = _solve_blocks if plain else _solve_scaled
        bad = None
        if not plain:
            # A NaN system has no verdict and a load past the float range (±inf) is held by no
            # cable: both are infeasible, and are solved as zero so that no NaN reaches a test.
            bad = ~(np.isfinite(J_L).all(axis=(1, 2)) & np.isfinite(rhs).all(axis=1))
            margin[bad] = -np.inf
            J_L = np.where(bad[:, None, None], 0.0, J_L)
            rhs = np.where(bad[:, None], 0.0, rhs)
        if self.uncabled.size:
            # Coordinates no cable acts on must carry no load at all.
            unheld = np.abs(rhs[:, self.uncabled]).max(axis=1) > CONSISTENCY_TOL
            margin[unheld] = -np.inf
        for cables, coords in self._groups:
            G = len(cables)
            # A[n, g] = J_L[n, cables[g]][:, coords[g]]ᵀ, stacked as (N·G, k, mb).
            A = np.swapaxes(J_L[:, cables[:, :, None], coords[:, None, :]], 2, 3)
            b = rhs[:, coords]
            Tb, mb = solve(A.reshape(N * G, *A.shape[2:]), b.reshape(N * G, -1), tmin, tmax)
            T[:, cables.ravel()] = Tb.reshape(N, -1)
            margin = np.minimum(margin, mb.reshape(N, G).min(axis=1))
        if bad is not None:
            T[bad] = np.nan
        return margin >= 0.0, margin, T

    # --- single configuration ---------------------------------------------------------------

    def solve(self, J_L: np.ndarray, rhs: np.ndarray) -> TensionResult:
        """Exact (interval) test and max-margin distribution for one configuration."""
        feasible, margin, T = self.solve_batch(J_L[None], rhs[None])
        return self._result(bool(feasible[0]), T[0], float(margin[0]), J_L, rhs)

    def solve_lp(self, J_L: np.ndarray, rhs: np.ndarray) -> TensionResult:
        """General path: one LP over all cables (maximise the common margin t)."""
        if not (np.isfinite(J_L).all() and np.isfinite(rhs).all()):
            return self._result(False, np.full(self.n_cables, np.nan), -np.inf, J_L, rhs)
        # Entries off the routing's structure are rounding noise (1e-17), which the exact path
        # never reads; after `_lp_max_margin` scales a row with a tiny moment arm to unit norm
        # they would couple cables that do not act on that coordinate.
        A = np.where(self.structure, J_L, 0.0).T
        T, margin = _lp_max_margin(A, rhs, self.limits.min_n, self.limits.max_n)
        return self._result(margin >= 0.0, T, margin, J_L, rhs)

    def _refusal(self, J_L: np.ndarray, rhs: np.ndarray) -> str:
        """Why no tensions can be computed or can hold the load before any solve; "" if none."""
        names = self.coordinate_names
        # Fast test (a NaN fails the comparison, a sum of metres cannot overflow); exact if not.
        finite = float(np.abs(rhs).max(initial=0.0)) < math.inf and math.isfinite(J_L.sum())
        if not finite and (np.isnan(rhs).any() or not np.isfinite(J_L).all()):
            return "the statics are not numbers (NaN load or non-finite J_L): no verdict but infeasible"
        beyond = [] if finite else [names[j] for j in np.flatnonzero(np.isinf(rhs))]
        if beyond:
            return f"the load on {', '.join(beyond)} is beyond the float range: no tensions hold it"
        unheld = [f"{names[j]} ({rhs[j]:.3g} N·m)" for j in self.uncabled
                  if abs(rhs[j]) > CONSISTENCY_TOL]
        if unheld:
            return f"no cable acts on {', '.join(unheld)}, yet the load drives it"
        return ""

    def _result(self, feasible: bool, T: np.ndarray, margin: float, J_L: np.ndarray,
                rhs: np.ndarray) -> TensionResult:
        refused = self._refusal(J_L, rhs)
        if refused:
            return TensionResult(False, None, -np.inf, np.inf, refused)
        if not np.isfinite(T).all():
            return self._unsolved(T, rhs)
        if margin > -1e150:  # |T| < 1e150 N: neither J_Lᵀ T nor the norm's squares overflow
            residual = float(np.linalg.norm(J_L.T @ T - rhs))
        else:
            with np.errstate(over="ignore", invalid="ignore"):
                residual = float(np.linalg.norm(J_L.T @ T - rhs))
        if feasible:
            return TensionResult(True, T, margin, residual)
        lim = self.limits
        worst = int(np.argmin(np.minimum(T - lim.min_n, lim.max_n - T)))
        side = "slack (below T_min)" if T[worst] - lim.min_n < lim.max_n - T[worst] else "above T_max"
        return TensionResult(
            False, T, margin, residual,
            f"best balance leaves cable {worst + 1} {side}: {T[worst]:.3g} N for limits "
            f"[{lim.min_n:g}, {lim.max_n:g}] N (margin {margin:.3g} N)",
        )

    def _unsolved(self, T: np.ndarray, rhs: np.ndarray) -> TensionResult:
        """A block with no solution (NaN tensions), or one that needs tensions past the float
        range (±inf): infeasible, with which."""
        if np.isnan(T).any():
            stuck = [self.coordinate_names[j] for block in self.blocks
                     if np.isnan(T[block.cables]).any() for j in block.coords]
            return TensionResult(
                False, None, -np.inf, np.inf,
                f"no tensions balance the load on {', '.join(stuck)}: the cables have no moment arm "
                "there (J_Lᵀ T = -∇V + Jᵀ F has no solution)",
            )
        return TensionResult(
            False, None, -np.inf, np.inf,
            f"the load (largest {np.abs(rhs).max():.3g} N·m) needs tensions beyond the float "
            f"range to balance; limits [{self.limits.min_n:g}, {self.limits.max_n:g}] N",
        )


def _solve_scaled(A: np.ndarray, b: np.ndarray, tmin: float, tmax: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """`_solve_blocks`, with each block whose load exceeds LOAD_SCALE solved in scaled units."""
    scale = np.abs(b).max(axis=1, initial=0.0) / LOAD_SCALE
    big = np.flatnonzero(scale > 1.0)
    if not big.size:
        return _solve_blocks(A, b, tmin, tmax)
    Tb, margin = np.empty((len(A), A.shape[2])), np.empty(len(A))
    small = scale <= 1.0
    Tb[small], margin[small] = _solve_blocks(A[small], b[small], tmin, tmax)
    for i in big:  # rare (loads above a kN·m): one at a time, as the limits scale per block
        s = scale[i]
        Ti, mi = _solve_blocks(A[i : i + 1], b[i : i + 1] / s, tmin / s, tmax / s)
        with np.errstate(over="ignore"):  # past the float range a tension is ±inf: so be it
            Tb[i], margin[i] = Ti[0] * s, mi[0] * s
    return Tb, margin


def _solve_blocks(A: np.ndarray, b: np.ndarray, tmin: float, tmax: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Closed form for safely full-rank k×(k+1) blocks (N, k, mb), the SVD path for the rest."""
    k, mb = A.shape[1], A.shape[2]
    if mb != k + 1:
        return _solve_blocks_svd(A, b, tmin, tmax)
    G = A @ np.swapaxes(A, 1, 2)
    nvec = null_vectors(A)
    det = np.einsum("ni,ni->n", nvec, nvec)
    trace = np.trace(G, axis1=1, axis2=2)
    with np.errstate(divide="ignore", invalid="ignore"):
        sigma_lb = np.sqrt(det / trace ** (k - 1))  # σmin² ≥ det / trace^(k-1)
    cut = RANK_SAFETY * np.maximum(RANK_RTOL * np.sqrt(trace), RANK_ATOL)
    s_abs = np.abs(nvec)
    safe = (sigma_lb > cut) & (s_abs.min(axis=1) > FLAT_RTOL * s_abs.max(axis=1))
    Tb = np.empty((len(A), mb))
    margin = np.empty(len(A))
    if safe.any():
        As, ns = A[safe], nvec[safe]
        Tp = np.einsum("nji,nj->ni", As, np.linalg.solve(G[safe], b[safe][..., None])[..., 0])
        lam, margin[safe] = line_max_margin(Tp, ns, tmin, tmax)
        Tb[safe] = Tp + lam[:, None] * ns
    if not safe.all():
        Tb[~safe], margin[~safe] = _solve_blocks_svd(A[~safe], b[~safe], tmin, tmax)
    return Tb, margin


def _solve_blocks_svd(A: np.ndarray, b: np.ndarray, tmin: float, tmax: float
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Blocks of any rank: SVD particular solution, then the line search or the LP."""
    N, mb = A.shape[0], A.shape[2]
    U, S, Vt = np.linalg.svd(A, full_matrices=True)
    rank = (S > np.maximum(RANK_RTOL * S[:, :1], RANK_ATOL)).sum(axis=1)
    # Particular least-squares solution T_p = V diag(1/S) Uᵀ b over the kept singular values.
    inv = np.where(np.arange(S.shape[1])[None] < rank[:, None], 1.0 / np.where(S > 0, S, 1.0), 0.0)
    coef = np.einsum("nij,ni->nj", U[:, :, : S.shape[1]], b) * inv
    Tp = np.einsum("nji,nj->ni", Vt[:, : S.shape[1]], coef)
    residual = np.linalg.norm(np.einsum("nij,nj->ni", A, Tp) - b, axis=1)
    Tb = np.full((N, mb), np.nan)
    margin = np.full(N, -np.inf)
    line = (rank == mb - 1) & (residual <= CONSISTENCY_TOL)
    if line.any():
        nvec = Vt[line, -1]
        lam, m_line = _max_margin_on_line(Tp[line], nvec, tmin, tmax)
        Tb[line] = Tp[line] + lam[:, None] * nvec
        margin[line] = m_line
    for i in np.flatnonzero(~line & (residual <= CONSISTENCY_TOL)):
        Tb[i], margin[i] = _lp_max_margin(A[i], b[i], tmin, tmax)
    return Tb, margin


def _lp_max_margin(A: np.ndarray, b: np.ndarray, tmin: float, tmax: float) -> tuple[np.ndarray, float]:
    """max t s.t. A T = b, tmin + t ≤ T ≤ tmax - t. Returns (T, t); (NaN, -inf) if A T = b is void.

    HiGHS drops matrix entries below 1e-9, calls residuals below 1e-7 zero and reads values of 1e20
    as infinite, so the rows are prepared to make it decide as the exact path does: loads above
    LOAD_SCALE in scaled units; a row without moment arm (norm ≤ RANK_ATOL) decided here with
    CONSISTENCY_TOL, then dropped; the other rows at unit norm (same solutions), so that a 1e-10 m
    moment arm still binds the tensions.
    """
    s = max(1.0, float(np.abs(b).max(initial=0.0)) / LOAD_SCALE)
    b, tmin, tmax = b / s, tmin / s, tmax / s
    norms = np.linalg.norm(A, axis=1)
    dead = norms <= RANK_ATOL
    if np.any(np.abs(b[dead]) > CONSISTENCY_TOL):
        return np.full(A.shape[1], np.nan), -np.inf
    A, b = A[~dead] / norms[~dead, None], b[~dead] / norms[~dead]
    T, t = _highs_max_margin(A, b, tmin, tmax)
    if np.isfinite(t) and len(b):
        # HiGHS meets A T = b to its 1e-7 tolerance; one least-squares step brings the residual
        # to rounding (moving T by as little), and the margin is then that of the T returned.
        T = T - np.linalg.lstsq(A, A @ T - b, rcond=RANK_RTOL)[0]
        t = float(np.minimum(T - tmin, tmax - T).min())
    with np.errstate(over="ignore"):
        return T * s, t * s


def _highs_max_margin(A: np.ndarray, b: np.ndarray, tmin: float, tmax: float
                      ) -> tuple[np.ndarray, float]:
    """The LP of `_lp_max_margin` as HiGHS gets it."""
    nc, m = A.shape
    # Variables [T (m), t]; minimise -t. t has no lower bound: a negative optimum is the deficit.
    c = np.zeros(m + 1)
    c[-1] = -1.0
    A_ub = np.block([[-np.eye(m), np.ones((m, 1))], [np.eye(m), np.ones((m, 1))]])
    b_ub = np.concatenate([-np.full(m, tmin), np.full(m, tmax)])
    A_eq = np.hstack([A, np.zeros((nc, 1))])
    bounds = [(None, None)] * m + [(None, (tmax - tmin) / 2)]
    res = linprog(c, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b, bounds=bounds, method="highs")
    if res.status != 0:
        return np.full(m, np.nan), -np.inf
    return res.x[:m], float(res.x[-1])


def balance_system(robot: Robot, state: KinematicState, force_world: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(J_L, rhs) of (1) at one state, ball-joint rows as torques about the ball centres.

    J_L is (m, n) and rhs (n,) = -∇V + Jᵀ F, with F the external force on the tip (world, N).
    """
    J_L = robot.cables.jacobian(state)  # wraps' constant columns included; no ball overwrites them
    rhs = -robot.gravity(state.q)
    force_base, e = None, 0
    if force_world is not None:
        unit, e = split_magnitude(np.asarray(force_world, float))
        rhs = rhs + unscale(state.position_jacobian().T @ unit, e)
        force_base = robot.mount.rotation.T @ unit
    if not robot.ball_joints:
        return J_L, rhs
    data = robot.subtree_mass_data(state.q)
    anchors = robot.cables.anchor_positions(state)
    tip = state.placement(robot.tip_frame_id).translation
    g = robot.model.gravity.linear
    for ball, moved in zip(robot.ball_joints, robot.ball_anchor_masks, strict=True):
        cols, j3 = list(ball.coords), ball.joints[2]
        centre = data.oMi[ball.joints[0]].translation
        J_L[:, cols] = robot.cables.torque_arms(anchors, centre, moved)
        rhs[cols] = cross(_mass_moment(data, j3, centre), g)
        if force_base is not None:
            rhs[cols] += unscale(cross(tip - centre, force_base), e)
    return J_L, rhs


def _mass_moment(data: pin.Data, joint: int, centre: np.ndarray) -> np.ndarray:
    """M (c_com - c) of the subtree of `joint` about `centre`; zero for a massless subtree.

    Pinocchio stores the subtree centre as Σ m_k c_k / M, which is 0/0 = NaN when M = 0: the
    product M · NaN would put NaN into the load rows, although a massless subtree has no weight.
    """
    mass = float(data.mass[joint])
    if mass == 0.0:
        return np.zeros(3)
    com = data.oMi[joint].act(data.com[joint])  # Pinocchio keeps subtree centres in the joint frame
    return mass * (com - centre)


def solve_tensions(robot: Robot, q: np.ndarray, force_world: np.ndarray | None = None,
                   method: str = "exact") -> TensionResult:
    """Tension test of the robot at q under gravity and an optional tip force ("exact" or "lp")."""
    if robot.cables is None:
        raise RobotModelError(f"robot {robot.name!r} has no cables: give it a routing file")
    q = robot.check_q(q)
    if force_world is not None:
        force_world = np.asarray(force_world, float)
        if force_world.shape != (3,) or not np.isfinite(force_world).all():
            raise UserInputError(f"force must be 3 finite numbers (N), got {force_world!r}")
    J_L, rhs = balance_system(robot, robot.state(q), force_world)
    solver = robot.tension_solver
    return solver.solve(J_L, rhs) if method == "exact" else solver.solve_lp(J_L, rhs)
