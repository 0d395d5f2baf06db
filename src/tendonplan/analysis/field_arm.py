"""The field problem of a robot at a pose: its bodies, its electrodes, the cables and the walls.

Bodies come from the robot's collision shapes placed by FK at q (world frame: the robot's
mount, i.e. the scene frame when it stands on a carrier):

    link carrying the tip frame   -> the probe electrode, at the contact voltage ("hv")
    root link (on the carrier)    -> grounded electrode ("ground"), the paper's fixed platform
    every other link              -> dielectric (epoxy)

Cylinders, spheres, boxes and capsules (a cylinder and two spheres) go in exactly; any other
shape (a mesh) by its bounding cylinder (`robot.shapes.bounding_cylinder`), noted in the result.

The live conductor the probe touches: with a scene, the cable named by id (its jacket and joint
sleeves, segment by segment); without one, the paper's "220 kV cylindrical charged body", a
cylinder of `contact_radius_m` x `contact_length_m` whose surface holds the probe tip, its
axis along the tip frame's x (across the probe).

The domain: with a scene, the box the tunnel's structure spans across (y, z) within a window of
`window_m` along x beyond the arm and its conductor: its side, floor and ceiling faces are the
grounded walls (exact for the built-in `rect` tunnel's lining; the circumscribed box of a round
lining; racks, posts and brackets are not modelled), its two cut ends symmetry planes
(∂φ/∂n = 0: exact for straight cables running through them). Without a scene, the bounding box
of everything grown by `box_margin_m` on each side, with the open far-field condition of
`field_fem` on all six faces.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import coal
import numpy as np
import pinocchio as pin

from tendonplan.analysis.field_mesh import Box, Classifier, Cylinder, Solid, Sphere, box_face_classifier
from tendonplan.errors import UserInputError
from tendonplan.robot.selfcollision import geometry_link
from tendonplan.robot.shapes import bounding_cylinder
from tendonplan.scene.cables import Cable, segment_distance

HV, GROUND, WALL, OPEN, SYMMETRY, EPOXY = "hv", "ground", "wall", "open", "symmetry", "epoxy"
# The paper's five planes, probe end to base (section 5): name, frame ("elbow" is the robot's
# elbow frame). A robot without these frames gets one plane per link with geometry on its chain.
PAPER_PLANES = (("wrist_moving_platform", "wrist_moving"), ("wrist_fixed_platform", "wrist_fixed"),
                ("elbow", "elbow"), ("shoulder_moving_platform", "shoulder_moving"),
                ("shoulder_fixed_platform", "shoulder_fixed"))
PHASE_DEG = {"A": 0.0, "B": -120.0, "C": 120.0}
SIMPLIFY_M = 0.005  # how far a simplified cable axis may stray from the cables file (m)


class FieldPoseError(UserInputError):
    """The pose cannot be analysed as asked: a body in the live conductor, the arm out of the box."""


@dataclass(frozen=True)
class Plane:
    """A sampling plane: through `centre_m`, sampled along its diameter `axis` over ±radius_m."""

    name: str
    frame: str
    centre_m: np.ndarray
    axis: np.ndarray
    radius_m: float


@dataclass
class ArmBodies:
    """The robot at q as solids, its chain (tip to base, world, m) and its planes."""

    solids: list[Solid]
    chain_m: np.ndarray
    planes: list[Plane]
    tip_m: np.ndarray
    world_T_tip: pin.SE3
    notes: list[str] = field(default_factory=list)

    @property
    def dielectric(self) -> list[Solid]:
        return [s for s in self.solids if not s.conductor]


def arm_bodies(robot, q: np.ndarray) -> ArmBodies:
    """The robot's collision shapes at q as electrodes and dielectric (module docstring)."""
    model, geom = robot.model, robot.collision_model
    data, gdata = model.createData(), pin.GeometryData(geom)
    q_urdf = robot.E @ np.asarray(q, float)
    pin.forwardKinematics(model, data, q_urdf)
    pin.updateFramePlacements(model, data)
    pin.updateGeometryPlacements(model, data, geom, gdata, q_urdf)
    mount = robot.mount
    probe_link = _probe_link(robot, geom)
    solids, notes, radius_of = [], [], {}
    for k, g in enumerate(geom.geometryObjects):
        link = geometry_link(model, g)
        role = HV if link == probe_link else GROUND if g.parentJoint == 0 else EPOXY
        shapes, approx = _shapes(g.geometry, mount * gdata.oMg[k])
        if approx:
            notes.append(f"{g.name}: a {type(g.geometry).__name__}, modelled by its bounding cylinder")
        solids += [Solid(s, role, conductor=role != EPOXY) for s in shapes]
        radius_of[link] = max(radius_of.get(link, 0.0), _radius(g.geometry))
    world_T_tip = mount * data.oMf[robot.tip_frame_id]
    chain = _chain(model, data, mount, robot.tip_frame_id)
    planes = _planes(robot, data, mount, radius_of)
    return ArmBodies(solids, chain, planes, world_T_tip.translation.copy(), world_T_tip, notes)


