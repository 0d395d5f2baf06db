"""What a design's coverage numbers are measured on (plan/design.py): the footprints grown by the
acceptance cone for the bound, the confirmation's bands, the viewpoints the maps call likely, and
the peak tension of the reached configurations."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from tendonplan.plan.coverage import (
    CableCoverage,
    Coverage,
    CoveredCells,
    footprint_centre,
    footprint_centres,
)
from tendonplan.plan.stops import ViewpointStatus
from tendonplan.plan.targets import Viewpoint
from tendonplan.presets import Preset
from tendonplan.robot.statics import solve_tensions

CONE_EDGE_AXES = 24  # axes on the acceptance cone's edge that bound a footprint's shift


def band_share(cells: Mapping[str, CableCoverage | CoveredCells], bands: dict[str, np.ndarray]
               ) -> tuple[float, dict[str, float]]:
    """Covered share of the cells inside `bands` (plan/design.py, "sampled rings"), in total and
    per cable."""
    per_cable, covered, inside = {}, 0.0, 0.0
    for cid, c in cells.items():
        area = c.grid.area
        a_in, a_cov = float(area[bands[cid]].sum()), float(area[bands[cid] & c.covered].sum())
        per_cable[cid] = a_cov / a_in if a_in > 0 else 0.0
        covered, inside = covered + a_cov, inside + a_in
    return (covered / inside if inside > 0 else 0.0), per_cable


def jacket_share(cells: Mapping[str, CoveredCells]) -> tuple[float, dict[str, float]]:
    """Covered share of the whole jackets, in total and per cable, summed as Coverage.total and
    Coverage.per_cable sum them."""
    per_cable, covered, area = {}, 0.0, 0.0
    for cid, c in cells.items():
        a, a_cov = float(c.grid.area.sum()), float(c.grid.area[c.covered].sum())
        per_cable[cid] = a_cov / a
        covered, area = covered + a_cov, area + a
    return covered / area, per_cable


def band_areas(cov: Coverage, bands: dict[str, np.ndarray]) -> dict[str, float]:
    """Jacket area (m²) under each label inside `bands`: the confirmation's reasons on its own
    cells (outside them lie the rings it did not plan)."""
    out: dict[str, float] = {}
    for cid, c in cov.cables.items():
        inside = bands[cid]
        sums = np.bincount(c.label[inside], c.grid.area[inside], len(c.labels))
        for name, area in zip(c.labels, sums, strict=True):
            if area > 0.0:
                out[name] = out.get(name, 0.0) + float(area)
    return out


def grown_footprint(vp: Viewpoint, cone_deg: float) -> Viewpoint:
    """`vp` with its footprint radius grown by the largest shift of its foot over the cone's edge
    (the shift grows with the tilt, so the edge bounds the inside)."""
    foot = vp.footprint
    assert foot is not None
    s0, phi0 = footprint_centre(vp)
    t = np.radians(cone_deg)
    psi = np.linspace(0.0, 2.0 * math.pi, CONE_EDGE_AXES, endpoint=False)[:, None]
    across = np.cos(psi) * foot.tangent + np.sin(psi) * np.cross(vp.approach, foot.tangent)
    s, phi = footprint_centres(vp, math.cos(t) * vp.approach + math.sin(t) * across)
    dphi = (phi - phi0 + math.pi) % (2.0 * math.pi) - math.pi
    shift = float(np.max(np.hypot(s - s0, foot.jacket_radius_m * dphi)))
    # 1 % and a tenth of a millimetre over the sampled edge: the largest shift may fall between axes.
    grown = dataclasses.replace(foot, radius_m=foot.radius_m + 1.01 * shift + 1e-4)
    return dataclasses.replace(vp, footprint=grown)


def likely_ids(viewpoints: list[Viewpoint], pairs: Any) -> list[str]:
    """Ids of the viewpoints some candidate stop's map scores likely: exactly the pairs the stops
    stage would try."""
    likely = np.zeros(len(viewpoints), dtype=bool)
    for vps in pairs.vps:
        likely[vps] = True
    return [vp.id for vp, ok in zip(viewpoints, likely, strict=True) if ok]


def peak_tension_n(robot: Any, plan: Any, preset: Preset) -> float | None:
    """The largest cable tension over the reached viewpoints' configurations, each at its stop's
    mount with the probe's contact force (the exact statics test's max-margin tensions)."""
    mounted = {s.id: robot.with_mount(s.pose.se3()) for s in plan.stops}  # once a stop, not a viewpoint
    peak = None
    for o in plan.outcomes:
        if o.status is not ViewpointStatus.REACHED or o.q is None:
            continue
        force = -preset.probe.contact_force_n * o.probe_axis if o.probe_axis is not None else None
        result = solve_tensions(mounted[o.stop], o.q, force)
        if result.tensions is not None:
            peak = max(peak or 0.0, float(np.max(result.tensions)))
    return peak
