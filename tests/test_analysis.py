"""Analyses: ellipse fit, singular grid, fast statics = reference, Figure 8 by hand, workspace stats."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from tendonplan.analysis.ellipse import min_area_ellipse
from tendonplan.analysis.mounts import parse_mount
from tendonplan.analysis.singularity import NOT_SINGULAR, SINGULAR_CLASSES
from tendonplan.analysis.statics_sweep import (
    StaticsSweepParams,
    cable_stretch_sweep,
    compliance_deflection,
    joint_torques,
)
from tendonplan.analysis.workspace import (
    ChunkEvaluator,
    ChunkStore,
    TunnelSection,
    WorkspaceParams,
    analyse_workspace,
    check_samples,
    sample_workspace,
    section_coverage,
)
from tendonplan.errors import UserInputError

G = 9.81


# --- ellipse ---------------------------------------------------------------------------------------


def _ellipse_cloud(rng, a: float, b: float, angle: float, center: tuple[float, float], n: int,
                   boundary: int = 0) -> np.ndarray:
    r = np.sqrt(rng.uniform(size=n))
    t = rng.uniform(0.0, 2.0 * math.pi, n)
    local = np.column_stack((a * r * np.cos(t), b * r * np.sin(t)))
    if boundary:
        tb = np.linspace(0.0, 2.0 * math.pi, boundary, endpoint=False)
        local = np.vstack((local, np.column_stack((a * np.cos(tb), b * np.sin(tb)))))
    c, s = math.cos(angle), math.sin(angle)
    return local @ np.array([[c, s], [-s, c]]) + np.asarray(center)


def test_ellipse_recovers_paper_axes(rng) -> None:
    """The paper's 1.25 m x 1.65 m ellipse: exact with boundary points, within 0.1% from the inside."""
    a, b, angle = 1.65 / 2, 1.25 / 2, math.radians(20.0)
    e = min_area_ellipse(_ellipse_cloud(rng, a, b, angle, (0.3, 0.5), 20_000, boundary=48))
    assert e.major_axis == pytest.approx(1.65, abs=1e-5)
    assert e.minor_axis == pytest.approx(1.25, abs=1e-5)
    assert e.angle_rad == pytest.approx(angle, abs=1e-4)
    assert e.center == pytest.approx((0.3, 0.5), abs=1e-5)
    inner = min_area_ellipse(_ellipse_cloud(rng, a, b, angle, (0.3, 0.5), 20_000))
    assert inner.major_axis == pytest.approx(1.65, rel=1e-3) and inner.minor_axis <= 1.25
    assert inner.minor_axis == pytest.approx(1.25, rel=1e-3)
    assert inner.contains(_ellipse_cloud(rng, a, b, angle, (0.3, 0.5), 1000) * 0.999).all()


def test_ellipse_of_a_square_is_its_circumcircle() -> None:
    e = min_area_ellipse(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.5, 0.5]]))
    assert e.semi_major == pytest.approx(math.sqrt(0.5), abs=1e-6)
    assert e.semi_minor == pytest.approx(math.sqrt(0.5), abs=1e-6)
    with pytest.raises(ValueError, match="collinear"):
        min_area_ellipse(np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]))


# --- singularity -----------------------------------------------------------------------------------


