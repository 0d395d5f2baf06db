"""Shared fixtures: the paper arm and a Panda from example-robot-data (the standing second robot),
the built-in tunnel widened for collision tests."""

from __future__ import annotations

import sysconfig
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tendonplan.robot import Robot, paper_arm_robot
from tendonplan.scene.scene import Scene, load_scene
from tendonplan.scene.tunnel import build_scene

SHARE = Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix" / "share"
PANDA_URDF = SHARE / "example-robot-data" / "robots" / "panda_description" / "urdf" / "panda.urdf"
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def paper():
    return paper_arm_robot()


@pytest.fixture(scope="session")
def panda() -> Robot:
    return Robot.from_urdf(
        PANDA_URDF,
        package_dirs=[SHARE],
        tip_frame="panda_hand_tcp",
        locked_joints={"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0},
    )


# A ball of radius 5 cm on a prismatic joint along the base x axis, the ball the tip: distances
# to a wall or a cable end ahead of it are known by hand.
SLIDER_URDF = """<robot name="slider">
  <link name="base"/>
  <link name="ball">
    <inertial><mass value="1"/><inertia ixx="1e-3" iyy="1e-3" izz="1e-3" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision><geometry><sphere radius="0.05"/></geometry></collision>
  </link>
  <joint name="slide" type="prismatic">
    <parent link="base"/><child link="ball"/><axis xyz="1 0 0"/>
    <limit lower="-0.5" upper="0.5" effort="1" velocity="1"/>
  </joint>
</robot>"""


@pytest.fixture(scope="session")
def slider() -> Robot:
    return Robot.from_urdf_string(SLIDER_URDF, tip_frame="ball")


@pytest.fixture(scope="session")
def wide_rect(tmp_path_factory: pytest.TempPathFactory) -> Scene:
    """The built-in 10 m `rect` with a corridor across the whole floor: collision tests put the
    base beside the racks, where the real corridor refuses a carrier."""
    scene = load_scene(build_scene("rect").write(tmp_path_factory.mktemp("wide_rect")))
    return replace(scene, corridor=replace(scene.corridor, half_width_m=1.2))


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261212)


_exit_status = 0


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    global _exit_status
    _exit_status = int(exitstatus)


def pytest_unconfigure(config: pytest.Config) -> None:
    """Leave without interpreter teardown once OMPL is loaded: its nanobind bindings print dozens
    of reference-"leak" lines at exit, after pytest's summary, where they would be the run's last
    words (the CLI does the same, cli.run)."""
    import os
    import sys

    if "ompl" in sys.modules:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_exit_status)
