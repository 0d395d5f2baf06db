"""Vectorised kinematics for many configurations at once: tip positions, σmin, J_L, ∇V.

Written for any chain or tree of revolute, prismatic and fixed joints (Pinocchio has merged the
fixed ones into frames). Per joint j with parent i, placement (R0, t0), unit axis a and value θ:

    B_j = R_i R0,   R_j = B_j Rot(a, θ) = B_j + sin θ (B_j K) + (1 - cos θ) (B_j K²),  K = [a]×
    p_j = p_i + R_i t0 (+ B_j a θ for a prismatic joint)

so the whole batch costs a few (N, 3, 3) products per joint and no Python loop over samples.
Jacobian columns are z_j × (x - p_j) (revolute) or z_j (prismatic), z_j = B_j a, in the base frame.
The single-configuration path (Robot.state) is Pinocchio; tests hold this module to it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from tendonplan.robot.joints import joint_kind

if TYPE_CHECKING:
    from tendonplan.robot.model import Robot

DEFAULT_CHUNK = 8192  # configurations per block: keeps the per-joint (N, 3, 3) arrays in cache


def _rmul(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A @ B for a stack A (N, 3, 3) and one B (3, 3), as a single 2-D GEMM."""
    return (A.reshape(-1, 3) @ B).reshape(A.shape)