def test_singular_fraction_of_a_known_grid(paper) -> None:
    """3x3x3 grid over (θb1, α, θb2): singular exactly where the wrist is straight and either the
    elbow is straight (σmin = 0, the stretched arm) or the shoulder is at zero bend too (σmin 0.015).
    """
    vals = (-30.0, 0.0, 30.0)
    Q = np.radians([[20, 10, b1, a, -20, 15, b2] for b1, a, b2 in itertools.product(vals, vals, vals)])
    out = ChunkEvaluator(paper, WorkspaceParams()).evaluate(Q)
    sigma_pin = np.array([paper.sigma_min(q) for q in Q])
    np.testing.assert_allclose(out["sigma_min"], sigma_pin, atol=1e-7)  # √eig(J Jᵀ) near 0
    singular = out["singular_class"] != NOT_SINGULAR
    deg = np.degrees(Q)
    expected = (np.abs(deg[:, 6]) < 1e-9) & ((np.abs(deg[:, 3]) < 1e-9) | (np.abs(deg[:, 2]) < 1e-9))
    assert singular.tolist() == expected.tolist()
    assert singular.mean() == pytest.approx(5 / 27)
    assert out["sigma_min"][expected].max() == pytest.approx(0.0149, abs=5e-4)
    assert np.all(out["sigma_min"][~expected] > 0.069)
    assert set(out["singular_class"][singular]) == {SINGULAR_CLASSES.index("stretched")}


# --- statics sweep (Figure 8) ----------------------------------------------------------------------

HAND_POSE_DEG = (0.0, 0.0, 30.0, 45.0, 60.0, 0.0, 30.0)


def test_figure8_elbow_cables_by_hand(paper) -> None:
    """At θm1 = θr1 = θr2 = 0, θb1 = β: the shoulder is Ry(β), the elbow axis (cos β, 0, -sin β), and
    with d = h + l_probe the tip seen from the elbow pivot C, in C's frame, has
    r_y = d sin θb2 sin θm2 cos α - (k2 + d cos θb2) sin α, so the end load gives
    τ_α = -m g cos β r_y. The elbow block
    a5 T5 + a6 T6 = rhs_α with a5 = k1 k2 cos α / L5 = -a6 L6 / L5 has its max-margin point at
    T5 - mid = mid - T6, so ΔT5 = -ΔT6 = Δτ_α / (a5 - a6) and ΔL = ΔT / k.
    """
    k1, k2, h, lp, k = 0.05, 0.10, 0.15, 0.05, 1000.0
    beta, alpha, m2, b2 = (math.radians(v) for v in (30.0, 45.0, 60.0, 30.0))
    loads = (0.1, 0.4, 0.7, 1.0)
    sweep = cable_stretch_sweep(paper, StaticsSweepParams(HAND_POSE_DEG, loads))
    assert sweep.feasible.all()
    L5 = math.sqrt(k1**2 + k2**2 + 2 * k1 * k2 * math.sin(alpha))
    L6 = math.sqrt(k1**2 + k2**2 - 2 * k1 * k2 * math.sin(alpha))
    a5, a6 = k1 * k2 * math.cos(alpha) / L5, -k1 * k2 * math.cos(alpha) / L6
    d = h + lp
    r_y = d * math.sin(b2) * math.sin(m2) * math.cos(alpha) - (k2 + d * math.cos(b2)) * math.sin(alpha)
    arm = -math.cos(beta) * r_y
    for i, m in enumerate(loads):
        tau = m * G * arm
        assert sweep.joint_torques[i, 3] == pytest.approx(tau, rel=1e-9)
        assert sweep.delta_length_m[i, 4] == pytest.approx(tau / (a5 - a6) / k, rel=1e-9)
        assert sweep.delta_length_m[i, 5] == pytest.approx(-tau / (a5 - a6) / k, rel=1e-9)
    # 1 kg on this pose: 15.30 mm on the elbow cables.
    assert sweep.delta_length_m[-1, 4] == pytest.approx(0.015302, abs=1e-6)


