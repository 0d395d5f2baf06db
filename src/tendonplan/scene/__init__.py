"""Tunnel scenes and the collision world.

scene.py (scene.toml, cables files, loading), tunnel.py (built-in `rect` and `shield`),
scan.py (mesh and point-cloud import, simulated LiDAR), cables.py (cable centre lines as tubes),
collision.py (the robot against the scene in coal).
"""

from tendonplan.scene.cables import Cable, CableJoint
from tendonplan.scene.collision import (
    CarrierPose,
    CarrierPoseError,
    CheckResult,
    ClearanceParams,
    CollisionWorld,
    check_carrier_pose,
)
from tendonplan.scene.scan import LidarParams, ScanError
from tendonplan.scene.scene import Corridor, Scene, SceneError, load_scene, write_scan_scene
from tendonplan.scene.tunnel import build_scene

__all__ = [
    "Cable",
    "CableJoint",
    "CarrierPose",
    "CarrierPoseError",
    "CheckResult",
    "ClearanceParams",
    "CollisionWorld",
    "Corridor",
    "LidarParams",
    "ScanError",
    "Scene",
    "SceneError",
    "build_scene",
    "check_carrier_pose",
    "load_scene",
    "write_scan_scene",
]
