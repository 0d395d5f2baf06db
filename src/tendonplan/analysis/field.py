"""Insulation check: the electrostatic field along the arm at a pose, by finite elements.

The model (paper section 5, issue 15): ∇·(ε∇φ) = 0 in air bounded by the tunnel's walls (or a
far box with an open boundary), the arm's bodies an epoxy dielectric (ε_r = `epoxy_eps_r`),
the probe electrode and the cable it touches at the voltage, the fixed platform (the root link,
on the carrier) and the walls grounded, the other cables grounded or at their phase voltages.
Geometry: `field_arm`; mesh: `field_mesh` (gmsh); solve: `field_fem` (scikit-fem, pyamg).

Outputs: φ and |E| along the arm (its kinematic chain, tip to base, on the axis of its bodies)
and across the paper's five planes; the largest |E| in the air within `near_arm_m` of the
arm's dielectric, anywhere in the air (electrode edges included), and inside the dielectric;
margins as factors limit / field (≥ 1 holds):

- air: `air_breakdown_kv_per_m` = 3000 kV/m, the breakdown field of air at 20 °C and
  101.3 kPa in a uniform gap of a few centimetres (about 30 kV/cm; E. Kuffel, W. S. Zaengl and
  J. Kuffel, *High Voltage Engineering: Fundamentals*, 2nd ed., Newnes 2000, ch. 5, Paschen's
  law). The paper writes 300 kV/m (section 5), ten times lower; we keep the physical value and
  report the paper's beside it.
- epoxy: `epoxy_strength_kv_per_m` = 15 000 kV/m, the low end of the 15–22 kV/mm the paper
  gives for epoxy resin (section 5, Table 2; short-time strength by the method of IEC 60243-1).

P1 elements give E constant per tetrahedron; at the sharp edges of electrodes and platforms
the exact field is singular, so the "anywhere" maximum grows as the mesh is refined there
(benchmarks/field.py shows by how much) while the potentials and the field on the axis converge.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from tendonplan.analysis.field_arm import (
    EPOXY,
    GROUND,
    HV,
    OPEN,
    WALL,
    ArmBodies,
    FieldPoseError,
    arm_bodies,
    body_intrusions,
    bounds_of,
    cable_solids,
    contact_cylinder,
    free_space_domain,
    phase_potential_kv,
    probe_gap_m,
    tubes_of,
    tunnel_domain,
)
from tendonplan.analysis.field_fem import Potential, SolverParams, solve_potential
from tendonplan.analysis.field_mesh import AIR, FieldMesh, MeshSizing, build_mesh
from tendonplan.config import LENGTH, Checked, checked, ge, gt, le, one_of
from tendonplan.errors import UserInputError

Progress = Callable[[str], None]

# The paper's numbers at 220 kV (section 5): potential ranges on planes 1-3 (kV) and the
# maximum field along the arm (kV/m); the air threshold it quotes (kV/m).
PAPER_VOLTAGE_KV = 220.0
PAPER_PLANES_KV = {"wrist_moving_platform": (135.2, 138.4), "wrist_fixed_platform": (79.74, 80.12),
                   "elbow": (42.50, 43.70)}
PAPER_MAX_FIELD_KV_PER_M = 74.3
PAPER_AIR_THRESHOLD_KV_PER_M = 300.0


@dataclass(frozen=True)
class FieldParams(Checked):
    """Parameters of the insulation check (units in the names; sources in the module docstring)."""

    voltage_kv: float = checked(220.0, gt(0.0), le(1200.0))  # contacted conductor and probe
    epoxy_eps_r: float = checked(4.2, ge(1.0), le(100.0))
    air_breakdown_kv_per_m: float = checked(3000.0, gt(0.0), le(1e6))
    epoxy_strength_kv_per_m: float = checked(15000.0, gt(0.0), le(1e6))
    other_cables: str = checked("ground", one_of("ground", "phase"))
    contact_radius_m: float = checked(0.06, *LENGTH)  # no scene: the charged cylinder
    contact_length_m: float = checked(1.0, *LENGTH)
    box_margin_m: float = checked(2.0, *LENGTH)  # no scene: open box this far beyond everything
    window_m: float = checked(1.5, *LENGTH)  # scene: tunnel modelled this far beyond the arm
    contact_tolerance_m: float = checked(0.002, ge(0.0), le(0.1))  # probe tip depth allowed
    near_arm_m: float = checked(0.05, gt(0.0), le(10.0))
    profile_points: int = checked(300, ge(10), le(100_000))
    plane_points: int = checked(41, ge(3), le(10_000))
    mesh: MeshSizing = field(default_factory=MeshSizing)
    solver: SolverParams = field(default_factory=SolverParams)


@dataclass
class FieldModel:
    """One pose's meshed problem; `solve` at any voltage (the problem is linear in it)."""

    params: FieldParams
    arm: ArmBodies
    mesh: FieldMesh
    fraction: dict[str, float]  # Dirichlet label -> potential / voltage
    open_centre_m: np.ndarray | None
    contact: str
    probe_gap_m: float
    domain: dict[str, Any]
    notes: list[str]

    def solve(self, voltage_kv: float | None = None) -> FieldResult:
        """The field at `voltage_kv` (default: the params'), on this mesh."""
        v_kv = self.params.voltage_kv if voltage_kv is None else float(voltage_kv)
        if not v_kv > 0.0 or not math.isfinite(v_kv):
            raise UserInputError(f"voltage must be > 0 kV, got {v_kv}")
        eps = {r: (self.params.epoxy_eps_r if r == EPOXY else 1.0) for r in self.mesh.regions}
        dirichlet = {k: f * v_kv * 1e3 for k, f in self.fraction.items() if k in self.mesh.boundary}
        open_faces = {OPEN: self.open_centre_m} if self.open_centre_m is not None else None
        pot = solve_potential(self.mesh, eps, dirichlet, open_faces, self.params.solver)
        return FieldResult(self, v_kv, pot, dirichlet)


