"""The insulation check (issue 15): analytic cases, linearity, scale, the far boundary, the paper
pose, and `tendonplan analyze field` (exit codes, JSON keys, bad input)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import trimesh

from tendonplan.analysis.field import FieldParams, build_field_model
from tendonplan.analysis.field_fem import solve_potential
from tendonplan.analysis.field_mesh import (
    Box,
    Cylinder,
    FieldMeshError,
    MeshSizing,
    Solid,
    Sphere,
    box_face_classifier,
    build_mesh,
)
from tendonplan.cli import main
from tendonplan.robot import PaperArmParams, paper_arm_robot

# --- analytic cases -------------------------------------------------------------------------

# Coaxial cylinders with two dielectrics: inner conductor a (the probe's radius) at V, epoxy
# to c, air to the grounded b. D = q / (2πr) in both, so
#   φ(r) = q/(2π ε2) ln(b/r)                          c ≤ r ≤ b
#   φ(r) = q/(2π ε2) ln(b/c) + q/(2π ε1) ln(c/r)      a ≤ r ≤ c,   q/2π = V / (ln(c/a)/ε1 + ln(b/c)/ε2)
A_M, C_M, B_M, L_M, EPS1 = 0.008, 0.03, 0.1, 0.05, 4.2


def _coax(a: float, c: float, b: float, length: float, sizing: MeshSizing):
    def classify(_centre, bbox):  # the two flat ends are symmetry planes, the mantle grounded
        return "end" if abs(bbox[5] - bbox[2]) < 1e-5 else "ground"

    axis = ((0.0, 0.0, 0.0), (0.0, 0.0, length))
    mesh = build_mesh(Cylinder(*axis, b), [Solid(Cylinder(*axis, c), "epoxy"),
                                           Solid(Cylinder(*axis, a), "hv", conductor=True)],
                      classify, sizing)
    pot = solve_potential(mesh, {"air": 1.0, "epoxy": EPS1}, {"hv": 1.0, "ground": 0.0})
    q = 1.0 / (math.log(c / a) / EPS1 + math.log(b / c))

    def exact(r):
        return np.where(r > c, q * np.log(b / r), q * math.log(b / c) + q / EPS1 * np.log(c / r))

    return mesh, pot, exact


def test_coax_two_dielectrics_within_one_percent_at_the_default_mesh():
    """The default MeshSizing (what the arm uses) resolves the probe-sized coax within 1 % of V."""
    _, pot, exact = _coax(A_M, C_M, B_M, L_M, MeshSizing())
    r = np.linspace(A_M * 1.001, B_M * 0.999, 400)
    turn = np.linspace(0.0, 26 * math.pi, 400)
    pts = np.column_stack([r * np.cos(turn), r * np.sin(turn), np.full(400, L_M / 2)])
    phi, _, tet = pot.at(pts)
    ok = tet >= 0
    assert ok.sum() > 390
    err = np.abs(phi[ok] - exact(r[ok])).max()
    assert err < 0.01, f"max |φ - φ_exact| = {err:.4f} V of 1 V"
    # E_r = q/(ε r): its volume mean over a shell r1..r2 of each layer is
    # q/ε · 2 (r2 - r1)/(r2² - r1²); P1 gives E constant per tet, so compare means, within 3 %.
    mesh = pot.mesh
    centroid = mesh.points_m[mesh.tets].mean(axis=1)
    rc = np.linalg.norm(centroid[:, :2], axis=1)
    p = mesh.points_m[mesh.tets]
    vol = np.abs(np.linalg.det(p[:, 1:] - p[:, :1])) / 6
    e_r = np.einsum("ij,ij->i", pot.e_tet_v_per_m[:, :2], centroid[:, :2]) / rc
    q = 1.0 / (math.log(C_M / A_M) / EPS1 + math.log(B_M / C_M))
    for r1, r2, eps in ((0.015, 0.025, EPS1), (0.04, 0.09, 1.0)):
        shell = (rc > r1) & (rc < r2)
        mean = (e_r[shell] * vol[shell]).sum() / vol[shell].sum()
        assert mean == pytest.approx(q / eps * 2 * (r2 - r1) / (r2**2 - r1**2), rel=0.03)


def test_the_default_mesh_is_the_same_at_every_build():
    """One meshing thread by default (field_mesh.MESH_THREADS): the same inputs give the same
    mesh, node for node, so a field check is reproducible; HXT on two threads gave another
    mesh at every build (which made the 1 % bound above fail now and then)."""
    first, _, _ = _coax(A_M, C_M, B_M, L_M, MeshSizing())
    again, _, _ = _coax(A_M, C_M, B_M, L_M, MeshSizing())
    assert np.array_equal(first.points_m, again.points_m) and np.array_equal(first.tets, again.tets)


def test_coax_error_falls_at_the_p1_rate():
    """Uniform refinement: the L2 error of φ falls like h² for P1; on these pre-asymptotic
    meshes (polygonal circles of 10-23 sides) the measured order is 1.6-1.8; asserted > 1.5."""
    errors, sizes = [], [0.012, 0.008, 0.0055]
    for h in sizes:
        mesh, pot, exact = _coax(0.02, 0.045, 0.08, 0.024, MeshSizing(
            size_min_m=h, size_max_m=h, grow_distance_m=1.0, curvature_points=0, threads=1))
        p = mesh.points_m[mesh.tets]
        vol = np.abs(np.linalg.det(p[:, 1:] - p[:, :1])) / 6
        # 4-point rule on each tet (the vertices' barycentric mix at 0.585/0.138)
        w = np.full((4, 4), 0.1381966011250105) + np.eye(4) * (0.5854101966249685 - 0.1381966011250105)
        quad = np.einsum("qk,tkd->tqd", w, p)
        r = np.linalg.norm(quad[..., :2], axis=2)
        phi_h = np.einsum("qk,tk->tq", w, pot.phi_v[mesh.tets])
        errors.append(math.sqrt((vol[:, None] / 4 * (phi_h - exact(r)) ** 2).sum() / vol.sum()))
    order = math.log(errors[0] / errors[-1]) / math.log(sizes[0] / sizes[-1])
    assert errors[0] > errors[1] > errors[2]
    assert order > 1.5, f"L2 errors {errors}, order {order:.2f}"


def test_dielectric_sphere_in_a_uniform_field():
    """Interior field 3E₀/(εr + 2) within 2 %; the box carries the exact exterior potential
    φ = -E₀ z + E₀ a³ (εr - 1)/(εr + 2) z / r³, so its distance adds no error."""
    a, eps, e0, half = 0.1, 4.2, 1000.0, 0.3
    k = (eps - 1.0) / (eps + 2.0)

    def exterior(x):
        r3 = np.linalg.norm(x, axis=1) ** 3
        return -e0 * x[:, 2] + e0 * a**3 * k * x[:, 2] / r3

    lo, hi = np.full(3, -half), np.full(3, half)
    labels = {f"{s}{c}": "outer" for s in "+-" for c in "xyz"}
    mesh = build_mesh(Box((0.0, 0.0, 0.0), (half, half, half)),
                      [Solid(Sphere((0.0, 0.0, 0.0), a), "epoxy")],
                      box_face_classifier(lo, hi, labels),
                      MeshSizing(size_min_m=0.012, size_max_m=0.05, grow_distance_m=0.3))
    pot = solve_potential(mesh, {"air": 1.0, "epoxy": eps}, {"outer": exterior})
    inside = mesh.region_mask("epoxy")
    p = mesh.points_m[mesh.tets[inside]]
    vol = np.abs(np.linalg.det(p[:, 1:] - p[:, :1])) / 6
    e_mean = (pot.e_tet_v_per_m[inside] * vol[:, None]).sum(axis=0) / vol.sum()
    assert e_mean[2] == pytest.approx(3 * e0 / (eps + 2), rel=0.02)
    assert abs(e_mean[0]) < 0.01 * e0 and abs(e_mean[1]) < 0.01 * e0


def test_a_degenerate_part_is_named():
    lo, hi = np.full(3, -1.0), np.full(3, 1.0)
    with pytest.raises(FieldMeshError, match="upper arm"):
        build_mesh(Box((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)),
                   [Solid(Cylinder((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.1), "upper arm")],
                   box_face_classifier(lo, hi, {f"{s}{c}": "o" for s in "+-" for c in "xyz"}))



def _two_rods(sizing: MeshSizing):
    """A grounded box with two 3 cm conductor rods 0.3 m apart: one `fine`, one not."""
    lo, hi = np.array([-0.4, -0.4, 0.0]), np.array([0.4, 0.4, 0.2])
    rods = [Solid(Cylinder((x, 0.0, 0.0), (x, 0.0, 0.2), 0.03), name, conductor=True, fine=fine)
            for x, name, fine in ((-0.15, "fine", True), (0.15, "coarse", False))]
    classify = box_face_classifier(lo, hi, {f"{s}{c}": "outer" for s in "+-" for c in "xyz"})
    return build_mesh(Box((0.0, 0.0, 0.1), (0.4, 0.4, 0.1)), rods, classify, sizing)


def _mean_edge_m(mesh, label: str) -> float:
    p = mesh.points_m[mesh.boundary[label]]
    return float(np.linalg.norm(p - np.roll(p, 1, axis=1), axis=2).mean())


def test_a_coarse_solid_gets_its_curvature_size_and_a_fine_one_the_minimum():
    """On the rod marked fine the triangles are size_min_m; on the other they follow its
    curvature, 2π·3 cm/16 = 11.8 mm, and the tets beside it are well shaped: sized from the
    fine rod alone, 72 % of them had a quality 6√2·V/l³max below 0.1 (big tets on small
    faces), against 0.07 % when the coarse rod sizes its own neighbourhood."""
    sizing = MeshSizing(size_min_m=0.004, size_max_m=0.1, grow_distance_m=0.4, curvature_points=16)
    mesh = _two_rods(sizing)
    coarse = 2 * math.pi * 0.03 / 16
    assert _mean_edge_m(mesh, "fine") < 1.5 * sizing.size_min_m
    assert 0.7 * coarse < _mean_edge_m(mesh, "coarse") < 1.3 * coarse
    p = mesh.points_m[mesh.tets]
    edges = np.linalg.norm(p[:, [0, 0, 0, 1, 1, 2]] - p[:, [1, 2, 3, 2, 3, 3]], axis=2)
    quality = 6 * math.sqrt(2) * np.abs(np.linalg.det(p[:, 1:] - p[:, :1])) / 6 / edges.max(axis=1) ** 3
    beside = np.isin(mesh.tets, np.unique(mesh.boundary["coarse"])).any(axis=1)
    assert beside.sum() > 500 and (quality[beside] < 0.1).mean() < 0.01


def test_the_locator_agrees_with_every_tet_tried():
    """`TetLocator` against brute force (every tet's barycentric coordinates) on points inside
    the air, inside both rods (holes: -1) and outside the box (-1); the size-class search,
    which settles what the nearest centroids do not, on its own on the same points."""
    from tendonplan.analysis.field_fem import TetLocator

    mesh = _two_rods(MeshSizing(size_min_m=0.01, size_max_m=0.08, grow_distance_m=0.3,
                                curvature_points=10))
    rng = np.random.default_rng(7)
    in_rods = [np.array([x, 0.0, 0.0]) + rng.uniform([-0.02, -0.02, 0.02], [0.02, 0.02, 0.18],
                                                     (100, 3)) for x in (-0.15, 0.15)]
    pts = np.vstack([rng.uniform([-0.45, -0.45, -0.02], [0.45, 0.45, 0.22], (700, 3)), *in_rods])
    p = mesh.points_m[mesh.tets]
    inv = np.linalg.inv(np.transpose(p[:, 1:] - p[:, :1], (0, 2, 1)))
    truth = np.full(len(pts), False)
    for i, x in enumerate(pts):
        l123 = np.einsum("kij,kj->ki", inv, x - p[:, 0])
        truth[i] = ((np.column_stack([1 - l123.sum(axis=1), l123])) >= -1e-9).all(axis=1).any()
    assert truth[:700].sum() > 300 and not truth[700:].any()
    locator = TetLocator(mesh)
    for how in ("find", "by class"):
        if how == "find":
            tet, lam = locator.find(pts)
        else:
            tet, lam = np.full(len(pts), -1), np.zeros((len(pts), 4))
            locator._settle_by_class(pts, np.arange(len(pts)), tet, lam, 1e-9)
        assert np.array_equal(tet >= 0, truth), how
        ok = tet >= 0
        assert (lam[ok] >= -1e-9).all() and np.allclose(lam[ok].sum(axis=1), 1.0)
        assert np.allclose(np.einsum("nk,nkd->nd", lam[ok], p[tet[ok]]), pts[ok], atol=1e-12), how

# --- the arm --------------------------------------------------------------------------------

COARSE = MeshSizing(size_min_m=0.012, size_max_m=0.5, grow_distance_m=1.0, curvature_points=10)
Q0 = np.zeros(7)


def _coarse(**kw) -> FieldParams:
    return FieldParams(mesh=COARSE, profile_points=120, plane_points=21, **kw)


@pytest.fixture(scope="module")
def arm_model():
    return build_field_model(paper_arm_robot(), Q0, _coarse(box_margin_m=1.5))


@pytest.fixture(scope="module")
def arm_result(arm_model):
    return arm_model.solve()


def _plane_mid(result) -> np.ndarray:
    return np.array([(p["potential_kv_min"] + p["potential_kv_max"]) / 2 for p in result.planes()])


def test_linear_in_voltage(arm_model, arm_result):
    """220 V on the same mesh gives 1e-3 of 220 kV, to the solver's tolerance."""
    low = arm_model.solve(0.22)
    ratio = low.potential.phi_v / 1e-3
    assert np.abs(ratio - arm_result.potential.phi_v).max() < 1e-6 * 220e3
    assert low.maxima()["solid"][0] == pytest.approx(1e-3 * arm_result.maxima()["solid"][0],
                                                     rel=1e-6)


def test_paper_pose_planes(arm_result):
    """Planes fall from the probe to the grounded base. Our model (collision shapes in open
    space, the paper's charged cylinder at the tip) gives plane 1 at V where the probe crosses
    it, and planes 2 and 3 well above the paper's 80 and 43 kV: about 119 and 98 kV. Bands
    asserted: ours ±8 kV (mesh and box), and the stated gap to the paper's."""
    planes = arm_result.planes()
    mid = _plane_mid(arm_result)
    assert [p["name"] for p in planes][:3] == ["wrist_moving_platform", "wrist_fixed_platform",
                                                "elbow"]
    assert (np.diff(mid) < 0).all()
    assert planes[0]["potential_kv_max"] == pytest.approx(220.0, abs=0.5)
    assert planes[-1]["potential_kv_max"] < 1.0  # the grounded fixed platform
    assert 111.0 < mid[1] < 127.0 and 90.0 < mid[2] < 106.0
    assert mid[1] - 80.0 > 25.0 and mid[2] - 43.0 > 40.0  # the gap to the paper is real
    s = arm_result.summary()
    assert 20.0 < s["max_field_profile_kv_per_m"] < 3000.0
    assert s["max_field_solid_kv_per_m"] > s["max_field_profile_kv_per_m"] * 0.5
    assert s["paper"]["paper_internal_check"]["wrist_mean_field_kv_per_m"] == pytest.approx(
        379, abs=1)


def test_far_boundary_distance(arm_result):
    """Moving the open box from 1.5 m to 3 m beyond the arm moves no plane by 1 % of V (stated
    tolerance: 2.2 kV at 220 kV)."""
    far = build_field_model(paper_arm_robot(), Q0, _coarse(box_margin_m=3.0)).solve()
    diff = np.abs(_plane_mid(far) - _plane_mid(arm_result))
    assert diff.max() < 2.2, diff


def _scaled_arm(k: float) -> PaperArmParams:
    """The paper arm with every length and collision size times k."""
    return PaperArmParams().scaled(k)


def test_half_scale_profile_overlaps(arm_result):
    """The 1:2 arm (and its charged cylinder and box) on the same absolute mesh sizes: the
    potential profile against the relative distance overlaps the full-size one within 3 % of V
    (profile beyond the probe's end, and the five planes),
    and its field is twice as strong on the same relative positions (within 15 %)."""
    half = build_field_model(paper_arm_robot(_scaled_arm(0.5)), Q0,
                             _coarse(box_margin_m=0.75, contact_radius_m=0.03,
                                     contact_length_m=0.5)).solve()
    full_p, half_p = arm_result.profile(), half.profile()
    s_rel = full_p["distance_m"] / full_p["distance_m"][-1]
    phi_half = np.interp(s_rel, half_p["distance_m"] / half_p["distance_m"][-1],
                         half_p["potential_kv"])
    # Off the step where the probe electrode ends (φ falls ~35 kV within a few mm there, so a
    # sample either side of it is mesh luck), and on the five planes:
    away = s_rel > 0.07
    assert np.abs(phi_half - full_p["potential_kv"])[away].max() < 0.03 * 220.0
    assert np.abs(_plane_mid(half) - _plane_mid(arm_result)).max() < 0.03 * 220.0
    mid = (s_rel > 0.3) & (s_rel < 0.8)  # the upper arm, away from the electrodes
    e_half = np.interp(s_rel, half_p["distance_m"] / half_p["distance_m"][-1],
                       half_p["field_kv_per_m"])
    assert np.median(e_half[mid] / full_p["field_kv_per_m"][mid]) == pytest.approx(2.0, rel=0.15)


# --- the command line -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def box_scene(tmp_path_factory):
    """A 4 m box tunnel with cable T-A touching the tip of the upright arm on a 0.4 m mast
    (tip at z = 1.5), T-B across the tunnel at x = 1 through the upper arm, T-C along a wall."""
    d = tmp_path_factory.mktemp("scene")
    box = trimesh.creation.box(extents=(4.0, 2.5, 1.8))
    box.apply_translation((2.0, 0.0, 0.9))
    box.export(d / "tunnel.ply")
    (d / "cables.toml").write_text(
        '[[cable]]\nid = "T-A"\nradius_m = 0.06\nvoltage_kv = 220\n'
        "points = [[0.0, 0.0, 1.56], [4.0, 0.0, 1.56]]\n"
        '[[cable]]\nid = "T-B"\nradius_m = 0.03\nvoltage_kv = 220\n'
        "points = [[1.0, -1.0, 0.9], [1.0, 1.0, 0.9]]\n"
        '[[cable]]\nid = "T-C"\nradius_m = 0.04\nvoltage_kv = 220\n'
        "points = [[0.0, 0.9, 1.2], [4.0, 0.9, 1.2]]\n")
    (d / "scene.toml").write_text(
        'name = "box"\ncables = "cables.toml"\n[geometry]\nmesh = "tunnel.ply"\n'
        "[corridor]\ncenterline = [[1.0, 0.0], [3.0, 0.0]]\nhalf_width_m = 0.25\n"
        "mast_min_m = 0.4\nmast_max_m = 1.0\n")
    return d / "scene.toml"


COARSE_ARGS = ["--mesh-size-m", "0.025", "--mesh-max-m", "0.5"]


def test_cli_writes_field_json(box_scene, tmp_path, capsys):
    out = tmp_path / "f"
    code = main(["analyze", "field", "--scene", str(box_scene), "--base", "2.5,0.0,0,0.4",
                 "--cable", "T-A", "--deg", "--other-cables", "phase", *COARSE_ARGS, "--json",
                 "-o", str(out),
                 "--", "0", "0", "0", "0", "0", "0", "0"])
    assert code == 0
    s = json.loads(capsys.readouterr().out)
    for key in ("voltage_kv", "planes", "profile", "max_field_air_kv_per_m",
                "max_field_solid_kv_per_m", "margins"):
        assert key in s
    assert [set(p) >= {"name", "potential_kv_min", "potential_kv_max", "field_kv_per_m_max"}
            for p in s["planes"]] == [True] * 5
    assert set(s["profile"]) >= {"distance_m", "potential_kv", "field_kv_per_m"}
    assert s["domain"]["kind"] == "tunnel walls"
    assert s["planes"][0]["potential_kv_max"] == pytest.approx(220.0, abs=0.5)
    assert json.loads((out / "field.json").read_text())["voltage_kv"] == 220.0
    assert (out / "field_profile.csv").is_file() and (out / "field_section.png").is_file()
    # the other cables at the instant phase A peaks: B and C at cos(±120°) = -1/2 of it
    assert s["electrodes_kv"]["cable T-B"] == pytest.approx(-110.0)
    assert s["electrodes_kv"]["cable T-C"] == pytest.approx(-110.0)


@pytest.mark.parametrize(("args", "message"), [
    (["--voltage-kv", "0"], "--voltage-kv: must be > 0"),
    (["--voltage-kv", "-5"], "--voltage-kv: must be > 0"),
    (["--cable", "T-A"], "give --scene too"),
    (["--mesh-size-m", "-1"], "--mesh-size-m: must be > 0"),
])
def test_cli_bad_input_without_scene(args, message, tmp_path, capsys):
    code = main(["analyze", "field", *args, "-o", str(tmp_path / "f"), "--", *["0"] * 7])
    assert code == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "f").exists()