def _probe_link(robot, geom: pin.GeometryModel) -> str | None:
    """The first link with geometry from the tip frame up (the probe)."""
    links = {geometry_link(robot.model, g) for g in geom.geometryObjects}
    frame = robot.tip_frame_id
    while True:
        f = robot.model.frames[frame]
        if f.type == pin.FrameType.BODY and f.name in links:
            return f.name
        if frame == 0:
            return None
        frame = f.parentFrame


def _shapes(shape: coal.CollisionGeometry, world_T: pin.SE3) -> tuple[list, bool]:
    """The solid shapes of one coal geometry in the world; True if only its bounding cylinder."""
    R, p = world_T.rotation, world_T.translation
    if isinstance(shape, coal.Sphere):
        return [Sphere(tuple(p), shape.radius)], False
    if isinstance(shape, coal.Box):
        return [Box(tuple(p), tuple(np.asarray(shape.halfSide, float)), tuple(map(tuple, R)))], False
    cyl = bounding_cylinder(shape)
    c, a = p + R @ cyl.centre, R @ cyl.axis
    ends = (c - cyl.half_length * a, c + cyl.half_length * a)
    if isinstance(shape, coal.Capsule):
        parts: list = [Sphere(tuple(e), cyl.sweep) for e in ends]
        if cyl.half_length > 0:
            parts.append(Cylinder(tuple(ends[0]), tuple(ends[1]), cyl.sweep))
        return parts, False
    exact = isinstance(shape, coal.Cylinder)
    return [Cylinder(tuple(ends[0]), tuple(ends[1]), cyl.radius + cyl.sweep)], not exact


def _radius(shape: coal.CollisionGeometry) -> float:
    cyl = bounding_cylinder(shape)
    return float(cyl.radius + cyl.sweep)


def _chain(model: pin.Model, data: pin.Data, mount: pin.SE3, tip: int) -> np.ndarray:
    """Frame origins from the tip up to the base origin (world, m), repeats dropped."""
    points, frame = [], tip
    while True:
        points.append((mount * data.oMf[frame]).translation.copy())
        if frame == 0:
            break
        frame = model.frames[frame].parentFrame
    out = [points[0]]
    for p in points[1:]:
        if np.linalg.norm(p - out[-1]) > 1e-9:
            out.append(p)
    return np.array(out)


