"""What the carrier can do, and the candidate stops it offers in a scene.

A carrier pose is world_T_base = Trans(x, y, z) · Rz(yaw) · Rx(tilt) (scene/collision.py's
CarrierPose): (x, y) in the corridor, z the mast height, yaw about the vertical and the mast
head's tilt about the carrier's forward axis. The preset's [carrier] table bounds the mast, lists
the tilts the mast head can lock at and the yaw steps, and sets how densely the corridor is
sampled for candidate stops. The scene's corridor bounds the mast too: a candidate must satisfy
both, and a scene whose corridor leaves the carrier no mast height is refused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from itertools import pairwise

import numpy as np

from tendonplan.config import (
    LENGTH,
    Checked,
    ParamError,
    Rule,
    checked,
    each,
    ge,
    gt,
    integer,
    le,
    min_items,
    rules,
)
from tendonplan.errors import UserInputError
from tendonplan.scene.collision import CarrierPose
from tendonplan.scene.scene import Scene

ANGLE_TOL_DEG = 1e-6  # a pose's tilt matches an allowed one within this


def _not_below(other: str) -> Rule:
    """The value must be at least the field `other` (an upper bound of a range)."""

    def rule(value: float, obj: object) -> str | None:
        low = getattr(obj, other)
        return None if value >= low else f"must be >= {other} = {low!r} (the range is inverted)"

    return rule


def _distinct(values: tuple[float, ...], _obj: object) -> str | None:
    turned = sorted(round(v % 360.0, 6) % 360.0 for v in values)
    return None if len(set(turned)) == len(turned) else "must not list the same tilt twice"


@dataclass(frozen=True)
class CarrierParams(Checked):
    """The carrier's limits and how candidate stops sample them (units in the names).

    mast_min_m..mast_max_m is the mast range, intersected with the scene corridor's; mast_steps
    heights are spread evenly over it. tilts_deg are the tilts the mast head locks at (default the
    inspection domain's 0, ±45°, ±90°, 180°). Yaws are multiples of yaw_step_deg from the corridor's
    heading. Stops are stop_step_m apart along the corridor's centre line and at lateral_steps
    offsets across it, kept corridor_margin_m inside its edges.
    """

    mast_min_m: float = checked(0.4, ge(0.0), le(10.0))
    mast_max_m: float = checked(1.0, ge(0.0), le(10.0), _not_below("mast_min_m"))
    mast_steps: int = checked(3, integer, ge(1), le(100))
    tilts_deg: tuple[float, ...] = field(
        default=(0.0, 45.0, -45.0, 90.0, -90.0, 180.0),
        metadata=rules(min_items(1), each(ge(-180.0), le(180.0)), _distinct))
    yaw_step_deg: float = checked(90.0, gt(0.0), le(360.0))
    stop_step_m: float = checked(0.25, *LENGTH)
    lateral_steps: int = checked(3, integer, ge(1), le(100))
    corridor_margin_m: float = checked(0.0, ge(0.0), le(10.0))

    @property
    def tilts_rad(self) -> tuple[float, ...]:
        return tuple(math.radians(t) for t in self.tilts_deg)

    def yaws_rad(self) -> np.ndarray:
        """Yaw offsets from the corridor heading: multiples of yaw_step_deg in [0°, 360°)."""
        n = max(1, math.floor(360.0 / self.yaw_step_deg + 1e-9))
        return np.radians(self.yaw_step_deg * np.arange(n))


def mast_heights(scene: Scene, params: CarrierParams) -> np.ndarray:
    """mast_steps heights over the carrier's mast range within the corridor's (m)."""
    lo = max(params.mast_min_m, scene.corridor.mast_min_m)
    hi = min(params.mast_max_m, scene.corridor.mast_max_m)
    if lo > hi + 1e-9:
        raise UserInputError(
            f"scene {scene.name!r}: the carrier does not fit: its mast range {params.mast_min_m:g}.."
            f"{params.mast_max_m:g} m and the corridor's {scene.corridor.mast_min_m:g}.."
            f"{scene.corridor.mast_max_m:g} m do not overlap")
    return np.linspace(lo, hi, params.mast_steps) if params.mast_steps > 1 else np.array([0.5 * (lo + hi)])


def _lateral_offsets(scene: Scene, params: CarrierParams) -> np.ndarray:
    half = scene.corridor.half_width_m - params.corridor_margin_m
    if half < 0.0:
        raise UserInputError(
            f"scene {scene.name!r}: the carrier does not fit: corridor half width "
            f"{scene.corridor.half_width_m:g} m is less than the margin {params.corridor_margin_m:g} m")
    return np.linspace(-half, half, params.lateral_steps) if params.lateral_steps > 1 else np.zeros(1)


def _stations(centerline: np.ndarray, step_m: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """Points every ≤ step_m along the polyline, both ends included, with the unit heading."""
    out = []
    for a, b in pairwise(centerline):
        length = float(np.linalg.norm(b - a))
        if length == 0.0:
            continue
        heading = (b - a) / length
        n = max(1, math.ceil(length / step_m - 1e-9))
        start = 0 if not out else 1  # a shared vertex once
        out += [(a + heading * length * k / n, heading) for k in range(start, n + 1)]
    return out


def candidate_stops(scene: Scene, params: CarrierParams) -> list[CarrierPose]:
    """Every candidate carrier pose: stations × lateral offsets × mast heights × yaws × tilts,
    ordered along the corridor (each inside the corridor by construction)."""
    centerline = np.asarray(scene.corridor.centerline, dtype=float)
    heights, offsets = mast_heights(scene, params), _lateral_offsets(scene, params)
    out = []
    for point, heading in _stations(centerline, params.stop_step_m):
        left = np.array([-heading[1], heading[0]])
        yaw0 = math.atan2(heading[1], heading[0])
        for offset in offsets:
            x, y = point + offset * left
            for z in heights:
                for yaw in params.yaws_rad():
                    for tilt in params.tilts_rad:
                        out.append(CarrierPose(float(x), float(y), _wrap(yaw0 + float(yaw)), float(z), tilt))
    return out


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def check_tilt(pose: CarrierPose, params: CarrierParams, where: str = "--base") -> None:
    """Refuse a pose whose tilt is not one the carrier locks at."""
    tilt = math.degrees(pose.tilt)
    if any(abs((tilt - t + 180.0) % 360.0 - 180.0) <= ANGLE_TOL_DEG for t in params.tilts_deg):
        return
    allowed = ", ".join(f"{t:g}" for t in params.tilts_deg)
    raise ParamError(where, f"tilt {tilt:g}° is not one the carrier's [carrier] tilts_deg allows ({allowed})",
                     pose.tilt)
