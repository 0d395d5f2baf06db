"""The independent checker's arm: kinematics, cable anchors and statics of its own.

Pinocchio on a copy of the robot's model (FK, Jacobians, RNEA) and the statics written as torques
about each ball joint's centre and solved with HiGHS (plan/check.py, module docstring, for the
equations). Nothing here calls the planner's BatchKinematics, CableSet or tension solver.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin
from scipy.optimize import linprog

from tendonplan.errors import UserInputError
from tendonplan.robot.joints import joint_kind
from tendonplan.robot.model import STANDARD_GRAVITY

if TYPE_CHECKING:
    from tendonplan.robot import Robot

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
MAX_MINORS = 20_000  # C(m, r) beyond this is refused: the sign test would cost more than the LP
NOISE_REL = 1e-9  # a minor below this share of its rows' Hadamard bound is rounding, not a value
MINOR_CHUNK = 256  # samples whose minors are taken at once (256 × 120 of 7 × 7: 12 MB)
ROOT_STEPS = 60  # Illinois steps to a minor's root: superlinear, so far fewer are taken


class Arm:
    """Pinocchio on a copy of the robot's model, gravity of the mount; anchors from the robot file."""

    def __init__(self, robot: Robot, mount: pin.SE3, tip_force_world: np.ndarray | None) -> None:
        self.model = pin.Model(robot.model)
        # Gravity acts along world -Z; the model computes in its base frame.
        self.model.gravity = pin.Motion(mount.rotation.T @ np.array([0.0, 0.0, -STANDARD_GRAVITY]),
                                        np.zeros(3))
        self.data = self.model.createData()
        self.E = robot.E
        self.names = list(robot.coordinate_names)
        self.tip = self.model.getFrameId(robot.tip_frame)
        self.tip_joint = int(self.model.frames[self.tip].parentJoint)
        self.force = None if tip_force_world is None else mount.rotation.T @ tip_force_world
        cables = robot.routing.cables if robot.routing is not None and robot.cables is not None else []
        self.cable_names = [c.name for c in cables]
        self.m = len(cables)
        anchors = [(self.model.getFrameId(a.frame), np.array(a.xyz, float), c)
                   for c, cable in enumerate(cables) for a in cable.anchors]
        self.anchor_frame = np.array([f for f, _, _ in anchors], int)
        self.anchor_xyz = np.array([x for _, x, _ in anchors], float).reshape(-1, 3)
        self.anchor_cable = np.array([c for _, _, c in anchors], int)
        self.anchor_joint = [int(self.model.frames[int(f)].parentJoint) for f in self.anchor_frame]
        # Each frame is read once per state; anchors index into the frames they are fixed to.
        self._frames = sorted({int(f) for f in self.anchor_frame})
        self._slot = np.array([self._frames.index(int(f)) for f in self.anchor_frame], int)
        self._has_next = np.append(self.anchor_cable[1:] == self.anchor_cable[:-1], False)
        self._has_prev = np.insert(self.anchor_cable[1:] == self.anchor_cable[:-1], 0, False)
        self.one_hot = np.eye(max(self.m, 1))[self.anchor_cable][:, : self.m]  # (A, m)
        self.sheaves = [sheave_of(self.model, self.E, self.names, c, w)
                        for c, cable in enumerate(cables) for w in cable.wraps]
        self.balance = Balance(self, robot) if self.m else None

    def qu(self, q: np.ndarray) -> np.ndarray:
        return self.E @ q

    def kinematics(self, q: np.ndarray) -> None:
        """Joint placements, world-frame joint Jacobians and frame placements at q."""
        pin.computeJointJacobians(self.model, self.data, self.qu(q))
        pin.updateFramePlacements(self.model, self.data)

    def sigma_min(self) -> float:
        """σmin of the tip's 3×n position Jacobian in q (after `kinematics`)."""
        J = pin.getFrameJacobian(self.model, self.data, self.tip, LWA).reshape(6, -1)[:3] @ self.E
        return float(np.linalg.svd(J, compute_uv=False)[-1])

    def anchors_from(self, R: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Anchor positions (..., A, 3) from their frames' rotations (..., F, 3, 3) and
        translations (..., F, 3)."""
        s = self._slot
        return np.einsum("...aij,aj->...ai", R[..., s, :, :], self.anchor_xyz) + p[..., s, :]

    def lengths_from(self, x: np.ndarray) -> np.ndarray:
        """Cable lengths (..., m) along the anchors (..., A, 3), without the sheaves' arcs."""
        seg = np.linalg.norm(x[..., 1:, :] - x[..., :-1, :], axis=-1)
        joined = self._has_next[:-1]
        return seg[..., joined] @ self.one_hot[:-1][joined]

    def lengths(self, q: np.ndarray) -> np.ndarray:
        return self.lengths_many(q[None])[0]

    def lengths_many(self, Q: np.ndarray) -> np.ndarray:
        """Cable lengths (N, m) at each row of Q (N, n): FK state by state, the rest at once."""
        F = len(self._frames)
        R, p = np.empty((len(Q), F, 3, 3)), np.empty((len(Q), F, 3))
        for n, q in enumerate(Q):
            pin.framesForwardKinematics(self.model, self.data, self.qu(q))
            for i, f in enumerate(self._frames):
                M = self.data.oMf[f]
                R[n, i], p[n, i] = M.rotation, M.translation
        L = self.lengths_from(self.anchors_from(R, p))
        qu = Q @ self.E.T
        for sh in self.sheaves:
            L[:, sh.cable] += sh.radius_m * (sh.angle_at_zero_rad + sh.sign * sh.factor * qu[:, sh.idx_q])
        return L

    def pulls(self, x: np.ndarray) -> np.ndarray:
        """(..., A, 3): the force on each anchor per newton of its cable's tension, u_next − u_prev."""
        d = x[..., 1:, :] - x[..., :-1, :]
        u = d / np.maximum(np.linalg.norm(d, axis=-1), 1e-300)[..., None]
        f = np.zeros_like(x)
        f[..., self._has_next, :] += u[..., self._has_next[:-1], :]
        f[..., self._has_prev, :] -= u[..., self._has_prev[1:], :]
        return f

    def poses(self, Q: np.ndarray) -> Poses:
        """What the statics read of Pinocchio at each row of Q (N, n), one `kinematics` each."""
        N, F, nj = len(Q), len(self._frames), self.model.njoints
        out = Poses(np.empty((N, F, 3, 3)), np.empty((N, F, 3)), np.empty((N, 3)),
                    np.empty((N, nj, 3, 3)), np.empty((N, nj, 3)), np.empty((N, 6, self.model.nv)))
        for n, q in enumerate(Q):
            self.kinematics(q)
            data = self.data
            for i, f in enumerate(self._frames):
                out.frame_R[n, i], out.frame_p[n, i] = data.oMf[f].rotation, data.oMf[f].translation
            for j, M in enumerate(data.oMi):
                out.joint_R[n, j], out.joint_p[n, j] = M.rotation, M.translation
            out.tip_p[n] = data.oMf[self.tip].translation
            out.J[n] = data.J
        return out


@dataclass(frozen=True)
class Poses:
    """Per state (leading axis N): the anchors' frames, the tip, every joint, the joint Jacobians."""

    frame_R: np.ndarray  # (N, F, 3, 3), the frames anchors are fixed to (Arm._frames)
    frame_p: np.ndarray  # (N, F, 3)
    tip_p: np.ndarray  # (N, 3)
    joint_R: np.ndarray  # (N, njoints, 3, 3), Pinocchio's oMi
    joint_p: np.ndarray  # (N, njoints, 3)
    J: np.ndarray  # (N, 6, nv), world-frame joint Jacobians (data.J)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b over the last axis (length 3), as np.cross gives, without its axis handling, which
    was a tenth of the checker's time at six small products a sample."""
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


@dataclass(frozen=True)
class Sheave:
    """A cable's arc on a sheave that turns with one URDF joint (its value is `factor`·q_k)."""

    cable: int
    joint: int
    idx_q: int
    idx_v: int
    factor: float  # ±1: q_k = factor · q_urdf[idx_q]
    sign: float
    radius_m: float
    angle_at_zero_rad: float

    def torque_per_n(self) -> float:
        """N·m per newton on the joint's child (the parent gets the opposite): −∂arc/∂q_urdf."""
        return -self.sign * self.factor * self.radius_m


def sheave_of(model: pin.Model, E: np.ndarray, names: list[str], cable: int, wrap: Any) -> Sheave:
    """The sheave of one routing wrap: the URDF joint that coordinate alone drives."""
    k = names.index(wrap.coordinate)
    [row] = np.flatnonzero(E[:, k])  # the Robot refused a coordinate driving more than one joint
    joint = next(j for j in range(1, model.njoints) if model.joints[j].idx_q == row)
    return Sheave(cable, joint, int(row), int(model.joints[joint].idx_v), float(E[row, k]),
                   float(wrap.sign), float(wrap.radius_m), float(wrap.angle_at_zero_rad))


class Balance:
    """The rows of the dynamics' balance: A T + tip = required(q̈), ball rows about their centres."""

    def __init__(self, arm: Arm, robot: Robot) -> None:
        model = arm.model
        self.arm = arm
        self.balls = []
        for ball in robot.ball_joints:
            moved = np.isin(arm.anchor_joint, list(ball.moved))
            self.balls.append((ball.joints[0], list(ball.coords), moved, arm.tip_joint in ball.moved))
        self.ball_joints = [ball.moved for ball in robot.ball_joints]
        in_ball = {c for _, coords, _, _ in self.balls for c in coords}
        self.free = [i for i in range(len(arm.names)) if i not in in_ball]
        # Which anchors (and the tip) each URDF joint moves: its subtree.
        nv = model.nv
        self.v_of_joint = {j: model.joints[j].idx_v for j in range(1, model.njoints)}
        self.moves = np.zeros((nv, len(arm.anchor_joint)))
        self.moves_tip = np.zeros(nv)
        for j, v in self.v_of_joint.items():
            self.moves[v] = [j in model.supports[a] for a in arm.anchor_joint]
            self.moves_tip[v] = j in model.supports[arm.tip_joint]
        self.rows_names = ([f"{model.names[j1]} ball {axis}" for j1, _, _, _ in self.balls
                            for axis in "xyz"] + [arm.names[i] for i in self.free])

    def at(self, q: np.ndarray, dq: np.ndarray, accelerations: list[np.ndarray]
           ) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
        """(A, tip, [required at each q̈]) at one state: A T + tip = required is the balance."""
        A, tip, required = self.at_many(q[None], dq[None], [ddq[None] for ddq in accelerations])
        return A[0], tip[0], [r[0] for r in required]

    def at_many(self, Q: np.ndarray, dQ: np.ndarray, accelerations: list[np.ndarray]
                ) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
        """`at` for every row of Q and dQ (N, n), each acceleration (N, n): A (N, rows, m), tip
        (N, rows) and required (N, rows). Pinocchio state by state, the algebra at once."""
        poses = self.arm.poses(Q)
        A, tip = self._supplied(poses)
        return A, tip, [self._required(Q, dQ, ddQ, poses) for ddQ in accelerations]

    def _required(self, Q: np.ndarray, dQ: np.ndarray, ddQ: np.ndarray, poses: Poses) -> np.ndarray:
        """What the joints must transmit for the motion (RNEA): ball moments, then Eᵀ τ rows."""
        arm = self.arm
        out = np.empty((len(Q), len(self.rows_names)))
        nb = 3 * len(self.balls)
        for n in range(len(Q)):
            tau = pin.rnea(arm.model, arm.data, arm.qu(Q[n]), arm.E @ dQ[n], arm.E @ ddQ[n])
            # RNEA's wrenches are local and it does not update oMi: turn them by the poses'.
            for b, (j1, _, _, _) in enumerate(self.balls):
                out[n, 3 * b:3 * b + 3] = poses.joint_R[n, j1] @ arm.data.f[j1].angular
            out[n, nb:] = arm.E[:, self.free].T @ tau
        return out

    def _supplied(self, poses: Poses) -> tuple[np.ndarray, np.ndarray]:
        """(A (N, rows, m), tip (N, rows)): what unit tensions and the tip give at each state."""
        arm = self.arm
        x = arm.anchors_from(poses.frame_R, poses.frame_p)  # (N, A, 3)
        f = arm.pulls(x)
        tip_x = poses.tip_p
        force = arm.force if arm.force is not None else np.zeros(3)
        couples = self._sheave_couples(poses)  # per sheave, world torque (N, 3) on its joint's child
        blocks, tips = [], []
        for (j1, _, moved, tip_moved), joints in zip(self.balls, self.ball_joints, strict=True):
            c = poses.joint_p[:, j1]  # (N, 3)
            arms = cross(x - c[:, None], f) * moved[:, None]
            block = np.einsum("nak,am->nkm", arms, arm.one_hot)
            for sh, couple in zip(arm.sheaves, couples, strict=True):
                # the child's torque counts if the subtree holds the child, the parent's if the parent
                held = (sh.joint in joints) - (int(arm.model.parents[sh.joint]) in joints)
                block[:, :, sh.cable] += held * couple
            blocks.append(block)
            tips.append(cross(tip_x - c, force) if tip_moved else np.zeros_like(tip_x))
        # A joint's power under a force F at x: v₀·F + ω·(x × F), (v₀; ω) its world Jacobian column.
        wrench = np.concatenate([f, cross(x, f)], axis=-1)  # (N, A, 6)
        per_joint = (np.einsum("nsv,nas->nva", poses.J, wrench) * self.moves) @ arm.one_hot  # (N, nv, m)
        for sh in arm.sheaves:  # a couple between parent and child powers its own joint only
            per_joint[:, sh.idx_v, sh.cable] += sh.torque_per_n()
        tip_wrench = np.concatenate([np.broadcast_to(force, tip_x.shape), cross(tip_x, force)], axis=-1)
        tip_power = np.einsum("nsv,ns->nv", poses.J, tip_wrench) * self.moves_tip
        E_free = arm.E[:, self.free]
        A = np.concatenate([*blocks, E_free.T @ per_joint], axis=1)
        tip = np.concatenate([*tips, tip_power @ E_free], axis=1)
        return A, tip

    def _sheave_couples(self, poses: Poses) -> list[np.ndarray]:
        """Per sheave, the world torque (N, 3) per newton on its joint's child, about its axis."""
        arm, out = self.arm, []
        for sh in arm.sheaves:
            axis = poses.joint_R[:, sh.joint] @ joint_kind(arm.model.joints[sh.joint])[1]
            out.append(sh.torque_per_n() * axis)
        return out


def min_residuals(e: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row n of e and d (N, r): min over λ in [0, 1] of max_i |e_i − λ d_i| and its λ (exact:
    a convex piecewise-linear function of λ is least at a breakpoint or an end)."""
    i, j = np.triu_indices(e.shape[1], 1)
    ends = np.broadcast_to([0.0, 1.0], (len(e), 2))
    with np.errstate(divide="ignore", invalid="ignore"):
        cand = np.concatenate([ends, e / d, (e[:, i] - e[:, j]) / (d[:, i] - d[:, j]),
                               (e[:, i] + e[:, j]) / (d[:, i] + d[:, j])], axis=1)  # (N, K)
        values = np.abs(e[:, None, :] - cand[:, :, None] * d[:, None, :]).max(axis=2)
    values[~(np.isfinite(cand) & (cand >= 0.0) & (cand <= 1.0))] = np.inf
    k = np.argmin(values, axis=1)
    rows = np.arange(len(e))
    return values[rows, k], cand[rows, k]


def lp_margin(A: np.ndarray, b_lo: np.ndarray, d: np.ndarray, tmin: float, tmax: float
               ) -> tuple[float | None, str]:
    """HiGHS: the largest common margin t of T_min + t ≤ T ≤ T_max − t with A T = b_lo + λ d for
    some λ in [0, 1], or None and HiGHS's word when it finds none (the balance has no solution)."""
    m = A.shape[1]
    # x = [T (m), λ, t]; maximise t.
    c = np.zeros(m + 2)
    c[-1] = -1.0
    eye = np.eye(m)
    A_ub = np.block([[-eye, np.zeros((m, 1)), np.ones((m, 1))], [eye, np.zeros((m, 1)), np.ones((m, 1))]])
    b_ub = np.concatenate([np.full(m, -tmin), np.full(m, tmax)])
    A_eq = np.hstack([A, -d[:, None], np.zeros((len(d), 1))])
    bounds = [(None, None)] * m + [(0.0, 1.0), (None, (tmax - tmin) / 2)]
    res = linprog(c, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_lo, bounds=bounds, method="highs")
    return (float(res.x[-1]), "") if res.status == 0 else (None, str(res.message))


class BalanceMinors:
    """Every r × r minor of the balance matrix A (r rows, m cables) over the Hadamard bound of A's
    rows (plan/check.py, module docstring, "Between samples")."""

    def __init__(self, rows: int, cables: int, robot_name: str) -> None:
        count = math.comb(cables, rows) if 0 < rows <= cables else 0
        if count > MAX_MINORS:
            raise UserInputError(f"robot {robot_name!r}: the checker's test between samples needs "
                                 f"C({cables}, {rows}) = {count} minors of its balance (at most "
                                 f"{MAX_MINORS})")
        self.subsets = np.array(list(itertools.combinations(range(cables), rows)), int
                                ).reshape(count, rows)

    def __call__(self, A: np.ndarray) -> np.ndarray:
        """(N, S) scaled minors of A (N, r, m); |value| ≤ NOISE_REL counts as 0."""
        out = np.zeros((len(A), len(self.subsets)))
        if not len(self.subsets):
            return out
        # In chunks: the square blocks of a whole trajectory (12 k samples, 120 minors of 7 × 7)
        # would take half a gigabyte at once.
        for start in range(0, len(A), MINOR_CHUNK):
            part = A[start:start + MINOR_CHUNK]
            square = np.moveaxis(part[:, :, self.subsets], 2, 1)  # (n, S, r, r)
            bound = np.prod(np.linalg.norm(part, axis=2), axis=1)
            out[start:start + MINOR_CHUNK] = np.linalg.det(square) / np.maximum(bound, 1e-300)[:, None]
        return np.where(np.abs(out) > NOISE_REL, out, 0.0)

    def crossings(self, values: np.ndarray, at: Callable[[int, float], np.ndarray]
                  ) -> list[tuple[int, float, tuple[int, ...]]]:
        """(k, s, cables): where a minor is nonzero of opposite signs at samples k and k + 1, its
        root at the fraction s of the way, found on `at(k, s)` (the minors there). One entry per
        distinct root: the minors that share a factor share its root."""
        out: dict[tuple[int, float], tuple[int, float, tuple[int, ...]]] = {}
        for k, j in zip(*np.nonzero(values[:-1] * values[1:] < 0.0), strict=True):
            s = illinois(lambda s, k=int(k), j=int(j): float(at(k, s)[j]), values[k, j], values[k + 1, j])
            out.setdefault((int(k), round(s, 9)), (int(k), s, tuple(self.subsets[j].tolist())))
        return list(out.values())


def illinois(f: Callable[[float], float], f_lo: float, f_hi: float) -> float:
    """A root in (0, 1) of f, f(0) = f_lo and f(1) = f_hi of opposite signs: regula falsi with the
    Illinois halving, which keeps it from creeping in from one side."""
    lo, hi, side, s = 0.0, 1.0, 0, 0.5
    for _ in range(ROOT_STEPS):
        s = (lo * f_hi - hi * f_lo) / (f_hi - f_lo)
        value = f(s)
        if value == 0.0 or hi - lo < 1e-12:
            break
        if (value < 0.0) == (f_lo < 0.0):
            lo, f_lo = s, value
            f_hi = f_hi / 2 if side == -1 else f_hi
            side = -1
        else:
            hi, f_hi = s, value
            f_lo = f_lo / 2 if side == 1 else f_lo
            side = 1
    return s
