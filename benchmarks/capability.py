"""Capability map: build time and size, scoring throughput, agreement with the IK, and a baseline.

    .venv/bin/python benchmarks/capability.py [--samples 100000,300000,1000000] [--tilt-deg 45]
        [--gaps-m 0.06,0.1] [--tilts-samples 0]

For each sample count: the map's build time, cells and bytes, the scoring throughput on 1e6 poses
near the workspace, and its agreement with the IK (`IKSolver`, no scene, the same σ and tension
margins, the robot mounted at the tilt):
- recall: the share of IK-solved poses the map scores > 0 (must be 100 %),
- precision: the share of map-positive random poses (uniform in the reach ball, uniform
  directions) that the IK solves.
The same with the stops stage's sample-gap test on top (`map+gap`, `[stops] max_sample_gap_m`, or
each of `--gaps-m`).
The baseline is a brute-force nearest-sample search: a k-d tree over every valid sample's
(tip, λ·axis) with λ = voxel / chord(θ + r), a pose positive when its nearest valid sample is
within √2 voxel in that metric; same samples, same IK poses.

Then the maps of the carrier's six tilts (0, ±45°, ±90°, 180°) built in one pass
(`CapabilityMap.build_tilts`: the placements, σmin, cells and J_L shared) against one map at a time,
without and with a 20 N contact force, and whether the arrays are identical (`--tilts-samples`).
"""

from __future__ import annotations

import argparse
import functools
import math
import time

import numpy as np
import pinocchio as pin
from scipy.spatial import cKDTree

from tendonplan.plan.capability import CapabilityMap, CapabilityParams
from tendonplan.plan.capability_build import rx
from tendonplan.plan.ik import IKParams, IKSolver, _batch_verdict
from tendonplan.plan.stops import StopsParams
from tendonplan.robot import Robot, paper_arm_robot
from tendonplan.robot.batch import BatchKinematics


