"""Cables as polylines of anchors fixed to frames, plus arcs on sheaves: L(q) and J_L = ∂L/∂q.

For a segment from anchor a to anchor b with unit direction u = (x_b - x_a) / |x_b - x_a|,
∂|x_b - x_a|/∂q = uᵀ (J_b - J_a), where the point Jacobian of an anchor at r = R_f xyz from the
origin of its frame f is J_lin,f - [r]× J_ang,f. A segment whose anchors sit on one body (frames
of one joint) keeps its length: its rows are exactly zero (not rounding noise) and it spans no
coordinate; it must not have length zero (no direction), which is refused here.

A wrap (routing.py) adds r (θ0 + sign · q_k) to its cable: a constant sign · r in column k of
J_L, and column k in the cable's structure. It lies on a sheave that a rigid turn of a whole
subtree carries along unchanged, so it adds nothing to the torque arms of a ball joint's rows
(`torque_arms`); wraps on a ball joint's own coordinates are refused (`refuse_ball_wraps`).
Nothing here knows a particular robot.
"""

from __future__ import annotations

from itertools import pairwise
from typing import TYPE_CHECKING

import numpy as np

from tendonplan.errors import RobotModelError
from tendonplan.robot.batch import cross
from tendonplan.robot.joints import joint_kind
from tendonplan.robot.routing import Routing, WrapSpec, wrap_complaint

if TYPE_CHECKING:
    from tendonplan.robot.joints import BallJoint
    from tendonplan.robot.model import KinematicState, Robot


