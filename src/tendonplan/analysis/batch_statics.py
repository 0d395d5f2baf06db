"""Fast batched cable Jacobians and tension feasibility for sampling-scale analyses (1e6 configurations).

Two shortcuts over `BatchKinematics.cable_lengths_and_jacobian` and `TensionSolver.solve_batch`,
both exact and held to them by the tests:

* J_L. A joint that moves both anchors of a segment moves them rigidly, so it cannot change the
  segment's length: with u the unit segment direction, only joints in the symmetric difference of the
  two anchors' support sets contribute, each by `±z_j · ((x - p_j) × u)` (revolute) or `±z_j · u`
  (prismatic). The paper arm needs 26 such triple products per sample instead of 20 full point
  Jacobians.
* Tension test. A block of the virtual-work equations `A T = b` with `A` of shape (k, k+1) and full
  rank has the one-dimensional null space spanned by the generalized cross product
  `n_i = (-1)^i det(A without column i)` (signed k×k minors; `|n|² = det(A Aᵀ)` by Cauchy–Binet)
  and the particular solution `T_p = Aᵀ (A Aᵀ)⁻¹ b`, so no SVD is needed, and the max-margin point
  on the line `T_p + λ n` (the one `TensionSolver` finds) is in closed form (`line_max_margin`).
  Rows whose block is not safely of full rank (a lower bound on σ_min below the solver's own rank
  cut) or has a cable the null motion leaves unchanged, and robots with blocks of other shapes, go
  to `TensionSolver.solve_batch` unchanged.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from tendonplan.robot.batch import BatchState
from tendonplan.robot.joints import joint_kind
from tendonplan.robot.statics import CONSISTENCY_TOL, RANK_ATOL, RANK_RTOL, TensionSolver

if TYPE_CHECKING:
    from tendonplan.robot.model import Robot

RANK_SAFETY = 10.0  # the σ_min lower bound must clear the solver's rank cut by this factor
FLAT_RTOL = 1e-9  # a null-vector entry below this (relative) makes a flat piece: left to the solver


def _triple(z: np.ndarray, r: np.ndarray, u: np.ndarray) -> np.ndarray:
    """z · (r × u) row-wise for (N, 3) arrays, written out (np.cross is slower on small rows)."""
    return (z[:, 0] * (r[:, 1] * u[:, 2] - r[:, 2] * u[:, 1])
            + z[:, 1] * (r[:, 2] * u[:, 0] - r[:, 0] * u[:, 2])
            + z[:, 2] * (r[:, 0] * u[:, 1] - r[:, 1] * u[:, 0]))


class CableJacobian:
    """J_L (N, m, n) of a robot's cables from batched placements, by support-set differences."""

    def __init__(self, robot: Robot) -> None:
        cables, model = robot.cables, robot.model
        if cables is None:
            raise ValueError(f"robot {robot.name!r} has no cables")
        self.E = robot.E
        self.n_cables = len(cables)
        # Each anchor as a point fixed to a joint: (joint, position in that joint's frame).
        self._anchors: list[tuple[int, np.ndarray]] = []
        for slot, xyz in zip(cables.anchor_slot, cables.anchor_xyz, strict=True):
            frame = model.frames[cables.frame_ids[slot]]
            self._anchors.append((int(frame.parentJoint),
                                  frame.placement.rotation @ xyz + frame.placement.translation))
        supports = [set(model.supports[j]) - {0} for j in range(model.njoints)]
        revolute = [False] + [joint_kind(model.joints[j])[0] == "revolute" for j in range(1, model.njoints)]
        self._segments: list[tuple[int, int, int, list[tuple[int, int, float, bool, int]]]] = []
        for a, b, c in zip(cables.seg_a, cables.seg_b, cables.seg_cable, strict=True):
            sa, sb = supports[self._anchors[a][0]], supports[self._anchors[b][0]]
            terms = [(j, b, 1.0, revolute[j], model.joints[j].idx_q) for j in sorted(sb - sa)]
            terms += [(j, a, -1.0, revolute[j], model.joints[j].idx_q) for j in sorted(sa - sb)]
            self._segments.append((int(a), int(b), int(c), terms))

    def __call__(self, st: BatchState) -> np.ndarray:
        N = len(st.q)
        x = [st.p[j] + st.R[j].reshape(-1, 3).dot(local).reshape(N, 3) for j, local in self._anchors]
        Ju = np.zeros((N, self.n_cables, self.E.shape[0]))
        for a, b, c, terms in self._segments:
            d = x[b] - x[a]
            u = d / np.sqrt(np.einsum("ni,ni->n", d, d))[:, None]
            for j, anchor, sign, revolute, col in terms:
                if revolute:
                    Ju[:, c, col] += sign * _triple(st.z[j], x[anchor] - st.p[j], u)
                else:
                    Ju[:, c, col] += sign * np.einsum("ni,ni->n", st.z[j], u)
        return Ju @ self.E


