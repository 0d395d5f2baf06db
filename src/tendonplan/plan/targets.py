"""Viewpoints on cables: probe poses at a standoff from the jacket, looking along the inward normal.

A ring at arc length s along a cable's centre line has `sectors` viewpoints evenly around the
jacket. With t the centre line's unit tangent there and side = t × z (horizontal; for a cable
running along +x it faces -y), sector k has the outward normal n = cos φ side + sin φ (t × side),
φ = 2πk / sectors, i.e. a right-handed turn about t (for +x: sector 0 faces -y, a quarter turn
faces down). The tip sits at the jacket radius there (a joint sleeve's where one is) plus the
standoff along n, and the probe points along -n (inspection-domain.md, "Viewpoints and coverage").

The same (s, φ) chart unrolls the jacket for coverage (plan/coverage.py): a viewpoint's nominal
footprint is the geodesic disc of `footprint_radius_m` about its foot (s, φ_k) on the jacket.

Rings along a whole cable (`viewpoints`): n = ceil((L - 2 m) / Δ) + 1 rings spaced evenly over
[m, L - m] (L the centre line's length, m the end margin, Δ the axial step), so the spacing
h = (L - 2 m) / (n - 1) never exceeds Δ; a cable no longer than 2 m gets one ring at L / 2.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from tendonplan.config import LENGTH, Checked, checked, ge, integer, le
from tendonplan.errors import UserInputError
from tendonplan.scene.cables import Cable

_Z = np.array([0.0, 0.0, 1.0])
_X = np.array([1.0, 0.0, 0.0])
# Ring counts are ceil((L - 2 m) / Δ) + 1; a quotient this close above an integer is that integer
# (10.0 / 0.1 is 100.00000000000001 in floating point).
_COUNT_TOL = 1e-9


@dataclass(frozen=True)
class ViewpointParams(Checked):
    """How viewpoints sample a cable (m): rings along it, sectors around it, and the sensor.

    end_margin_m is how far from each cable end the first and last rings sit. The default, half
    the default axial step, puts a cable end where the middle between two rings would be, so the
    band at an end is covered exactly like the band between two rings: less would spend footprint
    off the end of the jacket, more than footprint_radius_m would leave the end itself uncovered.
    """

    axial_step_m: float = checked(0.10, *LENGTH)
    sectors: int = checked(8, integer, ge(1), le(360))
    standoff_m: float = checked(0.03, ge(0.0), le(1.0))
    footprint_radius_m: float = checked(0.05, *LENGTH)
    end_margin_m: float = checked(0.05, ge(0.0), le(100.0))


@dataclass(frozen=True)
class Footprint:
    """Where a viewpoint's sensor looks on the jacket, and the local cylinder it lies on.

    The nominal foot is (s_m, phi_rad) in the unrolled chart (module docstring); the footprint is
    the geodesic disc of radius_m about it. The local cylinder (axis_point + λ tangent, radius
    jacket_radius_m, φ measured from `side` towards tangent × side) is what a tilted probe axis is
    intersected with (coverage.footprint_centre).
    """

    s_m: float
    phi_rad: float
    radius_m: float
    jacket_radius_m: float
    axis_point: np.ndarray = field(repr=False)  # (3,) centre-line point at s_m
    tangent: np.ndarray = field(repr=False)  # (3,) unit
    side: np.ndarray = field(repr=False)  # (3,) unit, the φ = 0 direction

    @property
    def turned(self) -> np.ndarray:
        """The φ = π/2 direction, tangent × side."""
        return np.cross(self.tangent, self.side)


@dataclass(frozen=True)
class Viewpoint:
    """One probe pose to reach: tip position and approach direction (scene frame), and where.

    `id` is f"{cable}/s{ring:04d}/k{sector}" for a ring numbered along the cable (`viewpoints`),
    or with the arc length in place of the ring number when `ring` is called without one.
    """

    cable: str
    s_m: float  # arc length along the cable's centre line
    sector: int
    position: np.ndarray  # (3,) m
    approach: np.ndarray  # (3,) unit, the direction the probe points (wrist to tip)
    id: str = ""
    footprint: Footprint | None = None


def _arc_lengths(cable: Cable) -> tuple[np.ndarray, np.ndarray]:
    """Segment lengths and cumulative arc length at each vertex of the centre line."""
    seg = np.linalg.norm(np.diff(cable.xyz, axis=0), axis=1)
    return seg, np.concatenate([[0.0], np.cumsum(seg)])


def point_on(cable: Cable, s_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Centre-line point and unit tangent at arc length s_m (within [0, length])."""
    xyz = cable.xyz
    seg, s = _arc_lengths(cable)
    if not 0.0 <= s_m <= s[-1]:
        raise UserInputError(f"cable {cable.id!r}: s = {s_m} m is outside [0, {s[-1]:.3f}] m")
    k = int(np.clip(np.searchsorted(s, s_m, side="right") - 1, 0, len(seg) - 1))
    tangent = (xyz[k + 1] - xyz[k]) / seg[k]
    return xyz[k] + tangent * (s_m - s[k]), tangent


