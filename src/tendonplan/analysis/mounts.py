"""Named base mountings for the analyses: how the arm's base frame sits in the world (tunnel) frame.

The world frame is the tunnel's: x along the tunnel, y across it, z up. The base origin is at the
world origin (the analyses place it in the tunnel section themselves); only the rotation differs.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from tendonplan.errors import UserInputError

MOUNT_HELP = ("upright (base +Z up, default), inverted (hanging, +Z down), sideways (+Z across the "
              "tunnel, world +y), tilt:DEG (+Z tilted DEG degrees from up towards world +y)")


def _tilt(deg: float) -> pin.SE3:
    # Rx(-θ) turns +Z towards +y by θ.
    return pin.SE3(pin.utils.rpyToMatrix(-math.radians(deg), 0.0, 0.0), np.zeros(3))


NAMED_MOUNTS = {"upright": 0.0, "sideways": 90.0, "inverted": 180.0}


def parse_mount(text: str) -> pin.SE3:
    """world_T_base for a mount name (see MOUNT_HELP); UserInputError for anything else."""
    name = text.strip().lower()
    if name in NAMED_MOUNTS:
        return _tilt(NAMED_MOUNTS[name])
    if name.startswith("tilt:"):
        try:
            deg = float(name[5:])
        except ValueError:
            deg = math.nan
        if math.isfinite(deg) and -180.0 <= deg <= 180.0:
            return _tilt(deg)
    raise UserInputError(f"--mount: unknown mount {text!r}; known: {MOUNT_HELP}")
