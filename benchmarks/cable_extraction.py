"""Issue 13's benchmark: cables found in simulated tunnel scans against the true cables files.

    .venv/bin/python benchmarks/cable_extraction.py [--quick] [--out DIR] [--min-ring-share S]

Runs, each extraction in a fresh process so its peak memory is its own:

1. both built-in scenes (10 m) at three range-noise levels (2.5, 5 and 10 mm), 20 % dropout as
   NaN rows, scanned from two mast heights (0.65 m and 1.15 m) at 0.5° steps; each point
   records the station that saw it, as `tendonplan scene scan` writes it;
2. the 10 mm scans again without the stations (a plain x, y, z cloud: the circle fits fall
   back to geometric residuals, which range noise along the rays biases; the baseline);
3. a 20 M-point scan: the rect tunnel long enough that the same scan gives 20 M rows;
4. the baseline: a RANSAC cylinder fit (scene/extract_ransac.py) against the slice fits on the
   hard cases of the 10 mm rect scan: the drop, the joint bay's bend, an underside on a bracket.

and prints one table with the issue's goals beside the figures. --quick skips the 20 M scan;
--min-ring-share runs every extraction at that detection threshold (ExtractParams, default 0.33).
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from tendonplan.errors import ConfigError
from tendonplan.scene.cables import Cable
from tendonplan.scene.extract import ExtractParams, extract_cables, load_scan_points
from tendonplan.scene.extract_ransac import ransac_cylinder
from tendonplan.scene.extract_score import MATCH_M, compare_cables, polyline_distance
from tendonplan.scene.scan import LidarParams, read_cloud_chunks, save_cloud_ply
from tendonplan.scene.scene import cables_toml, load_cables, load_scene, simulate_scene_scan
from tendonplan.scene.tunnel import build_scene

NOISES_M = (0.0025, 0.005, 0.01)
HEIGHTS_M = (0.65, 1.15)
DROPOUT = 0.2
BIG_POINTS = 20_000_000
GOALS = {"found_share": 0.98, "false_share": 0.01, "centre_rms_m": 0.01, "radius_err_max_m": 0.005,
         "big_wall_s": 60.0, "big_peak_gib": 4.0}


# --- figures -------------------------------------------------------------------------------------


def compare(found: tuple[Cable, ...], truth: tuple[Cable, ...]) -> dict[str, object]:
    """The test figures (scene/extract_score.py), the counts as n/m."""
    f = compare_cables(found, truth, MATCH_M)
    return {k: f[k] for k in ("found_share", "false_share", "centre_rms_m", "radius_err_max_m")} | {
        "ids_right": f"{f['same_id']}/{f['true']}", "cables": f"{f['found']}/{f['true']}",
        "joints": f"{f['joints_found']}/{f['joints_true']}"}


# --- one run, in its own process -----------------------------------------------------------------


def make_scan(kind: str, length_m: float, noise_m: float, folder: Path, seed: int = 1) -> Path:
    """Build the scene, scan it and write DIR/cloud.ply and DIR/truth.toml."""
    built = build_scene(kind, length_m=length_m)
    scene = load_scene(built.write(folder))
    params = LidarParams(range_noise_m=noise_m, dropout=DROPOUT, seed=seed)
    points = simulate_scene_scan(scene, params, HEIGHTS_M, origins=True)  # as `scene scan` writes
    save_cloud_ply(points, folder / "cloud.ply")
    (folder / "truth.toml").write_text(cables_toml(built.cables))
    return folder / "cloud.ply"


def run_one(cloud: Path, truth: Path, min_ring_share: float | None = None,
            origins: bool = True) -> dict[str, object]:
    """One extraction, timed from reading the file; `origins=False` drops the stations read."""
    params = ExtractParams() if min_ring_share is None else ExtractParams(min_ring_share=min_ring_share)
    started = time.perf_counter()
    points, _ = load_scan_points(cloud, params)
    found = extract_cables(points if origins else points[:, :3], params, where=str(cloud))
    wall = time.perf_counter() - started
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux: KiB
    rows = sum(len(c) for c in read_cloud_chunks(cloud))
    out = {"rows": rows, "wall_s": round(wall, 2), "peak_gib": round(peak / 2**30, 3),
           "unsure": len(found.unsure), "origins": "yes" if origins and points.shape[1] == 6 else "no"}
    out.update(compare(found.cables, load_cables(truth)))
    if origins:  # the RANSAC comparison reads the run with the stations
        (cloud.parent / "found.toml").write_text(cables_toml(found.cables))
    return out


def _child(*args: str) -> dict[str, object]:
    res = subprocess.run([sys.executable, __file__, *args], capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


# --- the RANSAC baseline -------------------------------------------------------------------------


def hard_cases(truth: tuple[Cable, ...]) -> list[tuple[str, str, float]]:
    """(case, cable, x) of the rect scene's hard places."""
    jointed = next(c for c in truth if c.joint)
    bend_x = float(jointed.xyz[np.argmax(np.abs(np.diff(jointed.xyz[:, 1])) > 0), 0]) + 0.4
    drop = next(c for c in truth if c.id == "R3-A")
    z = drop.xyz[:, 2]
    drop_x = float(drop.xyz[np.argmin(np.abs(z - (z.max() + z.min()) / 2)), 0])
    return [("drop (mid-slope)", "R3-A", drop_x), ("bend (joint bay)", jointed.id, bend_x),
            ("underside on a bracket", "L1-B", 3.5), ("straight, clear", "L1-C", 4.0)]