def build_field_model(robot, q: np.ndarray, params: FieldParams | None = None, scene=None,
                      cable_id: str | None = None, progress: Progress | None = None) -> FieldModel:
    """Geometry and mesh of the problem at q (`robot` mounted in the scene frame if `scene`)."""
    params = params or FieldParams()
    say = progress or (lambda _m: None)
    arm = arm_bodies(robot, robot.check_q(q))
    notes = list(arm.notes)
    if scene is None:
        if cable_id is not None:
            raise UserInputError("--cable names a cable of a scene; give --scene too")
        hv = contact_cylinder(arm, params.contact_radius_m, params.contact_length_m)
        tubes = tubes_of(hv)
        body_intrusions(arm, tubes, "the charged cylinder", params.contact_tolerance_m)
        solids = [*arm.solids, hv]
        box, classify, centre = free_space_domain(solids, params.box_margin_m)
        fraction = {HV: 1.0, GROUND: 0.0}
        contact, open_centre = "charged cylinder (paper section 5)", centre
        domain = {"kind": "open box", "margin_m": params.box_margin_m}
    else:
        solids, box, classify, fraction, contact, tubes = _scene_problem(arm, scene, cable_id,
                                                                          params, notes)
        open_centre = None
        domain = {"kind": "tunnel walls", "window_m": params.window_m}
    lo = np.asarray(box.centre_m) - box.half_m
    domain.update({"min_m": lo.tolist(), "max_m": (lo + 2 * np.asarray(box.half_m)).tolist()})
    gap = probe_gap_m(arm, tubes)
    if gap > 1e-6:
        notes.append(f"the probe tip is {1000 * gap:.1f} mm from the live conductor; the probe is "
                     "held at the voltage all the same (worst case: as if touching)")
    say(f"meshing {len(solids)} solids (gmsh, size {params.mesh.size_min_m:g}.."
        f"{params.mesh.size_max_m:g} m)")
    mesh = build_mesh(box, solids, classify, params.mesh)
    if HV not in mesh.boundary:
        raise FieldPoseError("the probe electrode lies outside the air domain")
    say(f"mesh: {len(mesh.points_m)} nodes, {len(mesh.tets)} tetrahedra in {mesh.mesh_s:.1f} s")
    return FieldModel(params, arm, mesh, fraction, open_centre, contact, gap, domain, notes)