def _planes(robot, data: pin.Data, mount: pin.SE3, radius_of: dict[str, float]) -> list[Plane]:
    model = robot.model
    wanted = [(n, robot.elbow_frame if f == "elbow" else f) for n, f in PAPER_PLANES]
    if not all(f and model.existFrame(f) for _, f in wanted):
        chain_links = []
        frame = robot.tip_frame_id
        while frame != 0:
            f = model.frames[frame]
            if f.type == pin.FrameType.BODY and f.name in radius_of:
                chain_links.append(f.name)
            frame = f.parentFrame
        wanted = [(n, n) for n in chain_links]
    planes = []
    for name, frame in wanted:
        T = mount * data.oMf[model.getFrameId(frame)]
        planes.append(Plane(name, frame, T.translation.copy(), T.rotation[:, 0].copy(),
                            radius_of.get(frame, 0.05)))
    return planes


# --- the conductor the probe touches --------------------------------------------------------


def contact_cylinder(arm: ArmBodies, radius_m: float, length_m: float) -> Solid:
    """The paper's charged cylinder: its surface holds the tip, its axis across the probe."""
    R = arm.world_T_tip.rotation
    centre = arm.tip_m + radius_m * R[:, 2]
    half = 0.5 * length_m * R[:, 0]
    return Solid(Cylinder(tuple(centre - half), tuple(centre + half), radius_m), HV, conductor=True)


def tubes_of(solid: Solid) -> list[tuple[np.ndarray, float]]:
    """A conductor shape as (polyline, radius) tubes, for the contact checks."""
    s = solid.shape
    if isinstance(s, Cylinder):
        return [(np.array([s.p0_m, s.p1_m]), s.radius_m)]
    if isinstance(s, Sphere):
        return [(np.array([s.centre_m, s.centre_m]), s.radius_m)]
    return []


def body_intrusions(arm: ArmBodies, tubes: Sequence[tuple[np.ndarray, float]], what: str,
                    tolerance_m: float, contacted: bool = True) -> None:
    """Refuse a pose where a body reaches into a cable: for the contacted one (`contacted`), a
    body other than the probe, or the probe tip deeper than `tolerance_m`; for any other cable,
    any body at all, the probe included (surface points of each body)."""
    tip_depth = -_gap(arm.tip_m[None], tubes)[0]
    if contacted and tip_depth > tolerance_m:
        raise FieldPoseError(f"the probe tip is {1000 * tip_depth:.1f} mm inside {what} "
                             f"(allowed {1000 * tolerance_m:.1f} mm): the pose collides with it")
    for solid in arm.solids:
        if solid.name == HV and contacted:
            continue
        points, reach = _surface(solid.shape)
        depth = float(np.max(reach - _gap(points, tubes)))
        if depth > (tolerance_m if contacted else 0.0):
            where = "beyond the probe" if contacted else "(not the cable the probe should touch)"
            raise FieldPoseError(f"a body of the arm ({solid.name} {type(solid.shape).__name__}) "
                                 f"reaches {1000 * depth:.1f} mm into {what}: the pose collides "
                                 f"with a live conductor {where}")


def _surface(shape) -> tuple[np.ndarray, float]:
    """Points on a shape's surface (rings and end discs of a cylinder, a box's corners, edges
    and faces) and a radius about them (a sphere's), for the intrusion test."""
    if isinstance(shape, Cylinder):
        p0, p1 = np.asarray(shape.p0_m), np.asarray(shape.p1_m)
        a = (p1 - p0) / np.linalg.norm(p1 - p0)
        u = np.cross(a, np.eye(3)[int(np.argmin(np.abs(a)))])
        u /= np.linalg.norm(u)
        v = np.cross(a, u)
        phi = np.linspace(0.0, 2 * np.pi, 24, endpoint=False)
        ring = np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v
        t = np.linspace(0.0, 1.0, 11)[:, None, None]
        radii = np.array([0.0, 0.5, 1.0])[:, None, None] * shape.radius_m
        side = (p0 + t * (p1 - p0)) + shape.radius_m * ring[None]
        ends = np.concatenate([p + radii * ring[None] for p in (p0, p1)])
        return np.concatenate([side.reshape(-1, 3), ends.reshape(-1, 3)]), 0.0
    if isinstance(shape, Sphere):
        return np.asarray([shape.centre_m]), shape.radius_m
    R, h = np.asarray(shape.rotation), np.asarray(shape.half_m)
    grid = np.array(list(itertools.product((-1.0, 0.0, 1.0), repeat=3)))
    return np.asarray(shape.centre_m) + (grid * h) @ R.T, 0.0