def test_figure8_default_pose_and_compliance(paper) -> None:
    sweep = cable_stretch_sweep(paper, StaticsSweepParams())
    assert sweep.feasible.all() and len(sweep.loads_kg) == 10
    np.testing.assert_allclose(sweep.stiffness_n_per_m, 1000.0)
    # Balance: every distribution satisfies J_Lᵀ T = -∇V + Jᵀ F.
    st = paper.state(sweep.q)
    J_L, J = paper.cables.jacobian(st), st.position_jacobian()
    for m, T in zip(sweep.loads_kg, sweep.tensions_n, strict=True):
        F = np.array([0.0, 0.0, -m * G])
        np.testing.assert_allclose(J_L.T @ T, -paper.gravity(sweep.q) + J.T @ F, atol=1e-8)
    # The end load stretches the elbow cables in opposite senses by the same amount.
    np.testing.assert_allclose(sweep.delta_length_m[:, 4], -sweep.delta_length_m[:, 5], atol=1e-12)
    # Compliance: the passive tension change balances the load increment; deflection is linear in F.
    F = np.array([0.0, 0.0, -G])
    dx, dq, dT = compliance_deflection(paper, sweep.q, F, 1000.0)
    np.testing.assert_allclose(J_L.T @ dT, J.T @ F, atol=1e-9)
    np.testing.assert_allclose(dx, J @ dq)
    assert F @ dx > 0.0  # the tip gives way along the load
    np.testing.assert_allclose(sweep.deflection_m[-1], dx, rtol=1e-12)
    np.testing.assert_allclose(compliance_deflection(paper, sweep.q, F, 1e5)[0], dx / 100, rtol=1e-9)
    np.testing.assert_allclose(joint_torques(paper, sweep.q, F), J.T @ F)


def test_statics_bad_input(paper) -> None:
    with pytest.raises(UserInputError, match="outside"):
        cable_stretch_sweep(paper, StaticsSweepParams(pose_deg=(0, 0, 0, 150, 0, 0, 0)))
    with pytest.raises(UserInputError, match="loads"):
        cable_stretch_sweep(paper, StaticsSweepParams(loads_kg=(-1.0,)))
    with pytest.raises(UserInputError, match="stiffness"):
        cable_stretch_sweep(paper, StaticsSweepParams(stiffness_n_per_m=0.0))


# --- workspace -------------------------------------------------------------------------------------


def test_workspace_statistics_and_determinism(paper) -> None:
    params = WorkspaceParams(samples=30_000, seed=7, workers=1, chunk=4096)
    result = analyse_workspace(paper, params)
    s = result.summary()
    assert s["samples"] == 30_000 and s["accepted"] == 30_000  # default radii: no self-contact
    # About a quarter of uniform samples are not tension-feasible (arm-model.md).
    assert 0.70 < s["tension_feasible_fraction"] < 0.78
    assert 0.065 < s["singular_fraction"] < 0.09
    classes = s["singular"]["classes"]
    assert classes["stretched"] > 0.8 * s["singular"]["singular"] > 0
    assert 1.1 < s["yoz_minor_axis"] < 1.3 and 1.7 < s["yoz_major_axis"] < 1.95
    assert 0.0 < s["section_coverage_tension_feasible"] <= s["section_coverage"] < 0.35
    assert 0.08 < s["manipulability_median"] < 0.1
    # Same samples whatever the number of worker processes.
    small = WorkspaceParams(samples=5000, seed=7, chunk=1024, workers=1)
    one = sample_workspace(paper, small)
    two = sample_workspace(paper, WorkspaceParams(samples=5000, seed=7, chunk=1024, workers=2))
    for key in ("q", "tip_world", "sigma_min", "tension_margin_n", "singular_class"):
        np.testing.assert_array_equal(getattr(one, key), getattr(two, key))


def test_section_coverage_of_a_known_rectangle() -> None:
    """Tips filling y ∈ [-0.49, 0.51], z ∈ [0, 0.5] from a base 0.4 m up: 1.0 x 0.5 of 2.5 x 1.8 m.

    (The rectangle is aligned with the 2 cm cells, which start at the section's left wall.)
    """
    sec = TunnelSection()
    y, z = np.meshgrid(np.arange(-0.49, 0.51, 0.01) + 0.005, np.arange(0.0, 0.5, 0.01) + 0.005)
    tips = np.column_stack((np.zeros(y.size), y.ravel(), z.ravel()))
    cov = section_coverage(tips, np.zeros(3), sec)
    assert cov.fraction == pytest.approx(0.5 / 4.5)
    assert cov.hit.shape == (90, 125) and cov.hit[20:45, 38:88].all() and not cov.hit[:20].any()
    far = section_coverage(tips + np.array([0.0, 5.0, 0.0]), np.zeros(3), sec)
    assert far.fraction == 0.0


