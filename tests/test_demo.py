"""`tendonplan demo` runs the default job end to end and its index says what it found."""

from __future__ import annotations

import json

import pytest

from tendonplan.cli import main


def test_demo_writes_the_default_job(tmp_path, capsys) -> None:
    assert main(["demo", "-o", str(tmp_path), "--samples", "3000"]) == 0
    index = json.loads((tmp_path / "demo.json").read_text())
    assert index["arm"]["total_mass_kg"] == pytest.approx(4.7)
    assert index["reference_poses"]["reference_3"]["tension_feasible"] is True
    assert index["reference_poses"]["reference_2"]["tension_feasible"] is False
    ws = index["workspace"]
    assert ws["samples"] == 3000 and 0.6 < ws["tension_feasible_fraction"] < 0.9
    assert all((tmp_path / "workspace" / f).is_file() for f in ("tension_feasible.png",
                                                                "fig11e_yoz_projection.png"))
    checks = index["scene"]["checks"]
    assert checks["centre line"]["collision"] is False
    assert checks["against the left rack"]["collision"] is True
    assert (tmp_path / "urdf" / "paper_arm.urdf").is_file()
    assert "wrote" in capsys.readouterr().out