def _at(c: Cable, x: float) -> np.ndarray:
    xyz = c.xyz
    return np.array([x, np.interp(x, xyz[:, 0], xyz[:, 1]), np.interp(x, xyz[:, 0], xyz[:, 2])])


def ransac_rows(cloud: Path, truth_path: Path, found_path: Path) -> list[dict[str, object]]:
    pts = np.vstack([c[np.isfinite(c).all(axis=1)] for c in read_cloud_chunks(cloud)])
    truth = {c.id: c for c in load_cables(truth_path)}
    found = {c.id: c for c in load_cables(found_path)}
    rows = []
    for case, cid, x in hard_cases(tuple(truth.values())):
        c_true = _at(truth[cid], x)
        window = pts[np.linalg.norm(pts - c_true, axis=1) <= 0.15]  # a 0.3 m ball: it and the clutter
        started = time.perf_counter()
        cyl = ransac_cylinder(window, 0.03, 0.2, 0.01, iterations=3000)
        ransac_s = time.perf_counter() - started
        mine = found.get(cid)
        mine_err = float(polyline_distance(c_true[None], mine.xyz)[0]) if mine else math.nan
        rows.append({
            "case": case, "cable": cid, "window_points": len(window),
            "ransac_centre_err_m": float(cyl.axis_distance(c_true)[0]) if cyl else math.nan,
            "ransac_radius_err_m": abs(cyl.radius_m - truth[cid].radius_m) if cyl else math.nan,
            "ransac_s": round(ransac_s, 2),
            "slices_centre_err_m": mine_err,
            "slices_radius_err_m": abs(mine.radius_m - truth[cid].radius_m) if mine else math.nan})
    return rows


# --- the table -----------------------------------------------------------------------------------


def _fmt(v: object) -> str:
    if isinstance(v, float):
        return f"{v:.4f}" if abs(v) < 10 else f"{v:.1f}"
    return str(v)


