"""The arm CLI: fk output keys and values, bad input, exit codes, no tracebacks."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from tendonplan.cli import main

FK_KEYS = {"probe", "probe_axis", "elbow", "cable_lengths", "sigma_min", "manipulability",
           "tension_feasible", "tensions", "within_limits"}


def _run(args, capsys):
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


def test_fk_json_reference_row(capsys) -> None:
    code, out, _ = _run(["fk", "--deg", "--json", "--", "-50", "55", "-25", "-60", "20", "-35", "50"],
                        capsys)
    assert code == 0
    data = json.loads(out)
    assert FK_KEYS <= set(data)
    np.testing.assert_allclose(data["probe"], [-0.321782, 0.509580, 0.680245], atol=5e-7)
    assert data["sigma_min"] == pytest.approx(0.250215, abs=5e-7)
    assert data["tension_feasible"] is True and len(data["tensions"]) == 10
    assert data["within_limits"] is True
    assert len(data["cable_lengths"]) == 10 and len(data["elbow"]) == 3


def test_fk_negative_values_without_separator(paper, capsys) -> None:
    q = [-0.1, 0.2, -0.3, 0.4, -0.5, 0.1, -0.2]
    code, out, _ = _run(["fk", "--json", *map(str, q)], capsys)
    data = json.loads(out)
    assert code == 0 and data["within_limits"] is True and data["q"] == q
    np.testing.assert_allclose(data["probe"], paper.tip_position(np.array(q)), atol=1e-12)


def test_fk_outside_limits_still_computes(capsys) -> None:
    code, out, _ = _run(["fk", "--json", "--deg", "0", "0", "0", "120", "0", "0", "0"], capsys)
    data = json.loads(out)
    assert code == 0 and data["within_limits"] is False
    assert "alpha" in data["limit_violations"][0] and "1.91986" in data["limit_violations"][0]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["fk", "1", "2"], "expected 7 values, got 2"),
        (["fk", "nan", "0", "0", "0", "0", "0", "0"], "q[0]: 'nan' is not finite"),
        (["fk", "0", "0", "0", "0", "0", "0", "inf"], "q[6]: 'inf' is not finite"),
        (["fk", "0", "x", "0", "0", "0", "0", "0"], "q[1]: 'x' is not a number"),
        (["arm", "--params", "/nonexistent/arm.toml"], "/nonexistent/arm.toml: file not found"),
    ],
)
def test_user_errors_exit_2_with_a_message(args, message, capsys) -> None:
    code, _, err = _run(args, capsys)
    assert code == 2
    assert message in err and "Traceback" not in err


def test_malformed_params_names_file_and_line(tmp_path, capsys) -> None:
    bad = tmp_path / "arm.toml"
    bad.write_text("[paper_arm]\nh = 0.1\n")
    code, _, err = _run(["arm", "--params", str(bad)], capsys)
    assert code == 2 and "unknown key(s) 'h'" in err and str(bad) in err


def test_console_script_urdf_export(tmp_path) -> None:
    proc = subprocess.run([sys.executable, "-m", "tendonplan", "urdf", "-o", str(tmp_path)],
                          capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "paper_arm.urdf").is_file() and (tmp_path / "paper_arm.routing.toml").is_file()
    assert not list(tmp_path.glob("*.tmp"))


def test_arm_summary_json(capsys) -> None:
    code, out, _ = _run(["arm", "--json"], capsys)
    data = json.loads(out)
    assert code == 0 and data["dof"] == 7 and data["total_mass_kg"] == pytest.approx(4.7)
    assert len(data["cables"]) == 10 and data["tension_n"] == [5.0, 600.0]


def test_fk_on_a_panda_through_the_cli(capsys) -> None:
    from conftest import PANDA_URDF, SHARE

    args = ["fk", "--json", "--urdf", str(PANDA_URDF), "--package-dir", str(SHARE),
            "--tip-frame", "panda_hand_tcp", "--lock", "panda_finger_joint1=0",
            "--lock", "panda_finger_joint2=0", "--", "0", "0", "0", "-1.5", "0", "1.5", "0"]
    code, out, err = _run(args, capsys)
    assert code == 0, err
    data = json.loads(out)
    assert data["cable_lengths"] is None and data["tension_feasible"] is None
    assert data["within_limits"] is True and data["sigma_min"] > 0.05
    code, _, err = _run(["fk", "--urdf", str(PANDA_URDF), "--lock", "finger", "--", "0"], capsys)
    assert code == 2 and "expected JOINT=VALUE" in err
