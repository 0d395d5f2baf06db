"""Viewpoints on cables: probe poses at a standoff from the jacket, looking along the inward normal.

A ring at arc length s along a cable's centre line has `sectors` viewpoints evenly around the
jacket. With t the centre line's unit tangent there and side = t × z (horizontal; for a cable
running along +x it faces -y), sector k has the outward normal n = cos φ side + sin φ (t × side),
φ = 2πk / sectors, i.e. a right-handed turn about t (for +x: sector 0 faces -y, a quarter turn
faces down). The tip sits at the jacket radius there (a joint sleeve's where one is) plus the
standoff along n, and the probe points along -n (inspection-domain.md, "Viewpoints and coverage").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tendonplan.errors import UserInputError
from tendonplan.scene.cables import Cable

_Z = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class Viewpoint:
    """One probe pose to reach: tip position and approach direction (scene frame), and where."""

    cable: str
    s_m: float  # arc length along the cable's centre line
    sector: int
    position: np.ndarray  # (3,) m
    approach: np.ndarray  # (3,) unit, the direction the probe points (wrist to tip)


def point_on(cable: Cable, s_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Centre-line point and unit tangent at arc length s_m (within [0, length])."""
    xyz = cable.xyz
    seg = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if not 0.0 <= s_m <= s[-1]:
        raise UserInputError(f"cable {cable.id!r}: s = {s_m} m is outside [0, {s[-1]:.3f}] m")
    k = int(np.clip(np.searchsorted(s, s_m, side="right") - 1, 0, len(seg) - 1))
    tangent = (xyz[k + 1] - xyz[k]) / seg[k]
    return xyz[k] + tangent * (s_m - s[k]), tangent


def jacket_radius(cable: Cable, s_m: float) -> float:
    """The outer radius at arc length s_m: a joint sleeve's where one is, else the cable's."""
    sleeves = [j.radius_m for j in cable.joint if abs(s_m - j.s_m) <= 0.5 * j.length_m]
    return max([cable.radius_m, *sleeves])


def ring(cable: Cable, s_m: float, sectors: int = 8, standoff_m: float = 0.03) -> list[Viewpoint]:
    """The `sectors` viewpoints around the jacket at arc length s_m (module docstring)."""
    if sectors < 1:
        raise UserInputError(f"sectors must be >= 1, got {sectors}")
    centre, tangent = point_on(cable, s_m)
    side = np.cross(tangent, _Z)
    if np.linalg.norm(side) < 1e-9:  # a vertical run: any horizontal direction will do
        side = np.cross(tangent, [1.0, 0.0, 0.0])
    side /= np.linalg.norm(side)
    turned = np.cross(tangent, side)
    reach = jacket_radius(cable, s_m) + standoff_m
    out = []
    for k in range(sectors):
        phi = 2.0 * math.pi * k / sectors
        normal = math.cos(phi) * side + math.sin(phi) * turned
        out.append(Viewpoint(cable.id, s_m, k, centre + reach * normal, -normal))
    return out