def _det(cols: list[np.ndarray]) -> np.ndarray:
    """Determinants (N,) of the square matrices whose columns are `cols` (each (N, k))."""
    k = len(cols)
    if k == 1:
        return cols[0][:, 0]
    if k == 2:
        return cols[0][:, 0] * cols[1][:, 1] - cols[0][:, 1] * cols[1][:, 0]
    if k == 3:
        return _triple(cols[0], cols[1], cols[2])
    return np.linalg.det(np.stack(cols, axis=2))


def null_vectors(A: np.ndarray) -> np.ndarray:
    """Generalized cross product n (N, k+1) of A (N, k, k+1): A n = 0, |n|² = det(A Aᵀ)."""
    k = A.shape[1]
    cols = [A[:, :, i] for i in range(k + 1)]
    return np.stack([(-1.0) ** i * _det(cols[:i] + cols[i + 1:]) for i in range(k + 1)], axis=1)


def line_max_margin(Tp: np.ndarray, nvec: np.ndarray, tmin: float, tmax: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """max over λ of min_i min(T_i - tmin, tmax - T_i), T = Tp + λ n, in closed form; (λ*, margin*).

    With w = (tmax - tmin)/2, s_i = |n_i| and c_i the λ that puts cable i mid-range, cable i's margin
    is the tent w - s_i |λ - c_i|. The largest t with all tents ≥ t is where the intervals
    |λ - c_i| ≤ (w - t)/s_i still meet, i.e. t* = w - max over pairs |c_i - c_j| s_i s_j / (s_i + s_j),
    reached at the binding pair's crossing λ* = (s_i c_i + s_j c_j) / (s_i + s_j). All n_i ≠ 0.
    """
    w, mid = 0.5 * (tmax - tmin), 0.5 * (tmax + tmin)
    s = np.abs(nvec)
    c = (mid - Tp) / nvec
    m = Tp.shape[1]
    i, j = np.triu_indices(m, 1)
    ss = s[:, i] + s[:, j]
    deficit = np.abs(c[:, i] - c[:, j]) * s[:, i] * s[:, j] / ss
    best = np.argmax(deficit, axis=1)
    rows = np.arange(len(Tp))
    bi, bj = i[best], j[best]
    lam = (s[rows, bi] * c[rows, bi] + s[rows, bj] * c[rows, bj]) / ss[rows, best]
    return lam, w - deficit[rows, best]


class LineTensionTest:
    """Exact batched tension test equal to `TensionSolver.solve_batch`, without per-row SVDs."""

    def __init__(self, solver: TensionSolver) -> None:
        self.solver = solver
        self.line_blocks = all(len(b.cables) == len(b.coords) + 1 for b in solver.blocks)

    def __call__(self, J_L: np.ndarray, rhs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """feasible (N,), margin_n (N,), max-margin tensions T (N, m), as `TensionSolver.solve_batch`."""
        solver = self.solver
        if not self.line_blocks:
            return solver.solve_batch(J_L, rhs)
        N = J_L.shape[0]
        lim = solver.limits
        T = np.full((N, solver.n_cables), np.nan)
        margin = np.full(N, np.inf)
        if solver.uncabled.size:
            margin[np.abs(rhs[:, solver.uncabled]).max(axis=1) > CONSISTENCY_TOL] = -np.inf
        fallback = np.zeros(N, bool)
        for block in solver.blocks:
            A = np.swapaxes(J_L[:, block.cables][:, :, block.coords], 1, 2)  # (N, k, k+1)
            b = rhs[:, block.coords]
            k = A.shape[1]
            G = A @ np.swapaxes(A, 1, 2)
            nvec = null_vectors(A)
            det = np.einsum("ni,ni->n", nvec, nvec)
            trace = np.trace(G, axis1=1, axis2=2)
            # σ_min² ≥ det / trace^(k-1); below the solver's rank cut (with slack) use the solver.
            with np.errstate(divide="ignore", invalid="ignore"):
                sigma_lb = np.sqrt(det / trace ** (k - 1))
            cut = RANK_SAFETY * np.maximum(RANK_RTOL * np.sqrt(trace), RANK_ATOL)
            s_abs = np.abs(nvec)
            safe = (sigma_lb > cut) & (s_abs.min(axis=1) > FLAT_RTOL * s_abs.max(axis=1))
            fallback |= ~safe
            G_safe = np.where(safe[:, None, None], G, np.eye(k))
            Tp = np.einsum("nji,nj->ni", A, np.linalg.solve(G_safe, b[..., None])[..., 0])
            n_safe = np.where(safe[:, None], nvec, 1.0)
            lam, m_block = line_max_margin(Tp, n_safe, lim.min_n, lim.max_n)
            T[:, block.cables] = Tp + lam[:, None] * n_safe
            margin = np.minimum(margin, m_block)
        if fallback.any():
            _, margin[fallback], T[fallback] = solver.solve_batch(J_L[fallback], rhs[fallback])
        return margin >= 0.0, margin, T
