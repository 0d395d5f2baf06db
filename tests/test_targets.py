"""Viewpoints on cables: positions at the standoff, approach along the inward normal, sectors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tendonplan.errors import UserInputError
from tendonplan.plan.targets import jacket_radius, point_on, ring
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
