"""Argument helpers shared by the sub-commands: robot selection, JSON output, number parsing."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

import numpy as np

from tendonplan.errors import UserInputError

if TYPE_CHECKING:
    from tendonplan.robot import Robot
    from tendonplan.scene.collision import CollisionWorld


class OneLineParser(argparse.ArgumentParser):
    """argparse with errors on one line (`PROG: error: MESSAGE`, exit 2): no usage block above
    it, so scripts and people read the cause first; `--help` still shows the usage."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


BASE_HELP = ("carrier pose in the scene: arm base at (X, Y) m, YAW about +Z (rad), mast height Z "
             "(default: the corridor's lowest), mast-head TILT about the carrier's forward axis "
             "(rad); refused outside the scene's corridor or mast range")


def finite_float(text: str) -> float:
    """argparse type: a finite float (NaN and inf are refused with the value named)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not finite")
    return value


def positive_int(text: str) -> int:
    """argparse type: an integer > 0."""
    return _bounded_int(text, 1)


def nonnegative_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    return _bounded_int(text, 0)


def seed_int(text: str) -> int:
    """argparse type: a random seed, 0 ≤ seed < 2**63 (numpy's generators take no negative seed)."""
    value = _bounded_int(text, 0)
    if value >= 2**63:
        raise argparse.ArgumentTypeError(f"must be < 2**63, got {value}")
    return value


def _bounded_int(text: str, low: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"must be {'> 0' if low == 1 else f'>= {low}'}, got {value}")
    return value


def add_robot_arguments(parser: argparse.ArgumentParser) -> None:
    """--params / --urdf / --routing choose the robot; the paper arm is the default."""
    group = parser.add_argument_group("robot")
    group.add_argument("--params", type=Path, help="paper-arm parameters TOML (default: paper values)")
    group.add_argument("--urdf", type=Path, help="any URDF instead of the paper arm")
    group.add_argument("--routing", type=Path, help="cable-routing TOML for --urdf")
    group.add_argument("--tip-frame", help="frame of the tool tip for --urdf (default: last frame)")
    group.add_argument("--package-dir", type=Path, action="append", default=[], metavar="DIR",
                       help="where package:// meshes of --urdf resolve (repeatable; default: its folder)")
    group.add_argument("--lock", action="append", default=[], metavar="JOINT=VALUE",
                       help="fix a joint of --urdf at a value (e.g. a gripper finger; repeatable)")


ROBOT_KEYS = ("params", "urdf", "routing", "tip_frame", "package_dir", "lock")


def robot_record(args: argparse.Namespace) -> dict[str, Any]:
    """The robot arguments as data (absolute paths), so a later command rebuilds the same robot."""
    def path(p: Path | None) -> str | None:
        return None if p is None else str(Path(p).resolve())

    return {"params": path(args.params), "urdf": path(args.urdf), "routing": path(args.routing),
            "tip_frame": args.tip_frame, "package_dir": [path(d) for d in args.package_dir],
            "lock": list(args.lock)}


def paper_arm_record() -> dict[str, Any]:
    """The record of the default robot: the paper arm with its paper parameters."""
    return robot_record(argparse.Namespace(params=None, urdf=None, routing=None, tip_frame=None,
                                           package_dir=[], lock=[]))


def robot_from_record(record: dict[str, Any], where: str):
    """The Robot a `robot_record` names; `where` (a file) is named in any error."""
    if not isinstance(record, dict) or set(record) != set(ROBOT_KEYS):
        raise UserInputError(f"{where}: 'robot' must be a table with keys {', '.join(ROBOT_KEYS)}")
    paths = {k: None if record[k] is None else Path(record[k]) for k in ("params", "urdf", "routing")}
    args = argparse.Namespace(**paths, tip_frame=record["tip_frame"],
                              package_dir=[Path(d) for d in record["package_dir"]],
                              lock=list(record["lock"]))
    return load_robot(args)


def load_robot(args: argparse.Namespace):
    """The Robot the arguments name (the paper arm unless --urdf)."""
    from tendonplan.robot import PaperArmParams, Robot, paper_arm_robot

    if args.urdf is None:
        given = [flag for flag, value in (("--routing", args.routing), ("--tip-frame", args.tip_frame),
                                          ("--package-dir", args.package_dir), ("--lock", args.lock))
                 if value]
        if given:
            raise UserInputError(f"{', '.join(given)} describe(s) a --urdf robot; the paper arm "
                                 "takes --params only (give --urdf FILE, or drop them)")
    if args.urdf is not None:
        if args.params is not None:
            raise UserInputError("--params is for the paper arm; do not combine it with --urdf")
        return Robot.from_urdf(args.urdf, routing=args.routing, tip_frame=args.tip_frame,
                               package_dirs=args.package_dir or None,
                               locked_joints=_locked_joints(args.lock))
    params = PaperArmParams.load(args.params) if args.params else PaperArmParams()
    return paper_arm_robot(params)


def _locked_joints(items: list[str]) -> dict[str, float]:
    locked = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise UserInputError(f"--lock {item!r}: expected JOINT=VALUE, e.g. panda_finger_joint1=0")
        locked[name] = parse_vector([value], 1, f"--lock {name}")[0]
    return locked


def parse_vector(values: list[str], size: int, name: str) -> np.ndarray:
    """Exactly `size` finite numbers, else an error naming `name` and what was given."""
    if len(values) != size:
        raise UserInputError(f"{name}: expected {size} values, got {len(values)}")
    out = np.empty(size)
    for i, text in enumerate(values):
        try:
            out[i] = float(text)
        except ValueError:
            raise UserInputError(f"{name}[{i}]: {text!r} is not a number") from None
        if not math.isfinite(out[i]):
            raise UserInputError(f"{name}[{i}]: {text!r} is not finite")
    return out


def to_jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def print_json(obj: Any) -> None:
    json.dump(to_jsonable(obj), sys.stdout, indent=2)
    sys.stdout.write("\n")


def robot_on_carrier(robot: Robot, scene_path: str | Path, base: str | None, clearance: Any,
                     deg: bool = False, carrier: Any = None) -> tuple[Robot, CollisionWorld]:
    """The robot mounted at the carrier pose `base` (default: the corridor's start, lowest mast)
    and its collision world there; a pose outside the corridor, or (given the preset's
    `carrier` table) at a tilt the mast head does not lock at, is refused before any world is built."""
    from tendonplan.scene.collision import CarrierPose, CollisionWorld, check_carrier_pose
    from tendonplan.scene.scene import load_scene

    scene = load_scene(scene_path)
    start = scene.corridor.centerline[0]
    pose = (CarrierPose.parse(base, deg, default_z=scene.corridor.mast_min_m) if base
            else CarrierPose(start[0], start[1], 0.0, scene.corridor.mast_min_m))
    check_carrier_pose(scene, pose)
    if carrier is not None:
        from tendonplan.plan.carrier import check_tilt

        check_tilt(pose, carrier)
    return CollisionWorld.on_carrier(robot, scene, pose, params=clearance)


def builtin_scene(directory: Path) -> Path:
    """The built-in 10 m rect, written into `directory` (the default scene of stops and inspect)."""
    from tendonplan.scene.tunnel import build_scene

    return build_scene("rect").write(directory)


def scene_cables(scene: Any, text: str | None) -> list[Any] | None:
    """The cables a --cables ID,... names (None: all), refused by name when unknown."""
    if text is None:
        return None
    wanted = [t.strip() for t in text.split(",") if t.strip()]
    known = {c.id: c for c in scene.cables}
    unknown = [w for w in wanted if w not in known]
    if unknown or not wanted:
        raise UserInputError(f"--cables: no cable {unknown[0] if unknown else text!r} in scene "
                             f"{scene.name!r}; its cables are {', '.join(known)}")
    return [known[w] for w in wanted]


class Progress:
    """Progress on stderr: one line redrawn at most once a second on a terminal, else a line
    every 10 s (a log stays short); each with the stage, how far, and the time spent."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.tty = sys.stderr.isatty()
        self.t0 = time.perf_counter()
        self.last = -1e9
        self.stage = ""

    def __call__(self, stage: str, done: int, total: int) -> None:
        now = time.perf_counter()
        gap = 1.0 if self.tty else 10.0
        if not self.enabled or (now - self.last < gap and stage == self.stage):
            return
        self.last, self.stage = now, stage
        text = f"[{now - self.t0:6.1f} s] {stage}: {done}" + (f"/{total}" if total else "")
        if self.tty:
            print("\r" + text.ljust(78), end="", file=sys.stderr, flush=True)
        else:
            print(text, file=sys.stderr, flush=True)

    def done(self) -> None:
        if self.enabled and self.tty and self.stage:
            print(file=sys.stderr)


@contextlib.contextmanager
def dask_client(args: argparse.Namespace) -> Iterator[Any]:
    """None (this process) for one worker; a LocalCluster of N processes; or the given scheduler.
    Both flags at once are refused before anything starts."""
    if args.scheduler and args.workers != 1:
        raise UserInputError("--workers starts a local cluster; --scheduler uses an existing one: give one")
    if args.scheduler is None and args.workers == 1:
        yield None
        return
    from distributed import Client, LocalCluster

    if args.scheduler is not None:
        try:
            client = Client(args.scheduler, timeout="10s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise UserInputError(f"--scheduler {args.scheduler}: cannot connect ({exc})") from None
        with client:
            yield client
        return
    with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        yield client
