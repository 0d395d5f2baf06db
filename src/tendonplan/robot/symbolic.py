"""CasADi expressions of a Pinocchio kinematic tree in the robot's actuated coordinates.

PyPI's `pin` ships without `pinocchio.casadi`, so the expressions are built here from the
model's joint placements, joint axes, frames and inertias. Coordinates are the actuated q,
with the URDF joint values `q_urdf = E q` (E constant); every expression is a function of q.
Supported joints: revolute and prismatic, aligned or unaligned (one coordinate each); fixed
joints are frames. The expressions are SX, so they can be composed into an NLP or wrapped
into `casadi.Function`s (and `.map`-ed for batches).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from itertools import pairwise
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np
import pinocchio as pin

from tendonplan.errors import RobotModelError
from tendonplan.robot.joints import joint_kind

if TYPE_CHECKING:
    from tendonplan.robot.model import Robot

Anchor = tuple[str, Sequence[float]]
"""A point fixed to a frame: (frame name, xyz in that frame, metres)."""


@dataclass(frozen=True)
class _Pose:
    """A rigid transform with SX entries: world point = R @ local + p."""

    R: ca.SX
    p: ca.SX

    def compose(self, R: ca.SX | np.ndarray, p: ca.SX | np.ndarray) -> _Pose:
        return _Pose(ca.mtimes(self.R, R), self.p + ca.mtimes(self.R, p))

    def apply(self, xyz: ca.SX | np.ndarray) -> ca.SX:
        return self.p + ca.mtimes(self.R, xyz)


def _skew(a: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _rotation(axis: np.ndarray, angle: ca.SX) -> ca.SX:
    """Rodrigues' formula, entry by entry, so zero coefficients leave structural zeros."""
    K = _skew(axis)
    K2 = K @ K
    s, c1 = ca.sin(angle), 1.0 - ca.cos(angle)
    R = ca.SX.zeros(3, 3)
    for i in range(3):
        for j in range(3):
            entry = ca.SX(1.0 if i == j else 0.0)
            if K[i, j] != 0.0:
                entry += K[i, j] * s
            if K2[i, j] != 0.0:
                entry += K2[i, j] * c1
            R[i, j] = entry
    return R