def table(rows: list[dict[str, object]], keys: list[str]) -> str:
    cells = [keys] + [[_fmt(r.get(k, "")) for k in keys] for r in rows]
    width = [max(len(c[i]) for c in cells) for i in range(len(keys))]
    lines = ["  ".join(c[i].rjust(width[i]) for i in range(len(keys))) for c in cells]
    return "\n".join([lines[0], "  ".join("-" * w for w in width), *lines[1:]])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="skip the 20 M-point scan")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--scan", nargs=4, metavar=("KIND", "LENGTH", "NOISE", "DIR"), help=argparse.SUPPRESS)
    ap.add_argument("--min-ring-share", type=float, default=None, metavar="S",
                    help="detection threshold of every extraction (default: ExtractParams')")
    ap.add_argument("--one", nargs="+", metavar="CLOUD TRUTH [SHARE]", help=argparse.SUPPRESS)
    ap.add_argument("--no-origins", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.min_ring_share is not None:
        try:  # the parameter files' own rule, before any child runs
            ExtractParams(min_ring_share=args.min_ring_share)
        except ConfigError as exc:
            ap.error(f"--min-ring-share: {exc}")
    if args.scan:
        kind, length, noise, folder = args.scan
        cloud = make_scan(kind, float(length), float(noise), Path(folder))
        print(json.dumps({"cloud": str(cloud)}))
        return
    if args.one:
        share = float(args.one[2]) if len(args.one) > 2 else None
        print(json.dumps(run_one(Path(args.one[0]), Path(args.one[1]), share, not args.no_origins)))
        return
    root = args.out or Path(tempfile.mkdtemp(prefix="cable-bench-"))
    rows = []
    runs = [(k, 10.0, n, True) for k in ("rect", "shield") for n in NOISES_M]
    runs += [(k, 10.0, NOISES_M[-1], False) for k in ("rect", "shield")]  # the same scans, bare
    if not args.quick:
        runs.append(("rect", 44.0, 0.01, True))  # 2 heights x 44 stations x 245k rays: about 20 M rows
    for kind, length, noise, origins in runs:
        folder = root / f"{kind}-{length:g}m-{noise * 1000:g}mm"
        folder.mkdir(parents=True, exist_ok=True)
        if origins:
            _child("--scan", kind, str(length), str(noise), str(folder))
        row = {"scan": f"{kind} {length:g} m", "noise_mm": noise * 1000}
        share = [] if args.min_ring_share is None else [str(args.min_ring_share)]
        bare = [] if origins else ["--no-origins"]
        row.update(_child("--one", str(folder / "cloud.ply"), str(folder / "truth.toml"), *share, *bare))
        rows.append(row)
        print(f"done {row['scan']} {row['noise_mm']} mm: {row['wall_s']} s", file=sys.stderr, flush=True)
    hard = root / "rect-10m-10mm"
    baseline = ransac_rows(hard / "cloud.ply", hard / "truth.toml", hard / "found.toml")
    share = ExtractParams().min_ring_share if args.min_ring_share is None else args.min_ring_share
    print("\nCable extraction (issue 13): slices + robust circle fits, tracks linked by KD-tree, "
          f"ends followed along each cable; 20 % dropout, scans from {HEIGHTS_M} m, 0.5° steps; "
          f"min_ring_share {share:g}")
    print(table(rows, ["scan", "noise_mm", "origins", "rows", "cables", "ids_right", "joints", "found_share",
                       "false_share", "centre_rms_m", "radius_err_max_m", "unsure", "wall_s", "peak_gib"]))
    print("\ngoals: found_share >= 0.98, false_share <= 0.01, centre_rms_m <= 0.01, radius_err_max_m "
          "<= 0.005; 20 M points in <= 60 s and <= 4 GiB on 2 cores")
    for r in rows:
        met = [r["found_share"] >= GOALS["found_share"], r["false_share"] <= GOALS["false_share"],
               r["centre_rms_m"] <= GOALS["centre_rms_m"], r["radius_err_max_m"] <= GOALS["radius_err_max_m"]]
        if r["rows"] >= BIG_POINTS * 0.95:
            met += [r["wall_s"] <= GOALS["big_wall_s"], r["peak_gib"] <= GOALS["big_peak_gib"]]
        print(f"  {r['scan']} {r['noise_mm']} mm, origins {r['origins']}: {sum(met)}/{len(met)} goals met")
    print("\nBaseline on the hard cases of the rect 10 m, 10 mm scan: a RANSAC cylinder in a 0.3 m "
          "ball around the true centre (it and its clutter) against the slice-fit centre line")
    print(table(baseline, ["case", "cable", "window_points", "ransac_centre_err_m", "ransac_radius_err_m",
                           "ransac_s", "slices_centre_err_m", "slices_radius_err_m"]))
    print(f"\nfiles in {root}")


if __name__ == "__main__":
    main()
