"""Coverage on unrolled jackets: a hand-counted disc, the gaps the default sampling leaves, reasons
for uncovered cells, the built-in rect's viewpoints, and footprints that follow a tilted probe."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tendonplan.config import ParamError
from tendonplan.errors import UserInputError
from tendonplan.plan.coverage import (
    COVERED,
    NOT_REACHED,
    OUTSIDE,
    TILTED,
    GridParams,
    coverage,
    covered_cells,
    footprint_centre,
    jacket_grid,
)
from tendonplan.plan.design_coverage import jacket_share
from tendonplan.plan.targets import ViewpointParams, point_on, scene_viewpoints, viewpoints
from tendonplan.scene.cables import Cable, CableJoint, segment_distance
from tendonplan.scene.tunnel import build_scene

R, RF, STANDOFF = 0.06, 0.05, 0.03  # jacket and footprint radii, standoff (m): the defaults


def _straight(length: float = 0.4, radius: float = R, joint: tuple[CableJoint, ...] = ()) -> Cable:
    return Cable("S", ((0.0, 0.0, 1.0), (length, 0.0, 1.0)), radius, joint=joint)


def _vp(vps, ring: int, sector: int):
    return next(v for v in vps if v.id == f"S/s{ring:04d}/k{sector}")


def _disc_bracket(rho: float, diagonal: float) -> tuple[float, float]:
    """Whole cells counted by their centres: π(ρ - D/2)² <= A <= π(ρ + D/2)² (coverage docstring)."""
    return math.pi * (rho - diagonal / 2) ** 2, math.pi * (rho + diagonal / 2) ** 2


def _lens_fraction(step: float, radius: float, sectors: int, rho: float) -> float:
    """Uncovered share of a lattice of feet `step` apart along, 2b = 2πr/sectors around.

    Midway between rings, at arc x from the nearest sector line, the band |u| < ρ - sqrt(ρ² - x²)
    about the mid-line is farther than ρ from every foot (valid for step = 2ρ, b < ρ). Over one
    sector: ∫_{-b}^{b} 2(ρ - sqrt(ρ² - x²)) dx = 2(2ρb - b sqrt(ρ² - b²) - ρ² asin(b / ρ)).
    """
    b = math.pi * radius / sectors
    lens = 2 * (2 * rho * b - b * math.sqrt(rho**2 - b**2) - rho**2 * math.asin(b / rho))
    return lens / (step * 2 * b)


@pytest.mark.parametrize("sector", [0, 3])  # sector 0's disc straddles φ = 0 and wraps round
@pytest.mark.parametrize("grid", [GridParams(0.01, 5.0), GridParams(), GridParams(0.001, 1.0)])
def test_one_viewpoint_covers_the_geodesic_disc(sector: int, grid: GridParams) -> None:
    cable = _straight()
    vps = viewpoints(cable)
    vp = _vp(vps, 1, sector)  # s = 0.15 m, away from the ends
    cov = coverage([cable], vps, [vp.id], grid=grid).cables["S"]
    g = cov.grid
    # Hand count: the foot sits on a cell corner, so the covered cells are the lattice points
    # (Δs (i + 1/2), r Δφ (j + 1/2)) inside the disc, counted here without the code under test.
    n = math.ceil(RF / min(g.ds, R * g.dphi)) + 1
    count = sum(math.hypot(g.ds * (i + 0.5), R * g.dphi * (j + 0.5)) <= RF
                for i in range(-n, n) for j in range(-n, n))
    assert cov.covered.sum() == count
    assert cov.covered_area_m2 == pytest.approx(count * R * g.dphi * g.ds, rel=1e-12)
    low, high = _disc_bracket(RF, g.diagonal)
    assert low <= cov.covered_area_m2 <= high  # π r_f² to the grid's resolution
    assert cov.fraction == pytest.approx(cov.covered_area_m2 / (2 * math.pi * R * 0.4), rel=1e-12)
    # The disc sits about the foot (s = 0.15, φ = sector · 45°), wrapped round φ = 0.
    i, j = np.nonzero(cov.covered)
    d_phi = (g.phi[j] - math.radians(45 * sector) + math.pi) % (2 * math.pi) - math.pi
    assert abs(g.s[i].mean() - 0.15) < 1e-12 and abs(d_phi.mean()) < 1e-12
    assert set(np.unique(cov.label)) == {0, cov.labels.index(NOT_REACHED), cov.labels.index(OUTSIDE)}


def _default_gaps() -> set[tuple[int, int]]:
    """The cells of the 0.4 m, r = 0.06 jacket the default sampling leaves, counted by hand.

    Rings sit at s = 0.05, 0.15, 0.25, 0.35 m, feet every 45° from φ = 0. On the default grid
    (5 mm × 2.5°) the rows nearest the mid-lines s = 0.1, 0.2, 0.3 m and the ends are u = 2.5 mm
    off them: 47.5 mm from the nearest ring. A cell at arc x from the nearest sector line is
    outside every footprint when 47.5² + x² > 50², x > 15.6 mm = 14.9°: the six columns of
    centres 16.25°..28.75° about each 22.5° + 45° k. The next rows (u = 7.5 mm) would need
    x > 26.3 mm, beyond the 23.6 mm half sector, and are covered.
    """
    rows = (0, 19, 20, 39, 40, 59, 60, 79)
    cols = [j + 18 * k for k in range(8) for j in range(6, 12)]
    return {(i, j) for i in rows for j in cols}


def test_every_viewpoint_reached_leaves_the_lenses_between_rings() -> None:
    """The domain defaults do not cover the whole jacket: (Δ/2)² + (πr/8)² = 0.0553² > r_f²."""
    cable = _straight()
    vps = viewpoints(cable)
    cov = coverage([cable], vps, [v.id for v in vps]).cables["S"]
    gaps = {(int(i), int(j)) for i, j in zip(*np.nonzero(~cov.covered), strict=True)}
    assert gaps == _default_gaps()
    assert (cov.label[~cov.covered] == cov.labels.index(OUTSIDE)).all()
    assert cov.fraction == pytest.approx(1 - len(gaps) / cov.label.size, rel=1e-12)  # 0.9667
    assert cov.area_by_label() == pytest.approx(
        {COVERED: cov.covered_area_m2, OUTSIDE: cov.area_m2 - cov.covered_area_m2})


def test_the_default_sampling_covers_96_percent_of_a_006_jacket() -> None:
    """At a fine grid, footprints shrunk and grown by D/2 bracket the true covered share, and the
    lens integral (3.84 % uncovered) falls inside: full coverage does not."""
    cable = _straight()
    grid = GridParams(0.0005, 0.25)
    half = jacket_grid(cable, grid).diagonal / 2
    shrunk, grown = (viewpoints(cable, ViewpointParams(footprint_radius_m=RF + d)) for d in (-half, half))
    share = [coverage([cable], vps, [v.id for v in vps], grid=grid).cables["S"].fraction
             for vps in (shrunk, grown)]
    truth = 1 - _lens_fraction(0.10, R, 8, RF)
    assert truth == pytest.approx(0.96165, abs=1e-5)
    assert share[0] <= truth <= share[1] < 1.0


def test_rings_close_enough_cover_everything() -> None:
    """(Δ/2)² + (πr/8)² <= r_f², and an end margin within sqrt(r_f² - (πr/8)²): no gap left."""
    cable = _straight()
    vps = viewpoints(cable, ViewpointParams(axial_step_m=0.08, end_margin_m=0.04))
    cov = coverage([cable], vps, [v.id for v in vps])
    assert cov.total == 1.0 and cov.area_by_label().keys() == {COVERED}


def test_nothing_reached_labels_every_cell_with_a_reason() -> None:
    cable = _straight()
    vps = viewpoints(cable)
    reasons = {v.id: "collision" if v.sector % 2 == 0 else "out of reach" for v in vps
               if "/s0003/" not in v.id}
    cov = coverage([cable], vps, [], reasons=reasons)
    c = cov.cables["S"]
    assert cov.total == 0.0 and cov.per_cable == {"S": 0.0}
    names = np.array(c.labels)[c.label]
    assert COVERED not in names
    assert {(int(i), int(j)) for i, j in zip(*np.nonzero(names == OUTSIDE), strict=True)} == _default_gaps()
    # Cell centres (s, φ) = (0.1525, 91.25°) and (0.1525, 113.75°): nearest foot (0.15, 90°), a
    # collision, and (0.15, 135°), out of reach. The last ring (s = 0.35) has no reasons given.
    col = c.grid.phi.searchsorted(math.radians(90))
    assert names[30, col] == "collision" and names[30, col + 9] == "out of reach"
    assert names[75, col] == NOT_REACHED
    assert set(names.ravel()) == {"collision", "out of reach", NOT_REACHED, OUTSIDE}


def test_total_is_area_weighted_over_cables_and_sleeves() -> None:
    thin = _straight(1.0)
    sleeved = Cable("J", ((0.0, 1.0, 1.0), (1.0, 1.0, 1.0)), R, joint=(CableJoint(0.5, 0.3, 0.125),))
    vps = scene_viewpoints([thin, sleeved])
    cov = coverage([thin, sleeved], vps, [v.id for v in vps if v.cable == "S"])
    area = {"S": 2 * math.pi * R, "J": 2 * math.pi * (0.7 * R + 0.3 * 0.125)}  # Pappus, ∫ 2π r ds
    for cid, c in cov.cables.items():
        assert c.area_m2 == pytest.approx(area[cid], rel=1e-12)
    assert cov.per_cable["J"] == 0.0
    assert cov.total == pytest.approx(cov.per_cable["S"] * area["S"] / sum(area.values()), rel=1e-12)


def test_covered_cells_are_the_cells_coverage_calls_covered() -> None:
    """The bound's one-pass mask against coverage's nearest-footprint labelling, on rect's bend,
    drop and sleeve with a random half of the viewpoints reached, and on a sleeved cable with
    none of its viewpoints reached (every cell uncovered)."""
    scene = build_scene("rect", length_m=4.0)
    cables = [c for c in scene.cables if c.id in ("L1-A", "L3-C")] + [
        Cable("J", ((0.0, 1.0, 1.0), (1.0, 1.0, 1.0)), R, joint=(CableJoint(0.5, 0.3, 0.125),))]
    vps = scene_viewpoints(cables)
    rng = np.random.default_rng(2)
    reached = [v.id for v in vps if v.cable != "J" and rng.random() < 0.5]
    for grid in (None, GridParams(0.01, 5.0)):
        full = coverage(cables, vps, reached, grid=grid)
        mask = covered_cells(cables, vps, reached, grid=grid)
        assert mask.keys() == full.cables.keys()
        for cid, c in full.cables.items():
            assert np.array_equal(mask[cid].covered, c.covered), cid
            assert np.array_equal(mask[cid].grid.area, c.grid.area)
        assert 0.0 < full.per_cable["L1-A"] < 1.0 and not mask["J"].covered.any()
        assert jacket_share(mask) == (full.total, full.per_cable)  # the bound's sums, to the last digit
    with pytest.raises(UserInputError, match="no viewpoint 'nope'"):
        covered_cells(cables, vps, ["nope"])


def _rings(length: float, p: ViewpointParams) -> int:
    """ceil((L - 2 m) / Δ) + 1 rings (targets module docstring)."""
    return math.ceil((length - 2 * p.end_margin_m) / p.axial_step_m - 1e-9) + 1


def test_rect_gets_viewpoints_through_the_bend_the_drop_and_the_sleeve() -> None:
    cables = build_scene("rect").cables
    p = ViewpointParams()
    vps = scene_viewpoints(cables, p)
    assert len(vps) == sum(p.sectors * _rings(c.length_m, p) for c in cables) == 12056
    assert len({v.id for v in vps}) == len(vps)
    for cable in cables:
        mine = [v for v in vps if v.cable == cable.id]
        s = np.unique([v.s_m for v in mine])
        gaps = np.diff(s)
        assert s[0] == pytest.approx(0.05) and s[-1] == pytest.approx(cable.length_m - 0.05)
        assert np.ptp(gaps) < 1e-9 and gaps.max() <= 0.10 + 1e-12
        # Every tip stands off the jacket it faces, bends included: off its own ring's centre
        # by exactly the reach, and off the whole centre line by no less than the reach less
        # 0.2 mm (a ring next to a vertex of the drop's polyline is that much nearer the next
        # segment on the inside of the turn).
        reach = []
        for v in mine:
            centre, tangent = point_on(cable, v.s_m)
            off = v.position - centre
            sleeve = any(abs(v.s_m - j.s_m) <= j.length_m / 2 for j in cable.joint)
            reach.append((0.125 if sleeve else R) + STANDOFF)
            assert np.linalg.norm(off) == pytest.approx(reach[-1], abs=1e-12) and abs(off @ tangent) < 1e-12
            np.testing.assert_allclose(v.approach, -off / reach[-1], atol=1e-12)
        tips = np.array([v.position for v in mine])
        dist = np.min([segment_distance(tips, a, b) for a, b in zip(cable.xyz[:-1], cable.xyz[1:],
                                                                    strict=True)], axis=0)
        assert (dist >= np.array(reach) - 2e-4).all()
    tangents = {c.id: np.array([point_on(c, v.s_m)[1] for v in vps if v.cable == c.id]) for c in cables}
    assert (np.abs(tangents["L2-C"][:, 1]) > 0.05).any()  # the joint bay's S-bend
    assert (np.abs(tangents["R3-A"][:, 2]) > 0.05).any()  # the drop between tiers
    sleeve = [v for v in vps if v.cable == "L2-C" and np.isclose(v.footprint.jacket_radius_m, 0.125)]
    assert len(sleeve) == 8 * 9  # rings every 0.1 m over the 0.9 m sleeve


def test_a_tilted_probe_moves_the_footprint_by_standoff_tan_theta() -> None:
    cable = _straight()
    vps = viewpoints(cable)
    vp = _vp(vps, 2, 2)  # s = 0.25, facing down: normal -z, approach +z
    t, e_phi = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])  # dn/dφ at φ = 90°: -side = +y
    for deg in (3.0, 15.0):  # the contact and non-contact acceptance cones
        th = math.radians(deg)
        s, phi = footprint_centre(vp, math.cos(th) * vp.approach + math.sin(th) * t)
        assert s - 0.25 == pytest.approx(STANDOFF * math.tan(th), abs=1e-12)  # exact along the cable
        assert phi == pytest.approx(math.pi / 2, abs=1e-12)
        s, phi = footprint_centre(vp, math.cos(th) * vp.approach + math.sin(th) * e_phi)
        big = R + STANDOFF  # the line from the tip meets the circle of radius R
        lam = big * math.cos(th) - math.sqrt(R**2 - (big * math.sin(th)) ** 2)
        exact = R * math.atan2(lam * math.sin(th), big - lam * math.cos(th))
        assert s == pytest.approx(0.25, abs=1e-12)
        assert R * (phi - math.pi / 2) == pytest.approx(exact, abs=1e-12)
        assert R * (phi - math.pi / 2) == pytest.approx(STANDOFF * math.tan(th), rel=(STANDOFF / R) * th)
    nominal = (vp.s_m, math.pi / 2)
    assert footprint_centre(vp, -vp.approach) == nominal  # pointing away: the nominal foot
    assert footprint_centre(vp, t) == nominal  # along the cable: never meets it


def test_a_tilted_probe_covers_a_shifted_disc() -> None:
    cable = _straight()
    vps = viewpoints(cable)
    vp = _vp(vps, 2, 2)
    th = math.radians(15.0)
    axis = math.cos(th) * vp.approach + math.sin(th) * np.array([1.0, 0.0, 0.0])
    grid = GridParams(0.001, 1.0)
    c = coverage([cable], vps, [vp.id], probe_axes={vp.id: axis}, grid=grid).cables["S"]
    i, _ = np.nonzero(c.covered)
    assert c.grid.s[i].mean() == pytest.approx(0.25 + STANDOFF * math.tan(th), abs=c.grid.ds / 2)
    low, high = _disc_bracket(RF, c.grid.diagonal)
    assert low <= c.covered_area_m2 <= high
    # The strip of the nominal disc the tilt uncovered is put down to the tilt.
    assert TILTED in c.area_by_label()


def test_bad_ids_and_grids_are_user_errors() -> None:
    cable = _straight()
    vps = viewpoints(cable)
    first, second = vps[0].id, vps[1].id
    with pytest.raises(UserInputError, match="reached: no viewpoint 'nope'"):
        coverage([cable], vps, ["nope"])
    with pytest.raises(UserInputError, match="is reached and has a reason"):
        coverage([cable], vps, [first], reasons={first: "collision"})
    with pytest.raises(UserInputError, match="is not reached"):
        coverage([cable], vps, [first], probe_axes={second: np.ones(3)})
    with pytest.raises(UserInputError, match="not among the cables"):
        coverage([_straight(0.5, joint=())][:0], vps, [])
    with pytest.raises(ParamError, match="angle_deg must divide 360"):
        GridParams(angle_deg=7.0)
