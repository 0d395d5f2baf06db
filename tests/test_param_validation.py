"""Parameter files checked against physics when loaded: the arm, its routing, the tunnel, the
LiDAR and the planner presets.

Every bad value goes through the real command line: exit code 2, one line on stderr naming the
file, the key and the value, no traceback, and nothing in the -o folder. Numeric values of a
preset and of the paper arm are fuzzed: a file either loads and its physics holds, or it is
refused with a ConfigError naming the key, never another exception.
"""

from __future__ import annotations

import copy
import json
import math
import re
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import tomli_w
from conftest import REPO
from hypothesis import example, given, settings
from hypothesis import strategies as st

from tendonplan.cli import main
from tendonplan.errors import ConfigError
from tendonplan.presets import PRESET_DIR, Preset, load_preset
from tendonplan.robot import PaperArmParams, Robot, paper_arm_robot
from tendonplan.robot.routing import load_routing

ROUTING = REPO / "urdf" / "paper_arm.routing.toml"
URDF = REPO / "urdf" / "paper_arm.urdf"
IK_ARGS = ["--target", "0.3", "0.1", "0.7", "--approach", "1", "0", "0"]

# How each kind of file is used: the file's base content, and the command that reads it
# ({file} the parameter file, {out} the output folder, {scene} a built tunnel to scan).
KINDS: dict[str, tuple[dict[str, Any], list[str]]] = {
    "arm": ({"paper_arm": {}}, ["urdf", "-o", "{out}", "--params", "{file}"]),
    "routing": (tomllib.loads(ROUTING.read_text(encoding="utf-8")),
                ["analyze", "statics", "--urdf", str(URDF), "--routing", "{file}", "-o", "{out}"]),
    "preset": ({}, ["ik", *IK_ARGS, "--preset", "{file}"]),
    "rect": ({}, ["scene", "build", "rect", "--params", "{file}", "-o", "{out}"]),
    "shield": ({}, ["scene", "build", "shield", "--params", "{file}", "-o", "{out}"]),
    "lidar": ({}, ["scene", "scan", "{scene}", "-o", "{out}", "--params", "{file}"]),
}

