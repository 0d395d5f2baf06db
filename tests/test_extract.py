"""Finding the cables in a scan: simulated scans of both built-in scenes against their true cables.

The scans are heavier than `scene scan`'s defaults (1 cm range noise, 20 % dropout as NaN rows)
and short (5 m) to keep the suite fast; the benchmark runs the long and the 20 M-point ones.
Like `scene scan`'s, each point records the station that saw it; one test drops them.
They are taken from two mast heights, 0.65 m and 1.15 m: from one height level with a tier (the
default 0.9 m sits at the middle tier's height) the outer phase hides the two behind it entirely.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import least_squares

from tendonplan.cli import main
from tendonplan.errors import ConfigError
from tendonplan.scene.cables import Cable
from tendonplan.scene.extract import (
    ExtractParams,
    NoCablesFound,
    ScanTooSparse,
    extract_cables,
)
from tendonplan.scene.extract_fit import MIN_INCIDENCE_COS, _FitPoints, _model, fit_circles, kasa_fit
from tendonplan.scene.extract_score import MATCH_M, compare_cables
from tendonplan.scene.scan import LidarParams, save_cloud_ply
from tendonplan.scene.scene import Scene, cables_toml, load_cables, load_scene, simulate_scene_scan
from tendonplan.scene.tunnel import build_scene

HEAVY = LidarParams(azimuth_step_deg=0.5, elevation_step_deg=0.5, range_noise_m=0.01, dropout=0.2,
                    seed=7)
HEIGHTS_M = (0.65, 1.15)


def _scan(kind: str, folder: Path, structure_only: bool = False) -> tuple[np.ndarray, tuple[Cable, ...]]:
    built = build_scene(kind, length_m=5.0)
    if structure_only:  # the racks, posts and brackets without a cable on them
        built.structure.export(folder / "tunnel.ply")
        scene = Scene("bare", folder / "tunnel.ply", "mesh", (), built.corridor, mesh=built.structure)
    else:
        scene = load_scene(built.write(folder))
    return simulate_scene_scan(scene, HEAVY, HEIGHTS_M, origins=True), built.cables


@pytest.fixture(scope="module")
def rect(tmp_path_factory: pytest.TempPathFactory):
    folder = tmp_path_factory.mktemp("rect")
    points, truth = _scan("rect", folder)
    save_cloud_ply(points, folder / "cloud.ply")
    return points, truth, extract_cables(points), folder


@pytest.fixture(scope="module")
def shield(tmp_path_factory: pytest.TempPathFactory):
    points, truth = _scan("shield", tmp_path_factory.mktemp("shield"))
    return points, truth, extract_cables(points)


def compare(found: tuple[Cable, ...], truth: tuple[Cable, ...]) -> dict[str, float]:
    """The test figures (scene/extract_score.py), with the share of found cables named right."""
    figures = compare_cables(found, truth, MATCH_M)
    return figures | {"ids_right": figures["same_id"] / len(found)}


def test_rect_scan_gives_its_cables(rect) -> None:
    _, truth, found, _ = rect
    figures = compare(found.cables, truth)
    assert [c.id for c in found.cables] == sorted(c.id for c in truth)  # L1-A .. R3-C, R2 spare
    assert figures["found_share"] >= 0.98
    assert figures["false_share"] <= 0.01
    assert figures["centre_rms_m"] <= 0.003  # 1.0 mm measured; 4.4 mm without the stations
    assert figures["radius_err_max_m"] <= 0.003  # 0.9 mm measured; 5.1 mm without them
    drop = next(c for c in found.cables if c.id == "R3-A").xyz
    assert drop[0, 2] == pytest.approx(1.31, abs=0.02) and drop[-1, 2] == pytest.approx(0.91, abs=0.02)


def test_the_joint_sleeve_is_found_where_it_is(rect) -> None:
    _, truth, found, _ = rect
    (true_joint,) = next(c for c in truth if c.id == "L2-C").joint
    jointed = [c for c in found.cables if c.joint]
    assert [c.id for c in jointed] == ["L2-C"]
    (joint,) = jointed[0].joint
    assert joint.s_m == pytest.approx(true_joint.s_m, abs=0.1)
    assert joint.length_m == pytest.approx(true_joint.length_m, abs=0.15)
    assert joint.radius_m == pytest.approx(true_joint.radius_m, abs=0.01)


def test_shield_scan_follows_the_bend(shield) -> None:
    _, truth, found = shield
    figures = compare(found.cables, truth)
    assert [c.id for c in found.cables] == sorted(c.id for c in truth)
    assert figures["found_share"] >= 0.98 and figures["false_share"] <= 0.01
    # the goals are 1 cm and 5 mm; 1.6 mm and 1.2 mm measured (5.5 and 5.9 mm bare)
    assert figures["centre_rms_m"] <= 0.003 and figures["radius_err_max_m"] <= 0.003
    assert not any(c.joint for c in found.cables)


def test_a_bare_cloud_still_gives_the_cables(shield) -> None:
    """Without the stations (a plain x, y, z cloud) the fits fall back to distances to the
    circle: every cable still, its radius biased small by the range noise along the rays."""
    points, truth, with_origins = shield
    found = extract_cables(points[:, :3])
    figures = compare(found.cables, truth)
    assert [c.id for c in found.cables] == [c.id for c in with_origins.cables]
    assert figures["found_share"] >= 0.98 and figures["false_share"] <= 0.01
    assert figures["centre_rms_m"] <= 0.01 and 0.003 < figures["radius_err_max_m"] <= 0.008


def test_structure_alone_gives_no_cable(tmp_path: Path) -> None:
    points, _ = _scan("rect", tmp_path, structure_only=True)
    with pytest.raises(NoCablesFound, match="no cables found") as err:
        extract_cables(points)
    assert err.value.exit_code == 3


def test_a_cable_that_leaves_the_scan_ends_there(rect) -> None:
    points, truth, _, _ = rect
    # the left wall's upper tiers end at x = 3.6, as if they turned into a shaft out of the scan
    # (past the joint bay: behind the sleeve L2-B is hidden from both mast heights)
    gone = (points[:, 0] > 3.6) & (points[:, 1] > 0.3) & (points[:, 2] > 0.7)
    found = extract_cables(points[~gone])
    upper = [c for c in found.cables if c.id[:2] in ("L2", "L3")]
    assert len(upper) == 6
    for c in upper:
        assert c.xyz[:, 0].max() == pytest.approx(3.6, abs=0.1), c.id  # not drawn on past the scan
    assert sum("inside the scan" in u["reason"] for u in found.unsure) >= 6
    assert len([c for c in found.cables if c.id[:2] not in ("L2", "L3")]) == len(truth) - 6


def test_robust_circle_fit_is_the_least_squares_minimum() -> None:
    """The batched IRLS fit stops where scipy's least_squares with the same Cauchy loss does."""
    rng = np.random.default_rng(3)
    phi = rng.uniform(-0.2, math.pi + 0.2, 300)  # a half-seen jacket
    q = np.column_stack([0.3 + 0.06 * np.cos(phi), -0.1 + 0.06 * np.sin(phi)])
    q += rng.normal(0, 0.004, q.shape)
    clean_centre, clean_r = kasa_fit(q[40:])
    assert clean_centre == pytest.approx([0.3, -0.1], abs=0.003) and clean_r == pytest.approx(0.06, abs=0.003)
    q[:40] = np.column_stack([rng.normal(0.4, 0.004, 40), rng.uniform(-0.2, 0.0, 40)])  # a post beside it
    centre0, r0 = np.array([0.31, -0.09]), 0.05  # where the slab vote would start it
    ours = fit_circles(q, np.zeros(len(q), dtype=int), centre0[None], np.array([r0]), 0.01, iterations=60)

    def residual(x: np.ndarray) -> np.ndarray:
        return np.hypot(*(q - x[:2]).T) - x[2]

    ref = least_squares(residual, [*centre0, r0], loss="cauchy", f_scale=0.01, xtol=1e-12, ftol=1e-12)
    assert ours.centre[0] == pytest.approx(ref.x[:2], abs=1e-4)  # a tenth of a millimetre
    assert ours.radius[0] == pytest.approx(ref.x[2], abs=1e-4)
    assert ours.radius[0] == pytest.approx(0.06, abs=0.003)


