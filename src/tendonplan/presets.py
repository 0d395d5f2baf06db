"""Planner presets: one TOML file in `planners/` per way of working, picked with `--preset`.

A preset holds the parameters of every planning stage that has them, each in its own table
([ik], [clearance], [probe], [plan], [timing], [carrier], [capability], [stops], [design]); unknown tables
and keys are rejected. The dataclass defaults are the `default` preset, and a test holds
`planners/default.toml` to them, so defaults are tuned in one place.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from tendonplan.config import Checked, checked, from_mapping, ge, le, lt, read_toml
from tendonplan.errors import ConfigError
from tendonplan.plan.capability import CapabilityParams
from tendonplan.plan.carrier import CarrierParams
from tendonplan.plan.design_space import DesignParams
from tendonplan.plan.ik import IKParams
from tendonplan.plan.motion import MotionParams
from tendonplan.plan.stops import StopsParams
from tendonplan.plan.timing import TimingParams
from tendonplan.scene.collision import ClearanceParams

# planners/ beside src/ in a checkout (and in an editable install).
PRESET_DIR = Path(__file__).resolve().parents[2] / "planners"


@dataclass(frozen=True)
class ProbeParams(Checked):
    """The sensor at the tip: contact force along the probe axis (N; 0 for non-contact sensing),
    and its acceptance cone: a viewpoint is reached when the probe axis lies within
    acceptance_deg of the approach (the jacket's inward normal)."""

    contact_force_n: float = checked(0.0, ge(0.0), le(100.0))
    acceptance_deg: float = checked(15.0, ge(0.0), lt(90.0))


@dataclass(frozen=True)
class Preset:
    """Every planning stage's parameters, as one named preset."""

    ik: IKParams = field(default_factory=IKParams)
    clearance: ClearanceParams = field(default_factory=ClearanceParams)
    probe: ProbeParams = field(default_factory=ProbeParams)
    plan: MotionParams = field(default_factory=MotionParams)
    timing: TimingParams = field(default_factory=TimingParams)
    carrier: CarrierParams = field(default_factory=CarrierParams)
    capability: CapabilityParams = field(default_factory=CapabilityParams)
    stops: StopsParams = field(default_factory=StopsParams)
    design: DesignParams = field(default_factory=DesignParams)


def preset_names() -> list[str]:
    return sorted(p.stem for p in PRESET_DIR.glob("*.toml")) if PRESET_DIR.is_dir() else []


def load_preset(name_or_path: str | Path) -> Preset:
    """A preset by name (a file in planners/) or by path; `default` needs no file."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        if str(name_or_path) == "default" and not (PRESET_DIR / "default.toml").is_file():
            return Preset()
        path = PRESET_DIR / f"{name_or_path}.toml"
        if not path.is_file():
            known = ", ".join(preset_names()) or "none found"
            raise ConfigError(f"unknown preset {str(name_or_path)!r}; presets in {PRESET_DIR}: {known}")
    # Every table's rules run as it is built; from_mapping names the file, table and key.
    return from_mapping(Preset, read_toml(path), str(path))
