"""Cables as polylines of anchors fixed to frames: lengths L(q) and the Jacobian J_L = ∂L/∂q.

For a segment from anchor a to anchor b with unit direction u = (x_b - x_a) / |x_b - x_a|,
∂|x_b - x_a|/∂q = uᵀ (J_b - J_a), where the point Jacobian of an anchor at r = R_f xyz from the
origin of its frame f is J_lin,f - [r]× J_ang,f. Nothing here knows a particular robot.
"""

from __future__ import annotations

from itertools import pairwise
from typing import TYPE_CHECKING

import numpy as np

from tendonplan.errors import RobotModelError
from tendonplan.robot.batch import cross
from tendonplan.robot.routing import Routing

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


class CableSet:
    """The robot's cables: lengths, length Jacobian and which coordinates each cable spans."""

    def __init__(self, robot: Robot, names: list[str], anchors: list[list[tuple[str, np.ndarray]]]):
        self.names = names
        self.anchors = anchors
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
        self.structure = self._structure(robot)

    @classmethod
    def from_routing(cls, robot: Robot, routing: Routing) -> CableSet:
        return cls(
            robot,
            [c.name for c in routing.cables],
            [[(a.frame, np.array(a.xyz, float)) for a in c.anchors] for c in routing.cables],
        )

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

    def lengths(self, state: KinematicState) -> np.ndarray:
        """L(q), one length per cable (m)."""
        _, seg_len = self._segments(self.anchor_positions(state))
        if self._one_segment_each:
            return seg_len
        return np.bincount(self.seg_cable, seg_len, minlength=len(self))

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
        J_L = np.zeros((len(self), state.robot.nq))
        np.add.at(J_L, self.seg_cable, rows)
        return np.bincount(self.seg_cable, seg_len, minlength=len(self)), J_L

    def moved_by(self, balls: list[BallJoint]) -> list[np.ndarray]:
        """Per ball joint, which anchors (A,) it turns."""
        return [np.isin(self.anchor_joint, list(ball.moved)) for ball in balls]

    def torque_arms(self, anchors: np.ndarray, centre: np.ndarray, moved: np.ndarray) -> np.ndarray:
        """∂L/∂ω (m, 3): length change per rotation ω of the anchors `moved` about `centre`.

        A segment a -> b with unit u changes by uᵀ(ω × r_b - ω × r_a) = ωᵀ(r_b × u - r_a × u).
        """
        d, seg_len = self._segments(anchors)
        u = d / seg_len[:, None]
        r = anchors - centre
        arm = (cross(r[self.seg_b], u) * moved[self.seg_b, None]
               - cross(r[self.seg_a], u) * moved[self.seg_a, None])
        out = np.zeros((len(self), 3))
        np.add.at(out, self.seg_cable, arm)
        return out

    def jacobian(self, state: KinematicState) -> np.ndarray:
        return self.lengths_and_jacobian(state)[1]
