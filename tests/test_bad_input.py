"""Every command against bad input, as a careless or hostile user gives it.

Each case must end with exit code 2, exactly one line on stderr that names what is wrong, no
traceback, nothing on stdout that a script could mistake for a result, and nothing written:
the output folder does not exist afterwards and the working folder holds no new files.
Numeric arguments are also fuzzed (hypothesis): a value is either used or refused that way.
"""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path

import pytest
from conftest import PANDA_URDF, REPO, SHARE
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tendonplan.cli import main

Q7 = ["0"] * 7
IK = ["--target", "0.3", "0.3", "0.8", "--approach", "1", "0", "0"]


def _robot(joints: str, name: str = "r") -> str:
    return f'<robot name="{name}"><link name="base"/>{joints}</robot>'


def _joint(name: str, parent: str, child: str, lower: str = "-1", upper: str = "1",
           kind: str = "revolute") -> str:
    return (f'<link name="{child}"/><joint name="{name}" type="{kind}"><parent link="{parent}"/>'
            f'<child link="{child}"/><origin xyz="0 0 0.3"/><axis xyz="0 0 1"/>'
            f'<limit lower="{lower}" upper="{upper}" effort="1" velocity="1"/></joint>')


# Files the cases refer to as {name}; written once per module into a folder of their own.
FILES: dict[str, str | bytes] = {
    "swapped.urdf": _robot(_joint("j1", "base", "l1", "1", "-1")),
    "frozen.urdf": _robot(_joint("j1", "base", "l1", "0.5", "0.5")),
    "loop.urdf": '<robot name="loop"><link name="a"/><link name="b"/>'
                 + '<joint name="j1" type="revolute"><parent link="a"/><child link="b"/>'
                 + '<limit lower="-1" upper="1" effort="1" velocity="1"/></joint>'
                 + '<joint name="j2" type="revolute"><parent link="b"/><child link="a"/>'
                 + '<limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>',
    "orphan.urdf": _robot(_joint("j1", "nowhere", "l1")),
    "truncated.urdf": "<robot name='x'><link name='base'/><joint",
    "planar.urdf": _robot(_joint("j1", "base", "l1") + _joint("j2", "l1", "l2")),
    "latin1.toml": "# caf\xe9\n[paper_arm]\n".encode("latin-1"),
    "malformed.toml": "[paper_arm\nupper_arm_m = 0.5\n",
    "arm_unknown.toml": "[paper_arm]\nupper_arm = 0.5\n",
    "arm_text.toml": "[paper_arm]\nupper_arm_m = \"long\"\n",
    "arm_negative_length.toml": "[paper_arm]\nupper_arm_m = -0.5\n",
    "arm_huge_length.toml": "[paper_arm]\nupper_arm_m = 1e9\n",
    "arm_negative_mass.toml": "[paper_arm]\n[paper_arm.masses]\nupper_arm_kg = -1.0\n",
    "arm_tension_order.toml": "[paper_arm]\ntension_min_n = 600.0\ntension_max_n = 5.0\n",
    "arm_nan.toml": "[paper_arm]\nupper_arm_m = nan\n",
    "preset_unknown.toml": "[ik]\nmax_iterations = 10\n",
    "preset_zero_iter.toml": "[ik]\nmax_iter = 0\n",
    "preset_negative_tol.toml": "[ik]\nposition_tol_m = -0.001\n",
    "preset_negative_clearance.toml": "[clearance]\nclearance_m = -0.05\n",
    "preset_force.toml": "[probe]\ncontact_force_n = -2.0\n",
    "preset_extra_unknown.toml": "[ik.extra]\nno_such_ipopt_option = 1\n",
    "preset_extra_type.toml": "[ik.extra]\nmax_cpu_time = \"fast\"\n",
    "preset_top_unknown.toml": "[iik]\nmax_iter = 10\n",
    "tunnel_negative.toml": "length_m = -10.0\n",
    "tunnel_huge.toml": "length_m = 1e9\n",
    "tunnel_unknown.toml": "lenght_m = 10.0\n",
    "tunnel_short_bracket.toml": "[rack]\nbracket_depth_m = 0.3\n",
    "lidar_tiny_step.toml": "azimuth_step_deg = 1e-7\nelevation_step_deg = 1e-7\n",
    "lidar_zero_spacing.toml": "station_spacing_m = 0.0\n",
    "lidar_dropout.toml": "dropout = 1.5\n",
    "lidar_elevation.toml": "elevation_min_deg = 10.0\nelevation_max_deg = -10.0\n",
    "routing_bad.toml": "[robot]\nname = 1\n",
    "cloud_truncated.ply": "ply\nformat ascii 1.0\nelement vertex 1000\nproperty float x\n"
                           "property float y\nproperty float z\nend_header\n0 0 0\n1 1 1\n",
    "cloud_binary_truncated.ply": b"ply\nformat binary_little_endian 1.0\nelement vertex 1000\n"
                                  b"property float x\nproperty float y\nproperty float z\n"
                                  b"end_header\n" + struct.pack("<3f", 0, 0, 0) * 3,
    "cloud_text.xyz": "0 0 zero\n1 1 1\n",
    "lonely/cloud.xyz": "0 0 0\n1 1 1\n",
    "cables.toml": "[[cable]]\nid = \"C1\"\npoints = [[0, 0.5, 1], [4, 0.5, 1]]\nradius_m = 0.06\n",
    "cables_negative.toml": "[[cable]]\nid = \"C1\"\npoints = [[0, 0.5, 1], [4, 0.5, 1]]\n"
                            "radius_m = -0.06\n",
    "scene_no_geometry.toml": "name = \"x\"\n[geometry]\n",
    "scene_missing_mesh.toml": "name = \"x\"\n[geometry]\nmesh = \"nope.ply\"\n",
    "scene_corridor.toml": "name = \"x\"\n[geometry]\nmesh = \"nope.ply\"\n[corridor]\n"
                           "centerline = [[0, 0]]\n",
    "not_a_folder": "a file where a folder is expected\n",
}