def _ray_noise_arc(rng: np.random.Generator, n: int = 1500) -> tuple[np.ndarray, np.ndarray]:
    """A 6 cm jacket at the origin seen from (1.2, 0.4), 1 cm range noise along each ray, its
    points from -60° to +60° about the view direction (the rest hidden): points and origins."""
    o = np.array([1.2, 0.4])
    view = math.atan2(o[1], o[0])
    centre_to_o = np.linalg.norm(o)
    half = math.asin(0.06 / centre_to_o)
    a = rng.uniform(-half, half, 4 * n) + view + math.pi  # rays from o, about the direction to 0
    u = np.column_stack([np.cos(a), np.sin(a)])
    b = u @ o
    t = -b - np.sqrt(b * b - o @ o + 0.06**2)
    hit = o + t[:, None] * u
    off_view = (np.arctan2(hit[:, 1], hit[:, 0]) - view + math.pi) % (2 * math.pi) - math.pi
    seen = np.abs(off_view) <= math.radians(60)
    t, u = t[seen][:n], u[seen][:n]
    q = o + (t + rng.normal(0.0, 0.01, len(t)))[:, None] * u
    return q, np.broadcast_to(o, q.shape).copy()


def test_range_residuals_undo_the_bias_of_ray_noise() -> None:
    """Noise along the rays makes the geometric fit of a one-sided arc small; the range fit
    with the stations recovers the radius, and it is scipy's minimum of the same residual."""
    rng = np.random.default_rng(11)
    q, o = _ray_noise_arc(rng)
    one = np.zeros(len(q), dtype=int)
    start = (np.zeros((1, 2)), np.array([0.06]))
    geometric = fit_circles(q, one, *start, 0.01, iterations=60)
    ranged = fit_circles(q, one, *start, 0.01, iterations=60, origin=o)
    assert geometric.radius[0] < 0.06 - 0.005  # the bias: 8.6 mm small at this seed
    assert ranged.radius[0] == pytest.approx(0.06, abs=0.0015)
    assert np.linalg.norm(ranged.centre[0]) < 0.0015

    def residual(x: np.ndarray) -> np.ndarray:  # written apart from _model: the entry range
        u = (q - o) / np.linalg.norm(q - o, axis=1, keepdims=True)
        e = o - x[:2]
        b = (u * e).sum(axis=1)
        disc = b * b - (e * e).sum(axis=1) + x[2] ** 2
        hits = disc >= (MIN_INCIDENCE_COS * x[2]) ** 2
        entry = -b - np.sqrt(np.maximum(disc, 0.0))
        geo = (np.hypot(*(q - x[:2]).T) - x[2]) / MIN_INCIDENCE_COS
        return np.where(hits, entry - np.linalg.norm(q - o, axis=1), geo)

    ref = least_squares(residual, [0.0, 0.0, 0.06], loss="cauchy", f_scale=0.01, xtol=1e-12, ftol=1e-12)
    assert ranged.centre[0] == pytest.approx(ref.x[:2], abs=1e-4)
    assert ranged.radius[0] == pytest.approx(ref.x[2], abs=1e-4)


