"""The cable-routing file: actuated coordinates, their map to URDF joints, limits, and the cables.

A routing file is TOML beside a URDF::

    [robot]       name, tip_frame, elbow_frame, coordinates = [...], lower_rad = [...], upper_rad = [...]
    [[robot.joint_map]]  joint = "<urdf joint>", coefficients = { <coordinate> = <factor>, ... }
    [tension]     min_n, max_n, stiffness_n_per_m
    [[cables]]    name, anchors = [{ frame = "<link or frame>", xyz = [x, y, z] }, ...],
                  wraps = [{ coordinate = "<coordinate>", radius_m = r, sign = ±1,
                             angle_at_zero_rad = θ0 }, ...]                       (optional)

`q_urdf[joint] = Σ factor · q[coordinate]` (a constant linear map, arm-model.md). Every section is
optional except that a cable needs at least two anchors.

A cable's length is the sum of its straight segments (anchor to anchor) plus, for each wrap, the
arc it lies on a sheave of radius r concentric with the revolute joint whose angle the coordinate
is: r (θ0 + sign · q[coordinate]). So ∂L/∂q[coordinate] = sign · r, a constant moment arm (a
straight cable's arm changes with the pose, the paper arm's elbow cables' vanishes at α = ±90°).
The sheave turns with the joint, so the arc's end leaves the straight part where the last anchor
before the sheave sits: put that anchor at the tangent point, on the body that carries the joint
(the tangent point stays fixed there while the sheave turns). Rules:

- `coordinate` is one of [robot] coordinates, and it is the angle of exactly one revolute URDF
  joint (`q_urdf = ±q`, nothing else mixed in), not one of a hidden ball joint's three (whose
  statics rows are torques about the ball's centre, robot/joints.py);
- 0 < `radius_m` <= MAX_SHEAVE_RADIUS_M; `sign` is 1 or -1 (-1: turning q positive unwinds it);
- the wrap angle θ0 + sign · q stays >= 0 over the coordinate's limits (below zero the cable
  would have left the sheave: the arc and its constant arm no longer hold);
- two consecutive anchors on one frame must not coincide (a zero-length segment has no
  direction); robot/cables.py refuses the same for two frames of one body.

Example (a sheave of 3 cm on the elbow coordinate `alpha`, limits ±1.92 rad, unwinding as α grows)::

    [[cables]]
    name = "L5"
    anchors = [{ frame = "shoulder_moving", xyz = [0.0, 0.03, 0.0] },
               { frame = "upper_arm", xyz = [0.0, 0.03, 0.0] }]
    wraps = [{ coordinate = "alpha", radius_m = 0.03, sign = -1.0, angle_at_zero_rad = 1.92 }]
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path
from typing import Any

from tendonplan.config import (
    MAX_LENGTH_M,
    Checked,
    ParamError,
    above,
    checked,
    each,
    from_mapping,
    ge,
    gt,
    le,
    min_items,
    n_items,
    read_toml,
    rules,
)

MAX_TENSION_N = 1e6  # no robot's cable holds a meganewton
MAX_SHEAVE_RADIUS_M = 1.0  # a sheave on a robot joint; a metre is already a cable drum
MAX_WRAP_RAD = 20.0 * math.pi  # ten turns round one sheave: more is a typo, not a routing
WRAP_ANGLE_TOL_RAD = 1e-12  # rounding of a limit written as the wrap's own zero (θ0 = limit)


@dataclass(frozen=True)
class JointMapEntry:
    """One URDF joint value as a linear combination of actuated coordinates."""

    joint: str
    coefficients: dict[str, float]


def _distinct(names: list[str], _spec: Any) -> str | None:
    return None if len(set(names)) == len(names) else "has duplicate names"


def _one_per_coordinate(values: list[float], spec: RobotSpec) -> str | None:
    """Limits are optional, but if given there is one per coordinate."""
    n = len(spec.coordinates)
    return None if not values or len(values) == n else f"must have one value per coordinate ({n})"


def _above_lower(upper: list[float], spec: RobotSpec) -> None:
    """Each coordinate's upper limit above its lower one (a swapped pair is refused, not fixed)."""
    for i, (lo, hi) in enumerate(zip(spec.lower_rad, upper, strict=False)):
        if not hi > lo:
            name = spec.coordinates[i] if i < len(spec.coordinates) else "?"
            raise ParamError(f"[{i}]", f"({name}) must be > lower_rad[{i}] = {lo!r}", hi)


@dataclass(frozen=True)
class RobotSpec(Checked):
    """Actuated coordinates of a robot: names, limits in rad, and their map to URDF joints."""

    name: str = ""
    tip_frame: str = ""
    elbow_frame: str = ""  # optional: a frame reported as the elbow point (the paper arm's C)
    coordinates: list[str] = field(default_factory=list, metadata=rules(_distinct))
    lower_rad: list[float] = field(default_factory=list, metadata=rules(_one_per_coordinate))
    upper_rad: list[float] = field(default_factory=list,
                                   metadata=rules(_one_per_coordinate, _above_lower))
    joint_map: list[JointMapEntry] = field(default_factory=list)


