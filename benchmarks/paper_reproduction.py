"""Reproduce the paper's Figures 8 and 11 and write paper_reproduction.md (paper vs ours).

    .venv/bin/python benchmarks/paper_reproduction.py [-o out/paper_reproduction] [--samples 1000000]

Regenerates into the folder: fig11b_workspace_cloud.png, fig11c_manipulability.png,
fig11d_singular.png, fig11e_yoz_projection.png, tension_feasible.png, fig8_cable_stretch.png (+ csv,
json), and paper_reproduction.md with the paper's value, ours and the difference for each figure the
paper reports. The model is one reading of a paper whose equations are lost (arm-model.md): the
differences are findings, not numbers to tune away.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

import numpy as np

from tendonplan.analysis.ellipse import min_area_ellipse
from tendonplan.analysis.mounts import parse_mount
from tendonplan.analysis.plots import cable_stretch_figure, workspace_figures
from tendonplan.analysis.statics_sweep import StaticsSweepParams, cable_stretch_sweep, compliance_deflection
from tendonplan.analysis.workspace import (
    WorkspaceParams,
    analyse_workspace,
    sample_workspace,
    section_coverage,
)
from tendonplan.cli.common import to_jsonable
from tendonplan.config import write_text_atomic
from tendonplan.robot import PaperArmParams, paper_arm_robot
from tendonplan.robot.statics import solve_tensions

PAPER = {"yoz_minor_axis": 1.25, "yoz_major_axis": 1.65, "mass_kg": 4.7}
REALISTIC_STIFFNESS = 1e5  # N/m: a 4 mm polyester rope (EA ~ 25 kN) routed over ~0.25 m


def _row(quantity: str, paper: str, ours: str, diff: str, note: str) -> str:
    cells = (c.replace("|", "\\|") for c in (quantity, paper, ours, diff, note))  # |α| in a table
    return "| " + " | ".join(cells) + " |"


def _pct(x: float) -> str:
    return f"{100 * x:.1f}%"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", type=Path, default=Path("out/paper_reproduction"))
    ap.add_argument("--samples", type=int, default=1_000_000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    out = args.output
    out.mkdir(parents=True, exist_ok=True)

    robot = paper_arm_robot()
    t0 = time.perf_counter()
    ws = analyse_workspace(robot, WorkspaceParams(samples=args.samples, seed=args.seed, workers=args.workers))
    ws_seconds = time.perf_counter() - t0
    s, summary = ws.samples, ws.summary()
    acc = s.accepted
    figures = workspace_figures(ws, out)

    # The same cloud in the other vertical plane: the paper's "yoz" may be either.
    xoz = min_area_ellipse(s.tip_base[acc][:, [0, 2]])
    # Coverage counts hit cells, so it grows with the sample count: show it at a tenth of the run.
    tenth = np.flatnonzero(acc)[: max(3, acc.sum() // 10)]
    coverage_tenth = section_coverage(s.tip_world[tenth], robot.mount.translation, ws.params.section)
    # Manipulability against the elbow angle (the paper: high at intermediate elbow angles).
    alpha = np.degrees(np.abs(s.q[acc, 3]))
    w = s.manipulability[acc]
    bins = [(0, 20), (20, 50), (50, 80), (80, 110)]
    w_by_alpha = {f"{a}-{b}": float(np.median(w[(alpha >= a) & (alpha < b)])) for a, b in bins}
    # Tension limit sensitivity (arm-model.md: at T_max = 300 N more than half are infeasible).
    weak = paper_arm_robot(PaperArmParams(tension_max_n=300.0))
    weak_s = sample_workspace(weak, WorkspaceParams(samples=min(args.samples, 200_000), seed=args.seed,
                                                    workers=args.workers))
    weak_feasible = float(weak_s.tension_feasible[weak_s.accepted].mean())
    # Where the cables fail: feasible fraction against horizontal reach and tip height.
    tip, ok = s.tip_base[acc], s.tension_feasible[acc]
    reach = np.hypot(tip[:, 0], tip[:, 1])
    far, low, near = reach > 0.7, tip[:, 2] < 0.5, reach < 0.3
    # In paper coordinates the θm1 row at θb1 = 0 reads 0 = 0; the statics balance the ball joints'
    # torques instead, so the rest pose must agree with a pose 1e-6 rad away.
    side = robot.with_mount(parse_mount("sideways"))
    rest = [solve_tensions(side, q) for q in (np.zeros(7), np.array([0.0, 0.0, 1e-6, 0.0, 0.0, 0.0, 0.0]))]

    sweep = cable_stretch_sweep(robot, StaticsSweepParams())
    figures.append(cable_stretch_figure(sweep, out))
    fig8 = sweep.summary()
    write_text_atomic(out / "fig8_statics.json", json.dumps(to_jsonable(fig8), indent=2) + "\n")
    loads, dL = sweep.loads_kg, sweep.delta_length_m
    slope, icpt = np.polyfit(loads, dL, 1)
    nonlinear = float(np.abs(dL - (np.outer(loads, slope) + icpt)).max())
    one_kg = np.array([0.0, 0.0, -9.81])
    dx_real = compliance_deflection(robot, sweep.q, one_kg, REALISTIC_STIFFNESS)[0]
    mass = robot.total_mass()

    sing = summary["singular"]
    cls, flags = sing["classes"], sing["flags"]
    n_sing = max(sing["singular"], 1)
    rows = [
        "| quantity | paper | ours | difference | note |",
        "|---|---|---|---|---|",
        _row("yoz ellipse minor axis", "1.25 m", f"{ws.ellipse.minor_axis:.3f} m",
             f"{ws.ellipse.minor_axis - PAPER['yoz_minor_axis']:+.3f} m",
             "minimum-area enclosing ellipse of the projected cloud"),
        _row("yoz ellipse major axis", "1.65 m", f"{ws.ellipse.major_axis:.3f} m",
             f"{ws.ellipse.major_axis - PAPER['yoz_major_axis']:+.3f} m",
             f"major axis at {math.degrees(ws.ellipse.angle_rad):+.1f}° from y; centre "
             f"{ws.ellipse.center[1]:.2f} m above the base"),
        _row("yoz extent (y x z)", "-", f"{summary['yoz_extent_y']:.3f} m x {summary['yoz_extent_z']:.3f} m",
             "-", "bounding box of the projection; the ellipse encloses a dome, so it is larger"),
        _row("xoz ellipse (minor x major)", "-", f"{xoz.minor_axis:.3f} m x {xoz.major_axis:.3f} m", "-",
             "the other vertical plane: wider, because θm ∈ ±60° favours tilting along x"),
        _row("tunnel section covered (2.5 m x 1.8 m, base 0.4 m up, centre line)", "'sufficient'",
             f"{_pct(ws.coverage.fraction)} ({_pct(coverage_tenth.fraction)} at {len(tenth)} samples)",
             "-", "2 cm cells hit by the projection; grows with the sample count"),
        _row("... by tension-feasible tips only", "-", _pct(ws.coverage_feasible.fraction), "-",
             "what the cables can actually hold under gravity"),
        _row("singular region σmin < 0.06", "two kinds: elbow straight; shoulder and wrist axes aligned",
             f"{_pct(summary['singular_fraction'])} of samples", "-",
             f"classes: stretched {cls['stretched']} ({_pct(cls['stretched'] / n_sing)}), shoulder axes "
             f"aligned {cls['shoulder_axes_aligned']}, wrist axes aligned {cls['wrist_axes_aligned']}, "
             f"other {cls['other']}"),
        _row("... flags of the singular samples", "-",
             f"|α| < 10°: {_pct(flags['elbow_straight'] / n_sing)}; |θb1| < 5°: "
             f"{_pct(flags['shoulder_axes_aligned'] / n_sing)}; |θb2| < 5°: "
             f"{_pct(flags['wrist_axes_aligned'] / n_sing)}", "-",
             f"median |α| of singular samples {sing['elbow_abs_median_deg']:.1f}°"),
        _row("manipulability w, median", "heat map: high in the middle, low at the edges",
             f"{summary['manipulability_median']:.4f} m³", "-",
             "median w by |α| (deg): " + ", ".join(f"{k}: {v:.4f}" for k, v in w_by_alpha.items())),
        _row("tension-feasible under gravity (base upright)", "not studied",
             _pct(summary["tension_feasible_fraction"]), "-",
             f"T in [5, 600] N; with T_max = 300 N: {_pct(weak_feasible)}"),
        _row("mass", "4.7 kg", f"{mass:.2f} kg", f"{mass - PAPER['mass_kg']:+.2f} kg",
             "the mass split is an assumption of arm-model.md that sums to the paper's total"),
        _row("Figure 8: ΔL against end load 0.1..1 kg", "curves per cable (values lost)",
             f"max |ΔL| at 1 kg {1000 * np.abs(dL[-1]).max():.1f} mm", "-",
             f"pose {np.round(np.degrees(sweep.q), 0).tolist()} deg (ours: the paper's is lost), "
             f"k = 1000 N/m; largest deviation from a straight line {1000 * nonlinear:.2f} mm"),
        _row("probe deflection under 1 kg (cable compliance)", "'weak vibration resistance'",
             f"{1000 * np.linalg.norm(sweep.deflection_m[-1]):.0f} mm at k = 1000 N/m", "-",
             f"linear model far outside its range; {1000 * np.linalg.norm(dx_real):.1f} mm at "
             f"k = {REALISTIC_STIFFNESS:.0e} N/m (δx scales as 1/k)"),
    ]
    slopes = ", ".join(f"{n} {1000 * v:+.1f}" for n, v in zip(sweep.cable_names, slope, strict=True))
    md = f"""# Paper reproduction: Figures 8 and 11