# (argv with {file} placeholders, {out} for the output folder, {rect} for a built scene;
#  a piece of the expected message).
CASES: list[tuple[list[str], str]] = [
    # --- the robot -------------------------------------------------------------------------
    (["arm", "--urdf", "{missing.urdf}"], "URDF file not found"),
    (["arm", "--urdf", "{swapped.urdf}"], "joint 'j1': <limit> lower=1 > upper=-1"),
    (["arm", "--urdf", "{frozen.urdf}"], "joint 'j1': <limit> lower = upper = 0.5"),
    (["arm", "--urdf", "{loop.urdf}"], "No root link found"),
    (["arm", "--urdf", "{orphan.urdf}"], "parent link [nowhere] of joint [j1] not found"),
    (["arm", "--urdf", "{truncated.urdf}"], "cannot load URDF"),
    (["fk", "--urdf", "{planar.urdf}", "--lock", "j1=0", "--lock", "j2=0"], "fixes every joint"),
    (["fk", "--urdf", "{planar.urdf}", "--lock", "j9=0", "0"], "locked joint 'j9' is not in the URDF"),
    (["fk", "--urdf", "{planar.urdf}", "--lock", "j1", "0"], "expected JOINT=VALUE"),
    (["fk", "--urdf", "{planar.urdf}", "--lock", "j1=nan", "0"], "is not finite"),
    (["fk", "--lock", "j1=0", *Q7], "--lock describe(s) a --urdf robot"),
    (["fk", "--routing", "{routing_bad.toml}", *Q7], "--routing describe(s) a --urdf robot"),
    (["fk", "--tip-frame", "probe", *Q7], "--tip-frame describe(s) a --urdf robot"),
    (["fk", "--urdf", str(PANDA_URDF), "--params", "{arm_unknown.toml}", *Q7],
     "--params is for the paper arm"),
    (["fk", "--urdf", "{planar.urdf}", "--tip-frame", "nope", "0", "0"], "nope"),
    (["fk", "--urdf", "{planar.urdf}", "0"], "expected 2 values, got 1"),
    (["arm", "--params", "{missing.toml}"], "file not found"),
    (["arm", "--params", "{latin1.toml}"], "UTF-8"),
    (["arm", "--params", "{malformed.toml}"], "malformed TOML"),
    (["arm", "--params", "{arm_unknown.toml}"], "unknown key(s) 'upper_arm'"),
    (["arm", "--params", "{arm_text.toml}"], "upper_arm_m"),
    (["arm", "--params", "{arm_negative_length.toml}"], "upper_arm_m"),
    (["arm", "--params", "{arm_huge_length.toml}"], "upper_arm_m"),
    (["arm", "--params", "{arm_negative_mass.toml}"], "upper_arm_kg"),
    (["arm", "--params", "{arm_tension_order.toml}"], "tension_m"),
    (["arm", "--params", "{arm_nan.toml}"], "upper_arm_m"),
    (["urdf", "-o", "{out}", "--params", "{arm_negative_mass.toml}"], "upper_arm_kg"),
    (["urdf", "-o", "{not_a_folder}"], "is a file, not a folder"),
    (["urdf", "-o", "{not_a_folder}/sub"], "-o"),
    (["urdf"], "required: -o/--output"),
    # --- fk ------------------------------------------------------------------------------------
    (["fk", "0", "0"], "expected 7 values, got 2"),
    (["fk", *Q7[:6], "x"], "'x' is not a number"),
    (["fk", *Q7[:6], "nan"], "is not finite"),
    (["fk", *Q7[:6], "inf"], "is not finite"),
    (["fk", *Q7[:6], "1e400"], "is not finite"),
    (["fk", "--bogus", *Q7], "unrecognized arguments: --bogus"),
    (["bogus"], "invalid choice: 'bogus'"),
    # --- ik ------------------------------------------------------------------------------------
    (["ik", "--target", "0.3", "0.3", "--approach", "1", "0", "0"], "expected 3 arguments"),
    (["ik", "--target", "0.3", "0.3", "nan", "--approach", "1", "0", "0"], "--target[2]"),
    (["ik", "--target", "0.3", "0.3", "0.8", "--approach", "0", "0", "0"], "non-zero direction"),
    (["ik", "--target", "0.3", "0.3", "0.8", "--approach", "-0", "0", "-0.0"], "non-zero direction"),
    (["ik", *IK, "--force", "1e308", "0", "0"], "force 1e+308 N on the probe tip is beyond"),
    (["ik", *IK, "--force", "1", "x", "0"], "--force[1]"),
    (["ik", *IK, "--force", "inf", "0", "0"], "--force[0]"),
    (["ik", *IK, "--base", "5,0,0"], "give --scene too"),
    (["ik", *IK, "--preset", "nonesuch"], "nonesuch"),
    (["ik", *IK, "--preset", "{preset_unknown.toml}"], "max_iterations"),
    (["ik", *IK, "--preset", "{preset_zero_iter.toml}"], "max_iter"),
    (["ik", *IK, "--preset", "{preset_negative_tol.toml}"], "position_tol_m"),
    (["ik", *IK, "--preset", "{preset_negative_clearance.toml}"], "clearance_m"),
    (["ik", *IK, "--preset", "{preset_force.toml}"], "contact_force_n"),
    (["ik", *IK, "--preset", "{preset_extra_unknown.toml}"], "no_such_ipopt_option"),
    (["ik", *IK, "--preset", "{preset_extra_type.toml}"], "max_cpu_time"),
    (["ik", *IK, "--preset", "{preset_top_unknown.toml}"], "iik"),
    (["ik", *IK, "--preset", "{latin1.toml}"], "UTF-8"),
    (["ik", *IK, "--scene", "{rect}", "--base", "5,5,0"], "outside the corridor"),
    (["ik", *IK, "--scene", "{rect}", "--base", "5,0,0,3"], "mast height 3 m"),
    (["ik", *IK, "--scene", "{rect}", "--base=-1,0,0"], "beyond the end of the corridor"),
    (["ik", *IK, "--scene", "{rect}", "--base", "5,0"], "expected X,Y,YAW"),
    (["ik", *IK, "--scene", "{rect}", "--base", "5,0,x"], "not all numbers"),
    (["ik", *IK, "--scene", "{rect}", "--base", "5,0,nan"], "must be finite"),
    (["ik", *IK, "--scene", "{missing.toml}"], "file not found"),
    # --- scene ---------------------------------------------------------------------------------
    (["scene", "build", "tube", "-o", "{out}"], "invalid choice: 'tube'"),
    (["scene", "build", "rect", "--length", "-3", "-o", "{out}"], "--length"),
    (["scene", "build", "rect", "--length", "0", "-o", "{out}"], "--length"),
    (["scene", "build", "rect", "--length", "1e9", "-o", "{out}"], "length_m"),
    (["scene", "build", "rect", "--params", "{tunnel_negative.toml}", "-o", "{out}"], "length_m"),
    (["scene", "build", "rect", "--params", "{tunnel_huge.toml}", "-o", "{out}"], "length_m"),
    (["scene", "build", "rect", "--params", "{tunnel_unknown.toml}", "-o", "{out}"], "lenght_m"),
    (["scene", "build", "rect", "--params", "{tunnel_short_bracket.toml}", "-o", "{out}"],
     "bracket_depth_m"),
    (["scene", "build", "shield", "--params", "{tunnel_negative.toml}", "-o", "{out}"], "length_m"),
    (["scene", "build", "rect", "-o", "{not_a_folder}"], "is a file, not a folder"),
    (["scene", "scan", "{rect}", "-o", "{out}", "--params", "{lidar_tiny_step.toml}"], "memory"),
    (["scene", "scan", "{rect}", "-o", "{out}", "--params", "{lidar_zero_spacing.toml}"],
     "station_spacing_m"),
    (["scene", "scan", "{rect}", "-o", "{out}", "--params", "{lidar_dropout.toml}"], "dropout"),
    (["scene", "scan", "{rect}", "-o", "{out}", "--params", "{lidar_elevation.toml}"], "elevation"),
    (["scene", "scan", "{rect}", "-o", "{out}", "--params", "{latin1.toml}"], "UTF-8"),
    (["scene", "scan", "{missing.toml}", "-o", "{out}"], "file not found"),
    (["scene", "show", "{missing.toml}"], "file not found"),
    (["scene", "show", "{scene_no_geometry.toml}"], "exactly one of mesh"),
    (["scene", "show", "{scene_missing_mesh.toml}"], "nope.ply"),
    (["scene", "show", "{scene_corridor.toml}"], "centerline"),
    (["scene", "show", "{cloud_truncated.ply}", "--cables", "{cables.toml}"], "1000"),
    (["scene", "show", "{cloud_binary_truncated.ply}", "--cables", "{cables.toml}"], "1000"),
    (["scene", "show", "{cloud_text.xyz}", "--cables", "{cables_negative.toml}"], "radius_m"),
    (["scene", "show", "{lonely/cloud.xyz}"], "no cables to inspect"),
    (["scene", "check", "{rect}", "--base", "5,0,0", "--", *Q7[:6]], "expected 7 values"),
    (["scene", "check", "{rect}", "--base", "5,1.05,0", "--", *Q7], "outside the corridor"),
    (["scene", "check", "{rect}", "--base", "5,0,0,0.1", "--", *Q7], "mast height 0.1 m"),
    (["scene", "check", "{rect}", "--base", "5,0,0", "--clearance", "-1", "--", *Q7], "clearance_m"),
    (["scene", "check", "{rect}", "--base", "5,0,0", "--standoff", "nan", "--", *Q7], "not finite"),
    (["scene", "check", "{rect}", "--base", "5,0,0", "--probe-link", "nope", "--", *Q7],
     "probe link 'nope'"),
    (["scene", "check", "{rect}", "--base", "5,0,0", "--preset", "{preset_negative_clearance.toml}",
      "--", *Q7], "clearance_m"),
    # --- analyze -------------------------------------------------------------------------------
    (["analyze", "workspace", "--samples", "0", "-o", "{out}"], "must be > 0"),
    (["analyze", "workspace", "--samples", "1.5", "-o", "{out}"], "not a whole number"),
    (["analyze", "workspace", "--samples", "1e13", "-o", "{out}"], "GiB of memory"),
    (["analyze", "workspace", "--seed", "-1", "-o", "{out}"], "--seed: must be >= 0"),
    (["analyze", "workspace", "--seed", "x", "-o", "{out}"], "--seed"),
    (["analyze", "workspace", "--workers", "0", "-o", "{out}"], "--workers: must be > 0"),
    (["analyze", "workspace", "--workers", "1000", "--samples", "100", "-o", "{out}"],
     "--workers 1000 would need"),
    (["analyze", "workspace", "--mount", "upside", "-o", "{out}"], "unknown mount"),
    (["analyze", "workspace", "--tip-force", "1", "2", "nan", "-o", "{out}"], "--tip-force[2]"),
    (["analyze", "workspace", "-o", "{not_a_folder}", "--samples", "100"], "is a file, not a folder"),
    (["analyze", "workspace", "--params", "{arm_negative_mass.toml}", "-o", "{out}"], "upper_arm_kg"),
    (["analyze", "statics", "--pose", "0", "0", "0", "-o", "{out}"], "expected 7 values"),
    (["analyze", "statics", "--pose", *Q7[:3], "170", *Q7[:3], "-o", "{out}"], "outside"),
    (["analyze", "statics", "--mount", "tilt:abc", "-o", "{out}"], "unknown mount"),
    (["analyze", "statics", "--loads-kg", "nan", "-o", "{out}"], "not finite"),
    (["analyze", "statics", "--urdf", str(PANDA_URDF), "--package-dir", str(SHARE), "-o", "{out}"],
     "no cables"),
    # --- demo ----------------------------------------------------------------------------------
    (["demo", "-o", "{not_a_folder}"], "is a file, not a folder"),
    (["demo", "--samples", "0", "-o", "{out}"], "must be > 0"),
    (["demo", "--preset", "{preset_zero_iter.toml}", "-o", "{out}"], "max_iter"),
]


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("inputs")
    for name, content in FILES.items():
        path = folder / name
        path.parent.mkdir(exist_ok=True)
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content, encoding="utf-8")
    assert main(["scene", "build", "rect", "--length", "5", "-o", str(folder / "rect")]) == 0
    return folder