class SymbolicModel:
    """CasADi SX expressions of a pin.Model: frame poses, Jacobians, points, cables, gravity."""

    def __init__(self, model: pin.Model, E: np.ndarray | None = None) -> None:
        if model.nq != model.nv:
            raise RobotModelError("the symbolic model needs nq == nv (no continuous or free joints)")
        self.model = model
        self.E = np.eye(model.nq) if E is None else np.asarray(E, dtype=float)
        if self.E.ndim != 2 or self.E.shape[0] != model.nq:
            raise RobotModelError(f"E must have {model.nq} rows (model.nq), got shape {self.E.shape}")
        self.nq = self.E.shape[1]
        self.q = ca.SX.sym("q", self.nq)
        self._q_urdf = ca.mtimes(ca.DM(self.E), self.q)
        identity = _Pose(ca.SX.eye(3), ca.SX.zeros(3))
        self._kinds: list[tuple[str, np.ndarray]] = [("fixed", np.zeros(3))]
        self._local: list[_Pose] = [identity]  # parent joint frame -> joint frame, after motion
        for i in range(1, model.njoints):
            kind, axis = joint_kind(model.joints[i])
            x = self._q_urdf[model.joints[i].idx_q]
            revolute = kind == "revolute"
            motion = (_rotation(axis, x), np.zeros(3)) if revolute else (ca.SX.eye(3), axis * x)
            M = model.jointPlacements[i]
            self._kinds.append((kind, axis))
            self._local.append(identity.compose(M.rotation, M.translation).compose(*motion))
        self._relative: dict[tuple[int, int], _Pose] = {}
        self._poses = [self._pose_in(i, 0) for i in range(model.njoints)]

    def _pose_in(self, joint: int, ancestor: int) -> _Pose:
        """Pose of a joint frame in the frame of one of its ancestors (memoised)."""
        key = (joint, ancestor)
        if key not in self._relative:
            if joint == ancestor:
                self._relative[key] = _Pose(ca.SX.eye(3), ca.SX.zeros(3))
            else:
                up = self._pose_in(self.model.parents[joint], ancestor)
                self._relative[key] = up.compose(self._local[joint].R, self._local[joint].p)
        return self._relative[key]

    def _common_ancestor(self, a: int, b: int) -> int:
        support = set(self.model.supports[a])
        return next(j for j in reversed(self.model.supports[b]) if j in support)

    # ---- expressions -------------------------------------------------------------------

    def frame_id(self, frame: str) -> int:
        if not self.model.existFrame(frame):
            raise RobotModelError(f"frame {frame!r} is not in the model")
        return self.model.getFrameId(frame)

    def joint_pose(self, joint: int) -> tuple[ca.SX, ca.SX]:
        """(R, p): a joint frame's orientation and origin in the world (after its motion)."""
        return self._poses[joint].R, self._poses[joint].p

    def frame_pose(self, frame: str) -> tuple[ca.SX, ca.SX]:
        """(R, p): the frame's orientation and origin in the world."""
        f = self.model.frames[self.frame_id(frame)]
        pose = self._poses[f.parentJoint].compose(f.placement.rotation, f.placement.translation)
        return pose.R, pose.p

    def point(self, frame: str, xyz: Sequence[float]) -> ca.SX:
        """World position of the point `xyz` (frame coordinates) fixed to `frame`."""
        R, p = self.frame_pose(frame)
        return p + ca.mtimes(R, ca.DM(np.asarray(xyz, dtype=float)))

    def points(self, anchors: Sequence[Anchor]) -> ca.SX:
        """3 x k world positions of points fixed to frames."""
        return ca.horzcat(*(self.point(frame, xyz) for frame, xyz in anchors))

    def frame_jacobian(self, frame: str) -> ca.SX:
        """6 x nq Jacobian of the frame (linear; angular), Pinocchio's LOCAL_WORLD_ALIGNED, in q."""
        _, p = self.frame_pose(frame)
        angular = ca.SX.zeros(3, self.model.nq)
        j = self.model.frames[self.frame_id(frame)].parentJoint
        while j > 0:
            kind, axis = self._kinds[j]
            if kind == "revolute":
                # the joint axis is invariant under its own rotation, so the moved frame serves
                angular[:, self.model.joints[j].idx_q] = ca.mtimes(self._poses[j].R, axis)
            j = self.model.parents[j]
        return ca.vertcat(ca.jacobian(p, self.q), ca.mtimes(angular, ca.DM(self.E)))

    def position_jacobian(self, frame: str, xyz: Sequence[float] = (0.0, 0.0, 0.0)) -> ca.SX:
        """3 x nq Jacobian of the world position of a point fixed to `frame`."""
        return ca.jacobian(self.point(frame, xyz), self.q)

    def cable_lengths(self, cables: Sequence[Sequence[Anchor]]) -> ca.SX:
        """Length of each cable, a polyline of anchors: the sum of its segment lengths."""
        lengths = []
        for anchors in cables:
            if len(anchors) < 2:
                raise RobotModelError("a cable needs at least two anchors")
            lengths.append(sum(self._segment_length(a, b) for a, b in pairwise(anchors)))
        return ca.vertcat(*lengths) if lengths else ca.SX(0, 1)

    def _segment_length(self, a: Anchor, b: Anchor) -> ca.SX:
        # Measured in the deepest common ancestor of the two frames, so the expression depends
        # only on the joints between them (world coordinates would drag in the whole chain).
        fa, fb = (self.model.frames[self.frame_id(frame)] for frame, _ in (a, b))
        root = self._common_ancestor(fa.parentJoint, fb.parentJoint)
        ends = []
        for f, (_, xyz) in ((fa, a), (fb, b)):
            pose = self._pose_in(f.parentJoint, root)
            ends.append(pose.apply(f.placement.act(np.asarray(xyz, dtype=float))))
        return ca.norm_2(ends[1] - ends[0])

    def potential(self, g: ca.SX | None = None) -> ca.SX:
        """Gravity potential V(q) = -Σ m_i gᵀ c_i over the bodies (joules); g in the base frame,
        the model's own gravity unless given (a symbol makes the mount a parameter)."""
        g = ca.DM(np.asarray(self.model.gravity.linear, dtype=float)) if g is None else g
        V = ca.SX(0.0)
        for i in range(1, self.model.njoints):
            inertia = self.model.inertias[i]
            if inertia.mass != 0.0:
                V -= inertia.mass * ca.dot(g, self._poses[i].apply(inertia.lever))
        return V

    def mass_moment(self, joints: Iterable[int]) -> tuple[ca.SX, float]:
        """(Σ m_k c_k, Σ m_k) over the bodies of `joints`: their first mass moment and mass."""
        S, M = ca.SX.zeros(3), 0.0
        for j in joints:
            inertia = self.model.inertias[j]
            if inertia.mass != 0.0:
                S += inertia.mass * self._poses[j].apply(inertia.lever)
                M += inertia.mass
        return S, M

    def gravity(self, g: ca.SX | None = None) -> ca.SX:
        """Generalized gravity ∇V(q) = Eᵀ g_urdf(q), the torque that holds the arm still."""
        return ca.gradient(self.potential(g), self.q)

    # ---- functions ---------------------------------------------------------------------

    def function(self, name: str, outputs: dict[str, ca.SX]) -> ca.Function:
        """A casadi Function of q with the named outputs."""
        return ca.Function(name, [self.q], list(outputs.values()), ["q"], list(outputs))


