"""Benchmark of the insulation check (issue 15): mesh size against time, unknowns and answer.

1. The coaxial test (probe-sized inner conductor, epoxy and air, tests/test_field.py) over mesh
   sizes: nodes, max and L2 error of φ, and the solve by SuperLU and by pyamg-CG on the same
   system (the direct baseline in the same run).
2. The paper arm at the paper pose (upright, open box, the charged cylinder at the tip) over
   mesh sizes down to the default (the density that passes the coax test within 1 %): mesh,
   assembly and solve times, unknowns, plane potentials and the maxima, direct beside pyamg-CG
   where SuperLU fits.
3. Issue 15's goal: one pose at the default density in ≤ 60 s and ≤ 4 GiB on 2 cores.
4. The same goal for a scene pose, run as a user runs it (`tendonplan analyze field --scene`,
   its own process, figures included): the built-in rect at 10 m and 4 m (the 4 m window takes
   in every cable's drops), L3-C under the probe, every cable in the window. Beside it, in the
   same run, a narrow window (0.3 m) meshed both ways: cables at their curvature size (what the
   model does) and every surface at size_min_m (the naive mesh; at the default window it made
   15 M tetrahedra and was killed at 24 GiB).

    .venv/bin/python benchmarks/field.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import tendonplan.analysis.field_mesh as field_mesh
from tendonplan.analysis.field import FieldParams, build_field_model
from tendonplan.analysis.field_fem import SolverParams, solve_potential
from tendonplan.analysis.field_mesh import Cylinder, MeshSizing, Solid, build_mesh
from tendonplan.robot import paper_arm_robot
from tendonplan.scene import CarrierPose, build_scene, load_scene

A_M, C_M, B_M, L_M, EPS1 = 0.008, 0.03, 0.1, 0.05, 4.2
GOAL_S, GOAL_GIB = 60.0, 4.0
DIRECT_MAX_UNKNOWNS = 150_000  # SuperLU's fill on 3D meshes grows fast beyond this
# A pose of the stops stage's rect job (tests/test_field_check.py): tilted 90° on the carrier,
# the probe 30 mm from L3-C.
SCENE_POSE = CarrierPose(2.0, 0.0, -math.pi, 1.0, math.pi / 2)
SCENE_Q = (-1.0471975002643028, -0.13787832183525137, -1.047197542182336, 1.6392556785471135,
           -0.6960976767414375, 0.9419527967970835, 0.45205259775927287)


def coax_row(sizing: MeshSizing) -> dict[str, float]:
    def classify(_c: np.ndarray, bbox: np.ndarray) -> str:
        return "end" if abs(bbox[5] - bbox[2]) < 1e-5 else "ground"

    axis = ((0.0, 0.0, 0.0), (0.0, 0.0, L_M))
    mesh = build_mesh(Cylinder(*axis, B_M), [Solid(Cylinder(*axis, C_M), "epoxy"),
                                             Solid(Cylinder(*axis, A_M), "hv", conductor=True)],
                      classify, sizing)
    q = 1.0 / (math.log(C_M / A_M) / EPS1 + math.log(B_M / C_M))
    r = np.linalg.norm(mesh.points_m[:, :2], axis=1)
    exact = np.where(r > C_M, q * np.log(B_M / r), q * math.log(B_M / C_M) + q / EPS1 * np.log(C_M / r))
    row: dict[str, float] = {"h_m": sizing.size_min_m, "nodes": len(mesh.points_m), "mesh_s": mesh.mesh_s}
    for solver in ("direct", "amg-cg"):
        pot = solve_potential(mesh, {"air": 1.0, "epoxy": EPS1}, {"hv": 1.0, "ground": 0.0},
                              params=SolverParams(solver=solver))
        row[f"{solver}_s"] = pot.solve_s
        row["max_err"] = float(np.abs(pot.phi_v - exact).max())
        row["rms_err"] = float(np.sqrt(np.mean((pot.phi_v - exact) ** 2)))
    return row


def arm_row(size_min_m: float, direct: bool) -> dict[str, object]:
    params = FieldParams(mesh=MeshSizing(size_min_m=size_min_m),
                         solver=SolverParams(solver="amg-cg"))
    t0 = time.perf_counter()
    model = build_field_model(paper_arm_robot(), np.zeros(7), params)
    result = model.solve()
    total = time.perf_counter() - t0
    s = result.summary()
    row: dict[str, object] = {
        "h_m": size_min_m, "tets": s["mesh"]["tetrahedra"], "unknowns": s["solver"]["unknowns"],
        "mesh_s": s["mesh"]["mesh_s"], "assemble_s": s["solver"]["assemble_s"],
        "amg_s": s["solver"]["solve_s"], "amg_it": s["solver"]["iterations"], "total_s": total,
        "planes_kv": [round((p["potential_kv_min"] + p["potential_kv_max"]) / 2, 1) for p in s["planes"]],
        "profile_max": s["max_field_profile_kv_per_m"], "air_near": s["max_field_air_kv_per_m"],
        "air_any": s["max_field_air_anywhere_kv_per_m"], "solid": s["max_field_solid_kv_per_m"],
        "direct_s": None,
    }
    if direct and s["solver"]["unknowns"] <= DIRECT_MAX_UNKNOWNS:
        eps = {r: (params.epoxy_eps_r if r == "epoxy" else 1.0) for r in model.mesh.regions}
        dirichlet = {k: f * 220e3 for k, f in model.fraction.items() if k in model.mesh.boundary}
        pot = solve_potential(model.mesh, eps, dirichlet, {"open": model.open_centre_m},
                              SolverParams(solver="direct"))
        row["direct_s"] = pot.solve_s
        row["direct_vs_amg_max_dphi_v"] = float(np.abs(pot.phi_v - result.potential.phi_v).max())
    return row


def scene_cli_row(scene_toml: Path, out: Path) -> dict[str, object]:
    """`tendonplan analyze field --scene` in its own process: wall time, its peak RSS."""
    p = SCENE_POSE
    cmd = [str(Path(sys.executable).with_name("tendonplan")), "analyze", "field", "--scene", str(scene_toml),
           "--base", f"{p.x},{p.y},{p.yaw},{p.z},{p.tilt}", "--cable", "L3-C", "-o", str(out),
           "--json", "--", *map(str, SCENE_Q)]
    t0 = time.perf_counter()
    with tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True)
        stdout = proc.stdout.read()
        _, status, usage = os.wait4(proc.pid, 0)  # this child's own peak RSS
        proc.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            err.seek(0)
            raise SystemExit(f"analyze field failed ({proc.returncode}): {err.read().strip()[-400:]}")
    s = json.loads(stdout)
    return {"tets": s["mesh"]["tetrahedra"], "unknowns": s["solver"]["unknowns"],
            "mesh_s": s["mesh"]["mesh_s"], "assemble_s": s["solver"]["assemble_s"],
            "amg_s": s["solver"]["solve_s"], "total_s": wall, "gib": usage.ru_maxrss / 2**20,
            "planes_kv": [round((q["potential_kv_min"] + q["potential_kv_max"]) / 2, 1)
                          for q in s["planes"]], "air_near": s["max_field_air_kv_per_m"]}


def narrow_window_row(scene_toml: Path, naive: bool) -> dict[str, object]:
    """The model at a 0.3 m window, cables at their curvature size or (naive) at size_min_m."""
    saved = field_mesh._surface_size
    if naive:
        field_mesh._surface_size = lambda _solid, sizing: sizing.size_min_m
    try:
        t0 = time.perf_counter()
        model = build_field_model(paper_arm_robot().with_mount(SCENE_POSE.se3()), np.array(SCENE_Q),
                                  FieldParams(window_m=0.3), scene=load_scene(scene_toml),
                                  cable_id="L3-C")
        result = model.solve()
    finally:
        field_mesh._surface_size = saved
    return {"tets": len(model.mesh.tets), "total_s": time.perf_counter() - t0,
            "planes_kv": [round((q["potential_kv_min"] + q["potential_kv_max"]) / 2, 1)
                          for q in result.planes()]}


def scene_section(quick: bool) -> bool:
    print("\n4. scene pose, rect, L3-C under the probe, every cable in the window (the CLI in its "
          "own process)")
    print(f"{'scene':>10} {'tets':>8} {'unknowns':>8} {'mesh s':>6} {'asm s':>5} {'amg s':>5} "
          f"{'total s':>7} {'peak GiB':>8}  planes 1-5 (kV)")
    met = True
    with tempfile.TemporaryDirectory() as tmp:
        for length in (10.0,) if quick else (10.0, 4.0):
            toml = build_scene("rect", length_m=length).write(Path(tmp) / f"rect{length:g}")
            r = scene_cli_row(toml, Path(tmp) / f"field{length:g}")
            met &= r["total_s"] <= GOAL_S and r["gib"] <= GOAL_GIB
            print(f"{f'{length:g} m':>10} {r['tets']:8d} {r['unknowns']:8d} {r['mesh_s']:6.1f} "
                  f"{r['assemble_s']:5.1f} {r['amg_s']:5.1f} {r['total_s']:7.1f} {r['gib']:8.2f}  "
                  f"{r['planes_kv']}")
        print(f"\n   0.3 m window ({length:g} m rect), in this process: cables at their curvature "
              "size against every surface at size_min_m")
        rows = [narrow_window_row(toml, naive) for naive in (False, True)]
        for name, r in zip(("model", "naive"), rows, strict=True):
            print(f"{name:>10} {r['tets']:8d} tets {r['total_s']:7.1f} s  {r['planes_kv']}")
        gap = max(abs(a - b) for a, b in zip(rows[0]["planes_kv"], rows[1]["planes_kv"], strict=True))
        print(f"   naive / model: {rows[1]['tets'] / rows[0]['tets']:.1f}x the tetrahedra, "
              f"{rows[1]['total_s'] / rows[0]['total_s']:.1f}x the time; planes differ by at most "
              f"{gap:.2f} kV of 220")
    print(f"   goal for a scene pose (<= {GOAL_S:.0f} s, <= {GOAL_GIB:.0f} GiB): "
          f"{'met' if met else 'NOT met'}")
    return met


def peak_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # Linux: KiB


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer mesh sizes")
    args = ap.parse_args()
    default = MeshSizing()
    print("1. coax (a = 8 mm at 1 V, epoxy to 30 mm, air to 100 mm), default grading and curvature")
    print(f"{'h (m)':>8} {'nodes':>8} {'mesh s':>7} {'direct s':>9} {'amg-cg s':>9} {'max err':>8} "
          f"{'rms err':>8}")
    for h in ((0.008, 0.0035) if args.quick else (0.012, 0.008, 0.005, 0.0035, 0.0025)):
        r = coax_row(MeshSizing(size_min_m=h))
        print(f"{r['h_m']:8.4f} {r['nodes']:8d} {r['mesh_s']:7.2f} {r['direct_s']:9.3f} "
              f"{r['amg-cg_s']:9.3f} {100 * r['max_err']:7.3f}% {100 * r['rms_err']:7.3f}%")
    print("\n2. paper arm, q = 0, open box 2 m beyond, charged cylinder at the tip, 220 kV")
    print(f"{'h (m)':>7} {'tets':>8} {'unknowns':>8} {'mesh s':>6} {'asm s':>5} {'amg s':>5} {'it':>3} "
          f"{'direct s':>8} {'total s':>7}  planes 1-5 (kV)              |E| max kV/m: axis, air near, "
          "air any, epoxy")
    sizes = (0.008, default.size_min_m) if args.quick else (0.012, 0.008, 0.005, default.size_min_m)
    rows = []
    for h in sizes:
        r = arm_row(h, direct=True)
        rows.append(r)
        d = "-" if r["direct_s"] is None else f"{r['direct_s']:.1f}"
        print(f"{r['h_m']:7.4f} {r['tets']:8d} {r['unknowns']:8d} {r['mesh_s']:6.1f} {r['assemble_s']:5.1f} "
              f"{r['amg_s']:5.1f} {r['amg_it']:3d} {d:>8} {r['total_s']:7.1f}  {r['planes_kv']}  "
              f"{r['profile_max']:.0f}, {r['air_near']:.0f}, {r['air_any']:.0f}, {r['solid']:.0f}")
    last = rows[-1]
    gib = peak_gib()
    ok = last["total_s"] <= GOAL_S and gib <= GOAL_GIB
    print(f"\n3. goal (issue 15): one pose at the default density (h = {default.size_min_m} m, which "
          f"passes the coax test within 1 %) in <= {GOAL_S:.0f} s and <= {GOAL_GIB:.0f} GiB: "
          f"{last['total_s']:.1f} s, peak RSS of this whole run {gib:.2f} GiB -> "
          f"{'met' if ok else 'NOT met'}")
    scene_section(args.quick)


if __name__ == "__main__":
    main()