def _argv(template: list[str], files: Path, out: Path) -> list[str]:
    subs = {"out": str(out), "rect": str(files / "rect" / "scene.toml")}
    result = []
    for arg in template:
        if arg.startswith("{") and "}" in arg:
            key, rest = arg[1:].split("}", 1)
            arg = subs.get(key, str(files / key)) + rest
        result.append(arg)
    return result


def _run(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:  # argparse refuses its own arguments this way
        return int(exc.code or 0)


def _assert_refused(capsys: pytest.CaptureFixture[str], argv: list[str], expected: str,
                    out: Path, watched: Path) -> None:
    before = sorted(p.name for p in watched.iterdir())
    code = _run(argv)
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert code == 2, (argv, code, captured.err)
    assert len(lines) == 1, captured.err
    assert "Traceback" not in captured.err
    assert expected in lines[0], lines[0]
    assert lines[0].startswith("tendonplan"), lines[0]
    assert captured.out == ""
    assert not out.exists()
    assert sorted(p.name for p in watched.iterdir()) == before  # no staging, no temporaries


@pytest.mark.parametrize(("template", "expected"), CASES, ids=[" ".join(c[0])[:60] for c in CASES])
def test_bad_input_is_refused_in_one_line(template: list[str], expected: str, files: Path,
                                          tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out"
    _assert_refused(capsys, _argv(template, files, out), expected, out, tmp_path)


def test_the_suite_is_the_size_the_readme_states() -> None:
    readme = (REPO / "README.md").read_text(encoding="utf-8")
    assert f"{len(CASES)} bad-input cases" in readme


# --- fuzzing -----------------------------------------------------------------------------------

FUZZ = settings(max_examples=60, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture])
NUMBERS = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**30, 10**30),
                    st.sampled_from(["x", "", "1e999", "-0", "0x10", "1_0", " 1"]))


