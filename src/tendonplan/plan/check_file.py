"""The independent checker on a file: a trajectory CSV checked as its JSON metadata records it
(robot, scene, carrier pose, limits and gaps), each field read with an error naming it."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tendonplan.errors import ConfigError, UserInputError
from tendonplan.plan.check import (
    CheckParams,
    CheckReport,
    TrajectoryLimits,
    check_trajectory,
    recorded_number,
)
from tendonplan.scene.collision import CarrierPose, ClearanceParams, check_carrier_pose

if TYPE_CHECKING:
    from tendonplan.report.trajectory import Trajectory
    from tendonplan.robot import Robot
    from tendonplan.scene.scene import Scene


@dataclass(frozen=True)
class RecordedSetup:
    """What a trajectory's JSON says made it: robot, scene, carrier pose, limits and gaps."""

    robot: Robot
    scene: Scene | None
    base: CarrierPose | None
    limits: TrajectoryLimits
    clearance: ClearanceParams


def recorded_setup(traj: Trajectory, where: str, scene_path: str | Path | None = None,
                   base_text: str | None = None) -> RecordedSetup:
    """Rebuild robot, scene and pose from the metadata; `scene_path`/`base_text` override them.

    `base_text` is `X,Y,YAW[,Z[,TILT]]` (radians); a pose outside the scene's corridor is refused.
    """
    from tendonplan.cli.common import robot_from_record
    from tendonplan.scene.scene import load_scene

    meta = traj.metadata
    if not meta:
        raise UserInputError(f"{where}: no metadata JSON beside the CSV; the checker needs the "
                             "robot, limits and scene it records")
    if "robot" not in meta:
        raise UserInputError(f"{where}: no 'robot' record")
    robot = robot_from_record(meta["robot"], where)
    limits = TrajectoryLimits.from_metadata(meta, where)
    clearance = _clearance(meta.get("clearance"), where)
    recorded = meta.get("scene")
    if recorded is not None and not isinstance(recorded, str):
        raise UserInputError(f"{where}: 'scene' must be a path or null, got {recorded!r}")
    path = scene_path if scene_path is not None else recorded
    scene = None if path is None else load_scene(path)
    if base_text is not None:
        if scene is None:
            raise UserInputError("--base places the carrier in a scene; give --scene too (the "
                                 "trajectory records none)")
        base: CarrierPose | None = CarrierPose.parse(base_text, default_z=scene.corridor.mast_min_m)
    else:
        base = _recorded_base(meta.get("base"), where)
        if base is None and scene is not None:
            start = scene.corridor.centerline[0]
            base = CarrierPose(start[0], start[1], 0.0, scene.corridor.mast_min_m)
    if scene is not None and base is not None:
        check_carrier_pose(scene, base)
    return RecordedSetup(robot, scene, base, limits, clearance)


def _clearance(record: Any, where: str) -> ClearanceParams:
    if record is None:
        return ClearanceParams()
    if not isinstance(record, dict):
        raise UserInputError(f"{where}: 'clearance' must be a table of ClearanceParams fields")
    try:
        return ClearanceParams(**{k: recorded_number(v, f"clearance.{k}") for k, v in record.items()})
    except (TypeError, ValueError) as exc:
        raise UserInputError(f"{where}: clearance: {exc}") from None


def _recorded_base(record: Any, where: str) -> CarrierPose | None:
    if record is None:
        return None
    if not isinstance(record, dict):
        raise UserInputError(f"{where}: 'base' must be a table x, y, yaw, z, tilt or null")
    try:
        values = {k: recorded_number(v, f"base.{k}") for k, v in record.items()}
        pose = CarrierPose(**values)
    except (TypeError, ConfigError) as exc:
        raise UserInputError(f"{where}: base: {exc}") from None
    if not all(map(math.isfinite, asdict(pose).values())):
        raise UserInputError(f"{where}: base: values must be finite, got {record!r}")
    return pose


def check_file(csv_path: str | Path, scene_path: str | Path | None = None, base_text: str | None = None,
               params: CheckParams | None = None) -> CheckReport:
    """Read a trajectory CSV (and its JSON) and check it as its metadata records it."""
    from tendonplan.report.trajectory import read_trajectory

    traj = read_trajectory(csv_path)
    setup = recorded_setup(traj, str(Path(csv_path).with_suffix(".json")), scene_path, base_text)
    return check_trajectory(setup.robot, setup.scene, setup.base, traj, setup.limits, setup.clearance,
                            params)