def _sample(shape) -> tuple[np.ndarray, float]:
    """Points on a shape's axis and the radius about them that covers the shape."""
    if isinstance(shape, Cylinder):
        t = np.linspace(0.0, 1.0, 21)[:, None]
        p0, p1 = np.asarray(shape.p0_m), np.asarray(shape.p1_m)
        return p0 + t * (p1 - p0), shape.radius_m
    if isinstance(shape, Sphere):
        return np.asarray([shape.centre_m]), shape.radius_m
    return np.asarray([shape.centre_m]), float(np.linalg.norm(shape.half_m))


def _gap(points: np.ndarray, tubes: Sequence[tuple[np.ndarray, float]]) -> np.ndarray:
    """Distance of each point outside the nearest tube's surface (negative inside)."""
    gap = np.full(len(points), np.inf)
    for xyz, r in tubes:
        for a, b in itertools.pairwise(xyz):
            if np.linalg.norm(b - a) < 1e-12:
                d = np.linalg.norm(points - a, axis=1)
            else:
                d = segment_distance(points, a, b)
            gap = np.minimum(gap, d - r)
    return gap


def probe_gap_m(arm: ArmBodies, tubes: Sequence[tuple[np.ndarray, float]]) -> float:
    """How far the probe tip is from the live conductor's surface (m; < 0 inside)."""
    return float(_gap(arm.tip_m[None], tubes)[0])


# --- domains --------------------------------------------------------------------------------


def bounds_of(solids: Sequence[Solid]) -> np.ndarray:
    """(2, 3) bounding box of the solids (m)."""
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for s in solids:
        points, reach = _corners(s.shape)
        lo, hi = np.minimum(lo, points.min(axis=0) - reach), np.maximum(hi, points.max(axis=0) + reach)
    return np.array([lo, hi])


def _corners(shape) -> tuple[np.ndarray, float]:
    if isinstance(shape, Box):
        R, h = np.asarray(shape.rotation), np.asarray(shape.half_m)
        signs = np.array(list(itertools.product((-1, 1), repeat=3)))
        return np.asarray(shape.centre_m) + (signs * h) @ R.T, 0.0
    return _sample(shape)


def free_space_domain(solids: Sequence[Solid], margin_m: float) -> tuple[Box, Classifier, np.ndarray]:
    """The box `margin_m` beyond everything on each side, open on all faces; its centre."""
    lo, hi = bounds_of(solids)
    lo, hi = lo - margin_m, hi + margin_m
    centre = (lo + hi) / 2
    labels = {f"{s}{a}": OPEN for s in "+-" for a in "xyz"}
    return Box(tuple(centre), tuple((hi - lo) / 2)), box_face_classifier(lo, hi, labels), centre


def tunnel_domain(structure_points_m: np.ndarray, inner: np.ndarray, window_m: float
                  ) -> tuple[Box, Classifier, np.ndarray]:
    """The tunnel's box about `inner` (2, 3): x over inner ± window_m within the structure,
    y and z over the structure there (module docstring); walls and two symmetry cuts."""
    x_lo, x_hi = inner[0, 0] - window_m, inner[1, 0] + window_m
    near = structure_points_m[(structure_points_m[:, 0] >= x_lo) & (structure_points_m[:, 0] <= x_hi)]
    if len(near) < 4:
        raise FieldPoseError("no tunnel structure within the window about the arm: "
                             "the walls that bound the field are missing")
    lo, hi = near.min(axis=0), near.max(axis=0)
    lo[0], hi[0] = max(x_lo, lo[0]), min(x_hi, hi[0])
    outside = (inner[0] < lo - 1e-9) | (inner[1] > hi + 1e-9)
    if outside[1:].any():
        raise FieldPoseError("the arm or its conductor reaches outside the tunnel's walls "
                             f"(box {np.round(lo, 3).tolist()} .. {np.round(hi, 3).tolist()} m)")
    labels = {"-x": SYMMETRY, "+x": SYMMETRY, "-y": WALL, "+y": WALL, "-z": WALL, "+z": WALL}
    return (Box(tuple((lo + hi) / 2), tuple((hi - lo) / 2)), box_face_classifier(lo, hi, labels),
            (lo + hi) / 2)


