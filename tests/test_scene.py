"""Scenes: built-in tunnels, scene/cables files, mesh and point-cloud import, bad input, CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import trimesh

from tendonplan.cli import main
from tendonplan.errors import UserInputError
from tendonplan.scene.cables import Cable, near_cables, tube
from tendonplan.scene.scan import (
    LidarParams,
    read_cloud_chunks,
    save_cloud_ply,
    simulate_lidar,
    voxelize_cloud,
)
from tendonplan.scene.scene import cables_toml, load_scene
from tendonplan.scene.tunnel import RectTunnelParams, build_scene, rect_tunnel


@pytest.fixture(scope="module")
def rect():
    return build_scene("rect")


def _cable(built, cid: str) -> Cable:
    return next(c for c in built.cables if c.id == cid)


def test_rect_layout_follows_the_domain(rect) -> None:
    assert rect.structure.bounds == pytest.approx(np.array([[0, -1.27, 0], [10, 1.27, 1.8]]))
    ids = [c.id for c in rect.cables]
    assert len(ids) == 15 and "R2-A" not in ids  # right middle tier is the spare one
    la, lb = _cable(rect, "L1-A").xyz, _cable(rect, "L1-B").xyz
    assert la[0].tolist() == pytest.approx([0, 1.05, 0.51])  # 0.2 m from the wall, on the bracket
    assert lb[0, 1] == pytest.approx(0.85)  # 0.2 m phase spacing
    tiers = [_cable(rect, f"L{t}-A").xyz[0, 2] for t in (1, 2, 3)]
    assert np.diff(tiers) == pytest.approx([0.4, 0.4])  # tiers >= 0.35 m apart
    drop = _cable(rect, "R3-A").xyz
    assert drop[0, 2] == pytest.approx(1.31) and drop[-1, 2] == pytest.approx(0.91)
    assert drop[:, 2].min() == pytest.approx(0.91) and drop[:, 2].max() == pytest.approx(1.31)
    jointed = _cable(rect, "L2-C")
    (joint,) = jointed.joint
    assert joint.radius_m == 0.125 and joint.length_m == 0.9
    at = jointed.xyz[np.argmin(np.abs(jointed.xyz[:, 0] - 3.0))]
    assert at[1] == pytest.approx(1.25 - 0.7)  # bent 0.1 m out from its neighbour at the joint
    assert all(c.radius_m == 0.06 and c.voltage_kv == 220 for c in rect.cables)


def test_shield_bends_and_writes(tmp_path: Path) -> None:
    built = build_scene("shield", length_m=12.0)
    end = np.asarray(built.corridor.centerline)[-2:]
    heading = math.degrees(math.atan2(*(end[1] - end[0])[::-1]))
    assert heading == pytest.approx(15.0, abs=1e-6)
    assert built.corridor.length_m == pytest.approx(12.0, abs=1e-3)
    assert len(built.cables) == 18
    scene = load_scene(built.write(tmp_path))
    assert scene.kind == "mesh" and scene.bounds[1, 2] == pytest.approx(2.6, abs=1e-3)


def test_built_scene_round_trip(tmp_path: Path, rect) -> None:
    toml = rect.write(tmp_path)
    assert {p.name for p in tmp_path.iterdir()} == {"scene.toml", "tunnel.ply", "tunnel.glb",
                                                   "cables.toml"}
    assert len(trimesh.load(tmp_path / "tunnel.glb", force="mesh").faces) > len(rect.structure.faces)
    scene = load_scene(toml)
    assert [c.id for c in scene.cables] == [c.id for c in rect.cables]
    # all cable triangles recognised and cut out: what is left is the structure
    assert len(scene.mesh.faces) == len(rect.structure.faces)
    assert scene.warnings == []


def test_tube_contains_the_jacket() -> None:
    xyz = np.array([[0, 0, 0], [1, 0, 0], [2, 1, 0.0]])
    mesh = tube(xyz, 0.06)
    assert mesh.is_watertight and mesh.volume > 0
    # the round jacket (just inside r) lies inside the polygonal tube, bends included
    t = np.linspace(0.02, 0.98, 40)[:, None]
    phi = np.linspace(0, 2 * math.pi, 24, endpoint=False)
    ring = 0.0599 * np.stack([np.zeros_like(phi), np.cos(phi), np.sin(phi)], 1)
    first = (t * xyz[1])[:, None, :] + ring[None]
    assert mesh.contains(first.reshape(-1, 3)).all()
    # and the tube strays from it by the facet excess, at the 45° corner by the miter too
    pts = trimesh.sample.sample_surface(mesh, 2000, seed=0)[0]
    cable = Cable("c", tuple(map(tuple, xyz)), 0.06)
    assert near_cables(pts, [cable], 0.006).all()
    assert not near_cables(np.array([[0.5, 0.1, 0.0]]), [cable], 0.03).any()


def _cloud_files(tmp: Path, pts: np.ndarray) -> list[Path]:
    """The same points in every supported cloud format."""
    files = []
    np.save(tmp / "c.npy", pts)
    files.append(tmp / "c.npy")
    save_cloud_ply(pts, tmp / "bin.ply")
    files.append(tmp / "bin.ply")
    rows = "\n".join(" ".join(f"{v:.6f}" for v in p) for p in pts)
    (tmp / "ascii.ply").write_text("ply\nformat ascii 1.0\ncomment test\n"
                                   f"element vertex {len(pts)}\nproperty float x\nproperty float y\n"
                                   "property float z\nend_header\n" + rows + "\n")
    files.append(tmp / "ascii.ply")
    (tmp / "c.xyz").write_text(rows + "\n")
    files.append(tmp / "c.xyz")
    (tmp / "c.csv").write_text("x,y,z\n" + rows.replace(" ", ",") + "\n")
    files.append(tmp / "c.csv")
    head = ("VERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
            f"WIDTH {len(pts)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(pts)}\n")
    with_i = np.column_stack([pts, np.ones(len(pts))]).astype("<f4")
    (tmp / "a.pcd").write_text(head + "DATA ascii\n" + "\n".join(
        " ".join(f"{v:.6f}" for v in p) for p in with_i) + "\n")
    files.append(tmp / "a.pcd")
    (tmp / "b.pcd").write_bytes((head + "DATA binary\n").encode() + with_i.tobytes())
    files.append(tmp / "b.pcd")
    return files


def test_every_cloud_format_gives_the_same_voxels(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 1, (500, 3))
    pts[::50] = np.nan  # stray NaNs, counted and dropped
    ref = None
    for path in _cloud_files(tmp_path, pts):
        centres, stats = voxelize_cloud(path, 0.1)
        assert stats.points_read == 500 and stats.non_finite_dropped == 10, path
        assert stats.voxels == len(centres) <= 1000
        key = np.unique(np.round(centres, 6), axis=0)
        ref = key if ref is None else ref
        assert np.array_equal(key, ref), path
    expected = np.unique(np.floor(pts[np.isfinite(pts).all(1)].astype("<f4") / 0.1), axis=0)
    assert len(ref) == len(expected)


def test_scanner_origins_round_trip_through_ply_and_pcd(tmp_path: Path) -> None:
    """Each point's station (origin_x, origin_y, origin_z) is read back from binary and ASCII
    PLY and PCD, wherever the fields sit; without asking, or from a file without them, x, y, z."""
    rng = np.random.default_rng(1)
    pts = rng.uniform(-1, 1, (300, 6)).astype("<f4")
    pts[::30, :3] = np.nan  # a dropout keeps its station
    save_cloud_ply(pts, tmp_path / "bin.ply")
    rows = "\n".join(" ".join(f"{v:.7g}" for v in p) for p in pts[:, [3, 0, 4, 1, 5, 2]])
    (tmp_path / "ascii.ply").write_text(
        "ply\nformat ascii 1.0\n" f"element vertex {len(pts)}\n" + "".join(
            f"property float {n}\n" for n in ("origin_x", "x", "origin_y", "y", "origin_z", "z"))
        + "end_header\n" + rows + "\n")
    head = ("VERSION 0.7\nFIELDS x y z intensity origin_x origin_y origin_z\nSIZE 4 4 4 4 4 4 4\n"
            f"TYPE F F F F F F F\nCOUNT 1 1 1 1 1 1 1\nWIDTH {len(pts)}\nHEIGHT 1\nPOINTS {len(pts)}\n")
    with_i = np.column_stack([pts[:, :3], np.ones(len(pts)), pts[:, 3:]]).astype("<f4")
    (tmp_path / "b.pcd").write_bytes((head + "DATA binary\n").encode() + with_i.tobytes())
    (tmp_path / "a.pcd").write_text(head + "DATA ascii\n" + "\n".join(
        " ".join(f"{v:.7g}" for v in p) for p in with_i) + "\n")
    for name in ("bin.ply", "ascii.ply", "b.pcd", "a.pcd"):
        got = np.vstack(list(read_cloud_chunks(tmp_path / name, with_origins=True)))
        assert got.shape == (300, 6), name
        assert np.allclose(got, pts, rtol=1e-6, equal_nan=True), name
        assert np.vstack(list(read_cloud_chunks(tmp_path / name))).shape == (300, 3), name
    save_cloud_ply(pts[:, :3], tmp_path / "plain.ply")
    assert np.vstack(list(read_cloud_chunks(tmp_path / "plain.ply", with_origins=True))).shape == (300, 3)
    with pytest.raises(ValueError, match=r"\(n, 3\) or \(n, 6\)"):
        save_cloud_ply(pts[:, :4], tmp_path / "bad.ply")
    (tmp_path / "half.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 1\n" + "".join(
            f"property float {n}\n" for n in ("x", "y", "z", "origin_x", "origin_y"))
        + "end_header\n1 2 3 4 5\n")
    with pytest.raises(UserInputError, match=r"half\.ply: the scanner origins need .*origin_z missing"):
        list(read_cloud_chunks(tmp_path / "half.ply", with_origins=True))


def test_simulated_lidar_records_each_point_s_station() -> None:
    box = trimesh.creation.box((4, 4, 4))
    box.invert()
    stations = np.array([[0.0, 0.0, 0.0], [0.5, -0.3, 0.2]])
    params = LidarParams(azimuth_step_deg=5, elevation_step_deg=5, range_noise_m=0.01, dropout=0.1)
    bare = simulate_lidar(box, stations, params)
    full = simulate_lidar(box, stations, params, origins=True)
    assert full.shape == (len(bare), 6)
    assert np.array_equal(full[:, :3], bare, equal_nan=True)  # the same points, noise included
    per_station = len(bare) // 2
    assert (full[:per_station, 3:] == stations[0]).all() and (full[per_station:, 3:] == stations[1]).all()
    ok = np.isfinite(bare).all(axis=1)
    # each point's range from its own station, less that ray's true range to the box's inner
    # faces (|x| = 2): the 1 cm range noise and nothing else
    o, d = full[ok, 3:], full[ok, :3] - full[ok, 3:]
    ranges = np.linalg.norm(d, axis=1)
    u = d / ranges[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):  # the axes a ray runs parallel to
        to_face = np.where(u != 0, (2.0 * np.sign(u) - o) / u, np.inf).min(axis=1)
    error = ranges - to_face
    assert abs(error.mean()) < 0.001 and error.std() == pytest.approx(0.01, rel=0.05)


def test_simulated_lidar_occludes_and_drops(tmp_path: Path) -> None:
    box = trimesh.creation.box((4, 4, 4))
    box.invert()
    blocker = trimesh.creation.box((0.2, 4, 4))
    blocker.apply_translation((1.0, 0, 0))  # a wall between the scanner and the +x face
    mesh = trimesh.util.concatenate([box, blocker])
    params = LidarParams(azimuth_step_deg=2, elevation_step_deg=2, range_noise_m=0.0, dropout=0.1)
    pts = simulate_lidar(mesh, np.zeros((1, 3)), params)
    finite = pts[np.isfinite(pts).all(1)]
    assert 0.05 < 1 - len(finite) / len(pts) < 0.15
    assert finite[:, 0].max() == pytest.approx(0.9, abs=1e-6)  # nothing seen behind the wall


def test_bare_scan_with_cables_beside_it(tmp_path: Path, rect) -> None:
    full = trimesh.util.concatenate([rect.structure])
    full.export(tmp_path / "scan.stl")
    with pytest.raises(UserInputError, match=r"cables\.toml or cables\.json.*\[\[cable\]\]"):
        load_scene(tmp_path / "scan.stl")
    (tmp_path / "cables.json").write_text(json.dumps({"cable": [
        {"id": "X", "points": [[1, 0, 1], [2, 0, 1]], "radius_m": 0.06},
        {"id": "OUT", "points": [[1, 0, 1], [20, 0, 1]], "radius_m": 0.06}]}))
    scene = load_scene(tmp_path / "scan.stl")
    assert scene.kind == "mesh" and len(scene.cables) == 2
    assert len(scene.warnings) == 1 and "OUT" in scene.warnings[0] and " X" not in scene.warnings[0]
    assert scene.corridor.centerline[0] == pytest.approx((0.0, 0.0))


@pytest.mark.parametrize(("name", "content", "message"), [
    ("missing.ply", None, "file not found"),
    ("scan.las", b"x", "unknown .* format '.las'"),
    ("empty.xyz", b"", "empty point cloud"),
    ("nan.xyz", b"nan nan nan\ninf 0 0\n", "all 2 points are NaN"),
    ("flat.obj", b"v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n", "degenerate mesh"),
    ("short.ply", b"ply\nformat binary_little_endian 1.0\nelement vertex 10\nproperty float x\n"
                  b"property float y\nproperty float z\nend_header\n" + b"\0" * 12, "truncated"),
    ("z.pcd", b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 1\nDATA binary_compressed\n",
     "binary_compressed"),
])
def test_bad_scans_are_refused_with_the_file_named(tmp_path: Path, name: str, content: bytes | None,
                                                   message: str) -> None:
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    (tmp_path / "cables.toml").write_text(cables_toml([Cable("A", ((0, 0, 0), (1, 0, 0)), 0.06)]))
    with pytest.raises(UserInputError, match=message) as err:
        load_scene(path)
    assert name in str(err.value)


@pytest.mark.parametrize(("cables", "message"), [
    ('[[cable]]\nid = "A"\npoints = [[0, 0, 0], [1, 0, 0]]\nradius_m = 0.06\ncolour = 1\n',
     "unknown key.*'colour'"),
    ('[[cable]]\nid = "A"\npoints = [[0, 0, 0], [0, 0, 0]]\nradius_m = 0.06\n', "coincide"),
    ('[[cable]]\nid = "A"\npoints = [[0, 0, 0], [1, 0, 0]]\nradius_m = -1\n', "radius_m"),
    ('[[cable]]\nid = "A"\npoints = [[0, 0, 0], [1, 0, 0]]\nradius_m = 0.06\n'
     '[[cable.joint]]\ns_m = 0.9\n', "runs off the cable"),
    ('[[cable]]\nid = "A"\npoints = [[0, 0, 0], [1, 0, 0]]\nradius_m = 0.06\n' * 2, "duplicate"),
    ("wires = 3\n", r"\[\[cable\]\]"),
])
def test_bad_cables_files(tmp_path: Path, cables: str, message: str) -> None:
    rect_tunnel(RectTunnelParams()).write(tmp_path)
    (tmp_path / "cables.toml").write_text(cables)
    with pytest.raises(UserInputError, match=message) as err:
        load_scene(tmp_path / "scene.toml")
    assert "cables.toml" in str(err.value)


def test_bad_scene_and_tunnel_params(tmp_path: Path) -> None:
    (tmp_path / "scene.toml").write_text('name = "x"\n[geometry]\nmesh = "a.ply"\ncloud = "b.ply"\n')
    with pytest.raises(UserInputError, match="exactly one of mesh"):
        load_scene(tmp_path / "scene.toml")
    (tmp_path / "p.toml").write_text("length_m = 10.0\n[rack]\nbracket_depth_m = 0.45\n")
    with pytest.raises(UserInputError, match=r"bracket_depth_m=0\.45 does not carry"):
        build_scene("rect", params=tmp_path / "p.toml")
    with pytest.raises(UserInputError, match="too short"):
        build_scene("rect", length_m=2.0)


def test_cli_build_scan_show(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scene", "build", "rect", "--length", "6", "-o", str(tmp_path / "m"), "--json"]) == 0
    built = json.loads(capsys.readouterr().out)
    assert built["cables"] == 15
    lidar = tmp_path / "lidar.toml"
    lidar.write_text("azimuth_step_deg = 1.0\nelevation_step_deg = 1.0\nseed = 3\n")
    assert main(["scene", "scan", built["scene"], "-o", str(tmp_path / "s"),
                 "--params", str(lidar)]) == 0
    capsys.readouterr()
    stations = np.vstack(list(read_cloud_chunks(tmp_path / "s" / "cloud.ply", with_origins=True)))[:, 3:]
    assert stations.shape[1] == 3 and np.allclose(stations[:, 2], LidarParams().height_m)  # recorded
    assert main(["scene", "show", str(tmp_path / "s" / "scene.toml"), "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["kind"] == "cloud" and shown["points"]["non_finite_dropped"] > 0
    assert shown["points"]["voxels"] > 10000 and shown["corridor"]["half_width_m"] == 0.25
    assert shown["bounds_m"]["max"][0] == pytest.approx(6.0, abs=0.05)
    assert main(["scene", "show", str(tmp_path / "m" / "scene.toml")]) == 0
    assert "triangles:" in capsys.readouterr().out
    assert main(["scene", "show", str(tmp_path / "nope.toml")]) == 2
    assert "nope.toml: file not found" in capsys.readouterr().err
    lidar.write_text("spin = 1\n")
    assert main(["scene", "scan", built["scene"], "-o", str(tmp_path / "t"), "--params",
                 str(lidar)]) == 2
    assert "unknown key(s) 'spin'" in capsys.readouterr().err