# (kind, {dotted key: value} written into the file, key and value the message must name).
BAD: list[tuple[str, dict[str, Any], str, str]] = [
    # --- the paper arm ([paper_arm] of `urdf --params`) --------------------------------------
    ("arm", {"paper_arm.upper_arm_m": -0.5}, "upper_arm_m", "-0.5"),
    ("arm", {"paper_arm.upper_arm_m": 0.0}, "upper_arm_m", "0.0"),
    ("arm", {"paper_arm.upper_arm_m": math.nan}, "upper_arm_m", "nan"),
    ("arm", {"paper_arm.upper_arm_m": math.inf}, "upper_arm_m", "inf"),
    ("arm", {"paper_arm.joint_height_m": 1e9}, "joint_height_m", "1000000000.0"),
    ("arm", {"paper_arm.probe_length_m": 150}, "probe_length_m", "150.0"),
    ("arm", {"paper_arm.bend_limit_deg": 95.0}, "bend_limit_deg", "95.0"),
    ("arm", {"paper_arm.roll_limit_deg": 0.0}, "roll_limit_deg", "0.0"),
    ("arm", {"paper_arm.bend_direction_limit_deg": 5e-324}, "bend_direction_limit_deg", "5e-324"),
    ("arm", {"paper_arm.elbow_limit_deg": 200.0}, "elbow_limit_deg", "200.0"),
    ("arm", {"paper_arm.tension_min_n": -1.0}, "tension_min_n", "-1.0"),
    ("arm", {"paper_arm.tension_min_n": 700.0}, "tension_max_n", "700.0"),
    ("arm", {"paper_arm.tension_max_n": 2e6}, "tension_max_n", "2000000.0"),
    ("arm", {"paper_arm.cable_stiffness_n_per_m": 0.0}, "cable_stiffness_n_per_m", "0.0"),
    ("arm", {"paper_arm.joint_speed_rad_s": -1.0}, "joint_speed_rad_s", "-1.0"),
    ("arm", {"paper_arm.masses.probe_kg": -0.1}, "probe_kg", "-0.1"),
    ("arm", {"paper_arm.masses.upper_arm_kg": 5000.0}, "upper_arm_kg", "5000.0"),
    ("arm", {"paper_arm.geometry.shaft_radius_m": 0.0}, "shaft_radius_m", "0.0"),
    ("arm", {"paper_arm.geometry.platform_thickness_m": -0.01}, "platform_thickness_m", "-0.01"),
    # --- a routing file (`--routing`) ------------------------------------------------------
    ("routing", {"tension.min_n": -5.0}, "min_n", "-5.0"),
    ("routing", {"tension.max_n": 1.0}, "max_n", "1.0"),
    ("routing", {"tension.stiffness_n_per_m": 0.0}, "stiffness_n_per_m", "0.0"),
    ("routing", {"robot.upper_rad.2": -1.5}, "upper_rad[2]", "-1.5"),
    ("routing", {"robot.lower_rad": [0.0]}, "lower_rad", "[0.0]"),
    ("routing", {"robot.coordinates.1": "theta_m1"}, "coordinates", "['theta_m1', 'theta_m1'"),
    ("routing", {"cables.0.anchors.1.xyz": [0.0, 0.0, 500.0]}, "xyz[2]", "500.0"),
    ("routing", {"cables.0.anchors.1.xyz": [0.0, 0.05]}, "xyz", "(0.0, 0.05)"),
    # --- a planner preset (`--preset FILE`) ------------------------------------------------
    ("preset", {"ik.max_iter": 0}, "max_iter", "0"),
    ("preset", {"ik.max_iter": 2**40}, "max_iter", str(2**40)),
    ("preset", {"ik.position_tol_m": -0.001}, "position_tol_m", "-0.001"),
    ("preset", {"ik.angle_tol_deg": 270.0}, "angle_tol_deg", "270.0"),
    ("preset", {"ik.max_starts": 0}, "max_starts", "0"),
    ("preset", {"ik.library_size": 0}, "library_size", "0"),
    ("preset", {"ik.library_size": 10**12}, "library_size", str(10**12)),
    ("preset", {"ik.library_seed": -1}, "library_seed", "-1"),
    ("preset", {"ik.max_solve_s": 0.0}, "max_solve_s", "0.0"),
    ("preset", {"ik.sigma_threshold": -0.06}, "sigma_threshold", "-0.06"),
    ("preset", {"ik.clearance_rounds": 0}, "clearance_rounds", "0"),
    ("preset", {"ik.section_length_m": 500.0}, "section_length_m", "500.0"),
    ("preset", {"ik.extra.print_level": 13}, "print_level", "13"),
    ("preset", {"ik.extra.print_level": True}, "print_level", "True"),
    ("preset", {"ik.extra.max_iter": 0}, "max_iter", "0"),
    ("preset", {"ik.extra.max_iter": 5.5}, "max_iter", "5.5"),
    ("preset", {"ik.extra.tol": -1e-8}, "tol", "-1e-08"),
    ("preset", {"ik.extra.mu_strategy": "fast"}, "mu_strategy", "'fast'"),
    ("preset", {"ik.extra.linear_solver": "ma99"}, "linear_solver", "'ma99'"),
    ("preset", {"ik.extra.no_such_option": 1}, "no_such_option", "1"),
    ("preset", {"probe.contact_force_n": -2.0}, "contact_force_n", "-2.0"),
    ("preset", {"probe.contact_force_n": 500.0}, "contact_force_n", "500.0"),
    ("preset", {"clearance.clearance_m": -0.05}, "clearance_m", "-0.05"),
    # --- a tunnel (`scene build KIND --params`) --------------------------------------------
    ("rect", {"length_m": -10.0}, "length_m", "-10.0"),
    ("rect", {"length_m": 1e9}, "length_m", "1000000000.0"),
    ("rect", {"width_m": 0.0}, "width_m", "0.0"),
    ("rect", {"drop_at": 1.5}, "drop_at", "1.5"),
    ("rect", {"joint_at": -0.1}, "joint_at", "-0.1"),
    ("rect", {"rack.spacing_m": 1e-8, "rack.bracket_width_m": 1e-9}, "rack.spacing_m", "1e-08"),
    ("rect", {"rack.spacing_m": 0.01}, "spacing_m", "0.01"),
    ("rect", {"rack.tier_heights_m": []}, "tier_heights_m", "()"),
    ("rect", {"rack.tier_heights_m": [0.45, -0.85]}, "tier_heights_m[1]", "-0.85"),
    ("rect", {"rack.cable_radius_m": 0.0}, "cable_radius_m", "0.0"),
    ("rect", {"rack.voltage_kv": 5000.0}, "voltage_kv", "5000.0"),
    ("shield", {"length_m": 0.0}, "length_m", "0.0"),
    ("shield", {"diameter_m": 500.0}, "diameter_m", "500.0"),
    ("shield", {"floor_depth_m": 2.0}, "floor_depth_m", "2.0"),
    ("shield", {"bend_angle_deg": 270.0}, "bend_angle_deg", "270.0"),
    ("shield", {"length_m": 4.0, "bend_angle_deg": 170.0}, "bend_angle_deg", "170.0"),
    ("shield", {"corridor_half_width_m": -0.25}, "corridor_half_width_m", "-0.25"),
    # --- the simulated LiDAR (`scene scan --params`) ---------------------------------------
    ("lidar", {"station_spacing_m": 0.0}, "station_spacing_m", "0.0"),
    ("lidar", {"station_spacing_m": 0.001}, "station_spacing_m", "0.001"),
    ("lidar", {"azimuth_step_deg": 1e-7}, "azimuth_step_deg", "1e-07"),
    ("lidar", {"azimuth_step_deg": 400.0}, "azimuth_step_deg", "400.0"),
    ("lidar", {"elevation_min_deg": -95.0}, "elevation_min_deg", "-95.0"),
    ("lidar", {"elevation_min_deg": 10.0, "elevation_max_deg": -10.0}, "elevation_max_deg", "-10.0"),
    ("lidar", {"elevation_step_deg": 0.0}, "elevation_step_deg", "0.0"),
    ("lidar", {"max_range_m": -1.0}, "max_range_m", "-1.0"),
    ("lidar", {"range_noise_m": -0.005}, "range_noise_m", "-0.005"),
    ("lidar", {"dropout": 1.0}, "dropout", "1.0"),
    ("lidar", {"seed": -3}, "seed", "-3"),
    ("lidar", {"height_m": 0.0}, "height_m", "0.0"),
]