@dataclass(frozen=True)
class RobotExpressions:
    """The SX expressions an IK or a planner needs for one robot, all in terms of `q`.

    The statics system is `balance_jacobianᵀ T = balance_load + balance_force F` (F the tip force
    in the world), as `statics.balance_system` writes it: the rows of a ball joint's coordinates
    are torques about its centre along the base axes, the others are virtual work in q.
    """

    q: ca.SX
    tip_position: ca.SX  # 3
    tip_rotation: ca.SX  # 3 x 3, columns the tip frame axes in the world
    position_jacobian: ca.SX  # 3 x n
    cable_lengths: ca.SX  # m
    cable_jacobian: ca.SX  # m x n
    gravity: ca.SX  # n, ∇V(q)
    balance_jacobian: ca.SX  # m x n: J_L with ball columns ∂L/∂ω about the ball centres
    balance_load: ca.SX  # n: -∇V, ball rows M (c_com - c) x g
    balance_force: ca.SX  # n x 3: Jᵀ, ball rows [r_tip]x R_mountᵀ
    model: SymbolicModel  # for further expressions in the same q (base frame, no mount)

    def functions(self) -> ca.Function:
        """One Function q -> (tip_position, tip_rotation, J, L, J_L, grad_V)."""
        outs = {
            "tip_position": self.tip_position,
            "tip_rotation": self.tip_rotation,
            "J": self.position_jacobian,
            "L": self.cable_lengths,
            "J_L": self.cable_jacobian,
            "grad_V": self.gravity,
        }
        return ca.Function("robot_kinematics", [self.q], list(outs.values()), ["q"], list(outs))

    def balance_function(self) -> ca.Function:
        """(q, F) -> (J_L, rhs) of the statics, as `statics.balance_system` returns them."""
        F = ca.SX.sym("F", 3)
        rhs = self.balance_load + ca.mtimes(self.balance_force, F)
        return ca.Function("balance", [self.q, F], [self.balance_jacobian, rhs], ["q", "F"],
                           ["J_L", "rhs"])


def robot_expressions(robot: Robot) -> RobotExpressions:
    """Expressions of a Robot's tip (in the world, through its mount), cables and gravity."""
    g = ca.DM(np.asarray(robot.model.gravity.linear, dtype=float))  # base frame (Robot sets it)
    return _expressions(robot, robot.mount, g)


