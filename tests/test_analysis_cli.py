"""`tendonplan analyze workspace|statics`: JSON keys, files written, bad input exits 2."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tendonplan.cli import main

WORKSPACE_KEYS = ("samples", "accepted", "yoz_minor_axis", "yoz_major_axis", "singular_fraction",
                  "tension_feasible_fraction", "manipulability_median", "section_coverage")


def _run_json(capsys, argv: list[str]) -> dict:
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_workspace_json_and_files(capsys, tmp_path: Path) -> None:
    out = _run_json(capsys, ["analyze", "workspace", "--samples", "4000", "--workers", "1",
                             "--seed", "5", "-o", str(tmp_path), "--json"])
    for key in WORKSPACE_KEYS:
        assert key in out
    assert out["samples"] == 4000 and out["accepted"] == 4000
    for key in ("singular_fraction", "tension_feasible_fraction", "section_coverage"):
        assert 0.0 < out[key] < 1.0
    assert 1.0 < out["yoz_minor_axis"] < out["yoz_major_axis"] < 2.2
    names = {Path(f).name for f in out["files"]}
    assert {"workspace.json", "workspace_samples.npz", "fig11c_manipulability.png",
            "fig11d_singular.png", "fig11e_yoz_projection.png", "tension_feasible.png"} <= names
    assert json.loads((tmp_path / "workspace.json").read_text())["samples"] == 4000
    with np.load(tmp_path / "workspace_samples.npz") as npz:
        assert npz["q"].shape == (4000, 7) and npz["tension_feasible"].mean() == pytest.approx(
            out["tension_feasible_fraction"])
    assert not list(tmp_path.glob(".*.tmp"))  # atomic writes leave no temporaries


def test_workspace_mount_changes_feasibility(capsys, tmp_path: Path) -> None:
    args = ["analyze", "workspace", "--samples", "3000", "--workers", "1", "--no-plots", "--json"]
    up = _run_json(capsys, [*args, "-o", str(tmp_path / "up")])
    side = _run_json(capsys, [*args, "--mount", "sideways", "-o", str(tmp_path / "side")])
    assert side["mount"] == "sideways"
    assert side["singular_fraction"] == up["singular_fraction"]  # kinematics do not see gravity
    assert side["tension_feasible_fraction"] != up["tension_feasible_fraction"]


def test_statics_json(capsys, tmp_path: Path) -> None:
    out = _run_json(capsys, ["analyze", "statics", "--force", "0", "0", "-9.81", "-o", str(tmp_path),
                             "--json"])
    assert out["pose_deg"] == pytest.approx([-50, 55, -25, -60, 20, -35, 50])
    assert out["loads_kg"] == pytest.approx([0.1 * i for i in range(1, 11)])
    assert out["all_feasible"] is True and len(out["delta_length_m"]) == 10
    # τ for 1 kg equals the sweep's torque at its 1 kg row.
    assert out["force_joint_torques_nm"] == pytest.approx(out["joint_torques_nm"][-1])
    rows = (tmp_path / "fig8_cable_stretch.csv").read_text().splitlines()
    assert len(rows) == 11 and rows[0].startswith("load_kg,feasible,margin_n,dL_L1_m")
    assert (tmp_path / "fig8_cable_stretch.png").stat().st_size > 10_000


@pytest.mark.parametrize("argv, message", [
    (["analyze", "workspace", "--samples", "0"], "must be > 0"),
    (["analyze", "workspace", "--samples", "-5"], "must be > 0"),
    (["analyze", "workspace", "--samples", "1e13"], "GiB of memory"),
    (["analyze", "workspace", "--mount", "upside"], "unknown mount"),
    (["analyze", "statics", "--mount", "tilt:abc"], "unknown mount"),
    (["analyze", "statics", "--pose", "0", "0", "0"], "expected 7 values"),
    (["analyze", "statics", "--pose", "0", "0", "0", "170", "0", "0", "0"], "outside"),
])
def test_bad_input_exits_2(capsys, tmp_path: Path, argv: list[str], message: str) -> None:
    assert _exit_code([*argv, "-o", str(tmp_path)]) == 2
    assert message in capsys.readouterr().err


def test_unwritable_output_exits_2(capsys, tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert main(["analyze", "statics", "-o", str(blocker / "sub")]) == 2
    assert "cannot write there" in capsys.readouterr().err


def _exit_code(argv: list[str]) -> int:
    """main's return code, or argparse's exit code for arguments it refuses itself."""
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code)