def ik_poses(mounted: Robot, ik: IKSolver, n: int, rng: np.random.Generator
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n targets near sampled poses (pushed off them), base frame, and whether the IK solves each."""
    R = mounted.mount.rotation
    P, D, ok = [], [], []
    for q in mounted.random_q(n, rng):
        st = mounted.state(q)
        d = st.probe_axis + 0.3 * rng.normal(size=3)
        d /= np.linalg.norm(d)
        p = st.tip_position + 0.05 * rng.normal(size=3)
        ok.append(ik.solve(p, d).solved)
        P.append(R.T @ p)
        D.append(R.T @ d)
    return np.array(P), np.array(D), np.array(ok)


def random_poses(reach_m: float, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """n poses uniform in the reach ball with uniform directions (base frame)."""
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    p = u * reach_m * rng.uniform(size=(n, 1)) ** (1.0 / 3.0)
    d = rng.normal(size=(n, 3))
    return p, d / np.linalg.norm(d, axis=1)[:, None]


def solved_share(ik: IKSolver, R: np.ndarray, P: np.ndarray, D: np.ndarray) -> float:
    if not len(P):
        return math.nan
    return float(np.mean([ik.solve(R @ p, R @ d).solved for p, d in zip(P, D, strict=True)]))


class Baseline:
    """Brute force: the nearest valid sample in (tip, λ·axis) space, by a k-d tree."""

    def __init__(self, mounted: Robot, params: CapabilityParams, ik: IKParams, cone_rad: float) -> None:
        t0 = time.perf_counter()
        rng = np.random.default_rng(params.seed)
        batch = BatchKinematics(mounted)
        R = mounted.mount.rotation
        tips, axes = [], []
        for start in range(0, params.samples, 8192):
            Q = mounted.random_q(min(8192, params.samples - start), rng)
            v = _batch_verdict(mounted, batch, Q)
            keep = (v.sigma_min >= ik.sigma_required) & (v.margin_n >= ik.tension_margin_n)
            tips.append(v.tips[keep] @ R)
            axes.append(v.axes[keep] @ R)
        self.scale = params.voxel_m / (2.0 * math.sin(cone_rad / 2.0))
        self.radius = math.sqrt(2.0) * params.voxel_m
        self.tree = cKDTree(np.hstack((np.concatenate(tips), self.scale * np.concatenate(axes))))
        self.build_s = time.perf_counter() - t0

    def positive(self, p: np.ndarray, d: np.ndarray) -> np.ndarray:
        dist, _ = self.tree.query(np.hstack((p, self.scale * d)), k=1,
                                  distance_upper_bound=self.radius, workers=-1)
        return np.isfinite(dist)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", default="100000,300000,1000000")
    ap.add_argument("--tilt-deg", type=float, default=45.0)
    ap.add_argument("--ik-poses", type=int, default=150)
    ap.add_argument("--precision-poses", type=int, default=100)
    ap.add_argument("--tilts-samples", type=int, default=300_000,
                    help="samples per map of the six-tilt table (0: no table)")
    ap.add_argument("--gaps-m",
                    help="sample gaps to measure, comma-separated (default: [stops] max_sample_gap_m)")
    args = ap.parse_args()
    gaps = ([float(g) for g in args.gaps_m.split(",")] if args.gaps_m
            else [StopsParams().max_sample_gap_m])
    robot = paper_arm_robot()
    tilt = math.radians(args.tilt_deg)
    mounted = robot.with_mount(pin.SE3(rx(tilt), np.zeros(3)))
    R = mounted.mount.rotation
    prm = IKParams()
    ik = IKSolver(mounted, prm)
    rng = np.random.default_rng(11)
    t0 = time.perf_counter()
    P_ik, D_ik, solved = ik_poses(mounted, ik, args.ik_poses, rng)
    print(f"paper arm, tilt {args.tilt_deg:g}°, σ ≥ {prm.sigma_required:g}, tension margin "
          f"{prm.tension_margin_n:g} N, acceptance {prm.angle_tol_deg:g}° (the IK's tolerance); "
          f"IK: {solved.sum()} of {len(solved)} poses solved ({time.perf_counter() - t0:.1f} s)")
    P_rand, D_rand = random_poses(robot.reach_m, 200_000, rng)
    P_many, D_many = random_poses(robot.reach_m, 1_000_000, rng)
    head = (f"{'method':<9} {'samples':>9} {'build s':>8} {'cells':>8} {'MiB':>6} {'Mpairs/s':>9} "
            f"{'recall':>7} {'map+ %':>7} {'precision':>9}")
    print(head)
    print("-" * len(head))
    for samples in (int(s) for s in args.samples.split(",")):
        params = CapabilityParams(samples=samples)
        cmap = CapabilityMap.build(robot, tilt_rad=tilt, sigma_required=prm.sigma_required,
                                   tension_margin_n=prm.tension_margin_n, params=params)
        cmap.score(P_many[:10], D_many[:10], prm.angle_tol_deg)  # the dense score grid, once
        t = time.perf_counter()
        cmap.score(P_many, D_many, prm.angle_tol_deg)
        rate = len(P_many) / (time.perf_counter() - t) / 1e6
        _, _, rows, shares = cmap._dense_shares()
        mib = (sum(a.nbytes for a in (cmap.cells, cmap.count, cmap.valid, cmap.witness))
               + rows.nbytes + shares.nbytes) / 2**20
        recall = float(np.mean(cmap.score(P_ik, D_ik, prm.angle_tol_deg)[solved] > 0))
        pos = cmap.score(P_rand, D_rand, prm.angle_tol_deg) > 0
        picks = np.flatnonzero(pos)[: args.precision_poses]
        precision = solved_share(ik, R, P_rand[picks], D_rand[picks])
        print(f"{'map':<9} {samples:>9} {cmap.build_s:>8.2f} {len(cmap.cells):>8} {mib:>6.1f} "
              f"{rate:>9.2f} {recall:>7.1%} {pos.mean():>7.2%} {precision:>9.1%}", flush=True)
        mib += cmap.valid_poses.nbytes / 2**20
        for gap in gaps:  # the stops stage's sample-gap test on top
            gap_score = functools.partial(cmap.score, acceptance_deg=prm.angle_tol_deg, max_gap_m=gap)
            gap_score(P_many[:10], D_many[:10])  # its k-d tree, once
            t = time.perf_counter()
            gap_score(P_many, D_many)
            rate = len(P_many) / (time.perf_counter() - t) / 1e6
            recall = float(np.mean(gap_score(P_ik, D_ik)[solved] > 0))
            pos = gap_score(P_rand, D_rand) > 0
            picks = np.flatnonzero(pos)[: args.precision_poses]
            precision = solved_share(ik, R, P_rand[picks], D_rand[picks])
            label = "map+gap" if len(gaps) == 1 else f"gap {100 * gap:g}cm"
            print(f"{label:<9} {samples:>9} {cmap.build_s:>8.2f} {len(cmap.cells):>8} {mib:>6.1f} "
                  f"{rate:>9.2f} {recall:>7.1%} {pos.mean():>7.2%} {precision:>9.1%}", flush=True)
        base = Baseline(mounted, params, prm, math.radians(prm.angle_tol_deg) + cmap.bins.radius_rad)
        t = time.perf_counter()
        base.positive(P_many, D_many)
        rate = len(P_many) / (time.perf_counter() - t) / 1e6
        recall = float(np.mean(base.positive(P_ik, D_ik)[solved]))
        pos = base.positive(P_rand, D_rand)
        picks = np.flatnonzero(pos)[: args.precision_poses]
        precision = solved_share(ik, R, P_rand[picks], D_rand[picks])
        mib = base.tree.data.nbytes * 2 / 2**20  # the points and about as much tree
        print(f"{'k-d tree':<9} {samples:>9} {base.build_s:>8.2f} {base.tree.n:>8} {mib:>6.1f} "
              f"{rate:>9.2f} {recall:>7.1%} {pos.mean():>7.2%} {precision:>9.1%}", flush=True)
    print(cmap.to_json())
    if args.tilts_samples:
        tilts_table(robot, prm, CapabilityParams(samples=args.tilts_samples))


def tilts_table(robot: Robot, prm: IKParams, params: CapabilityParams) -> None:
    """Six tilts' maps in one pass against one at a time: seconds, ratio, identical arrays."""
    tilts = [math.radians(t) for t in (0.0, 45.0, -45.0, 90.0, -90.0, 180.0)]
    print(f"\nsix tilts' maps, {params.samples} samples each")
    print(f"{'contact force':>13} {'one at a time s':>15} {'one pass s':>10} {'ratio':>6} {'identical':>9}")
    for force in (0.0, 20.0):
        kw = {"sigma_required": prm.sigma_required, "tension_margin_n": prm.tension_margin_n,
              "contact_force_n": force, "params": params}
        t = time.perf_counter()
        alone = [CapabilityMap.build(robot, tilt_rad=tilt, **kw) for tilt in tilts]
        alone_s = time.perf_counter() - t
        t = time.perf_counter()
        together = CapabilityMap.build_tilts(robot, tilts_rad=tilts, **kw)
        together_s = time.perf_counter() - t
        same = all(np.array_equal(getattr(a, k), getattr(b, k)) for a, b in zip(alone, together, strict=True)
                   for k in ("cells", "count", "valid", "witness", "valid_poses"))
        print(f"{force:>11g} N {alone_s:>15.2f} {together_s:>10.2f} {alone_s / together_s:>5.1f}x "
              f"{'yes' if same else 'NO':>9}", flush=True)


if __name__ == "__main__":
    main()