def base_frame_expressions(robot: Robot, base_g: ca.SX) -> RobotExpressions:
    """The same in the arm's base frame, with gravity `base_g` (base frame) a symbol: the tip,
    its Jacobian and the tip force F are base-frame quantities, so one set of expressions serves
    every carrier pose (the pose only rotates the target, F and g into the base frame)."""
    return _expressions(robot, pin.SE3.Identity(), base_g)


def _expressions(robot: Robot, world_T_base: pin.SE3, base_g: ca.SX | ca.DM) -> RobotExpressions:
    sym = SymbolicModel(robot.model, robot.E)
    R_base, p_base = sym.frame_pose(robot.tip_frame)
    mount_R = ca.DM(world_T_base.rotation)
    p = ca.mtimes(mount_R, p_base) + ca.DM(world_T_base.translation)
    anchors = robot.cables.anchors if robot.cables is not None else ()
    L = sym.cable_lengths(anchors)
    if robot.cables is not None and robot.cables.wrap_cable.size:
        L = L + _wrap_lengths(robot, sym.q)
    J_L = ca.jacobian(L, sym.q) if L.numel() else ca.SX(0, sym.nq)
    J = ca.jacobian(p, sym.q)
    grad_V = sym.gravity(base_g)
    A, load, force = ca.SX(J_L), -grad_V, ca.SX(J.T)
    if robot.cables is not None and robot.ball_joints:
        x = [sym.point(frame, xyz) for cable in anchors for frame, xyz in cable]
        for ball, moved in zip(robot.ball_joints, robot.cables.moved_by(robot.ball_joints),
                               strict=True):
            cols = list(ball.coords)
            _, centre = sym.joint_pose(ball.joints[0])
            A[:, cols] = _torque_arms(robot, x, centre, moved)
            S, M = sym.mass_moment(ball.moved)
            load[cols] = ca.cross(S - M * centre, base_g)
            force[cols, :] = ca.mtimes(_skew_sx(p_base - centre), mount_R.T)
    return RobotExpressions(
        q=sym.q,
        tip_position=p,
        tip_rotation=ca.mtimes(mount_R, R_base),
        position_jacobian=J,
        cable_lengths=L,
        cable_jacobian=J_L,
        gravity=grad_V,
        balance_jacobian=A,
        balance_load=load,
        balance_force=force,
        model=sym,
    )


def _wrap_lengths(robot: Robot, q: ca.SX) -> ca.SX:
    """The arcs on sheaves per cable, r (θ0 + sign q_k) summed (routing.py): J_L gets sign · r
    from ca.jacobian, and the balance rows keep it (wraps are never on a ball's coordinates)."""
    cables = robot.cables
    assert cables is not None
    arcs = [ca.SX(0.0) for _ in range(len(cables))]
    for c, k, slope, offset in zip(cables.wrap_cable, cables.wrap_coordinate, cables.wrap_slope_m,
                                   cables.wrap_offset_m, strict=True):
        arcs[c] += float(offset) + float(slope) * q[int(k)]
    return ca.vertcat(*arcs)


def _skew_sx(a: ca.SX) -> ca.SX:
    """[a]x, so that [a]x b = a x b."""
    return ca.vertcat(
        ca.horzcat(0.0, -a[2], a[1]), ca.horzcat(a[2], 0.0, -a[0]), ca.horzcat(-a[1], a[0], 0.0)
    )


def _torque_arms(robot: Robot, x: list[ca.SX], centre: ca.SX, moved: np.ndarray) -> ca.SX:
    """∂L/∂ω (m x 3) of the anchors `moved` turning about `centre` (as `CableSet.torque_arms`)."""
    cables = robot.cables
    assert cables is not None
    rows = [ca.SX.zeros(1, 3) for _ in range(len(cables))]
    for a, b, c in zip(cables.seg_a, cables.seg_b, cables.seg_cable, strict=True):
        if moved[a] == moved[b]:
            continue  # both ends turn with the ball, or neither: the segment keeps its length
        d = x[b] - x[a]
        u = d / ca.norm_2(d)
        sign, k = (1.0, b) if moved[b] else (-1.0, a)
        rows[c] += sign * ca.cross(x[k] - centre, u).T
    return ca.vertcat(*rows)
