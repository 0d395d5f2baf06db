"""The closed-form tension margin of `statics.TensionSolver` as CasADi expressions of one state.

For a block of k coordinates and k + 1 cables, A (k × (k+1)) its rows of (1) and b its load, the
solutions are T = T_p + λ n with n the generalized cross product (n_i = (−1)^i det A without
column i, |n|² = det(A Aᵀ)) and T_p = Aᵀ (A Aᵀ)⁻¹ b; the largest common margin to [T_min, T_max]
along that line is w − max_{i<j} |c_i − c_j| s_i s_j / (s_i + s_j), with w = (T_max − T_min)/2,
s_i = |n_i| and c_i = (mid − T_p,i) / n_i (statics.py's module docstring). The state's margin is
the least over blocks.

The expressions return (margin, decided). `decided` is 1 exactly when the numpy solver would take
this same closed form for every block: the block is safely of full rank (σmin's lower bound
√(det / trace^(k−1)) above RANK_SAFETY times the rank cut), no cable is left flat by the null
motion, every load is at most LOAD_SCALE (larger ones are solved in scaled units there), and no
uncabled coordinate carries a load. Every comparison is false on NaN, so a non-finite state is
never decided here; undecided states go to `TensionSolver.solve_batch`.
"""

from __future__ import annotations

from itertools import combinations
from typing import TYPE_CHECKING

import casadi as ca

from tendonplan.robot.statics import (
    CONSISTENCY_TOL,
    FLAT_RTOL,
    LOAD_SCALE,
    RANK_ATOL,
    RANK_RTOL,
    RANK_SAFETY,
)

if TYPE_CHECKING:
    from tendonplan.robot.statics import TensionSolver


def tension_margin_outputs(solver: TensionSolver, J_L: ca.SX, rhs: ca.SX) -> ca.SX | None:
    """(margin, decided) for the system J_Lᵀ T = rhs (J_L m × n, rhs n); None when some block is
    not k × (k + 1) (those take the SVD path or an LP: no closed form)."""
    blocks = [(block.cables, block.coords) for block in solver.blocks]
    if any(len(cables) != len(coords) + 1 for cables, coords in blocks):
        return None
    tmin, tmax = solver.limits.min_n, solver.limits.max_n
    decided = _all([ca.fabs(rhs[i]) <= LOAD_SCALE for i in range(rhs.numel())]
                   + [ca.fabs(rhs[int(i)]) <= CONSISTENCY_TOL for i in solver.uncabled])
    margin = None
    for cables, coords in blocks:
        A = ca.vertcat(*(ca.horzcat(*(J_L[int(c), int(r)] for c in cables)) for r in coords))
        b = ca.vertcat(*(rhs[int(r)] for r in coords))
        block_margin, safe = _block(A, b, tmin, tmax)
        margin = block_margin if margin is None else ca.fmin(margin, block_margin)
        decided = decided * safe
    return ca.vertcat(margin, decided)


def _block(A: ca.SX, b: ca.SX, tmin: float, tmax: float) -> tuple[ca.SX, ca.SX]:
    k, mb = A.shape
    n = [(-1.0) ** i * _det(ca.horzcat(*(A[:, j] for j in range(mb) if j != i))) for i in range(mb)]
    det = sum(v * v for v in n)
    trace = ca.sumsqr(A)
    sigma_lb = ca.sqrt(det / trace ** (k - 1))
    cut = RANK_SAFETY * ca.fmax(RANK_RTOL * ca.sqrt(trace), RANK_ATOL)
    s = [ca.fabs(v) for v in n]
    s_min, s_max = _fold(ca.fmin, s), _fold(ca.fmax, s)
    safe = (sigma_lb > cut) * (s_min > FLAT_RTOL * s_max)
    Tp = ca.mtimes(A.T, ca.solve(ca.mtimes(A, A.T), b))
    w, mid = 0.5 * (tmax - tmin), 0.5 * (tmax + tmin)
    c = [(mid - Tp[i]) / n[i] for i in range(mb)]
    deficit = _fold(ca.fmax, [ca.fabs(c[i] - c[j]) * s[i] * s[j] / (s[i] + s[j])
                              for i, j in combinations(range(mb), 2)])
    return w - deficit, safe


def _det(M: ca.SX) -> ca.SX:
    return M[0, 0] if M.shape == (1, 1) else ca.det(M)


def _fold(op: object, items: list[ca.SX]) -> ca.SX:
    out = items[0]
    for item in items[1:]:
        out = op(out, item)  # type: ignore[operator]
    return out


def _all(conditions: list[ca.SX]) -> ca.SX:
    out = ca.SX(1.0)
    for condition in conditions:
        out = out * condition
    return out
