"""What kind of one-coordinate joint a Pinocchio joint model is, and its axis."""

from __future__ import annotations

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