def _set(data: Any, dotted: str, value: Any) -> None:
    """Set a value by a dotted path through tables and arrays (`cables.0.anchors.1.xyz`)."""
    *path, last = dotted.split(".")
    for part in path:
        data = data[int(part)] if part.isdigit() else data.setdefault(part, {})
    if last.isdigit():
        data[int(last)] = value
    else:
        data[last] = value


def _write(kind: str, values: dict[str, Any], path: Path) -> Path:
    data = copy.deepcopy(KINDS[kind][0])
    for dotted, value in values.items():
        _set(data, dotted, value)
    path.write_text(tomli_w.dumps(data), encoding="utf-8")
    return path


def _argv(kind: str, file: Path, out: Path, scene: Path) -> list[str]:
    subs = {"{file}": str(file), "{out}": str(out), "{scene}": str(scene)}
    return [subs.get(arg, arg) for arg in KINDS[kind][1]]


def _refused(argv: list[str], capsys: pytest.CaptureFixture[str], out: Path) -> str:
    """Run the CLI; assert exit 2, one stderr line, no traceback, no output; return the line."""
    code = main(argv)
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2, (argv, code, err)
    assert len(lines) == 1 and "Traceback" not in err, err
    assert not out.exists()
    return lines[0]


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small built tunnel to scan."""
    folder = tmp_path_factory.mktemp("rect")
    assert main(["scene", "build", "rect", "--length", "5", "-o", str(folder / "s")]) == 0
    return folder / "s" / "scene.toml"


@pytest.mark.parametrize(("kind", "values", "key", "value"), BAD,
                         ids=[f"{k}-{'-'.join(f'{d}={v}' for d, v in vals.items())}"[:60]
                              for k, vals, _, _ in BAD])
def test_bad_value_is_refused_in_one_line(kind: str, values: dict[str, Any], key: str, value: str,
                                          scene: Path, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str],
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    capsys.readouterr()  # the scene fixture's own output
    file = _write(kind, values, tmp_path / f"{kind}.toml")
    out = tmp_path / "out"
    line = _refused(_argv(kind, file, out, scene), capsys, out)
    # the value as given, or as the partner of a relation (tension_max_n > tension_min_n = 700.0)
    assert str(file) in line and key in line, line
    assert f"got {value}" in line or f"= {value}" in line, line
    assert sorted(p.name for p in tmp_path.iterdir()) == [file.name]  # no temporaries left


def test_the_table_covers_every_kind_of_file() -> None:
    assert len(BAD) >= 40
    assert {kind for kind, *_ in BAD} == set(KINDS)


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_a_file_that_is_not_utf8_is_named_with_its_line(kind: str, scene: Path, tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    file = tmp_path / f"{kind}.toml"
    file.write_bytes("# ok\n# café\n".encode("latin-1"))
    out = tmp_path / "out"
    line = _refused(_argv(kind, file, out, scene), capsys, out)
    assert str(file) in line and "not UTF-8" in line and "line 2" in line, line


def test_a_tunnel_length_override_is_checked_too(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    line = _refused(["scene", "build", "shield", "--length", "1e9", "-o", str(out)], capsys, out)
    assert "--length" in line and "length_m" in line and "got 1000000000.0" in line, line


@pytest.mark.parametrize("header", [
    "ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nproperty float y\n"
    "property float z\nend_header\n",
    "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nPOINTS 5\nDATA ascii\n",
], ids=["ply", "pcd"])
def test_a_truncated_ascii_cloud_is_refused(header: str, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    suffix = ".ply" if header.startswith("ply") else ".pcd"
    cloud = tmp_path / f"cloud{suffix}"
    cloud.write_text(header + "0 0 0\n1 1 1\n", encoding="ascii")
    (tmp_path / "cables.toml").write_text(
        '[[cable]]\nid = "C1"\npoints = [[0, 0.5, 1], [4, 0.5, 1]]\nradius_m = 0.06\n')
    line = _refused(["scene", "show", str(cloud)], capsys, tmp_path / "out")
    assert str(cloud) in line and "truncated" in line and "5 points" in line and "2 rows" in line


# --- the shipped files ----------------------------------------------------------------------


@pytest.mark.parametrize("path", sorted(PRESET_DIR.glob("*.toml")), ids=lambda p: p.name)
def test_shipped_presets_load(path: Path) -> None:
    preset = load_preset(path)
    assert preset == load_preset(path.stem) and isinstance(preset, Preset)


@pytest.mark.parametrize("urdf", sorted((REPO / "urdf").glob("*.urdf")), ids=lambda p: p.name)
def test_shipped_robots_load(urdf: Path, capsys: pytest.CaptureFixture[str]) -> None:
    routing = urdf.with_name(f"{urdf.stem}.routing.toml")
    robot = Robot.from_urdf(urdf, routing=routing if routing.is_file() else None)
    assert (robot.lower < robot.upper).all()
    if routing.is_file():
        assert load_routing(routing).robot.coordinates == robot.coordinate_names
    with_routing = ["--routing", str(routing)] if routing.is_file() else []
    assert main(["arm", "--json", "--urdf", str(urdf), *with_routing]) == 0
    assert json.loads(capsys.readouterr().out)["dof"] == robot.nq


# --- fuzzing ----------------------------------------------------------------------------------

# Numbers a careless file holds: anything a float can be, integers far past any range, and the
# edges (zero, the smallest subnormal, the largest float).
# Arm parameters ending in _m that are not positive lengths: the elbow offset is signed (either
# side of the arm axis), the sheave radius 0 means straight elbow cables.
SIGNED_OR_ZERO = {"elbow_offset_m", "elbow_sheave_radius_m"}
NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-1e3, max_value=1e3),
    st.integers(min_value=-(10**20), max_value=10**20),
    st.integers(min_value=-3, max_value=30),
    st.sampled_from([0, 0.0, -0.0, 5e-324, 1.7976931348623157e308, 2**31, 2**63]),
)
PRESET_KEYS = [f"ik.{name}" for name, value in vars(Preset().ik).items()
               if isinstance(value, int | float) and not isinstance(value, bool)]
PRESET_KEYS += ["probe.contact_force_n", "clearance.clearance_m", "ik.extra.print_level",
                "ik.extra.tol", "ik.extra.max_iter", "ik.extra.bound_frac"]
ARM_KEYS = [f"paper_arm.{name}" for name, value in vars(PaperArmParams()).items()
            if isinstance(value, float)]
ARM_KEYS += [f"paper_arm.masses.{name}" for name in vars(PaperArmParams().masses)]
ARM_KEYS += [f"paper_arm.geometry.{name}" for name in vars(PaperArmParams().geometry)]


def _fuzz_file(tmp_path_factory: pytest.TempPathFactory, kind: str, values: dict[str, Any]) -> Path:
    return _write(kind, values, tmp_path_factory.getbasetemp() / f"fuzz_{kind}.toml")


def _names_a_key(exc: ConfigError, values: dict[str, Any]) -> bool:
    # A relation names its partner too (tension_max_n > tension_min_n), so any drawn key will do.
    text = str(exc)
    return any(re.search(rf"\b{re.escape(k.rsplit('.', 1)[-1])}\b", text) for k in values)


def _preset_physics(p: Preset) -> None:
    ik = p.ik
    numbers = [v for v in vars(ik).values() if isinstance(v, int | float)]
    assert all(math.isfinite(v) for v in numbers)
    assert 0 < ik.position_tol_m <= 1 and 0 < ik.angle_tol_deg <= 180
    assert ik.sigma_required >= 0 and ik.tension_margin_n >= 0 and ik.ipopt_tol > 0
    assert min(ik.max_starts, ik.diagnose_starts, ik.max_iter, ik.library_size,
               ik.clearance_rounds) >= 1 and ik.library_seed >= 0
    assert ik.max_solve_s > 0 and ik.section_length_m > 0 and ik.seed_direction_m > 0
    assert 0 <= p.probe.contact_force_n <= 100 and p.clearance.clearance_m >= 0
    assert 0 <= ik.extra.get("print_level", 0) <= 12 and ik.extra.get("tol", 1) > 0
    assert ik.extra.get("max_iter", 1) >= 1 and 0 < ik.extra.get("bound_frac", 0.1) <= 0.5


def _arm_physics(p: PaperArmParams) -> None:
    lengths = [v for k, v in vars(p).items()
               if k.endswith("_m") and not k.endswith("_per_m") and k not in SIGNED_OR_ZERO]
    lengths += vars(p.geometry).values()
    assert all(0 < v <= 100 for v in lengths)
    assert -0.3 <= p.elbow_offset_m <= 0.3 and -120 <= p.probe_bend_deg <= 120
    assert 0 <= p.elbow_sheave_radius_m <= 0.3
    assert all(0 <= m <= 1000 for m in vars(p.masses).values())
    assert 0 <= p.tension_min_n < p.tension_max_n and p.cable_stiffness_n_per_m > 0
    assert p.joint_speed_rad_s > 0 and 0 < p.elbow_limit_deg <= 180
    robot = paper_arm_robot(p)  # the physics in the model it makes
    assert (robot.lower < robot.upper).all()
    assert robot.total_mass() == pytest.approx(sum(vars(p.masses).values()))
    assert robot.tension.min_n == p.tension_min_n and robot.tension.max_n == p.tension_max_n
    assert robot.state(np.zeros(robot.nq)).tip_position[2] > 0  # the arm stands up at rest


@settings(max_examples=300, deadline=None)
@given(values=st.dictionaries(st.sampled_from(PRESET_KEYS), NUMBERS, min_size=1, max_size=3))
def test_fuzzed_preset_loads_sound_or_names_the_key(values: dict[str, Any],
                                                    tmp_path_factory: pytest.TempPathFactory) -> None:
    path = _fuzz_file(tmp_path_factory, "preset", values)
    try:
        preset = load_preset(path)
    except ConfigError as exc:
        assert str(path) in str(exc) and _names_a_key(exc, values), (values, str(exc))
        return
    _preset_physics(preset)


@settings(max_examples=300, deadline=None)
@given(values=st.dictionaries(st.sampled_from(ARM_KEYS), NUMBERS, min_size=1, max_size=3))
# Found by this test: a sheave's cables along a 2e-16 m upper arm had no direction in the model.
@example(values={"paper_arm.upper_arm_m": 2.220446049250313e-16, "paper_arm.elbow_sheave_radius_m": 0.25})
def test_fuzzed_arm_loads_sound_or_names_the_key(values: dict[str, Any],
                                                 tmp_path_factory: pytest.TempPathFactory) -> None:
    path = _fuzz_file(tmp_path_factory, "arm", values)
    try:
        params = PaperArmParams.load(path)
    except ConfigError as exc:
        assert str(path) in str(exc) and _names_a_key(exc, values), (values, str(exc))
        return
    _arm_physics(params)