def cable_solids(cable: Cable, name: str, box_lo: np.ndarray, box_hi: np.ndarray) -> list[Solid]:
    """A cable's tubes within the box (grown by their radius) as conductor cylinders, with a
    sphere at each kept bend so the segments join without a notch. They are not `fine`: the
    mesh on them follows their distance to the arm (and their curvature), so metres of jacket
    far from the arm stay coarse while the contact under the probe is as fine as the probe."""
    out: list[Solid] = []
    for xyz, r in cable.tubes():
        xyz = _simplify(xyz)
        keep = [_segment_in_box(a, b, box_lo - r, box_hi + r) for a, b in itertools.pairwise(xyz)]
        for k, (a, b) in enumerate(itertools.pairwise(xyz)):
            if keep[k]:
                out.append(Solid(Cylinder(tuple(a), tuple(b), r), name, conductor=True, fine=False))
                if k + 1 < len(keep) and keep[k + 1]:
                    out.append(Solid(Sphere(tuple(b), r), name, conductor=True, fine=False))
    return out


def _simplify(xyz: np.ndarray, tolerance_m: float = SIMPLIFY_M) -> np.ndarray:
    """The polyline with as few vertices as keep it within tolerance_m of the original
    (Ramer–Douglas–Peucker): a drop's finely sampled arc becomes a few cylinders, so gmsh
    fragments tens of solids, not hundreds, while no jacket moves by more than a few mm."""
    if len(xyz) <= 2:
        return xyz
    a, b = xyz[0], xyz[-1]
    d = b - a
    length = float(np.linalg.norm(d))
    rel = xyz[1:-1] - a
    # distance to the chord a-b (to a itself for a closed loop)
    dist = np.linalg.norm(np.cross(rel, d / length) if length else rel, axis=1)
    k = int(np.argmax(dist)) + 1
    if dist[k - 1] <= tolerance_m:
        return np.vstack([a, b])
    return np.vstack([_simplify(xyz[: k + 1], tolerance_m)[:-1], _simplify(xyz[k:], tolerance_m)])


def _segment_in_box(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Whether segment a-b meets the box (slab test)."""
    t0, t1, d = 0.0, 1.0, b - a
    for k in range(3):
        if abs(d[k]) < 1e-15:
            if a[k] < lo[k] or a[k] > hi[k]:
                return False
            continue
        u, w = (lo[k] - a[k]) / d[k], (hi[k] - a[k]) / d[k]
        t0, t1 = max(t0, min(u, w)), min(t1, max(u, w))
        if t0 > t1:
            return False
    return True


def phase_potential_kv(cable: Cable, contacted: Cable, voltage_kv: float) -> float | None:
    """A cable's potential at the instant the contacted phase peaks at `voltage_kv`:
    V · (U_k / U_c) · cos(φ_k − φ_c), φ from the id's last letter A/B/C (None: no phase letter)."""
    own, ref = _phase(cable.id), _phase(contacted.id)
    if own is None or ref is None:
        return None
    scale = cable.voltage_kv / contacted.voltage_kv if contacted.voltage_kv > 0 else 0.0
    return voltage_kv * scale * math.cos(math.radians(own - ref))


def _phase(cable_id: str) -> float | None:
    letter = cable_id.rsplit("-", 1)[-1][-1:].upper() if cable_id else ""
    return PHASE_DEG.get(letter)
