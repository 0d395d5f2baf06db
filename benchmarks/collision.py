"""State-check speed of the collision world, and load time and peak memory of a 20 M point cloud.

    .venv/bin/python benchmarks/collision.py [--states 20000] [--points 20000000]

A state check is FK + every link-scene and self pair (`CollisionWorld.collides`, stopping at the
first hit); free states are the worst case since every pair runs. The naive baseline tests every
robot geometry against every scene part (each connected piece of the structure, each cable tube)
as its own object, with no cropping to the arm's reach and no splitting of long triangles: the
all-pairs narrow phase with no broad phase. One core; the cloud is loaded in a child process so
its peak RSS is its own.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pinocchio as pin
import trimesh

from tendonplan.robot import Robot, paper_arm_robot
from tendonplan.scene.cables import Cable, cables_mesh
from tendonplan.scene.collision import CarrierPose, CollisionWorld, bvh_model
from tendonplan.scene.scene import load_scene, write_scan_scene
from tendonplan.scene.tunnel import build_scene

BASE = CarrierPose(5.0, 0.0, 0.0)


def per_state_us(check: Callable[[np.ndarray], bool], Q: np.ndarray) -> float:
    t0 = time.perf_counter()
    for q in Q:
        check(q)
    return (time.perf_counter() - t0) / len(Q) * 1e6


def naive_world(robot: Robot, scene_mesh: trimesh.Trimesh,
                cables: tuple[Cable, ...]) -> tuple[Callable[[np.ndarray], bool], int, int]:
    """Every robot geometry against every scene part: pin's C++ pair loop, no culling."""
    parts = list(scene_mesh.split(only_watertight=False)) + [cables_mesh([c])[0] for c in cables]
    geom = robot.collision_model.copy()
    n = geom.ngeoms
    base_T_scene = BASE.se3().inverse()
    for k, part in enumerate(parts):
        gid = geom.addGeometryObject(pin.GeometryObject(f"part{k}", 0, 0, base_T_scene,
                                                        bvh_model(part.vertices, part.faces)))
        for i in range(n):
            geom.addCollisionPair(pin.CollisionPair(i, gid))
    data = pin.GeometryData(geom)
    for req in data.collisionRequests:
        req.security_margin = 0.05
    model_data = robot.model.createData()

    def check(q: np.ndarray) -> bool:
        return pin.computeCollisions(robot.model, model_data, geom, data, robot.E @ q, True)

    return check, len(parts), len(data.collisionRequests)


def panda() -> Robot | None:
    site = next(p for p in sys.path if p.endswith("site-packages"))
    share = os.path.join(site, "cmeel.prefix", "share")
    urdf = os.path.join(share, "example-robot-data/robots/panda_description/urdf/panda.urdf")
    if not os.path.isfile(urdf):
        return None
    return Robot.from_urdf(urdf, package_dirs=[share], tip_frame="panda_hand_tcp",
                           locked_joints={"panda_finger_joint1": 0.02, "panda_finger_joint2": 0.02})


def write_big_cloud(mesh: trimesh.Trimesh, path: Path, n: int, chunk: int = 2_000_000) -> None:
    """n points on the tunnel surface with 5 mm noise and 1 % NaN rows, written chunk by chunk."""
    rng = np.random.default_rng(0)
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"element vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"
              "end_header\n").encode("ascii")
    with path.open("wb") as fh:
        fh.write(header)
        for start in range(0, n, chunk):
            m = min(chunk, n - start)
            pts = trimesh.sample.sample_surface(mesh, m, seed=int(rng.integers(1 << 31)))[0]
            pts = pts + rng.normal(0, 0.005, pts.shape)
            pts[rng.random(m) < 0.01] = np.nan
            fh.write(np.ascontiguousarray(pts, dtype="<f4").tobytes())


