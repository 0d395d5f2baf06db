"""Reproduce the paper's Figures 8 and 11 and its insulation field (section 5); write paper_reproduction.md.

    .venv/bin/python benchmarks/paper_reproduction.py [-o out/paper_reproduction] [--samples 1000000]
        [--no-field | --field-mesh-m 0.0035]

Regenerates into the folder: fig11b_workspace_cloud.png, fig11c_manipulability.png,
fig11d_singular.png, fig11e_yoz_projection.png, tension_feasible.png, fig8_cable_stretch.png (+ csv,
json), field_reproduction.json, and paper_reproduction.md with the paper's value, ours and the
difference for each figure the paper reports. The field section (issue 15) solves the paper pose
(q = 0, open box, the charged cylinder at the tip) on one mesh at 220 kV and 220 V (linearity),
and the 1:2 arm on the same absolute mesh sizes (the scale test): about 2 x 40 s at the default
mesh; --field-mesh-m coarsens it, --no-field skips it. The model is one reading of a paper whose
equations are lost (arm-model.md): the differences are findings, not numbers to tune away.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

import numpy as np

from tendonplan.analysis import field as fld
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


# --- the insulation field (paper section 5, issue 15) ------------------------------------------


def _scaled_arm(k: float) -> PaperArmParams:
    """The paper arm with every length and collision size times k."""
    return PaperArmParams().scaled(k)


def _mid(planes: list[dict]) -> np.ndarray:
    return np.array([(p["potential_kv_min"] + p["potential_kv_max"]) / 2 for p in planes])


def _overlap(full, half) -> dict[str, float]:
    """The 1:2 arm's profile against the full one's on the relative distance from the probe:
    |Δφ| (kV) beyond the probe electrode's end (s/L > 0.07: φ steps there within a few mm) and
    on the planes, and the field ratio (half / full) on the upper arm (0.3 < s/L < 0.8)."""
    fp, hp = full.profile(), half.profile()
    s_rel = fp["distance_m"] / fp["distance_m"][-1]
    h_rel = hp["distance_m"] / hp["distance_m"][-1]
    dphi = np.abs(np.interp(s_rel, h_rel, hp["potential_kv"]) - fp["potential_kv"])
    mid = (s_rel > 0.3) & (s_rel < 0.8)
    ratio = np.interp(s_rel, h_rel, hp["field_kv_per_m"])[mid] / fp["field_kv_per_m"][mid]
    return {"max_dphi_kv": float(dphi[s_rel > 0.07].max()), "max_dphi_kv_all": float(dphi.max()),
            "rms_dphi_kv": float(np.sqrt(np.mean(dphi[s_rel > 0.07] ** 2))),
            "plane_dphi_kv": np.abs(_mid(half.planes()) - _mid(full.planes())).tolist(),
            "field_ratio_median": float(np.median(ratio)),
            "field_ratio_p10_p90": np.percentile(ratio, [10, 90]).tolist()}


def field_study(mesh_m: float) -> dict:
    """The paper pose at 220 kV and 220 V on one mesh, and the 1:2 arm at 220 kV."""
    from tendonplan.analysis.field_mesh import MeshSizing

    sizing = MeshSizing(size_min_m=mesh_m)
    t0 = time.perf_counter()
    model = fld.build_field_model(paper_arm_robot(), np.zeros(7), fld.FieldParams(mesh=sizing))
    full = model.solve()
    low = model.solve(0.22)  # same mesh, same matrix: only the boundary values differ
    t_full = time.perf_counter() - t0
    box = fld.FieldParams().box_margin_m
    half_params = fld.FieldParams(mesh=sizing, box_margin_m=box / 2, contact_radius_m=0.03,
                                  contact_length_m=0.5)  # the cylinder and box halved too
    half = fld.build_field_model(paper_arm_robot(_scaled_arm(0.5)), np.zeros(7), half_params).solve()
    s, ls = full.summary(), low.summary()
    live = np.abs(full.potential.phi_v) > 1.0  # nodes off the grounded ones (0/0 there)
    ratio = low.potential.phi_v[live] / full.potential.phi_v[live]
    return {
        "mesh_m": mesh_m, "seconds_full": t_full, "seconds_total": time.perf_counter() - t0,
        "summary": s, "planes_220v": ls["planes"],
        "linearity": {
            "phi_ratio_min": float(ratio.min()), "phi_ratio_max": float(ratio.max()),
            "phi_ratio_rel_dev": float(np.abs(ratio / 1e-3 - 1.0).max()),
            "max_dev_v_at_220kv": float(np.abs(low.potential.phi_v * 1e3 - full.potential.phi_v).max()),
            "field_ratio_solid": ls["max_field_solid_kv_per_m"] / s["max_field_solid_kv_per_m"],
            "field_ratio_profile": ls["max_field_profile_kv_per_m"] / s["max_field_profile_kv_per_m"]},
        "half_scale": {"planes": half.summary()["planes"], **_overlap(full, half),
                       "max_field_profile_kv_per_m": float(half.profile()["field_kv_per_m"].max())},
        "paper_internal": _paper_arithmetic(s["planes"]),
    }


def _paper_arithmetic(ours: list[dict]) -> dict:
    """The paper's numbers against each other: the mean field across each span between its
    planes (the spans from our chain, the paper's l and h), beside its reported maximum and its
    air threshold; the same spans in ours."""
    mid = {n: (a + b) / 2 for n, (a, b) in fld.PAPER_PLANES_KV.items()}
    at = {p["name"]: p["distance_from_probe_m"] for p in ours}
    ours_mid = dict(zip([p["name"] for p in ours], _mid(ours), strict=True))
    spans = []
    for a, b in (("wrist_moving_platform", "wrist_fixed_platform"), ("wrist_fixed_platform", "elbow")):
        gap = at[b] - at[a]
        spans.append({"from": a, "to": b, "gap_m": gap, "paper_drop_kv": mid[a] - mid[b],
                      "paper_mean_kv_per_m": (mid[a] - mid[b]) / gap,
                      "ours_drop_kv": float(ours_mid[a] - ours_mid[b]),
                      "ours_mean_kv_per_m": float((ours_mid[a] - ours_mid[b]) / gap)})
    # The elbow (43 kV) to the grounded fixed platform of the shoulder.
    gap = at["shoulder_fixed_platform"] - at["elbow"]
    spans.append({"from": "elbow", "to": "shoulder_fixed_platform", "gap_m": gap,
                  "paper_drop_kv": mid["elbow"], "paper_mean_kv_per_m": mid["elbow"] / gap,
                  "ours_drop_kv": float(ours_mid["elbow"]),
                  "ours_mean_kv_per_m": float(ours_mid["elbow"] / gap)})
    return {"consistency": fld.paper_consistency(), "spans": spans}


def field_rows(f: dict) -> list[str]:
    """The table rows of the field study."""
    s, lin, half = f["summary"], f["linearity"], f["half_scale"]
    rows = [_row("**Insulation field (section 5)**", "COMSOL, 220 kV", f"FEM, h = {f['mesh_m']:g} m",
                 "", f"q = 0, open box {fld.FieldParams().box_margin_m:g} m, charged cylinder at the tip")]
    for p, ref in zip(s["planes"], s["paper"]["planes"], strict=True):
        ours = f"{p['potential_kv_min']:.2f}–{p['potential_kv_max']:.2f} kV"
        if ref["paper_kv"] is None:
            rows.append(_row(f"φ on {p['name']}", "-", ours, "-",
                             f"{p['distance_from_probe_m']:.3f} m from the probe tip"))
            continue
        lo, hi = ref["paper_kv"]
        diff = (p["potential_kv_min"] + p["potential_kv_max"]) / 2 - (lo + hi) / 2
        rows.append(_row(f"φ on {p['name']}", f"{lo:.2f}–{hi:.2f} kV", ours, f"{diff:+.1f} kV (mid)",
                         f"{p['distance_from_probe_m']:.3f} m from the probe tip"))
    rows.append(_row("max |E| along the arm", f"{fld.PAPER_MAX_FIELD_KV_PER_M} kV/m",
                     f"{s['max_field_profile_kv_per_m']:.0f} kV/m",
                     f"x{s['max_field_profile_kv_per_m'] / fld.PAPER_MAX_FIELD_KV_PER_M:.1f}",
                     f"on the chain's axis; air within {fld.FieldParams().near_arm_m:g} m of the arm "
                     f"{s['max_field_air_kv_per_m']:.0f}, epoxy {s['max_field_solid_kv_per_m']:.0f} kV/m "
                     "(edge maxima grow with refinement)"))
    m = s["margins"]
    rows.append(_row("margins (limit / max)", f"air threshold {fld.PAPER_AIR_THRESHOLD_KV_PER_M:g} kV/m",
                     f"air x{m['air_factor']:.2f}, epoxy x{m['epoxy_factor']:.2f}", "-",
                     f"air breakdown {m['air_breakdown_kv_per_m']:g} kV/m (the paper writes "
                     f"{fld.PAPER_AIR_THRESHOLD_KV_PER_M:g}), epoxy {m['epoxy_strength_kv_per_m']:g} kV/m"))
    rows.append(_row("1:2 scaled arm: profiles overlap", "'overlap'",
                     f"max |Δφ| {half['max_dphi_kv']:.2f} kV ({_pct(half['max_dphi_kv'] / 220)} of V)",
                     "-", "against s/L beyond the probe electrode (s/L > 0.07; "
                     f"{half['max_dphi_kv_all']:.1f} kV at its end's step); "
                     f"rms {half['rms_dphi_kv']:.2f} kV; planes "
                     + ", ".join(f"{d:.2f}" for d in half["plane_dphi_kv"]) + " kV"))
    rows.append(_row("1:2 scaled arm: field", "not given", f"x{half['field_ratio_median']:.2f} (median)",
                     "-", "half / full on the upper arm (0.3 < s/L < 0.8); 2 expected (same φ over half "
                     "the length); p10-p90 "
                     f"{half['field_ratio_p10_p90'][0]:.2f}-{half['field_ratio_p10_p90'][1]:.2f}"))
    rows.append(_row("220 V against 220 kV (one mesh, two solves)", "'linear'",
                     f"φ ratio 1e-3 x (1 ± {lin['phi_ratio_rel_dev']:.1e})", "-",
                     f"1e-3 expected; max |1000 φ(220 V) - φ(220 kV)| {lin['max_dev_v_at_220kv']:.2e} V; "
                     f"max-field ratios {lin['field_ratio_profile']:.9f} (axis), "
                     f"{lin['field_ratio_solid']:.9f} (epoxy)"))
    c = f["paper_internal"]["consistency"]
    rows.append(_row("paper's own numbers: wrist", f"{c['reported_max_kv_per_m']} kV/m max",
                     f"{c['wrist_drop_kv']:.1f} kV / {c['wrist_gap_m']} m = "
                     f"{c['wrist_mean_field_kv_per_m']:.0f} kV/m",
                     f"x{c['wrist_mean_field_kv_per_m'] / c['reported_max_kv_per_m']:.1f}",
                     "the paper's planes 1-2 imply a mean field 5x its stated maximum (and above its "
                     f"own {fld.PAPER_AIR_THRESHOLD_KV_PER_M:g} kV/m threshold)"))
    return rows


def _above(spans: list[dict]) -> str:
    """Which of the paper's spans have a mean field above its reported maximum."""
    top = fld.PAPER_MAX_FIELD_KV_PER_M
    over = [f"{sp['from']} -> {sp['to']} ({sp['paper_mean_kv_per_m']:.0f} kV/m)"
            for sp in spans if sp["paper_mean_kv_per_m"] > top]
    under = [f"{sp['from']} -> {sp['to']} ({sp['paper_mean_kv_per_m']:.0f} kV/m)"
             for sp in spans if sp["paper_mean_kv_per_m"] <= top]
    return (f"the means over {', '.join(over) or 'no span'} exceed it, "
            f"those over {', '.join(under) or 'no span'} do not (so the maximum was likely read "
            "on the upper arm)" if over else "every span's mean is below it")


def field_markdown(f: dict) -> str:
    """The field section's prose: the findings, with the paper's arithmetic."""
    s, half = f["summary"], f["half_scale"]
    spans = f["paper_internal"]["spans"]
    lines = [f"- {sp['from']} -> {sp['to']} ({sp['gap_m']:.3f} m): the paper drops "
             f"{sp['paper_drop_kv']:.1f} kV, a mean of {sp['paper_mean_kv_per_m']:.0f} kV/m; ours drops "
             f"{sp['ours_drop_kv']:.1f} kV ({sp['ours_mean_kv_per_m']:.0f} kV/m)" for sp in spans]
    mid = _mid(s["planes"])
    return f"""
## Insulation field (section 5)

The paper pose (q = 0, upright) in an open box {fld.FieldParams().box_margin_m:g} m beyond the arm,
the paper's charged cylinder (r = 0.06 m, 1 m) at the probe, fixed platform grounded, epoxy
ε_r = {s['epoxy_eps_r']}; mesh h = {f['mesh_m']:g} m at the bodies ({s['mesh']['tetrahedra']} tetrahedra,
{s['solver']['unknowns']} unknowns, {s['solver']['name']}); {f['seconds_full']:.0f} s for the pose
(mesh and both solves), {f['seconds_total']:.0f} s with the 1:2 arm.

Spans between the planes (distances along our chain, the paper's l and h), the paper's mean field
beside ours:

{chr(10).join(lines)}

- {s['paper']['paper_internal_check']['text']}. A mean over a span is a lower bound on the maximum
  in it, so the paper's plane potentials and its {fld.PAPER_MAX_FIELD_KV_PER_M} kV/m cannot both hold:
  {_above(spans)}.
- Ours puts planes 2 and 3 at {mid[1]:.0f} and {mid[2]:.0f} kV, against the paper's 80 and 43 kV.
  Our probe electrode (held at V) crosses plane 1, so that plane reaches the full voltage where the
  paper has 135-138 kV; the epoxy bodies then divide the rest. The paper does not state its geometry
  (covers, the electrode's length, what else was grounded) closely enough to say which is right:
  the difference is a finding, not a number to tune.
- 1:2 scale: the potential against the relative distance overlaps within
  {half['max_dphi_kv']:.2f} kV ({_pct(half['max_dphi_kv'] / 220)} of V) beyond the probe electrode and
  within {max(half['plane_dphi_kv']):.2f} kV on the planes; the field is x{half['field_ratio_median']:.2f}
  on the upper arm (2 expected): electrostatics has no length scale, only the mesh does.
- 220 V against 220 kV: the same mesh and matrix give φ(220 V) / φ(220 kV) = 1e-3 within a relative
  {f['linearity']['phi_ratio_rel_dev']:.1e} at every node off the grounds (the solver's tolerance):
  the problem is linear in V, as the paper says.
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", type=Path, default=Path("out/paper_reproduction"))
    ap.add_argument("--samples", type=int, default=1_000_000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-field", action="store_true", help="skip the insulation field (section 5)")
    ap.add_argument("--field-mesh-m", type=float, default=0.0035,
                    help="element size at the arm's bodies for the field (default 0.0035: the "
                         "density that passes the coax test within 1 %%; 0.008 is ~4x faster)")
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
    field = None if args.no_field else field_study(args.field_mesh_m)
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
    if field is not None:
        rows += field_rows(field)
    slopes = ", ".join(f"{n} {1000 * v:+.1f}" for n, v in zip(sweep.cable_names, slope, strict=True))
    field_md = "\n(Insulation field skipped: --no-field.)\n" if field is None else field_markdown(field)
    md = f"""# Paper reproduction: Figures 8 and 11, the insulation field (section 5)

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

{field_md}
Figures: {", ".join(f.name for f in figures)}.
"""
    write_text_atomic(out / "paper_reproduction.md", md)
    write_text_atomic(out / "workspace.json", json.dumps(to_jsonable(summary), indent=2) + "\n")
    if field is not None:
        keep = {k: v for k, v in field.items() if k != "summary"}
        keep["summary"] = {k: v for k, v in field["summary"].items() if k != "profile"}
        write_text_atomic(out / "field_reproduction.json", json.dumps(to_jsonable(keep), indent=2) + "\n")
    print(md)
    print(f"wrote {out / 'paper_reproduction.md'}")


if __name__ == "__main__":
    main()
