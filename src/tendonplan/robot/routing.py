"""The cable-routing file: actuated coordinates, their map to URDF joints, limits, and the cables.

A routing file is TOML beside a URDF::

    [robot]       name, tip_frame, elbow_frame, coordinates = [...], lower_rad = [...], upper_rad = [...]
    [[robot.joint_map]]  joint = "<urdf joint>", coefficients = { <coordinate> = <factor>, ... }
    [tension]     min_n, max_n, stiffness_n_per_m
    [[cables]]    name, anchors = [{ frame = "<link or frame>", xyz = [x, y, z] }, ...]

`q_urdf[joint] = Σ factor · q[coordinate]` (a constant linear map, arm-model.md). Every section is
optional except that a cable needs at least two anchors.
"""

from __future__ import annotations

from dataclasses import dataclass, field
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


@dataclass(frozen=True)
class CableSpec(Checked):
    """A cable as a polyline of anchors; its length is the sum of its straight segments."""

    name: str
    anchors: list[Anchor] = field(metadata=rules(min_items(2)))


@dataclass(frozen=True)
class Routing:
    """Everything a routing file says about a robot."""

    robot: RobotSpec = field(default_factory=RobotSpec)
    tension: TensionLimits = field(default_factory=TensionLimits)
    cables: list[CableSpec] = field(default_factory=list)


def load_routing(path: str | Path) -> Routing:
    """Read and check a routing file; errors name the file and the offending key (the rules
    of each table above: limits in order, tensions min < max, cables of two anchors or more)."""
    return from_mapping(Routing, read_toml(path), str(path))
