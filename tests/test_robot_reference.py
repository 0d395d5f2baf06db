"""The paper arm against the model page's reference values and an independent closed form."""

from __future__ import annotations

import numpy as np
import pytest

from tendonplan.robot import PaperArmParams
from tendonplan.robot.statics import solve_tensions

# arm-model.md, "Reference values" and "Statics".
REFERENCE = [
    ([0, 0, 0, 0, 0, 0, 0], (0, 0, 1.1),
     [0.165831] * 4 + [0.111803] * 2 + [0.165831] * 4),
    ([30, -20, 40, 90, -45, 10, 35], (0.416555, -0.027075, 0.647093),
     [0.134966, 0.157369, 0.186858, 0.185491, 0.150000, 0.050000, 0.147515, 0.179857, 0.184196,
      0.142061]),
    ([-50, 55, -25, -60, 20, -35, 50], (-0.321782, 0.509580, 0.680245),
     [0.188095, 0.136532, 0.165015, 0.168384, 0.061966, 0.145466, 0.123326, 0.163671, 0.191845,
      0.186141]),
]
SIGMA_W = {1: (0.315294, 0.134832), 2: (0.250215, 0.106421)}
GRAVITY = {
    1: [1.42629, -1.42629, -11.64947, -2.38506, 0.21762, 0.0, -1.46804],
    2: [0.19305, -0.19305, 11.42795, 2.46163, -1.03894, 0.0, -0.54712],
}
FEASIBLE = {1: False, 2: True}


@pytest.mark.parametrize("row", range(3))
def test_reference_tip_and_cable_lengths(paper, row: int) -> None:
    q_deg, tip, lengths = REFERENCE[row]
    state = paper.state(np.radians(q_deg))
    # The page rounds to 6 decimals, so agreement is within half a unit of the last digit.
    np.testing.assert_allclose(state.tip_position, tip, atol=5e-7)
    np.testing.assert_allclose(paper.cables.lengths(state), lengths, atol=5e-7)


@pytest.mark.parametrize("row", [1, 2])
def test_reference_sigma_manipulability_gravity_feasibility(paper, row: int) -> None:
    q = np.radians(REFERENCE[row][0])
    state = paper.state(q)
    assert state.sigma_min == pytest.approx(SIGMA_W[row][0], abs=5e-7)
    assert state.manipulability == pytest.approx(SIGMA_W[row][1], abs=5e-7)
    np.testing.assert_allclose(paper.gravity(q), GRAVITY[row], atol=5e-6)
    assert solve_tensions(paper, q).feasible is FEASIBLE[row]


def test_rest_pose_is_singular_and_mass_is_paper(paper) -> None:
    assert paper.sigma_min(np.zeros(7)) == pytest.approx(0.0, abs=1e-12)
    assert paper.total_mass() == pytest.approx(4.7, abs=1e-12)


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _tz(d):
    T = np.eye(4)
    T[2, 3] = d
    return T


def _rodrigues(k, angle):
    """Homogeneous rotation about unit axis k (the paper's Rodrigues tilt)."""
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
    return T


def closed_form_tip(p: PaperArmParams, q) -> np.ndarray:
    """The page's first form O_T_o = Rot(k, θb) Tz(h) Rz(θr): independent of the URDF's Z-Y-Z."""
    tm1, tr1, tb1, alpha, tm2, tr2, tb2 = q
    h = p.joint_height_m

    def joint(tm, tr, tb):
        return _rodrigues((-np.sin(tm), np.cos(tm), 0.0), tb) @ _tz(h) @ _rz(tr)

    T = (joint(tm1, tr1, tb1) @ _tz(p.upper_arm_m) @ _rx(alpha) @ _tz(p.intermediate_link_m)
         @ joint(tm2, tr2, tb2) @ _tz(p.probe_length_m))
    return T[:3, 3], T[:3, 2]


def test_pinocchio_fk_matches_closed_form(paper, rng) -> None:
    p = PaperArmParams()
    for q in paper.random_q(200, rng):
        tip, axis = closed_form_tip(p, q)
        state = paper.state(q, jacobians=False)
        np.testing.assert_allclose(state.tip_position, tip, atol=1e-12)
        np.testing.assert_allclose(state.probe_axis, axis, atol=1e-12)


def test_elbow_cable_lengths_follow_closed_form(paper, rng) -> None:
    p = PaperArmParams()
    k1, k2 = p.elbow_bracket_m, p.intermediate_link_m
    for q in paper.random_q(50, rng):
        L = paper.cables.lengths(paper.state(q, jacobians=False))
        a = q[3]
        assert L[4] == pytest.approx(np.sqrt(k1**2 + k2**2 + 2 * k1 * k2 * np.sin(a)), abs=1e-14)
        assert L[5] == pytest.approx(np.sqrt(k1**2 + k2**2 - 2 * k1 * k2 * np.sin(a)), abs=1e-14)
