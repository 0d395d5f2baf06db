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

import math
from dataclasses import dataclass, field
from pathlib import Path

from tendonplan.config import from_mapping, read_toml
from tendonplan.errors import RobotModelError


@dataclass(frozen=True)
class JointMapEntry:
    """One URDF joint value as a linear combination of actuated coordinates."""

    joint: str
    coefficients: dict[str, float]


@dataclass(frozen=True)
class RobotSpec:
    """Actuated coordinates of a robot: names, limits in rad, and their map to URDF joints."""

    name: str = ""
    tip_frame: str = ""
    elbow_frame: str = ""  # optional: a frame reported as the elbow point (the paper arm's C)
    coordinates: list[str] = field(default_factory=list)
    lower_rad: list[float] = field(default_factory=list)
    upper_rad: list[float] = field(default_factory=list)
    joint_map: list[JointMapEntry] = field(default_factory=list)


@dataclass(frozen=True)
class TensionLimits:
    """Admissible cable tensions (N) and the cables' axial stiffness (N/m)."""

    min_n: float = 5.0
    max_n: float = 600.0
    stiffness_n_per_m: float = 1000.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_n < self.max_n:
            raise RobotModelError(
                f"tension limits need 0 <= min_n < max_n, got min_n={self.min_n}, max_n={self.max_n}"
            )
        if self.stiffness_n_per_m <= 0.0:
            raise RobotModelError(f"stiffness_n_per_m must be > 0, got {self.stiffness_n_per_m}")


@dataclass(frozen=True)
class Anchor:
    """A cable anchor: a point fixed to a frame (link or URDF frame), xyz in that frame (m)."""

    frame: str
    xyz: tuple[float, float, float]


@dataclass(frozen=True)
class CableSpec:
    """A cable as a polyline of anchors; its length is the sum of its straight segments."""

    name: str
    anchors: list[Anchor]


@dataclass(frozen=True)
class Routing:
    """Everything a routing file says about a robot."""

    robot: RobotSpec = field(default_factory=RobotSpec)
    tension: TensionLimits = field(default_factory=TensionLimits)
    cables: list[CableSpec] = field(default_factory=list)


def load_routing(path: str | Path) -> Routing:
    """Read and check a routing file; errors name the file and the offending key."""
    routing = from_mapping(Routing, read_toml(path), str(path))
    for i, cable in enumerate(routing.cables):
        where = f"{path}: cables[{i}] ({cable.name!r})"
        if len(cable.anchors) < 2:
            raise RobotModelError(f"{where}: a cable needs at least 2 anchors, got {len(cable.anchors)}")
        for anchor in cable.anchors:
            if len(anchor.xyz) != 3 or not all(math.isfinite(c) for c in anchor.xyz):
                raise RobotModelError(f"{where}: anchor xyz must be 3 finite numbers, got {anchor.xyz}")
    spec = routing.robot
    n = len(spec.coordinates)
    for key in ("lower_rad", "upper_rad"):
        values = getattr(spec, key)
        if values and len(values) != n:
            raise RobotModelError(
                f"{path}: robot.{key} has {len(values)} values for {n} coordinates"
            )
    if len(set(spec.coordinates)) != n:
        raise RobotModelError(f"{path}: robot.coordinates has duplicate names")
    return routing