def jacket_radii(cable: Cable, s_m: np.ndarray) -> np.ndarray:
    """The outer radius at each arc length of s_m: a joint sleeve's where one is, else the cable's.

    A sleeve of length ℓ centred at s_j covers |s - s_j| <= ℓ / 2; where sleeves overlap the
    widest one counts.
    """
    s = np.asarray(s_m, dtype=float)
    out = np.full(s.shape, cable.radius_m)
    for j in cable.joint:
        out = np.where(np.abs(s - j.s_m) <= 0.5 * j.length_m, np.maximum(out, j.radius_m), out)
    return out


def jacket_radius(cable: Cable, s_m: float) -> float:
    """The outer radius at arc length s_m: a joint sleeve's where one is, else the cable's."""
    return float(jacket_radii(cable, np.array(s_m)))


def ring_frame(tangent: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The sector frame about a unit tangent t: side = t × z (t × x on a vertical run), and t × side."""
    side = np.cross(tangent, _Z)
    if np.linalg.norm(side) < 1e-9:  # a vertical run: any horizontal direction will do
        side = np.cross(tangent, _X)
    side /= np.linalg.norm(side)
    return side, np.cross(tangent, side)


def ring(cable: Cable, s_m: float, sectors: int = 8, standoff_m: float = 0.03, *,
         footprint_radius_m: float = 0.05, index: int | None = None) -> list[Viewpoint]:
    """The `sectors` viewpoints around the jacket at arc length s_m (module docstring).

    `index` numbers the ring along its cable in the viewpoints' ids.
    """
    if sectors < 1:
        raise UserInputError(f"sectors must be >= 1, got {sectors}")
    centre, tangent = point_on(cable, s_m)
    side, turned = ring_frame(tangent)
    radius = jacket_radius(cable, s_m)
    reach = radius + standoff_m
    where = f"s{index:04d}" if index is not None else f"s{s_m:.4f}m"
    out = []
    for k in range(sectors):
        phi = 2.0 * math.pi * k / sectors
        normal = math.cos(phi) * side + math.sin(phi) * turned
        foot = Footprint(s_m, phi, footprint_radius_m, radius, centre, tangent, side)
        out.append(Viewpoint(cable.id, s_m, k, centre + reach * normal, -normal,
                             f"{cable.id}/{where}/k{k}", foot))
    return out


def ring_positions(length_m: float, params: ViewpointParams) -> np.ndarray:
    """Arc lengths of the rings on a cable of length_m (module docstring: evenly over [m, L - m])."""
    span = length_m - 2.0 * params.end_margin_m
    if span <= 0.0:
        return np.array([0.5 * length_m])
    n = math.ceil(span / params.axial_step_m - _COUNT_TOL) + 1
    return params.end_margin_m + span * np.arange(n) / (n - 1)


def viewpoints(cable: Cable, params: ViewpointParams | None = None) -> list[Viewpoint]:
    """Every viewpoint of one cable: a ring at each of `ring_positions`, through bends, drops and
    joint sleeves alike (a sleeve's rings stand off its own radius)."""
    p = params or ViewpointParams()
    return [vp for i, s in enumerate(ring_positions(cable.length_m, p))
            for vp in ring(cable, float(s), p.sectors, p.standoff_m,
                           footprint_radius_m=p.footprint_radius_m, index=i)]


def scene_viewpoints(cables: Iterable[Cable], params: ViewpointParams | None = None) -> list[Viewpoint]:
    """The viewpoints of every cable in turn (ids are unique while cable ids are)."""
    return [vp for cable in cables for vp in viewpoints(cable, params)]
