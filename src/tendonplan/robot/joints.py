"""What kind of one-coordinate joint a Pinocchio joint model is, its axis, and hidden ball joints."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from tendonplan.errors import RobotModelError

_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


def joint_kind(joint: pin.JointModel) -> tuple[str, np.ndarray]:
    """('revolute' | 'prismatic', unit axis in the joint frame) of a one-coordinate joint."""
    name = joint.shortname()
    for prefix, kind in (("JointModelR", "revolute"), ("JointModelP", "prismatic")):
        if not name.startswith(prefix):
            continue
        rest = name[len(prefix) :]
        if rest in _AXES:
            return kind, np.array(_AXES[rest])
        if rest in ("evoluteUnaligned", "rismaticUnaligned"):
            axis = np.asarray(joint.extract().axis, dtype=float)
            return kind, axis / np.linalg.norm(axis)
    raise RobotModelError(
        f"joint type {name} is not supported "
        "(only revolute and prismatic joints with one coordinate, aligned or unaligned)"
    )


@dataclass(frozen=True)
class BallJoint:
    """Three revolute joints about one centre, with nothing between them: a ball joint in disguise.

    Its three coordinates are singular where two axes line up (the paper arm's θb = 0), yet the body
    it carries can still turn about every axis there, so statics balances the torque about its
    centre along three fixed axes instead of the coordinate directions.
    """

    joints: tuple[int, int, int]
    coords: tuple[int, int, int]  # actuated coordinates that drive exactly these three joints
    moved: frozenset[int]  # joints whose bodies the ball turns (the third joint's subtree)


def find_ball_joints(model: pin.Model, E: np.ndarray, busy_joints: set[int],
                     tol: float = 1e-12) -> list[BallJoint]:
    """Chains j1 -> j2 -> j3 of revolute joints with a common origin and consecutive axes apart.

    `busy_joints` are joints that carry something of their own (cable anchors, tool frames): the
    links between the three joints must carry no mass and nothing in it, for the ball to be one.
    """
    children: dict[int, list[int]] = {}
    for j in range(1, model.njoints):
        children.setdefault(int(model.parents[j]), []).append(j)
    revolute = {j for j in range(1, model.njoints) if joint_kind(model.joints[j])[0] == "revolute"}
    balls = []
    for j1 in sorted(revolute):
        chain = [j1]
        while len(chain) < 3 and len(children.get(chain[-1], [])) == 1:
            chain.append(children[chain[-1]][0])
        if len(chain) < 3 or not set(chain) <= revolute:
            continue
        j2, j3 = chain[1], chain[2]
        if any(np.linalg.norm(model.jointPlacements[j].translation) > tol for j in (j2, j3)):
            continue
        if any(model.inertias[j].mass > 0.0 for j in (j1, j2)) or busy_joints & {j1, j2}:
            continue
        a1 = joint_kind(model.joints[j1])[1]
        a2 = model.jointPlacements[j2].rotation @ joint_kind(model.joints[j2])[1]
        a3 = (model.jointPlacements[j2].rotation @ model.jointPlacements[j3].rotation
              @ joint_kind(model.joints[j3])[1])
        if min(np.linalg.norm(np.cross(a1, a2)), np.linalg.norm(np.cross(a2, a3))) < 1e-6:
            continue
        rows = [model.joints[j].idx_q for j in chain]
        coords = np.flatnonzero(np.abs(E[rows]).sum(axis=0) > 0)
        others = np.setdiff1d(np.arange(E.shape[0]), rows)
        if len(coords) != 3 or np.abs(E[np.ix_(others, coords)]).any():
            continue
        moved = frozenset(k for k in range(1, model.njoints) if j3 in model.supports[k])
        balls.append(BallJoint((j1, j2, j3), tuple(int(c) for c in coords), moved))
    return balls