def _scene_problem(arm: ArmBodies, scene, cable_id: str | None, params: FieldParams,
                   notes: list[str]):
    ids = [c.id for c in scene.cables]
    if cable_id is None:
        raise UserInputError(f"--cable: name the cable the probe touches (one of {', '.join(ids)})")
    if cable_id not in ids:
        raise UserInputError(f"--cable {cable_id!r}: no such cable in scene {scene.name!r} "
                             f"(cables: {', '.join(ids)})")
    contacted = scene.cables[ids.index(cable_id)]
    tubes = contacted.tubes()
    body_intrusions(arm, tubes, f"cable {cable_id}", params.contact_tolerance_m)
    inner = bounds_of(arm.solids)
    box, classify, _ = tunnel_domain(_structure_points(scene, inner, params.window_m), inner,
                                     params.window_m)
    lo = np.asarray(box.centre_m) - box.half_m
    hi = lo + 2 * np.asarray(box.half_m)
    solids = [*arm.solids, *cable_solids(contacted, HV, lo, hi)]
    fraction = {HV: 1.0, GROUND: 0.0, WALL: 0.0}
    for cable in scene.cables:
        if cable.id == cable_id:
            continue
        parts = cable_solids(cable, f"cable {cable.id}", lo, hi)
        if not parts:
            continue
        body_intrusions(arm, cable.tubes(), f"cable {cable.id}", 0.0, contacted=False)
        solids += parts
        f = 0.0
        if params.other_cables == "phase":
            kv = phase_potential_kv(cable, contacted, params.voltage_kv)
            if kv is None:
                notes.append(f"cable {cable.id}: no phase letter in its id; grounded")
            f = 0.0 if kv is None else kv / params.voltage_kv
        fraction[f"cable {cable.id}"] = f
    return solids, box, classify, fraction, f"cable {cable_id}", tubes


def _structure_points(scene, inner: np.ndarray, window_m: float) -> np.ndarray:
    """Points of the tunnel's structure near the window (mesh triangles split to ≤ 0.25 m)."""
    if scene.mesh is None:
        return np.asarray(scene.voxels, float)
    from trimesh.remesh import subdivide_to_size

    v, f = np.asarray(scene.mesh.vertices, float), np.asarray(scene.mesh.faces)
    tri = v[f]
    x_lo, x_hi = inner[0, 0] - window_m, inner[1, 0] + window_m
    near = (tri[:, :, 0].max(axis=1) >= x_lo) & (tri[:, :, 0].min(axis=1) <= x_hi)
    if not near.any():
        return np.zeros((0, 3))
    v2, _ = subdivide_to_size(v, f[near], 0.25)
    return v2


def analyse_field(robot, q: np.ndarray, params: FieldParams | None = None, scene=None,
                  cable_id: str | None = None, progress: Progress | None = None) -> FieldResult:
    """Build, mesh and solve the insulation check at q (see the module docstring)."""
    model = build_field_model(robot, q, params, scene, cable_id, progress)
    if progress:
        progress("solving")
    result = model.solve()
    if progress:
        progress(f"solved {result.potential.unknowns} unknowns ({result.potential.solver}, "
                 f"{result.potential.solve_s:.1f} s)")
    return result


# --- results --------------------------------------------------------------------------------