Generated by `benchmarks/paper_reproduction.py --samples {args.samples} --seed {args.seed}` in
{ws_seconds:.1f} s ({args.workers} workers, load average {os.getloadavg()[0]:.2f} at the end). Model:
arm-model.md defaults (l = 0.65 m, h = 0.15 m, limits ±60° and α ±110°, T in [5, 600] N). Samples:
{summary['samples']}, accepted (no self-collision) {summary['accepted']}.

{chr(10).join(rows)}

Figure 8 slopes dL/dm (mm/kg): {slopes}. The elbow cables L5 and L6 move by equal and opposite
amounts (a 1x2 block whose max-margin point keeps them equally far from mid-range); the curves are
piecewise linear: straight while the same pair of cables binds the max-margin distribution, with a
kink where the binding pair changes.

## Findings

- The workspace's yoz projection is a dome, not a full ellipse: the tip never goes below
  {s.tip_base[acc][:, 2].min():.2f} m above the base. Its enclosing ellipse is
  {ws.ellipse.minor_axis:.2f} m x {ws.ellipse.major_axis:.2f} m against the paper's 1.25 m x 1.65 m;
  the bounding box is {summary['yoz_extent_y']:.2f} m x {summary['yoz_extent_z']:.2f} m. The paper
  does not say how it fitted its ellipse, nor which horizontal axis its y is; our xoz projection is
  {xoz.minor_axis:.2f} m x {xoz.major_axis:.2f} m.