def test_sample_limits() -> None:
    with pytest.raises(UserInputError, match="> 0"):
        check_samples(0, 7, WorkspaceParams())
    with pytest.raises(UserInputError, match="GiB"):
        check_samples(10**12, 7, WorkspaceParams())


def test_mounts() -> None:
    np.testing.assert_allclose(parse_mount("sideways").rotation @ [0, 0, 1], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(parse_mount("inverted").rotation @ [0, 0, 1], [0, 0, -1], atol=1e-15)
    np.testing.assert_allclose(parse_mount("tilt:30").rotation @ [0, 0, 1],
                               [0, 0.5, math.sqrt(3) / 2], atol=1e-15)
    for bad in ("sideway", "tilt:", "tilt:x", "tilt:200"):
        with pytest.raises(UserInputError, match="unknown mount"):
            parse_mount(bad)


def test_tension_feasibility_depends_on_mount(paper) -> None:
    """Gravity follows the mount: hanging the arm changes which samples the cables can hold."""
    params = WorkspaceParams(samples=4000, seed=3, workers=1)
    up = sample_workspace(paper, params)
    down = sample_workspace(paper.with_mount(parse_mount("inverted")), params)
    np.testing.assert_array_equal(up.sigma_min, down.sigma_min)
    assert not np.array_equal(up.tension_feasible, down.tension_feasible)
    np.testing.assert_allclose(down.tip_world[:, 2], -up.tip_world[:, 2], atol=1e-12)
    np.testing.assert_array_equal(up.q, down.q)


def test_workspace_of_a_robot_without_cables(panda) -> None:
    """Any URDF: a Panda gets the kinematic analyses; meshes in self-contact at rest are rejected."""
    result = analyse_workspace(panda, WorkspaceParams(samples=1500, seed=1, workers=1))
    s = result.summary()
    assert s["tension_feasible_fraction"] is None and s["section_coverage_tension_feasible"] is None
    assert 0 < s["self_collision_rejected"] < s["samples"] == 1500
    assert s["accepted"] + s["self_collision_rejected"] == 1500
    assert s["yoz_major_axis"] > s["yoz_minor_axis"] > 0.5


def test_interrupted_run_resumes_from_its_chunks(paper, tmp_path) -> None:
    """Chunks already on disk are not evaluated again, and the result equals a straight run."""
    params = WorkspaceParams(samples=3000, seed=3, chunk=1000, workers=1)
    straight = sample_workspace(paper, params)
    folder = tmp_path / "chunks"
    store = ChunkStore(folder, paper, params)
    part = ChunkEvaluator(paper, params).run(1, 1000)  # as if the run had stopped after chunk 1
    marked = dict(part, sigma_min=np.full(1000, -1.0))  # a value no evaluation gives
    store.save(1, marked)
    resumed = sample_workspace(paper, params, checkpoint=folder)
    assert np.all(resumed.sigma_min[1000:2000] == -1.0)  # taken from disk, not recomputed
    np.testing.assert_array_equal(resumed.sigma_min[:1000], straight.sigma_min[:1000])
    np.testing.assert_array_equal(resumed.tension_feasible, straight.tension_feasible)
    assert folder.exists()  # the caller removes the chunks once its outputs are in place
    # Chunks of another run (other seed) are discarded, not mixed in.
    ChunkStore(folder, paper, params).save(0, marked)
    other = WorkspaceParams(samples=3000, seed=4, chunk=1000, workers=1)
    assert np.all(sample_workspace(paper, other, checkpoint=folder).sigma_min >= 0.0)