@dataclass
class FieldResult:
    """The solved field of one pose at one voltage, and what the check reads from it."""

    model: FieldModel
    voltage_kv: float
    potential: Potential
    dirichlet_v: dict[str, float]
    _cache: dict[str, Any] = field(default_factory=dict)

    # Sampling ----------------------------------------------------------------------------

    def sample(self, points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """φ (V), |E| (V/m) at points, and whether each lies inside an electrode (there φ is the
        electrode's and E = 0)."""
        phi, e, tet = self.potential.at(points_m)
        inside = tet < 0
        if inside.any():
            nodes, values = self._electrode_nodes()
            _, k = cKDTree(self.potential.mesh.points_m[nodes]).query(points_m[inside])
            phi[inside] = values[k]
            e[inside] = 0.0
        return phi, np.linalg.norm(e, axis=1), inside

    def _electrode_nodes(self) -> tuple[np.ndarray, np.ndarray]:
        if "electrodes" not in self._cache:
            mesh = self.potential.mesh
            nodes = np.unique(np.concatenate([mesh.boundary[k].ravel() for k in self.dirichlet_v]))
            self._cache["electrodes"] = (nodes, self.potential.phi_v[nodes])
        return self._cache["electrodes"]

    def profile(self) -> dict[str, np.ndarray]:
        """φ (kV) and |E| (kV/m) along the chain from the probe tip (s = 0) to the base."""
        if "profile" not in self._cache:
            chain = self.model.arm.chain_m
            s_knots = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(chain, axis=0), axis=1))])
            s = np.linspace(0.0, s_knots[-1], self.model.params.profile_points)
            pts = np.column_stack([np.interp(s, s_knots, chain[:, k]) for k in range(3)])
            phi, e, inside = self.sample(pts)
            self._cache["profile"] = {"distance_m": s, "potential_kv": phi / 1e3,
                                      "field_kv_per_m": e / 1e3, "in_electrode": inside,
                                      "points_m": pts}
        return self._cache["profile"]

    def planes(self) -> list[dict[str, Any]]:
        """Potential range and largest |E| across each plane's diameter."""
        out = []
        n = self.model.params.plane_points
        for plane in self.model.arm.planes:
            t = np.linspace(-plane.radius_m, plane.radius_m, n)[:, None]
            phi, e, inside = self.sample(plane.centre_m + t * plane.axis)
            out.append({"name": plane.name, "frame": plane.frame,
                        "distance_from_probe_m": self._arc_length(plane.centre_m),
                        "radius_m": plane.radius_m,
                        "potential_kv_min": float(phi.min() / 1e3),
                        "potential_kv_max": float(phi.max() / 1e3),
                        "field_kv_per_m_max": float(e.max() / 1e3),
                        "in_electrode": bool(inside.all())})
        return out

    def _arc_length(self, point: np.ndarray) -> float:
        """Distance from the probe tip along the chain to where `point` projects onto it."""
        chain = self.model.arm.chain_m
        best, s0, at = np.inf, 0.0, 0.0
        for a, b in itertools.pairwise(chain):
            d = b - a
            length = float(np.linalg.norm(d))
            t = float(np.clip((point - a) @ d / length**2, 0.0, 1.0))
            gap = float(np.linalg.norm(a + t * d - point))
            if gap < best - 1e-12:
                best, at = gap, s0 + t * length
            s0 += length
        return at

    # Maxima ------------------------------------------------------------------------------

    def maxima(self) -> dict[str, Any]:
        """Largest |E| (kV/m) in the air near the dielectric, in all the air, in the dielectric."""
        if "maxima" in self._cache:
            return self._cache["maxima"]
        mesh, e = self.potential.mesh, self.potential.e_norm_tet / 1e3
        centroid = mesh.points_m[mesh.tets].mean(axis=1)
        air, solid = mesh.region_mask(AIR), mesh.region_mask(EPOXY)
        near = np.zeros(len(e), dtype=bool)
        if solid.any():
            tree = cKDTree(mesh.points_m[np.unique(mesh.tets[solid])])
            d, _ = tree.query(centroid[air], distance_upper_bound=self.model.params.near_arm_m)
            near[np.flatnonzero(air)[np.isfinite(d)]] = True
        out = {}
        for key, mask in (("air_near_arm", near), ("air", air), ("solid", solid)):
            if mask.any():
                k = np.flatnonzero(mask)[int(np.argmax(e[mask]))]
                out[key] = (float(e[k]), centroid[k].tolist())
            else:
                out[key] = (0.0, None)
        self._cache["maxima"] = out
        return out

    def summary(self) -> dict[str, Any]:
        """What field.json holds (README: the insulation check)."""
        p, m, pot = self.model.params, self.model, self.potential
        prof, mx, planes = self.profile(), self.maxima(), self.planes()
        e_air, e_solid = mx["air_near_arm"][0], mx["solid"][0]
        return {
            "voltage_kv": self.voltage_kv,
            "contact": m.contact,
            "probe_gap_m": m.probe_gap_m,
            "planes": planes,
            "profile": {"distance_m": prof["distance_m"], "potential_kv": prof["potential_kv"],
                        "field_kv_per_m": prof["field_kv_per_m"],
                        "in_electrode": prof["in_electrode"]},
            "max_field_profile_kv_per_m": float(prof["field_kv_per_m"].max()),
            "max_field_air_kv_per_m": e_air,
            "max_field_air_at_m": mx["air_near_arm"][1],
            "max_field_air_anywhere_kv_per_m": mx["air"][0],
            "max_field_air_anywhere_at_m": mx["air"][1],
            "max_field_solid_kv_per_m": e_solid,
            "max_field_solid_at_m": mx["solid"][1],
            "margins": {
                "air_breakdown_kv_per_m": p.air_breakdown_kv_per_m,
                "air_factor": _factor(p.air_breakdown_kv_per_m, e_air),
                "air_factor_anywhere": _factor(p.air_breakdown_kv_per_m, mx["air"][0]),
                "epoxy_strength_kv_per_m": p.epoxy_strength_kv_per_m,
                "epoxy_factor": _factor(p.epoxy_strength_kv_per_m, e_solid),
                "air_ok": e_air < p.air_breakdown_kv_per_m,
                "epoxy_ok": e_solid < p.epoxy_strength_kv_per_m,
            },
            "electrodes_kv": {k: v / 1e3 for k, v in self.dirichlet_v.items()},
            "epoxy_eps_r": p.epoxy_eps_r,
            "domain": m.domain,
            "mesh": {"nodes": len(m.mesh.points_m), "tetrahedra": len(m.mesh.tets),
                     "size_min_m": p.mesh.size_min_m, "size_max_m": p.mesh.size_max_m,
                     "grow_distance_m": p.mesh.grow_distance_m,
                     "curvature_points": p.mesh.curvature_points, "mesh_s": m.mesh.mesh_s},
            "solver": {"name": pot.solver, "unknowns": pot.unknowns, "iterations": pot.iterations,
                       "relative_residual": pot.residual, "assemble_s": pot.assemble_s,
                       "solve_s": pot.solve_s},
            "paper": paper_comparison(planes, self.voltage_kv, float(prof["field_kv_per_m"].max())),
            "notes": m.notes,
        }