def test_range_residual_derivatives_match_finite_differences() -> None:
    rng = np.random.default_rng(5)
    q, o = _ray_noise_arc(rng, 200)
    o[::3] = np.nan  # points whose origin is not known keep the geometric residual
    pts = _FitPoints.of(q, np.zeros(len(q), dtype=int), o)
    centre, radius = np.array([[0.004, -0.003]]), np.array([0.058])
    _, jac = _model(pts, centre, radius)
    assert jac is not None
    h = 1e-7
    for i, (dc, dr) in enumerate([((h, 0.0), 0.0), ((0.0, h), 0.0), ((0.0, 0.0), h)]):
        up = _model(pts, centre + np.array(dc), radius + dr, jacobian=False)[0]
        down = _model(pts, centre - np.array(dc), radius - dr, jacobian=False)[0]
        fd = (up - down) / (2 * h)
        smooth = np.abs(fd) < 50  # a point at the grazing switch jumps there
        assert smooth.mean() > 0.95
        assert jac[i][smooth] == pytest.approx(fd[smooth], rel=1e-5, abs=1e-6)


def test_unknown_origins_fit_as_if_there_were_none() -> None:
    q, o = _ray_noise_arc(np.random.default_rng(2))
    one = np.zeros(len(q), dtype=int)
    start = (np.zeros((1, 2)), np.array([0.05]))
    bare = fit_circles(q, one, *start, 0.01)
    unknown = fit_circles(q, one, *start, 0.01, origin=np.full_like(o, np.nan))
    assert unknown.radius == pytest.approx(bare.radius, abs=1e-15)
    assert unknown.centre == pytest.approx(bare.centre, abs=1e-15)