@FUZZ
@given(q=st.lists(NUMBERS, min_size=0, max_size=9))
def test_fuzzed_fk_coordinates(q: list[object], capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["fk", "--json", "--", *map(str, q)]
    code = _run(argv)
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    values = [_number(v) for v in q]
    if len(q) == 7 and all(v is not None and math.isfinite(v) for v in values):
        assert code == 0 and len(json.loads(captured.out)["q"]) == 7
    else:
        assert code == 2 and len(captured.err.strip().splitlines()) == 1 and captured.out == ""


# Arm parameters ending in _m that are not positive lengths: the elbow offset is signed (either
# side of the arm axis), the sheave radius 0 means straight elbow cables.
SIGNED_OR_ZERO = {"elbow_offset_m", "elbow_sheave_radius_m"}

@FUZZ
@given(key=st.sampled_from(["upper_arm_m", "forearm_m", "tension_min_n", "tension_max_n",
                            "cable_stiffness_n_per_m"]),
       value=st.one_of(st.floats(allow_nan=False), st.integers(-10**20, 10**20), st.text(max_size=5),
                       st.booleans()))
def test_fuzzed_arm_parameters(key: str, value: object, tmp_path_factory: pytest.TempPathFactory,
                               capsys: pytest.CaptureFixture[str]) -> None:
    import tomli_w

    path = tmp_path_factory.mktemp("fuzz") / "arm.toml"
    path.write_text(tomli_w.dumps({"paper_arm": {key: value}}))
    code = _run(["arm", "--json", "--params", str(path)])
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    if code == 0:
        summary = json.loads(captured.out)
        arm = summary["paper_arm"]
        assert all(v > 0 for k, v in arm.items() if k.endswith("_m") and k not in SIGNED_OR_ZERO)
        assert -0.3 <= arm["elbow_offset_m"] <= 0.3 and -120 <= arm["probe_bend_deg"] <= 120
        assert 0 <= arm["elbow_sheave_radius_m"] <= 0.3
        lo, hi = summary["tension_n"]
        assert 0 <= lo < hi
    else:
        line = captured.err.strip()
        assert code == 2 and len(line.splitlines()) == 1 and str(path) in line and key in line


@FUZZ
@given(x=NUMBERS, y=NUMBERS, yaw=NUMBERS, z=NUMBERS)
def test_fuzzed_carrier_pose(x: object, y: object, yaw: object, z: object, files: Path,
                             capsys: pytest.CaptureFixture[str]) -> None:
    rect = files / "rect" / "scene.toml"
    base = ",".join(map(str, (x, y, yaw, z)))
    code = _run(["scene", "check", str(rect), f"--base={base}", "--json", "--", *Q7])
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    vx, vy, vz = _number(x), _number(y), _number(z)
    inside = (all(v is not None and math.isfinite(v) for v in (vx, vy, vz, _number(yaw)))
              and 0 <= vx <= 5 and abs(vy) <= 0.25 and 0.4 <= vz <= 1.0)
    if inside:
        assert code == 0 and "collision" in json.loads(captured.out)
    else:
        assert code == 2 and len(captured.err.strip().splitlines()) == 1 and captured.out == ""


def _number(v: object) -> float | None:
    try:
        return float(str(v))
    except ValueError:
        return None