def _factor(limit: float, value: float) -> float | None:
    return None if value <= 0.0 else limit / value


def paper_comparison(planes: list[dict[str, Any]], voltage_kv: float,
                     max_profile_kv_per_m: float) -> dict[str, Any]:
    """Ours beside the paper's (scaled to our voltage: the problem is linear in it)."""
    scale = voltage_kv / PAPER_VOLTAGE_KV
    rows = []
    for pl in planes:
        ref = PAPER_PLANES_KV.get(pl["name"])
        rows.append({"name": pl["name"],
                     "ours_kv": [pl["potential_kv_min"], pl["potential_kv_max"]],
                     "paper_kv": None if ref is None else [scale * ref[0], scale * ref[1]]})
    return {"planes": rows, "max_field_kv_per_m": {"ours_profile": max_profile_kv_per_m,
                                                   "paper": scale * PAPER_MAX_FIELD_KV_PER_M},
            "paper_air_threshold_kv_per_m": PAPER_AIR_THRESHOLD_KV_PER_M,
            "paper_internal_check": paper_consistency()}


def paper_consistency() -> dict[str, Any]:
    """The paper's own numbers against each other: the mean field across the wrist (planes 1
    to 2, 0.15 m apart: the joint height h) against its reported maximum along the arm."""
    drop_kv = (135.2 + 138.4) / 2 - (79.74 + 80.12) / 2
    mean = drop_kv / 0.15
    return {"wrist_drop_kv": drop_kv, "wrist_gap_m": 0.15, "wrist_mean_field_kv_per_m": mean,
            "reported_max_kv_per_m": PAPER_MAX_FIELD_KV_PER_M,
            "text": (f"planes 1-2 drop {drop_kv:.1f} kV over 0.15 m, a mean of {mean:.0f} kV/m, "
                     f"{mean / PAPER_MAX_FIELD_KV_PER_M:.1f}x the reported maximum of "
                     f"{PAPER_MAX_FIELD_KV_PER_M} kV/m along the arm")}