def _skew_rows(r: np.ndarray) -> np.ndarray:
    """[r]× for each row of r (A, 3) -> (A, 3, 3)."""
    S = np.zeros((*r.shape[:-1], 3, 3))
    S[..., 0, 1], S[..., 0, 2] = -r[..., 2], r[..., 1]
    S[..., 1, 0], S[..., 1, 2] = r[..., 2], -r[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -r[..., 1], r[..., 0]
    return S


MIN_SEGMENT_M = 1e-9  # a straight segment on one body shorter than this has no direction


class CableSet:
    """The robot's cables: lengths, length Jacobian and which coordinates each cable spans."""

    def __init__(self, robot: Robot, names: list[str], anchors: list[list[tuple[str, np.ndarray]]],
                 wraps: list[list[WrapSpec]] | None = None) -> None:
        self.names = names
        self.anchors = anchors
        self.wraps = wraps or [[] for _ in names]
        frame_names = sorted({frame for cable in anchors for frame, _ in cable})
        for frame in frame_names:
            if not robot.model.existFrame(frame):
                raise RobotModelError(f"cable anchor frame {frame!r} is not in robot {robot.name!r}")
        self.frame_ids = [robot.model.getFrameId(f) for f in frame_names]
        slot = {f: i for i, f in enumerate(frame_names)}
        # Flat anchor table; segment s joins anchors seg_a[s] -> seg_b[s] and belongs to seg_cable[s].
        self.anchor_slot = np.array([slot[f] for cable in anchors for f, _ in cable])
        self.anchor_xyz = np.array([xyz for cable in anchors for _, xyz in cable], dtype=float)
        self._anchor_h = np.vstack([self.anchor_xyz.T, np.ones(len(self.anchor_xyz))])  # (4, A)
        self._anchor_index = np.arange(len(self.anchor_xyz))
        starts = np.cumsum([0] + [len(c) for c in anchors])
        self.seg_a = np.concatenate([np.arange(s, e - 1) for s, e in pairwise(starts)])
        self.seg_b = self.seg_a + 1
        self.seg_cable = np.concatenate([np.full(len(c) - 1, i) for i, c in enumerate(anchors)])
        self._one_segment_each = len(self.seg_cable) == len(anchors)
        self.anchor_joint = np.array([robot.model.frames[self.frame_ids[s]].parentJoint
                                      for s in self.anchor_slot])
        # Segments on one body: constant length, exactly zero rows.
        self.seg_rigid = self.anchor_joint[self.seg_a] == self.anchor_joint[self.seg_b]
        self._refuse_zero_segments(robot)
        self._set_wraps(robot)
        self.structure = self._structure(robot)

    @classmethod
    def from_routing(cls, robot: Robot, routing: Routing) -> CableSet:
        return cls(
            robot,
            [c.name for c in routing.cables],
            [[(a.frame, np.array(a.xyz, float)) for a in c.anchors] for c in routing.cables],
            [list(c.wraps) for c in routing.cables],
        )

    # --- checks at load ----------------------------------------------------------------------

    def _refuse_zero_segments(self, robot: Robot) -> None:
        """Two anchors of one body at one point: the segment has length zero at every q."""
        model = robot.model
        local = np.array([model.frames[self.frame_ids[s]].placement.act(xyz)
                          for s, xyz in zip(self.anchor_slot, self.anchor_xyz, strict=True)])
        gap = np.linalg.norm(local[self.seg_b] - local[self.seg_a], axis=1)
        for s in np.flatnonzero(self.seg_rigid & (gap < MIN_SEGMENT_M)):
            c = int(self.seg_cable[s])
            i = int(self.seg_a[s] - self.seg_a[self.seg_cable == c][0])
            frames = [model.frames[self.frame_ids[self.anchor_slot[k]]].name
                      for k in (self.seg_a[s], self.seg_b[s])]
            raise RobotModelError(
                f"routing cable {self.names[c]!r}: anchors[{i}] ({frames[0]}) and anchors[{i + 1}] "
                f"({frames[1]}) are one point of one body ({gap[s]:.3g} m apart): a zero-length "
                "segment has no direction")

    def _set_wraps(self, robot: Robot) -> None:
        """Flat wrap tables and their constant J_L, after checking each against the robot."""
        cable, index, coord, slope, offset = [], [], [], [], []
        for c, wraps in enumerate(self.wraps):
            for w, wrap in enumerate(wraps):
                where = f"routing cables[{c}].wraps[{w}]"
                # Limits from [robot] were checked at load; the URDF's (none in [robot]) here.
                found = wrap_complaint(wrap, self.names[c], robot.coordinate_names,
                                       robot.lower, robot.upper, "the URDF")
                if found is not None:
                    key, text, value = found
                    raise RobotModelError(f"{where}.{key} {text}, got {value!r}")
                k = robot.coordinate_names.index(wrap.coordinate)
                _check_sheave_coordinate(robot, k, f"{where}.coordinate", self.names[c])
                cable.append(c)
                index.append(w)
                coord.append(k)
                slope.append(wrap.sign * wrap.radius_m)  # ∂L/∂q_k, m/rad
                offset.append(wrap.radius_m * wrap.angle_at_zero_rad)  # the arc at q_k = 0, m
        self.wrap_cable = np.array(cable, int)
        self.wrap_index = np.array(index, int)  # position in its cable's wraps (for errors)
        self.wrap_coordinate = np.array(coord, int)
        self.wrap_slope_m = np.array(slope, float)
        self.wrap_offset_m = np.array(offset, float)
        self.wrap_jacobian = np.zeros((len(self), robot.nq))
        np.add.at(self.wrap_jacobian, (self.wrap_cable, self.wrap_coordinate), self.wrap_slope_m)

    def refuse_ball_wraps(self, balls: list[BallJoint], coordinate_names: list[str]) -> None:
        """A wrap on a ball joint's coordinate: its rows are torques about the centre, where a
        coordinate's arc has no fixed arm (and the coordinates are singular at θb = 0)."""
        in_ball = {k for ball in balls for k in ball.coords}
        for c, w, k in zip(self.wrap_cable, self.wrap_index, self.wrap_coordinate, strict=True):
            if k in in_ball:
                raise RobotModelError(
                    f"routing cables[{c}].wraps[{w}].coordinate {coordinate_names[k]!r} (cable "
                    f"{self.names[c]!r}) is a coordinate of a ball joint (three revolutes about one "
                    "centre), whose statics are torques about the centre: a sheave there is not "
                    "supported, put it on a joint of its own")

    # --- geometry ------------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self.names)

    def _structure(self, robot: Robot) -> np.ndarray:
        """Boolean (m, n): cable i can change length when coordinate j moves."""
        model = robot.model
        parents = [model.frames[fid].parentJoint for fid in self.frame_ids]
        supports = [set(model.supports[j]) for j in parents]
        S = np.zeros((len(self), robot.nq), dtype=bool)
        for a, b, c in zip(self.seg_a, self.seg_b, self.seg_cable, strict=True):
            joints = supports[self.anchor_slot[a]] ^ supports[self.anchor_slot[b]]
            for j in joints - {0}:
                S[c] |= robot.E[model.joints[j].idx_q] != 0.0
        S[self.wrap_cable, self.wrap_coordinate] = True
        return S

    def anchor_positions(self, state: KinematicState) -> np.ndarray:
        """World-of-base positions of all anchors, (A, 3)."""
        # Every frame transforms every anchor in one product; keep each anchor's own frame.
        oMf = state.frame_placements()
        H = np.array([oMf[f].homogeneous for f in self.frame_ids])
        return (H @ self._anchor_h)[self.anchor_slot, :3, self._anchor_index]

    def _segments(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = x[self.seg_b] - x[self.seg_a]
        return d, np.sqrt(np.einsum("ij,ij->i", d, d))

    def wrap_lengths(self, q: np.ndarray) -> np.ndarray:
        """The arcs on the sheaves, summed per cable (m,) for q (n,), or (N, m) for q (N, n)."""
        arcs = self.wrap_offset_m + self.wrap_slope_m * q[..., self.wrap_coordinate]
        out = np.zeros((*q.shape[:-1], len(self)))
        np.add.at(out, (..., self.wrap_cable), arcs)
        return out

    def lengths(self, state: KinematicState) -> np.ndarray:
        """L(q), one length per cable (m)."""
        _, seg_len = self._segments(self.anchor_positions(state))
        L = seg_len if self._one_segment_each else np.bincount(self.seg_cable, seg_len,
                                                                minlength=len(self))
        return L + self.wrap_lengths(state.q) if self.wrap_cable.size else L

    def lengths_and_jacobian(self, state: KinematicState) -> tuple[np.ndarray, np.ndarray]:
        """L(q) (m,) and J_L(q) = ∂L/∂q (m, n)."""
        R = np.array([state.placement(f).rotation for f in self.frame_ids])
        p = np.array([state.placement(f).translation for f in self.frame_ids])
        Jf = np.array([state.frame_jacobian(f) for f in self.frame_ids])  # (F, 6, n)
        s = self.anchor_slot
        r = np.einsum("aij,aj->ai", R[s], self.anchor_xyz)
        x = r + p[s]
        J_anchor = Jf[s, :3] - _skew_rows(r) @ Jf[s, 3:]  # (A, 3, n)
        d, seg_len = self._segments(x)
        u = d / seg_len[:, None]
        rows = np.einsum("si,sin->sn", u, J_anchor[self.seg_b] - J_anchor[self.seg_a])
        rows[self.seg_rigid] = 0.0  # u ⟂ (J_b - J_a) on one body; zero, not rounding
        J_L = self.wrap_jacobian.copy()
        np.add.at(J_L, self.seg_cable, rows)
        L = np.bincount(self.seg_cable, seg_len, minlength=len(self)) + self.wrap_lengths(state.q)
        return L, J_L

    def moved_by(self, balls: list[BallJoint]) -> list[np.ndarray]:
        """Per ball joint, which anchors (A,) it turns."""
        return [np.isin(self.anchor_joint, list(ball.moved)) for ball in balls]

    def torque_arms(self, anchors: np.ndarray, centre: np.ndarray, moved: np.ndarray) -> np.ndarray:
        """∂L/∂ω (m, 3): length change per rotation ω of the anchors `moved` about `centre`.

        A segment a -> b with unit u changes by uᵀ(ω × r_b - ω × r_a) = ωᵀ(r_b × u - r_a × u).
        Wraps add nothing: a rigid turn of the subtree leaves every joint angle but the ball's own
        unchanged, and wraps on those are refused (`refuse_ball_wraps`).
        """
        d, seg_len = self._segments(anchors)
        u = d / seg_len[:, None]
        r = anchors - centre
        arm = (cross(r[self.seg_b], u) * moved[self.seg_b, None]
               - cross(r[self.seg_a], u) * moved[self.seg_a, None])
        arm[self.seg_rigid] = 0.0  # r_b × u - r_a × u = d × u: zero, not rounding
        out = np.zeros((len(self), 3))
        np.add.at(out, self.seg_cable, arm)
        return out

    def jacobian(self, state: KinematicState) -> np.ndarray:
        return self.lengths_and_jacobian(state)[1]


def _check_sheave_coordinate(robot: Robot, k: int, key: str, cable: str) -> None:
    """Coordinate k must be the angle of one revolute URDF joint (q_urdf = ±q_k, alone): then a
    sheave on that joint turns by exactly ±q_k and the arc is r (θ0 + sign q_k)."""
    column = robot.E[:, k]
    rows = np.flatnonzero(column)
    joints = [j for j in range(1, robot.model.njoints) if robot.model.joints[j].idx_q in rows]
    names = ", ".join(robot.model.names[j] for j in joints)
    alone = (len(rows) == 1 and abs(column[rows[0]]) == 1.0
             and np.count_nonzero(robot.E[rows[0]]) == 1)
    if not alone:
        raise RobotModelError(
            f"{key} {robot.coordinate_names[k]!r} (cable {cable!r}) drives URDF joint(s) {names} "
            "with factors other than one ±1 alone: a sheave turns with one revolute joint, so its "
            "coordinate must be that joint's angle (q_urdf = ±q)")
    if joint_kind(robot.model.joints[joints[0]])[0] != "revolute":
        raise RobotModelError(f"{key} {robot.coordinate_names[k]!r} (cable {cable!r}) drives "
                              f"{names}, a prismatic joint: a sheave needs a revolute one")