@dataclass(frozen=True)
class TensionLimits(Checked):
    """Admissible cable tensions (N) and the cables' axial stiffness (N/m)."""

    min_n: float = checked(5.0, ge(0.0), le(MAX_TENSION_N))
    max_n: float = checked(600.0, above("min_n"), le(MAX_TENSION_N))
    stiffness_n_per_m: float = checked(1000.0, gt(0.0))


@dataclass(frozen=True)
class Anchor(Checked):
    """A cable anchor: a point fixed to a frame (link or URDF frame), xyz in that frame (m)."""

    frame: str
    # an anchor on the robot, so within an arm's reach of its frame
    xyz: tuple[float, float, float] = field(
        metadata=rules(n_items(3), each(ge(-MAX_LENGTH_M), le(MAX_LENGTH_M))))


def _unit_sign(value: float, _spec: Any) -> str | None:
    return None if value in (1.0, -1.0) else "must be 1 or -1"


@dataclass(frozen=True)
class WrapSpec(Checked):
    """A stretch of cable on a sheave concentric with the revolute joint whose angle `coordinate`
    is: it adds r (θ0 + sign · q[coordinate]) to the cable's length (module docstring)."""

    coordinate: str
    radius_m: float = field(metadata=rules(gt(0.0), le(MAX_SHEAVE_RADIUS_M)))
    sign: float = field(metadata=rules(_unit_sign))
    angle_at_zero_rad: float = field(metadata=rules(ge(-MAX_WRAP_RAD), le(MAX_WRAP_RAD)))

    def angle_rad(self, q_rad: float) -> float:
        """The wrap angle at coordinate value q: how far round the sheave the cable lies."""
        return self.angle_at_zero_rad + self.sign * q_rad


def _no_zero_segment(anchors: list[Anchor], _spec: Any) -> None:
    """Two consecutive anchors at one point of one frame: a segment without a direction."""
    for i, (a, b) in enumerate(pairwise(anchors), start=1):
        if a.frame == b.frame and a.xyz == b.xyz:
            raise ParamError(f"[{i}]", f"coincides with anchors[{i - 1}] on frame {a.frame!r} (a "
                                       "zero-length segment has no direction)", b.xyz)


@dataclass(frozen=True)
class CableSpec(Checked):
    """A cable as a polyline of anchors and optional sheave wraps; its length is the sum of its
    straight segments and its arcs on the sheaves."""

    name: str
    anchors: list[Anchor] = field(metadata=rules(min_items(2), _no_zero_segment))
    wraps: list[WrapSpec] = field(default_factory=list)


def wrap_complaint(wrap: WrapSpec, cable: str, coordinates: list[str], lower_rad: Sequence[float],
                   upper_rad: Sequence[float], limits_from: str = "") -> tuple[str, str, Any] | None:
    """(key in the wrap, what is wrong, value) if the coordinates or limits refuse `wrap`, else None.

    The wrap angle is linear in q, so it is least at one of the two limits: both are tried.
    `limits_from` names where limits not from [robot] came from ("the URDF")."""
    if wrap.coordinate not in coordinates:
        return ("coordinate", f"(cable {cable!r}) must name a coordinate of [robot] "
                              f"({', '.join(coordinates)})", wrap.coordinate)
    k = coordinates.index(wrap.coordinate)
    if k >= min(len(lower_rad), len(upper_rad)):
        return None  # limits not given here: the robot's own (from the URDF) are checked later
    for side, bound in (("lower", lower_rad[k]), ("upper", upper_rad[k])):
        angle = wrap.angle_rad(float(bound))
        if angle < -WRAP_ANGLE_TOL_RAD:
            limit = f"its {side} limit in {limits_from}" if limits_from else f"{side}_rad[{k}]"
            return ("angle_at_zero_rad",
                    f"(cable {cable!r}) lets the cable leave the sheave at {limit} = {bound:g} rad "
                    f"of {wrap.coordinate}: the wrap angle angle_at_zero_rad + sign·q is "
                    f"{angle:.6g} rad there, must stay >= 0 over the limits", wrap.angle_at_zero_rad)
    return None


def _wraps_fit_robot(cables: list[CableSpec], routing: Routing) -> None:
    """Every wrap names one of [robot] coordinates and stays on its sheave within the limits
    (when [robot] lists them; else robot/cables.py checks against the URDF's)."""
    spec = routing.robot
    if not spec.coordinates:
        return
    for i, cable in enumerate(cables):
        for w, wrap in enumerate(cable.wraps):
            found = wrap_complaint(wrap, cable.name, spec.coordinates, spec.lower_rad, spec.upper_rad)
            if found is not None:
                key, text, value = found
                raise ParamError(f"[{i}].wraps[{w}].{key}", text, value)


@dataclass(frozen=True)
class Routing(Checked):
    """Everything a routing file says about a robot."""

    robot: RobotSpec = field(default_factory=RobotSpec)
    tension: TensionLimits = field(default_factory=TensionLimits)
    cables: list[CableSpec] = field(default_factory=list, metadata=rules(_wraps_fit_robot))


def load_routing(path: str | Path) -> Routing:
    """Read and check a routing file; errors name the file and the offending key (the rules
    of each table above: limits in order, tensions min < max, cables of two anchors or more)."""
    return from_mapping(Routing, read_toml(path), str(path))
