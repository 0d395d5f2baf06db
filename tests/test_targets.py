"""Viewpoints on cables: positions at the standoff, approach along the inward normal, sectors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tendonplan.config import ParamError
from tendonplan.errors import UserInputError
from tendonplan.plan.targets import (
    ViewpointParams,
    jacket_radii,
    jacket_radius,
    point_on,
    ring,
    ring_positions,
    viewpoints,
)
from tendonplan.scene.cables import Cable, CableJoint


def _bent() -> Cable:
    return Cable("B", ((0.0, 0.0, 1.0), (2.0, 0.0, 1.0), (2.0, 2.0, 1.0)), 0.06,
                 joint=(CableJoint(s_m=3.0, length_m=0.5, radius_m=0.125),))


def test_ring_on_a_straight_run() -> None:
    vps = ring(_bent(), 1.0, sectors=4, standoff_m=0.03)
    d = 0.06 + 0.03
    expected = [(1, -d, 1), (1, 0, 1 - d), (1, d, 1), (1, 0, 1 + d)]  # -y, down, +y, up
    for vp, pos in zip(vps, expected, strict=True):
        np.testing.assert_allclose(vp.position, pos, atol=1e-12)
        # The probe points at the axis, and the tip is exactly the standoff off the jacket.
        axis_point = np.array([1.0, 0.0, 1.0])
        np.testing.assert_allclose(vp.approach, (axis_point - vp.position) / d, atol=1e-12)
        assert np.linalg.norm(vp.position - axis_point) - 0.06 == pytest.approx(0.03)
    assert [vp.sector for vp in vps] == [0, 1, 2, 3]


def test_ring_after_the_bend_and_on_the_joint_sleeve() -> None:
    cable = _bent()
    centre, tangent = point_on(cable, 3.0)
    np.testing.assert_allclose(centre, [2.0, 1.0, 1.0])
    np.testing.assert_allclose(tangent, [0.0, 1.0, 0.0])
    assert jacket_radius(cable, 3.0) == 0.125 and jacket_radius(cable, 2.5) == 0.06
    for vp in ring(cable, 3.0, sectors=8):
        r = vp.position - centre
        assert abs(r @ tangent) < 1e-12  # in the plane across the cable
        assert np.linalg.norm(r) == pytest.approx(0.125 + 0.03)
        np.testing.assert_allclose(vp.approach, -r / np.linalg.norm(r), atol=1e-12)
    angles = [math.atan2(v.position[2] - 1.0, v.position[0] - 2.0) for v in ring(cable, 3.0, 8)]
    np.testing.assert_allclose(np.diff(np.unwrap(angles)), -np.pi / 4, atol=1e-12)


def test_out_of_range_is_a_user_error() -> None:
    with pytest.raises(UserInputError, match=r"s = 5.0 m is outside \[0, 4.000\]"):
        ring(_bent(), 5.0)
    with pytest.raises(UserInputError, match="sectors must be >= 1"):
        ring(_bent(), 1.0, sectors=0)


def test_rings_along_the_whole_cable() -> None:
    p = ViewpointParams()
    np.testing.assert_allclose(ring_positions(1.0, p), np.arange(0.05, 1.0, 0.1), atol=1e-12)  # 10 rings
    s = ring_positions(1.03, p)  # 0.93 m between the end rings: 11 rings 0.093 m apart
    assert len(s) == 11 and s[0] == 0.05 and s[-1] == pytest.approx(0.98)
    np.testing.assert_allclose(np.diff(s), 0.093, atol=1e-12)
    np.testing.assert_allclose(ring_positions(0.08, p), [0.04])  # shorter than two margins


def test_viewpoints_carry_ids_and_nominal_footprints() -> None:
    cable = _bent()
    vps = viewpoints(cable)
    assert len(vps) == 8 * 40 and len({v.id for v in vps}) == len(vps)
    assert vps[0].id == "B/s0000/k0" and vps[-1].id == "B/s0039/k7"
    for vp in vps[8:16]:  # ring 1 is the same as `ring` at its arc length
        twin = ring(cable, vp.s_m)[vp.sector]
        np.testing.assert_array_equal(vp.position, twin.position)
        np.testing.assert_array_equal(vp.approach, twin.approach)
    # Rings 0.1 m apart from s = 0.05: four well inside the sleeve (2.75..3.25 m), the rest off it.
    near = {v.footprint.jacket_radius_m for v in vps if abs(v.s_m - 3.0) < 0.2}
    far = {v.footprint.jacket_radius_m for v in vps if abs(v.s_m - 3.0) > 0.3}
    assert sum(abs(v.s_m - 3.0) < 0.2 for v in vps) == 8 * 4 and near == {0.125} and far == {0.06}
    foot = vps[8 + 3].footprint  # ring 1, sector 3: 135° from side (-y), towards down
    assert (foot.s_m, foot.phi_rad, foot.radius_m) == (vps[8].s_m, 3 * math.pi / 4, 0.05)
    np.testing.assert_allclose(foot.side, [0, -1, 0])
    np.testing.assert_allclose(foot.turned, [0, 0, -1])


def test_jacket_radii_match_jacket_radius() -> None:
    cable = _bent()
    s = np.linspace(0.0, 4.0, 81)
    np.testing.assert_array_equal(jacket_radii(cable, s), [jacket_radius(cable, float(v)) for v in s])


def test_bad_viewpoint_params_are_param_errors() -> None:
    with pytest.raises(ParamError, match="sectors must be >= 1"):
        ViewpointParams(sectors=0)
    with pytest.raises(ParamError, match="axial_step_m must be > 0"):
        ViewpointParams(axial_step_m=0.0)
