"""Planner presets: the default file is the dataclass defaults; names, files and bad keys."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tendonplan.cli import main
from tendonplan.errors import ConfigError
from tendonplan.presets import PRESET_DIR, Preset, load_preset, preset_names
from tendonplan.robot.statics import solve_tensions


def test_default_file_is_the_dataclass_defaults() -> None:
    assert load_preset(PRESET_DIR / "default.toml") == Preset()
    assert load_preset("default") == Preset()
    assert {"default", "contact", "fast", "thorough"} <= set(preset_names())


def test_contact_preset_only_adds_the_probe_force() -> None:
    contact = load_preset("contact")
    assert contact.probe.contact_force_n == 2.0
    assert contact.probe.acceptance_deg == 3.0 and Preset().probe.acceptance_deg == 15.0
    assert contact.ik == Preset().ik and contact.clearance == Preset().clearance
    assert contact.carrier == Preset().carrier


def test_carrier_limits_are_checked_as_a_range(tmp_path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[carrier]\nmast_min_m = 1.0\nmast_max_m = 0.5\n")
    inverted = r"carrier: mast_max_m must be >= mast_min_m = 1.0 \(the range is inverted\), got 0.5"
    with pytest.raises(ConfigError, match=inverted):
        load_preset(bad)
    bad.write_text("[carrier]\ntilts_deg = [0.0, 200.0]\n")
    with pytest.raises(ConfigError, match=r"carrier: tilts_deg\[1\] must be <= 180"):
        load_preset(bad)
    bad.write_text("[carrier]\ntilts_deg = [180.0, -180.0]\n")
    with pytest.raises(ConfigError, match="must not list the same tilt twice"):
        load_preset(bad)
    bad.write_text("[probe]\nacceptance_deg = 90\n")
    with pytest.raises(ConfigError, match="acceptance_deg must be < 90"):
        load_preset(bad)


def test_bad_presets_name_the_problem(tmp_path) -> None:
    with pytest.raises(ConfigError, match=r"unknown preset 'fastest'.*default"):
        load_preset("fastest")
    bad = tmp_path / "bad.toml"
    bad.write_text("[ik]\nposition_tol_mm = 1\n")
    with pytest.raises(ConfigError, match=r"bad.toml.ik: unknown key\(s\) 'position_tol_mm'"):
        load_preset(bad)
    bad.write_text("[clearance]\nclearance_m = -1\n")
    with pytest.raises(ConfigError, match="clearance_m must be >= 0"):
        load_preset(bad)
    bad.write_text("[motion]\nplanner = 'RRT'\n")
    with pytest.raises(ConfigError, match=r"unknown key.*'motion'"):
        load_preset(bad)


def test_contact_preset_loads_the_tip_in_ik(paper, capsys) -> None:
    """The jacket pushes the tip back along -approach with 2 N: the reported tensions hold that."""
    args = ["ik", "--json", "--target", "0.35", "0.1", "0.75", "--approach", "1", "0", "0"]
    assert main([*args, "--preset", "contact"]) == 0
    pressed = json.loads(capsys.readouterr().out)
    assert pressed["status"] == "solved"
    q = np.array(pressed["q"])
    held = solve_tensions(paper, q, force_world=np.array([-2.0, 0.0, 0.0]))
    np.testing.assert_allclose(pressed["tensions"], held.tensions, atol=1e-6)
    free = solve_tensions(paper, q)
    assert np.abs(free.tensions - held.tensions).max() > 0.1  # the force is not negligible
