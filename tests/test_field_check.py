"""The insulation check of an inspection run (issue 15 item 3): the closest approach of a stop's
trajectory to a cable against brute force, the check there on a coarse mesh, a refused pose,
`inspect --field-mesh-m`, and the report's table.

The trajectory is real: TOPPRA (`PathTimer`) between two configurations that `tendonplan stops`
found for cable L3-C of a 4 m `rect` (the SMALL_PRESET of tests/test_report_html.py, seed 1:
viewpoints L3-C/s0023/k7 and s0024/k7 at the stop below), each with the probe tip 3 cm off the
jacket. The scene keeps two of its fifteen cables (L3-C and its neighbour L3-B) so the mesh is a
dozen solids, not 169: the check takes about 10 s instead of minutes.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import time
from pathlib import Path

import numpy as np
import pytest

from tendonplan.analysis.field import FieldParams
from tendonplan.analysis.field_check import (
    MARGIN_KEYS,
    MAXIMA_KEYS,
    check_stops,
    closest_approach,
    field_check,
)
from tendonplan.analysis.field_mesh import MeshSizing
from tendonplan.cli import build_parser
from tendonplan.cli.common import paper_arm_record
from tendonplan.errors import UserInputError
from tendonplan.pipeline import JobSpec
from tendonplan.plan.timing import PathTimer, TimingParams
from tendonplan.report.html import render_report
from tendonplan.robot import paper_arm_robot
from tendonplan.scene import CarrierPose, build_scene, load_scene
from tendonplan.scene.cables import Cable, CableJoint

POSE = CarrierPose(2.0, 0.0, -math.pi, 1.0, math.pi / 2)
Q_A = [-1.0471975002643028, -0.13787832183525137, -1.047197542182336, 1.6392556785471135,
       -0.6960976767414375, 0.9419527967970835, 0.45205259775927287]
Q_B = [-1.021033404573943, -0.21877538935490184, -1.047197494252201, 1.6202196840024978,
       -0.46603293937553986, 0.9419403295333842, 0.1405783477347332]
KEPT = ("L3-B", "L3-C")
COARSE = FieldParams(mesh=MeshSizing(size_min_m=0.02, size_max_m=0.5, grow_distance_m=1.0,
                                     curvature_points=10),
                     profile_points=120, plane_points=21, window_m=0.5)


def _cables_toml(cables: list[Cable]) -> str:
    return "".join(f'[[cable]]\nid = "{c.id}"\nradius_m = {c.radius_m}\nvoltage_kv = {c.voltage_kv}\n'
                   f"points = {json.dumps(c.xyz.tolist())}\n\n" for c in cables)


@pytest.fixture(scope="module")
def rect(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_scene("rect", length_m=4.0).write(tmp_path_factory.mktemp("rect"))


@pytest.fixture(scope="module")
def two_cables(rect: Path) -> Path:
    """The rect scene with only L3-B and L3-C (the same tunnel mesh and corridor)."""
    keep = [c for c in load_scene(rect).cables if c.id in KEPT]
    (rect.parent / "cables2.toml").write_text(_cables_toml(keep))
    toml = rect.parent / "scene2.toml"
    toml.write_text(rect.read_text().replace('cables = "cables.toml"', 'cables = "cables2.toml"'))
    return toml


@pytest.fixture(scope="module")
def traj():
    timed = PathTimer(paper_arm_robot().with_mount(POSE.se3()), TimingParams()).time(np.array([Q_A, Q_B]))
    assert timed.timed, timed.reason
    return timed.trajectory


# --- the closest approach ---------------------------------------------------------------------


def _brute_force(robot, scene, pose, traj) -> tuple[int, str, float]:
    """Every sample against every segment of every tube, in plain Python arithmetic."""
    arm = robot.with_mount(pose.se3())
    best = (math.inf, -1, "")
    for k, q in enumerate(traj.q):
        p = [float(v) for v in arm.state(q).tip_position]
        for cable in scene.cables:
            for xyz, radius in cable.tubes():
                pts = [[float(v) for v in row] for row in xyz]
                for a, b in itertools.pairwise(pts):
                    ab = [b[i] - a[i] for i in range(3)]
                    t = sum((p[i] - a[i]) * ab[i] for i in range(3)) / sum(v * v for v in ab)
                    t = min(1.0, max(0.0, t))
                    d = math.dist(p, [a[i] + t * ab[i] for i in range(3)]) - radius
                    if d < best[0]:
                        best = (d, k, cable.id)
    return best[1], best[2], best[0]


def test_closest_approach_is_the_brute_force_minimum(rect: Path, traj) -> None:
    """All fifteen cables of the rect scene (bends and drops included), every sample."""
    scene, robot = load_scene(rect), paper_arm_robot()
    k, cable, d = closest_approach(robot, scene, POSE, traj)
    bk, bcable, bd = _brute_force(robot, scene, POSE, traj)
    assert (k, cable) == (bk, bcable) and d == pytest.approx(bd, abs=1e-12)
    assert cable == "L3-C" and 0.0 < d < 0.03  # 3 cm off at both ends, a little closer between


def test_a_joint_sleeve_counts_as_the_jacket(two_cables: Path, traj) -> None:
    """A sleeve on L3-B at the probe's x whose surface passes 5 mm from the first sample's tip is
    closer than L3-C's jacket (26-30 mm): it wins, at the brute force's distance."""
    scene, robot = load_scene(two_cables), paper_arm_robot()
    tip = robot.with_mount(POSE.se3()).state(traj.q[0]).tip_position
    b = next(c for c in scene.cables if c.id == "L3-B")
    radius = math.hypot(tip[1] - b.xyz[0, 1], tip[2] - b.xyz[0, 2]) - 0.005
    sleeve = Cable("L3-B", b.points, b.radius_m, joint=(_joint(float(tip[0] - b.xyz[0, 0]), radius),))
    scene = _with_cables(scene, [sleeve, *[c for c in scene.cables if c.id != "L3-B"]])
    _, cable, d = closest_approach(robot, scene, POSE, traj)
    assert cable == "L3-B" and d <= 0.005 + 1e-9
    assert d == pytest.approx(_brute_force(robot, scene, POSE, traj)[2], abs=1e-12)


def _joint(s_m: float, radius_m: float) -> CableJoint:
    return CableJoint(s_m, 0.5, radius_m)


def _with_cables(scene, cables):
    return dataclasses.replace(scene, cables=tuple(cables))


# --- the mesh in a scene ------------------------------------------------------------------------


def test_coarse_cables_leave_the_arm_potentials_as_a_fine_mesh_gives(two_cables: Path,
                                                                      monkeypatch) -> None:
    """The cables are meshed at their curvature size (2π·6 cm/16 = 2.4 cm), not at the arm's
    size_min_m (here 12 mm), except next to the arm: that takes a 15-cable rect window from
    15 M tetrahedra (OOM) to 1.1 M. Measured here against every surface at size_min_m: about
    0.5 kV of 220 kV on the five planes, with 40 % fewer tetrahedra."""
    import tendonplan.analysis.field_mesh as field_mesh
    from tendonplan.analysis.field import build_field_model

    params = FieldParams(mesh=MeshSizing(size_min_m=0.012, size_max_m=0.3, grow_distance_m=1.0,
                                         curvature_points=16),
                         profile_points=120, plane_points=21, window_m=0.2)
    robot, scene = paper_arm_robot().with_mount(POSE.se3()), load_scene(two_cables)

    def planes_kv() -> tuple[np.ndarray, int]:
        model = build_field_model(robot, np.array(Q_A), params, scene=scene, cable_id="L3-C")
        mid = [(p["potential_kv_min"] + p["potential_kv_max"]) / 2 for p in model.solve().planes()]
        return np.array(mid), len(model.mesh.tets)

    coarse, coarse_tets = planes_kv()
    monkeypatch.setattr(field_mesh, "_surface_size", lambda _solid, sizing: sizing.size_min_m)
    fine, fine_tets = planes_kv()
    assert coarse_tets < 0.8 * fine_tets
    assert np.abs(coarse - fine).max() < 0.005 * 220.0, (coarse, fine)
    assert coarse[0] > 150.0 and coarse[-1] < 1.0  # a real gradient along the arm, not zeros


# --- the check --------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def checked(two_cables: Path, traj) -> tuple[list[dict], float]:
    """`check_stops` as `inspect --field-check` calls it: one done stop, one failed (skipped)."""
    job = JobSpec(paper_arm_record(), str(two_cables), "default", 1)
    stops = [{"id": "stop001", "pose": _pose_list(), "status": "done"},
             {"id": "stop002", "pose": _pose_list(), "status": "failed"}]
    lines: list[str] = []
    t0 = time.perf_counter()
    out = check_stops(job, stops, {"stop001": ({}, traj), "stop002": ({}, None)},
                      progress=lambda stage, done, total: lines.append(stage), params=COARSE)
    seconds = time.perf_counter() - t0
    assert any("meshing" in s for s in lines) and lines[-1] == "field checks done"
    return out, seconds


def _pose_list() -> list[float]:
    return [POSE.x, POSE.y, POSE.yaw, POSE.z, POSE.tilt]


def test_the_check_at_the_closest_approach(checked, two_cables: Path, traj) -> None:
    records, seconds = checked
    assert seconds < 60.0  # about 10-25 s (load); the default mesh here would take minutes
    assert len(records) == 1
    r = records[0]
    json.dumps(r, allow_nan=False)  # JSON as it is
    k, cable, d = closest_approach(paper_arm_robot(), load_scene(two_cables), POSE, traj)
    assert (r["stop"], r["status"], r["sample"], r["cable"]) == ("stop001", "checked", k, cable)
    assert r["t_s"] == traj.t_s[k] and r["distance_m"] == d and r["q"] == traj.q[k].tolist()
    assert r["voltage_kv"] == 220.0 and r["probe_gap_m"] == pytest.approx(d, abs=1e-9)
    assert [p["name"] for p in r["planes"]] == ["wrist_moving_platform", "wrist_fixed_platform",
                                                 "elbow", "shoulder_moving_platform",
                                                 "shoulder_fixed_platform"]
    mid = [(p["potential_kv_min"] + p["potential_kv_max"]) / 2 for p in r["planes"]]
    assert r["planes"][0]["potential_kv_max"] == pytest.approx(220.0, abs=0.5)
    assert np.all(np.diff(mid) < 0) and r["planes"][-1]["potential_kv_max"] < 1.0
    assert all(r[key] > 0.0 for key in MAXIMA_KEYS)
    m = r["margins"]
    assert set(m) == set(MARGIN_KEYS)
    assert m["air_factor"] > 0.0 and m["epoxy_factor"] > 0.0
    assert m["air_factor"] == pytest.approx(3000.0 / r["max_field_air_kv_per_m"])
    assert m["epoxy_factor"] == pytest.approx(15000.0 / r["max_field_solid_kv_per_m"])


def test_a_probe_inside_the_cable_is_refused_not_raised(two_cables: Path, traj) -> None:
    """L3-C moved so its centre line runs 1 cm from the probe tip: 50 mm deep in the jacket."""
    scene, robot = load_scene(two_cables), paper_arm_robot()
    tip = robot.with_mount(POSE.se3()).state(traj.q[0]).tip_position
    deep = Cable("L3-C", ((0.0, tip[1], tip[2] - 0.01), (4.0, tip[1], tip[2] - 0.01)), 0.06)
    scene = _with_cables(scene, [deep, *[c for c in scene.cables if c.id != "L3-C"]])
    r = field_check(robot, scene, POSE, traj, COARSE, "stop009")
    assert r["status"] == "refused" and r["cable"] == "L3-C" and r["distance_m"] <= -0.05 + 1e-9
    assert "inside cable L3-C" in r["reason"] and "planes" not in r and "margins" not in r
    json.dumps(r, allow_nan=False)


# --- the command line ---------------------------------------------------------------------------


def test_inspect_takes_the_field_options() -> None:
    args = build_parser().parse_args(["inspect", "--field-check", "--field-mesh-m", "0.02"])
    assert args.field_check and args.field_mesh_m == 0.02
    assert build_parser().parse_args(["inspect"]).field_check is False


@pytest.mark.parametrize("value", ["0", "-1", "nan", "abc", "11"])
def test_a_bad_field_mesh_size_exits_2(value: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        build_parser().parse_args(["inspect", "--field-check", "--field-mesh-m", value])
    assert info.value.code == 2 and "--field-mesh-m" in capsys.readouterr().err


# --- the report ---------------------------------------------------------------------------------


def _run(tmp_path: Path, field_check: list | None) -> Path:
    plan = {"status": "planned", "reason": "", "stops": [], "viewpoints": [],
            "coverage": {"total": 0.1, "per_cable": {"L3-C": 0.1}}}
    if field_check is not None:
        plan["field_check"] = field_check
    run = tmp_path / "run"
    run.mkdir(exist_ok=True)
    (run / "plan.json").write_text(json.dumps(plan))
    return run


def test_the_report_lists_the_margins(checked, tmp_path: Path) -> None:
    good = checked[0][0]
    refused = {k: good[k] for k in ("stop", "sample", "t_s", "cable", "distance_m", "q")} | {
        "stop": "stop<b>2</b>", "status": "refused", "reason": "the probe tip is 50.0 mm inside"}
    text = render_report(_run(tmp_path, [good, refused])).read_text(encoding="utf-8")
    assert "Insulation check" in text
    assert f"{good['margins']['air_factor']:.2f}×" in text
    assert f"{good['margins']['epoxy_factor']:.2f}×" in text
    assert f"{good['max_field_solid_kv_per_m']:.0f}" in text
    assert f"{1000 * good['distance_m']:.1f} mm" in text
    assert "the probe tip is 50.0 mm inside" in text and "stop&lt;b&gt;2&lt;/b&gt;" in text
    assert "<b>2</b>" not in text.split('id="tp-data"')[0]  # escaped in the table


def test_the_report_without_field_check_has_no_section(tmp_path: Path) -> None:
    text = render_report(_run(tmp_path, None)).read_text(encoding="utf-8")
    assert "Insulation check" not in text


@pytest.mark.parametrize(("records", "message"), [
    ({"stop": "s"}, "key 'field_check' must be a list"),
    ([{"stop": "s", "status": "checked", "reason": "", "cable": "c", "distance_m": 0.02}],
     "key 'field_check[0].t_s' is missing"),
    ([{"stop": "s", "status": "checked", "reason": "", "cable": "c", "distance_m": 0.02, "t_s": 1.0,
       "max_field_air_kv_per_m": 1.0, "max_field_solid_kv_per_m": "x"}],
     "key 'field_check[0].max_field_solid_kv_per_m' must be a finite number"),
])
def test_a_malformed_field_check_is_one_line(records, message: str, tmp_path: Path) -> None:
    with pytest.raises(UserInputError) as info:
        render_report(_run(tmp_path, records))
    assert message in str(info.value) and "\n" not in str(info.value)