- The arm covers {_pct(ws.coverage.fraction)} of the 2.5 m x 1.8 m section from one carrier position
  (a reach of about 1.1 m cannot span 2.5 m x 1.8 m), and only {_pct(ws.coverage_feasible.fraction)}
  with the tension constraint. "Sufficient coverage" holds only with the carrier moving the base.
- No sample is in self-collision with the assumed collision radii (arm-model.md gives none): the
  folded wrist stays about 5 cm off the upper arm even at the limits. Thicker dielectric bodies (the
  paper's flexible insulating covers) would make the filter matter; it is tested on such a variant.
- About {_pct(1 - summary['tension_feasible_fraction'])} of uniformly sampled configurations
  cannot be held by the cables under gravity ({_pct(1 - weak_feasible)} at T_max = 300 N): the
  workspace a designer can use is smaller than the kinematic one, low and far out. Feasible:
  {_pct(ok[near].mean())} of tips within 0.3 m of the base axis, {_pct(ok[far].mean())} beyond
  0.7 m, {_pct(ok[low].mean())} of tips less than 0.5 m above the base (tension_feasible.png).
- Virtual work in paper coordinates (the model page's form) is blind at θb = 0 (the rest pose): the
  θm row of J_Lᵀ T = -∇V + Jᵀ F reads 0 = 0, so the torque about one platform axis goes unchecked.
  tendonplan balances each 3-DOF joint's torque about its centre along fixed axes instead (same
  solutions wherever the coordinates are regular). Base sideways, q = 0: margin
  {rest[0].margin_n:.1f} N with shoulder tensions {np.round(rest[0].tensions[:4], 1).tolist()} N;
  at θb1 = 1e-6 rad: margin {rest[1].margin_n:.1f} N, {np.round(rest[1].tensions[:4], 1).tolist()} N.
- The singular samples are dominated by the stretched arm (the tip cannot move radially at the
  reach boundary), i.e. the paper's "elbow straight"; the "axes aligned" kind is the 3-DOF joint at
  zero bend (θm and θr turn about the same axis). The paper's heat-map statement holds: median w
  grows from {w_by_alpha['0-20']:.3f} at |α| < 20° to {w_by_alpha['50-80']:.3f} at 50-80°.
- With the paper's k = 1000 N/m the arm is extremely soft: under 1 kg the linear compliance model
  predicts {1000 * np.linalg.norm(sweep.deflection_m[-1]):.0f} mm of tip motion, which only says the
  stiffness must be far higher in practice (EA/L of a real rope).

Figures: {", ".join(f.name for f in figures)}.
"""
    write_text_atomic(out / "paper_reproduction.md", md)
    write_text_atomic(out / "workspace.json", json.dumps(to_jsonable(summary), indent=2) + "\n")
    print(md)
    print(f"wrote {out / 'paper_reproduction.md'}")


if __name__ == "__main__":
    main()
