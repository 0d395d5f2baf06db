"""`tendonplan demo` runs the default job end to end and its index says what it found."""

from __future__ import annotations

import json

import pytest

from tendonplan.cli import main
from tendonplan.plan.ik import STATUSES


def test_demo_writes_the_default_job(tmp_path, capsys) -> None:
    preset = tmp_path / "interpreted.toml"  # the compiled NLP costs ~15 s on a fresh machine
    preset.write_text("[ik]\ncompile = false\n")
    out = tmp_path / "out"
    assert main(["demo", "-o", str(out), "--samples", "3000", "--preset", str(preset)]) == 0
    index = json.loads((out / "demo.json").read_text())
    assert index["arm"]["total_mass_kg"] == pytest.approx(4.7)
    assert index["reference_poses"]["reference_3"]["tension_feasible"] is True
    assert index["reference_poses"]["reference_2"]["tension_feasible"] is False
    ws = index["workspace"]
    assert ws["samples"] == 3000 and 0.6 < ws["tension_feasible_fraction"] < 0.9
    assert all((out / "workspace" / f).is_file() for f in ("tension_feasible.png",
                                                                "fig11e_yoz_projection.png"))
    checks = index["scene"]["checks"]
    assert checks["centre line"]["collision"] is False
    assert "collision" not in checks["against the left rack"]  # no verdict where no carrier stands
    assert "0.8 m outside the corridor" in checks["against the left rack"]["refused"]
    assert json.loads((out / ".tendonplan.json").read_text())["kind"] == "demo"
    assert (out / "urdf" / "paper_arm.urdf").is_file()
    ring = index["scene"]["viewpoints"]
    assert len(ring) == 8 and {v["status"] for v in ring} <= set(STATUSES)
    solved = [v for v in ring if v["status"] == "solved"]
    assert solved and all(v["position_error"] <= 1e-3 and v["sigma_min"] >= 0.07 for v in solved)
    motion = index["scene"]["motion"]  # between the two rings: planned, timed, checked, written
    assert motion["plan"]["status"] == "solved" and motion["timing"]["status"] == "timed"
    assert motion["check"]["ok"] and motion["check"]["violations"] == []
    assert (out / "motion" / "trajectory.csv").is_file() and (out / "motion" / "tensions.png").is_file()
    assert "wrote" in capsys.readouterr().out