def test_sparse_and_bad_scans_are_refused(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ScanTooSparse, match=r"a point every 0\.03 m"):
        extract_cables(rng.uniform(0, 10, (500, 3)))
    with pytest.raises(ConfigError, match="radius_max_m"):
        ExtractParams(radius_min_m=0.1, radius_max_m=0.05)


# --- the command line ---------------------------------------------------------------------------


def test_cli_scene_cables_writes_a_cables_file(rect, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    points, truth, _, _ = rect
    scan = tmp_path / "scan.ply"
    save_cloud_ply(points[points[:, 0] < 2.0], scan)  # every cable runs through the first 2 m
    out = tmp_path / "found.toml"
    assert main(["scene", "cables", str(scan), "-o", str(out), "--voltage-kv", "110", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert {"count", "total_length_m", "voltage_kv", "points_used", "point_spacing_m", "wall_s",
            "cables", "unsure", "cables_file"} <= set(summary)
    assert summary["count"] == len(truth)
    row = summary["cables"][0]
    assert {"id", "length_m", "radius_m", "fit_rms_m", "arc_deg", "fitted_share", "joints"} <= set(row)
    assert all(0 < c["fit_rms_m"] < 0.01 for c in summary["cables"])
    assert all({"cable", "xyz_m", "reason"} <= set(u) for u in summary["unsure"])
    text = out.read_text()
    assert "voltage_kv = 110 is given with --voltage-kv" in text
    cables = load_cables(out)
    assert len(cables) == len(truth) and {c.voltage_kv for c in cables} == {110.0}
    # the written file is a cables file like any other: the scan with it is a scene
    scene = load_scene(scan, out)
    assert scene.cables_source == str(out) and len(scene.cables) == len(truth)


def test_a_bare_scan_finds_its_cables_and_says_so(rect, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    points, truth, _, _ = rect
    bare = tmp_path / "scan.npy"
    np.save(bare, points[points[:, 0] < 2.0].astype(np.float32))  # no cables file beside it
    assert main(["scene", "show", str(bare), "--json"]) == 0
    captured = capsys.readouterr()
    shown = json.loads(captured.out)
    assert "finding the cables in the scan" in captured.err and "found " in captured.err
    assert shown["cables_source"] == "found in the scan"
    assert len(shown["cables"]) == len(truth)  # all of them start before x = 2 m
    assert not (tmp_path / "cables.toml").exists()  # nothing written beside the user's scan


@pytest.mark.parametrize(("content", "args", "message", "code"), [
    (None, [], "file not found", 2),
    (b"0 0 0\n1 1 zero\n", [], "bad row", 2),
    (b"0 0 0\n1 1 1\n", [], "a point every 0.03 m", 2),
    (b"0 0 0\n1 1 1\n", ["--voltage-kv", "-5"], "--voltage-kv", 2),
    (b"0 0 0\n1 1 1\n", ["--voltage-kv", "nan"], "not finite", 2),
])
def test_cli_scene_cables_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                    content: bytes | None, args: list[str], message: str, code: int) -> None:
    scan = tmp_path / "scan.xyz"
    if content is not None:
        scan.write_bytes(content)
    try:
        got = main(["scene", "cables", str(scan), "-o", str(tmp_path / "c.toml"), *args])
    except SystemExit as exc:  # argparse refuses its own arguments this way
        got = int(exc.code or 0)
    err = capsys.readouterr().err.strip().splitlines()
    assert got == code and len(err) == 1 and message in err[0], err
    assert not (tmp_path / "c.toml").exists()


def test_cli_scene_cables_structure_only_exits_3(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    points, _ = _scan("rect", tmp_path, structure_only=True)
    np.save(tmp_path / "bare.npy", points[points[:, 0] < 2.0])
    assert main(["scene", "cables", str(tmp_path / "bare.npy"), "-o", str(tmp_path / "c.toml")]) == 3
    assert "no cables found" in capsys.readouterr().err
    assert not (tmp_path / "c.toml").exists()
    (tmp_path / "p.toml").write_text("radius_min = 0.02\n")
    assert main(["scene", "cables", str(tmp_path / "bare.npy"), "-o", str(tmp_path / "c.toml"),
                 "--params", str(tmp_path / "p.toml")]) == 2
    assert "unknown key(s) 'radius_min'" in capsys.readouterr().err


# --- the mechanisms, each on its own ----------------------------------------------------------


def test_fits_in_one_batch_equal_each_group_fitted_alone() -> None:
    """`fit_circles` drops converged groups from its iterations: a group's fit must not depend
    on the others in the batch (half-seen jackets, 5 % strays, free and held radius)."""
    rng = np.random.default_rng(3)
    k = 40
    n = rng.integers(8, 200, k)
    group = np.repeat(np.arange(k), n)
    r_true = rng.uniform(0.03, 0.15, k)
    ang = rng.uniform(-0.3, 2.5, len(group))
    q = rng.normal(0, 0.02, (k, 2))[group] + r_true[group, None] * np.column_stack(
        [np.cos(ang), np.sin(ang)]) + rng.normal(0, 0.005, (len(group), 2))
    q[rng.random(len(group)) < 0.05] += 0.05
    r0 = r_true * rng.uniform(0.8, 1.2, k)
    for fixed in (None, r_true):
        batch = fit_circles(q, group, np.zeros((k, 2)), r0, 0.01, fixed)
        for g in range(k):
            alone = fit_circles(q[group == g], np.zeros(n[g], dtype=int), np.zeros((1, 2)), r0[g:g + 1],
                                0.01, None if fixed is None else fixed[g:g + 1])
            assert np.allclose(batch.centre[g], alone.centre[0], atol=1e-12, rtol=0)
            assert batch.radius[g] == pytest.approx(alone.radius[0], abs=1e-12)
            assert batch.converged[g] == alone.converged[0]


def test_spacing_by_voxel_flags_equals_the_sorted_count(monkeypatch: pytest.MonkeyPatch) -> None:
    import tendonplan.scene.extract as extract

    rng = np.random.default_rng(0)
    pts = rng.uniform([-3, -2, 0], [40, 2, 4], (300_000, 3)).astype(np.float32)
    pts[:100_000, 2] = 0.0  # a floor: many points per voxel
    monkeypatch.setattr(extract, "CHUNK_ROWS", 70_001)  # several uneven chunks
    flags = extract.point_spacing_m(pts)
    monkeypatch.setattr(extract, "OCCUPANCY_BITMAP_MAX", 0)
    assert extract.point_spacing_m(pts) == flags
    idx = np.floor(pts / 0.05).astype(np.int64)
    assert flags == pytest.approx(0.05 * math.sqrt(len(np.unique(idx, axis=0)) / len(pts)), rel=1e-12)


def test_the_fits_do_not_depend_on_the_batching(rect, monkeypatch: pytest.MonkeyPatch) -> None:
    import tendonplan.scene.extract as extract

    points, _, found, _ = rect
    monkeypatch.setattr(extract, "FIT_BATCH_POINTS", 5000)  # a batch per track or two
    small = extract_cables(points)
    assert [c.id for c in small.cables] == [c.id for c in found.cables]
    for a, b in zip(small.cables, found.cables, strict=True):
        assert np.array_equal(a.xyz, b.xyz) and a.radius_m == b.radius_m


def _straight(s0: float, s1: float, y: float, good: np.ndarray | None = None):
    from tendonplan.scene.extract_assemble import Section

    s = np.arange(s0, s1 + 1e-9, 0.05)
    centre = np.column_stack([s, np.full(len(s), y), np.full(len(s), 1.31)])
    ok = np.ones(len(s), dtype=bool) if good is None else good
    return Section(s, centre, np.full(len(s), 0.06), np.full(len(s), 0.006), np.full(len(s), 180.0), ok)


def test_a_piece_end_that_follows_a_post_is_trimmed_and_joined(monkeypatch: pytest.MonkeyPatch) -> None:
    """A track's last three sections led 2, 5 and 8 cm across (a post beside the jacket), then
    a 0.4 m gap to the rest of the cable: joining drops the fewest of them that it must and
    joins; without the trim the pieces stay apart (a 44 m rect scan split three cables so)."""
    import tendonplan.scene.extract_assemble as assemble
    from tendonplan.scene.extract_assemble import AssembleParams, _join

    a, b = _straight(0.0, 5.0, 0.85), _straight(5.4, 9.0, 0.85)
    a.centre_m[-3:, 1] -= [0.02, 0.05, 0.08]
    p = AssembleParams(0.05, 1.4, 0.4, 3.0, 0.002, 0.3)
    joined = _join([a, b], p)
    assert len(joined) == 1
    one = joined[0]
    assert one.s_m[0] == 0.0 and one.s_m[-1] == pytest.approx(9.0)
    # the fewest sections go: the 5 and 8 cm ones (the 2 cm one is within the join's reach)
    assert np.abs(one.centre_m[:, 1] - 0.85).max() == pytest.approx(0.02)
    assert not one.good[(one.s_m > 4.91) & (one.s_m < 5.39)].any()  # bridged, not claimed seen
    monkeypatch.setattr(assemble, "TRIM_M", 0.0)
    assert len(_join([a, b], p)) == 2


def test_an_end_grows_along_its_last_half_metre_not_its_last_two_sections() -> None:
    """The growth direction of an end is the line through its last 0.5 m of good sections: the
    last two sections shifted 4 cm across and 2 cm down (an occluder) turn it by under 6°,
    where the last four sections' end points turned it by 17°."""
    from tendonplan.scene.extract_grow import _end_sections, _line_direction

    sec = _straight(0.0, 3.0, 0.85)
    sec.centre_m[-2:, 1] -= 0.04
    sec.centre_m[-2:, 2] -= 0.02
    for sign, forward, limit in ((1, [1.0, 0.0, 0.0], 6.0), (-1, [-1.0, 0.0, 0.0], 1e-6)):
        tail = _end_sections(sec, sign)
        assert len(tail) == 11 and tail[-1] == (len(sec) - 1 if sign > 0 else 0)
        angle = math.degrees(math.acos(min(1.0, _line_direction(sec.centre_m[tail]) @ forward)))
        assert angle < limit
    old = sec.centre_m[-1] - sec.centre_m[-4]
    assert math.degrees(math.acos(old[0] / np.linalg.norm(old))) > 15.0


def test_a_bridged_stretch_with_little_seen_is_structure() -> None:
    """`_runs`: 2 good sections, 8 unseen, 4 good (0.75 m of a post and its bracket) are not a
    cable; 0.75 m with two 0.1 m occlusions (a real jacket behind brackets) is."""
    from tendonplan.scene.extract import _runs

    p = ExtractParams()
    post = np.zeros(15, dtype=bool)
    post[[0, 1, 10, 11, 12, 13]] = True
    assert _runs(_straight(0.0, 0.7, 0.85, post), p) == []
    jacket = np.ones(15, dtype=bool)
    jacket[[4, 5, 10, 11]] = False
    (run,) = _runs(_straight(0.0, 0.7, 0.85, jacket), p)
    assert len(run) == 15


def test_the_slab_trees_give_each_track_the_points_a_distance_test_gives(rect) -> None:
    """`_assign` asks one k-d tree per slab about every track there: the same points, in the
    same order, as testing each point's distance to each track's circle."""
    import tendonplan.scene.extract as extract

    points, _, _, _ = rect
    p = ExtractParams()
    frame = extract.estimate_frame(points[np.isfinite(points).all(axis=1)], np.random.default_rng(0))
    scan = extract._SortedScan.build(points[np.isfinite(points).all(axis=1)].astype(np.float32), frame)
    tracks = extract._link(extract._detect(scan, p), p)[:6]
    near = extract._assign(scan, tracks, p)
    step = p.slab_step_m
    edges = np.arange(scan.s[0], scan.s[-1] + step, step)
    for t, got in zip(tracks, near, strict=True):
        ts, lzr = np.asarray(t.s), np.asarray(t.lzr)
        k = np.arange(int((ts[0] - scan.s[0]) // step), int((ts[-1] - scan.s[0]) // step) + 1)
        mid = edges[k] + step / 2
        circle = np.column_stack([np.interp(mid, ts, lzr[:, i]) for i in range(3)])
        slope = np.hypot(*np.gradient(circle[:, :2], step, axis=0).T) if len(k) > 1 else np.zeros(1)
        want = []
        for kk, c, sl in zip(k, circle, slope, strict=True):
            lo, hi = np.searchsorted(scan.s, [edges[kk], edges[kk] + step])
            lz = np.column_stack([scan.l[lo:hi], scan.xyz[lo:hi, 2]]).astype(float)
            reach = c[2] + 2 * p.gather_m + sl * step / 2 + p.fit_half_length_m
            want.append(lo + np.flatnonzero(np.hypot(*(lz - c[:2]).T) <= reach))
        want = np.concatenate(want)
        assert len(got.s) == len(want) > 0
        assert np.array_equal(got.s, scan.s[want]) and np.array_equal(got.xyz, scan.xyz[want].astype(float))


def test_the_screen_drops_no_track_that_gives_a_cable(rect, monkeypatch: pytest.MonkeyPatch) -> None:
    """The first pass fits only the tracks with two good fits among every 4th section: with
    every track fitted in full the same cables come out, and the screen did drop tracks."""
    import tendonplan.scene.extract as extract

    points, _, found, _ = rect
    seen: list[tuple[int, int]] = []
    screened = extract._screened

    def counting(jobs, frame, p):
        kept = screened(jobs, frame, p)
        seen.append((len(jobs), len(kept)))
        return kept

    monkeypatch.setattr(extract, "_screened", counting)
    extract_cables(points)
    assert seen and seen[0][1] < seen[0][0]
    monkeypatch.setattr(extract, "_screened", lambda jobs, frame, p: jobs)
    full = extract_cables(points)
    assert [c.id for c in full.cables] == [c.id for c in found.cables]
    for a, b in zip(full.cables, found.cables, strict=True):
        assert np.array_equal(a.xyz, b.xyz) and a.radius_m == b.radius_m


def test_weak_candidates_find_the_shields_hidden_phases_at_low_noise(tmp_path: Path) -> None:
    """At 2.5 mm noise the inner phases of the shield's middle tier, seen over two 70° arcs
    between the mast heights, score under min_ring_share: weak candidates (0.25, any radius
    but the smallest) find all 18 cables; without them three are missed."""
    built = build_scene("shield", length_m=5.0)
    scene = load_scene(built.write(tmp_path))
    light = LidarParams(azimuth_step_deg=0.5, elevation_step_deg=0.5, range_noise_m=0.0025,
                        dropout=0.2, seed=1)
    points = simulate_scene_scan(scene, light, HEIGHTS_M)
    found = extract_cables(points)
    figures = compare(found.cables, built.cables)
    assert [c.id for c in found.cables] == sorted(c.id for c in built.cables)
    assert figures["found_share"] >= 0.98 and figures["false_share"] <= 0.01
    strong_only = extract_cables(points, ExtractParams(weak_ring_share=0.33))
    missed = {c.id for c in built.cables} - {c.id for c in strong_only.cables}
    assert compare(strong_only.cables, built.cables)["found_share"] < 0.9, missed


def test_a_track_does_not_coast_on_its_slope_onto_the_next_cable() -> None:
    """At the rect's drop a track's last circles stepped across (rack-edge circles beside its
    jacket) and, 0.4 m on, its slope carried it onto the next cable: 16 cables for 15 at 10 mm
    noise. Past one slab a track's prediction holds its position."""
    from tendonplan.scene.extract import _link

    def circle(l: float, z: float) -> np.ndarray:
        return np.array([l, z, 0.06, 0.5])

    slabs = []
    for k in range(17):
        s = 0.05 + 0.1 * k
        here = []
        if k <= 10:
            here.append(circle(-0.85, 1.31))
        elif k in (11, 12):
            here.append(circle(-0.85 + (0.04 if k == 11 else 0.08), 1.30))  # stepping across
        if k <= 14:
            here.append(circle(-0.65, 1.31))  # the neighbour, unseen where it starts to drop
        if k == 16:
            here.append(circle(-0.66, 1.27))
        slabs.append((s, np.array(here).reshape(-1, 4)))
    tracks = _link(slabs, ExtractParams())
    track = next(t for t in tracks if abs(t.lzr[0][0] + 0.85) < 1e-9)
    assert track.s[-1] == pytest.approx(1.25) and track.lzr[-1][0] == pytest.approx(-0.77)
    neighbour = next(t for t in tracks if abs(t.lzr[0][0] + 0.65) < 1e-9)
    assert neighbour.lzr[-1][:2] == pytest.approx([-0.66, 1.27])
    # with the slope followed over the whole gap (a slab as long as it), it takes the neighbour's
    coasting = _link(slabs, ExtractParams(slab_step_m=1.0, min_length_m=0.5))
    strayed = next(t for t in coasting if abs(t.lzr[0][0] + 0.85) < 1e-9)
    assert strayed.lzr[-1][0] == pytest.approx(-0.66)


def test_the_threads_change_nothing(rect, monkeypatch: pytest.MonkeyPatch) -> None:
    """The slab votes and the fit batches run on two threads (on two cores): one thread gives
    the same cables, to the last digit."""
    import tendonplan.scene.extract as extract

    points, _, found, _ = rect
    monkeypatch.setattr(extract, "THREADS", 1)
    alone = extract_cables(points)
    assert cables_toml(alone.cables) == cables_toml(found.cables)


def test_an_interrupt_in_the_threads_drops_the_items_not_started(monkeypatch: pytest.MonkeyPatch) -> None:
    """Leaving a thread pool runs every queued item first, unless they are cancelled: an
    exception (Ctrl-C included) must drop the items not started, so that `scene cables` stops at
    once (0.4-0.8 s to exit 130 on a 21 M-point scan, wherever the interrupt falls)."""
    import time

    import tendonplan.scene.extract as extract

    monkeypatch.setattr(extract, "THREADS", 2)
    ran: list[int] = []

    def item(k: int) -> int:
        ran.append(k)
        time.sleep(0.02)
        if k == 1:
            raise KeyboardInterrupt
        return k

    with pytest.raises(KeyboardInterrupt):
        extract._in_threads(item, list(range(200)))
    assert len(ran) < 20  # the few started while item 1 ran; all 200 without the cancel
    assert extract._in_threads(lambda k: 2 * k, list(range(50))) == [2 * k for k in range(50)]