LOAD_CHILD = """
import sys, time
t0 = time.perf_counter()
from tendonplan.scene.scene import load_scene
from tendonplan.scene.collision import CollisionWorld, CarrierPose
from tendonplan.robot import paper_arm_robot
scene = load_scene(sys.argv[1])
t1 = time.perf_counter()
world = CollisionWorld.for_robot(paper_arm_robot(), scene)
world.set_base(CarrierPose(5.0, 0.0, 0.0))
t2 = time.perf_counter()
s = scene.cloud_stats
# VmHWM, not ru_maxrss: exec keeps the parent's high-water mark in ru_maxrss
hwm = next(ln for ln in open("/proc/self/status") if ln.startswith("VmHWM")).split()[1]
print(s.points_read, s.non_finite_dropped, s.voxels, t1 - t0, t2 - t1, int(hwm) / 1024)
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=20000)
    ap.add_argument("--points", type=int, default=20_000_000, help="0 skips the big cloud")
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    tmp = Path(tempfile.mkdtemp(prefix="tendonplan-bench-"))
    mesh_toml = build_scene("rect").write(tmp / "mesh")
    mesh_scene = load_scene(mesh_toml)
    t0 = time.perf_counter()
    scan_toml = write_scan_scene(mesh_scene, tmp / "scan")
    scan_s = time.perf_counter() - t0
    cloud_scene = load_scene(scan_toml)
    robot = paper_arm_robot()
    rng = np.random.default_rng(0)
    Q = robot.random_q(args.states, rng)

    rows = []
    worlds = {"mesh": CollisionWorld.for_robot(robot, mesh_scene),
              "cloud (OcTree)": CollisionWorld.for_robot(robot, cloud_scene)}
    for name, world in worlds.items():
        world.set_base(BASE)
        hit = world.collides_many(Q)
        free = Q[~hit]
        t0 = time.perf_counter()
        world.set_base(CarrierPose(5.01, 0.0, 0.0))
        set_base_ms = (time.perf_counter() - t0) * 1e3
        world.set_base(BASE)
        rows.append((f"paper arm, {name}", len(world.pairs), per_state_us(world.collides, Q),
                     per_state_us(world.collides, free), f"{hit.mean():.0%} collide; "
                     f"set_base {set_base_ms:.0f} ms"))
    batch = worlds["mesh"]
    t0 = time.perf_counter()
    batch.collides_many(Q)
    rows.append(("paper arm, mesh, collides_many", len(batch.pairs),
                 (time.perf_counter() - t0) / len(Q) * 1e6, float("nan"), "batch API"))
    check, parts, pairs = naive_world(robot, mesh_scene.mesh, mesh_scene.cables)
    hit = worlds["mesh"].collides_many(Q)
    rows.append(("paper arm, mesh, naive all pairs", pairs, per_state_us(check, Q[:2000]),
                 per_state_us(check, Q[~hit][:2000]), f"{parts} scene parts, no self pairs"))
    arm = panda()
    if arm is not None:
        world = CollisionWorld.for_robot(arm, mesh_scene)
        world.set_base(BASE)
        Qp = arm.random_q(min(args.states, 5000), rng)
        hit = world.collides_many(Qp)
        rows.append(("Panda (meshes), mesh", len(world.pairs), per_state_us(world.collides, Qp),
                     per_state_us(world.collides, Qp[~hit]), f"{hit.mean():.0%} collide"))

    print(f"rect tunnel: {len(mesh_scene.mesh.faces)} structure triangles, "
          f"{len(mesh_scene.cables)} cables; simulated scan {cloud_scene.cloud_stats.points_read} "
          f"points ({scan_s:.1f} s) -> {cloud_scene.cloud_stats.voxels} voxels of "
          f"{cloud_scene.voxel_m} m; {args.states} random states at base (5, 0, 0)")
    print(f"{'world':36s} {'pairs':>5s} {'us/state':>9s} {'us/free':>8s} {'checks/s':>9s}  note")
    for name, n_pairs, us, us_free, note in rows:
        free_txt = f"{us_free:8.1f}" if us_free == us_free else f"{'-':>8s}"
        print(f"{name:36s} {n_pairs:5d} {us:9.1f} {free_txt} {1e6 / us:9.0f}  {note}")
    naive = next(r for r in rows if "naive" in r[0])
    ours = rows[0]
    print(f"speed-up over the naive baseline (free states): {naive[3] / ours[3]:.1f}x")

    if args.points:
        cloud_dir = tmp / "big"
        cloud_dir.mkdir()
        t0 = time.perf_counter()
        full = trimesh.util.concatenate([mesh_scene.mesh, cables_mesh(mesh_scene.cables)[0]])
        write_big_cloud(full, cloud_dir / "cloud.ply", args.points)
        gen_s = time.perf_counter() - t0
        (cloud_dir / "cables.toml").write_text((tmp / "mesh" / "cables.toml").read_text())
        out = subprocess.run([sys.executable, "-c", LOAD_CHILD, str(cloud_dir / "cloud.ply")],
                             check=True, capture_output=True, text=True).stdout.split()
        read, dropped, voxels = (int(v) for v in out[:3])
        load_s, world_s, peak_mib = (float(v) for v in out[3:])
        size_mib = (cloud_dir / "cloud.ply").stat().st_size / 2**20
        print(f"\n{read:,} point cloud ({size_mib:.0f} MiB binary PLY, written in {gen_s:.0f} s): "
              f"load + clean + voxelise {load_s:.1f} s ({dropped:,} NaN dropped, {voxels:,} "
              f"voxels), collision world {world_s:.1f} s, peak RSS {peak_mib:.0f} MiB")
        (cloud_dir / "cloud.ply").unlink()
    print(f"(parent peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB)")


if __name__ == "__main__":
    main()