@pytest.mark.parametrize(("args", "message"), [
    (["--cable", "NOPE"], "no such cable"),
    ([], "--cable: name the cable"),
    (["--cable", "T-B"], "beyond the probe"),  # T-B crosses the upper arm
    (["--cable", "T-A"], "into cable T-B"),  # touching T-A, but T-B still crosses the arm
    (["--cable", "T-A", "--base", "1.0,0.0,0,0.45"], "probe tip is 50.0 mm inside"),
])
def test_cli_bad_input_with_scene(box_scene, args, message, tmp_path, capsys):
    base = [] if "--base" in args else ["--base", "1.0,0.0,0"]
    code = main(["analyze", "field", "--scene", str(box_scene), *base, *args,
                 "-o", str(tmp_path / "f"), "--", *["0"] * 7])
    assert code == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "f").exists()


def test_cli_wrong_pose_size(tmp_path, capsys):
    assert main(["analyze", "field", "-o", str(tmp_path / "f"), "--", "0", "0"]) == 2
    assert "expected 7 values" in capsys.readouterr().err


def test_a_mesh_that_would_not_fit_in_memory_is_refused_before_assembling() -> None:
    """The memory guard on its own: a mesh of 1e10 tetrahedra (tens of TB) is refused with the
    options to coarsen, a small one passes (a rect scene pose at the default mesh was OOM-killed)."""
    from tendonplan.analysis.field_fem import _check_memory
    from tendonplan.errors import UserInputError

    with pytest.raises(UserInputError, match=r"10,000,000,000 tetrahedra.*coarsen the mesh \(--mesh-size-m"):
        _check_memory(10**10)
    _check_memory(1000)