def _apply(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    """A @ v for a stack A (N, 3, 3) and one vector v (3,)."""
    return (A.reshape(-1, 3) @ v).reshape(A.shape[:-1])


def triple(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """a · (b × c) row-wise for (N, 3) arrays, written out (np.cross is slow on small rows)."""
    return (a[:, 0] * (b[:, 1] * c[:, 2] - b[:, 2] * c[:, 1])
            + a[:, 1] * (b[:, 2] * c[:, 0] - b[:, 0] * c[:, 2])
            + a[:, 2] * (b[:, 0] * c[:, 1] - b[:, 1] * c[:, 0]))


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b row-wise for (..., 3) arrays (np.cross costs tens of µs of overhead per call)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def split_magnitude(v: np.ndarray) -> tuple[np.ndarray, int]:
    """(v / 2^e, e) with the largest |entry| of v / 2^e in [0.5, 1): a load built from the scaled
    vector and multiplied back by `unscale` is the exact product rounded once. A force near the
    float limit then gives a torque that is huge or, past the float range, ±inf (a load no cable
    holds), never an intermediate overflow like inf - inf = NaN."""
    _, e = np.frexp(np.abs(v).max(initial=0.0))
    return np.ldexp(v, -e), int(e)


def unscale(x: np.ndarray, e: int) -> np.ndarray:
    """x · 2^e; beyond the float range the value is ±inf, which is what it then means."""
    with np.errstate(over="ignore"):
        return np.ldexp(x, e)


def _skew(a: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


@dataclass
class BatchState:
    """Joint placements of N configurations in the base frame, with the values they came from."""

    q: np.ndarray  # (N, n) actuated coordinates
    R: list[np.ndarray]  # per joint (N, 3, 3); index 0 is the universe (identity)
    p: list[np.ndarray]  # per joint (N, 3)
    z: list[np.ndarray]  # per joint (N, 3): axes in the base frame (zero for the universe)


class BatchKinematics:
    """Batched FK, position Jacobians, σmin, cable lengths and J_L, gravity gradient for one Robot."""

    def __init__(self, robot: Robot) -> None:
        model = robot.model
        self.robot = robot
        self.E = robot.E
        self.parents = [int(i) for i in model.parents]
        self.idx_q = [model.joints[j].idx_q for j in range(model.njoints)]
        # Per joint (index 0, the universe, has no motion): placement, axis, kind, [a]× and [a]×².
        kinds = [("fixed", np.zeros(3))] + [joint_kind(model.joints[j]) for j in range(1, model.njoints)]
        self.R0 = [M.rotation.copy() for M in model.jointPlacements]
        self.t0 = [M.translation.copy() for M in model.jointPlacements]
        self.axis = [a for _, a in kinds]
        self.revolute = [kind == "revolute" for kind, _ in kinds]
        self.K = [_skew(a) for a in self.axis]
        self.K2 = [K @ K for K in self.K]
        self.supports = [set(model.supports[j]) - {0} for j in range(model.njoints)]
        self.gravity = np.array(model.gravity.linear)
        self._tip = self._frame(robot.tip_frame_id)
        self._bodies = [(j, model.inertias[j].mass, model.inertias[j].lever.copy())
                        for j in range(1, model.njoints) if model.inertias[j].mass > 0.0]
        self._subtree = [[k for k in range(1, model.njoints) if j in self.supports[k]]
                         for j in range(model.njoints)]
        cables = robot.cables
        # Each anchor as a point fixed to a joint: (joint, position in that joint's frame).
        self._anchors: list[tuple[int, np.ndarray]] = []
        if cables is not None:
            for slot, xyz in zip(cables.anchor_slot, cables.anchor_xyz, strict=True):
                j, Rf, tf = self._frame(cables.frame_ids[slot])
                self._anchors.append((j, Rf @ xyz + tf))
            self._segments = self._cable_terms()

    def _frame(self, frame_id: int) -> tuple[int, np.ndarray, np.ndarray]:
        f = self.robot.model.frames[frame_id]
        return f.parentJoint, f.placement.rotation.copy(), f.placement.translation.copy()

    # --- placements -------------------------------------------------------------------------

    def placements(self, Q: np.ndarray, joints: int | None = None) -> BatchState:
        """Joint placements for Q (N, n); `joints` stops after that many joints (tip-only paths)."""
        Q = np.asarray(Q, float)
        Qu = Q @ self.E.T
        N, nj = len(Q), len(self.parents) if joints is None else joints
        R = [np.broadcast_to(np.eye(3), (N, 3, 3))]
        p = [np.zeros((N, 3))]
        z = [np.zeros((N, 3))]
        for j in range(1, nj):
            i = self.parents[j]
            theta = Qu[:, self.idx_q[j]]
            B = _rmul(R[i], self.R0[j])
            z.append(_apply(B, self.axis[j]))
            pj = p[i] + _apply(R[i], self.t0[j])
            if self.revolute[j]:
                s, c = np.sin(theta)[:, None, None], np.cos(theta)[:, None, None]
                Rj = B + s * _rmul(B, self.K[j]) + (1.0 - c) * _rmul(B, self.K2[j])
            else:
                Rj = B
                pj = pj + z[j] * theta[:, None]
            R.append(Rj)
            p.append(pj)
        return BatchState(Q, R, p, z)

    def frame_positions(self, st: BatchState, frame_id: int, xyz: np.ndarray | None = None) -> np.ndarray:
        """Base-frame positions (N, 3) of a point fixed to a frame (its origin by default)."""
        j, Rf, tf = self._frame(frame_id)
        local = tf if xyz is None else tf + Rf @ np.asarray(xyz, float)
        return st.p[j] + _apply(st.R[j], local)

    def point_jacobian(self, st: BatchState, joint: int, x: np.ndarray) -> np.ndarray:
        """(N, 3, n) Jacobian in q of points x (N, 3) rigidly attached to `joint`."""
        Ju = np.zeros((len(x), 3, self.E.shape[0]))
        for j in self.supports[joint]:
            col = cross(st.z[j], x - st.p[j]) if self.revolute[j] else st.z[j]
            Ju[:, :, self.idx_q[j]] = col
        return Ju @ self.E

    # --- tip --------------------------------------------------------------------------------

    def tip_base(self, st: BatchState) -> np.ndarray:
        """Tip positions (N, 3) in the base frame."""
        j, _, tf = self._tip
        return st.p[j] + _apply(st.R[j], tf)

    def tip_axis_base(self, st: BatchState) -> np.ndarray:
        """The tip frame's +Z (the probe axis) (N, 3) in the base frame."""
        j, Rf, _ = self._tip
        return _apply(st.R[j], Rf[:, 2])

    def tip_positions(self, st: BatchState) -> np.ndarray:
        """Tip positions in the world (N, 3) (the robot's mount applied)."""
        x = self.tip_base(st)
        M = self.robot.mount
        return x @ M.rotation.T + M.translation

    def tip_jacobians(self, st: BatchState) -> np.ndarray:
        """Base-frame position Jacobians of the tip (N, 3, n)."""
        return self.point_jacobian(st, self._tip[0], self.tip_base(st))

    def tip_and_sigma(self, Q: np.ndarray, chunk: int = DEFAULT_CHUNK) -> tuple[np.ndarray, np.ndarray]:
        """Tip positions (N, 3) and σmin (N,) for Q (N, n), in chunks."""
        tips, sig = [], []
        for start in range(0, len(Q), chunk):
            st = self.placements(Q[start : start + chunk])
            tips.append(self.tip_positions(st))
            sig.append(singular_values(self.tip_jacobians(st))[:, -1])
        return np.concatenate(tips), np.concatenate(sig)

    def tip_positions_only(self, Q: np.ndarray, chunk: int = DEFAULT_CHUNK) -> np.ndarray:
        upto = self._tip[0] + 1
        return np.concatenate([self.tip_positions(self.placements(Q[s : s + chunk], upto))
                               for s in range(0, len(Q), chunk)])

    # --- cables and gravity -----------------------------------------------------------------

    def _cable_terms(self) -> list[tuple[int, int, int, list[tuple[int, int, float]]]]:
        """Per segment (a, b, cable, [(joint, anchor, ±1)]): the joints that change its length.

        A joint moving both anchors moves them rigidly, so only the symmetric difference of the
        two anchors' supports contributes, each by ±z_j·((x - p_j) × u) (revolute) or ±z_j·u.
        """
        cables = self.robot.cables
        terms = []
        for a, b, c in zip(cables.seg_a, cables.seg_b, cables.seg_cable, strict=True):
            sa, sb = self.supports[self._anchors[a][0]], self.supports[self._anchors[b][0]]
            joints = [(j, int(b), 1.0) for j in sorted(sb - sa)]
            joints += [(j, int(a), -1.0) for j in sorted(sa - sb)]
            terms.append((int(a), int(b), int(c), joints))
        return terms

    def anchor_positions(self, st: BatchState) -> list[np.ndarray]:
        """Base-frame positions of every cable anchor, one (N, 3) array per anchor."""
        N = len(st.q)
        return [st.p[j] + (st.R[j].reshape(-1, 3) @ local).reshape(N, 3) for j, local in self._anchors]

    def _segment_geometry(self, st: BatchState) -> tuple[list[np.ndarray], ...]:
        """Anchor positions, and per segment its length (N,) and unit direction (N, 3)."""
        x = self.anchor_positions(st)
        lengths, units = [], []
        for a, b, _, _ in self._segments:
            d = x[b] - x[a]
            length = np.sqrt(np.einsum("ni,ni->n", d, d))
            lengths.append(length)
            units.append(d / length[:, None])
        return x, lengths, units

    def cable_lengths_and_jacobian(self, st: BatchState) -> tuple[np.ndarray, np.ndarray]:
        """L (N, m) and J_L (N, m, n) for the robot's cables."""
        return self._cable_system(st, *self._segment_geometry(st))

    def _cable_system(self, st: BatchState, x: list[np.ndarray], lengths: list[np.ndarray],
                      units: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        N, m = len(st.q), len(self.robot.cables)
        L = np.zeros((N, m))
        J_u = np.zeros((N, m, self.E.shape[0]))
        for (_, _, c, joints), length, u in zip(self._segments, lengths, units, strict=True):
            L[:, c] += length
            for j, anchor, sign in joints:
                row = (triple(st.z[j], x[anchor] - st.p[j], u) if self.revolute[j]
                       else np.einsum("ni,ni->n", st.z[j], u))
                J_u[:, c, self.idx_q[j]] += sign * row
        # Arcs on sheaves: r (θ0 + sign q_k), a constant sign · r in column k (cables.py).
        cables = self.robot.cables
        return L + cables.wrap_lengths(st.q), J_u @ self.E + cables.wrap_jacobian

    def balance_system(self, st: BatchState, force_world: np.ndarray | None = None
                       ) -> tuple[np.ndarray, np.ndarray]:
        """(J_L (N, m, n), rhs (N, n)) of the statics, as `statics.balance_system` for each row:
        `balance_jacobian` and the loads, gravity's and the tip force's (world frame)."""
        rhs = self.gravity_rhs(st)
        if force_world is not None:
            unit, e = split_magnitude(np.asarray(force_world, float))
            rhs += unscale(self.force_rhs(st, self.robot.mount.rotation.T @ unit), e)
        return self.balance_jacobian(st), rhs

    def balance_jacobian(self, st: BatchState) -> np.ndarray:
        """J_L (N, m, n) of the statics: the cable Jacobian, a ball joint's columns as the cables'
        moments about its centre. It does not depend on the mount.

        Wraps keep their constant columns: they are never on a ball's coordinates (cables.py)."""
        x, lengths, units = self._segment_geometry(st)
        _, J_L = self._cable_system(st, x, lengths, units)
        for ball, moved in zip(self.robot.ball_joints, self.robot.ball_anchor_masks, strict=True):
            cols, centre = list(ball.coords), st.p[ball.joints[0]]
            J_L[:, :, cols] = 0.0
            for (a, b, c, _), u in zip(self._segments, units, strict=True):
                if moved[a] == moved[b]:
                    continue  # both anchors turn with the ball, or neither: the length stays
                sign, anchor = (1.0, b) if moved[b] else (-1.0, a)
                J_L[:, c, cols] += sign * cross(x[anchor] - centre, u)
        return J_L

    def gravity_rhs(self, st: BatchState) -> np.ndarray:
        """Gravity's load (N, n) on the statics' rows (a ball joint's: its torque about the centre)."""
        rhs = -self.gravity_gradient(st)
        for ball in self.robot.ball_joints:
            S, M = self._mass_moment(st, ball.moved)
            rhs[:, list(ball.coords)] = cross(S - M * st.p[ball.joints[0]], self.gravity)
        return rhs

    def force_rhs(self, st: BatchState, force_base: np.ndarray) -> np.ndarray:
        """The load (N, n) of a force at the tip, one for all (3,) or one per row (N, 3), in the
        base frame: J_tipᵀ F (a ball joint's rows: the force's torque about its centre). Linear
        in the force, not scaled."""
        J = self.tip_jacobians(st)
        rhs = np.einsum("nij,ni->nj", J, np.broadcast_to(force_base, (len(J), 3)))
        tip = self.tip_base(st)
        for ball in self.robot.ball_joints:
            rhs[:, list(ball.coords)] = cross(tip - st.p[ball.joints[0]], force_base)
        return rhs

    def _mass_moment(self, st: BatchState, joints: frozenset[int]) -> tuple[np.ndarray, float]:
        """Σ m_k c_k (N, 3) and Σ m_k over the bodies of `joints`."""
        bodies = [(j, m, lever) for j, m, lever in self._bodies if j in joints]
        S = sum(m * (st.p[j] + _apply(st.R[j], lever)) for j, m, lever in bodies)
        return S, sum(m for _, m, _ in bodies)

    def gravity_gradient(self, st: BatchState) -> np.ndarray:
        """∇V (N, n): Σ over bodies k of -m_k gᵀ ∂c_k/∂q, grouped per joint through subtree sums."""
        N, nj = len(st.q), len(self.parents)
        mass_moment = np.zeros((N, nj, 3))  # Σ m_k c_k over bodies of joint j
        mass = np.zeros(nj)
        for j, m, lever in self._bodies:
            mass_moment[:, j] = m * (st.p[j] + _apply(st.R[j], lever))
            mass[j] = m
        g = self.gravity
        grad_u = np.zeros((N, self.E.shape[0]))
        for j in range(1, nj):
            sub = self._subtree[j]
            S, M = mass_moment[:, sub].sum(axis=1), mass[sub].sum()
            if self.revolute[j]:
                grad_u[:, self.idx_q[j]] = -cross(st.z[j], S - M * st.p[j]) @ g
            else:
                grad_u[:, self.idx_q[j]] = -M * (st.z[j] @ g)
        return grad_u @ self.E


def singular_values(J: np.ndarray) -> np.ndarray:
    """Singular values (N, 3), descending, of position Jacobians (N, 3, n) via eig of J Jᵀ."""
    ev = np.linalg.eigvalsh(J @ np.swapaxes(J, 1, 2))
    return np.sqrt(np.clip(ev[:, ::-1], 0.0, None))
