"""Tetrahedral meshes of electrostatic problems, built with gmsh's OpenCASCADE kernel.

A problem is a bounded domain (a box or a cylinder, the air) and solids inside it, each either
a *conductor* (removed from the mesh; its surface carries a Dirichlet potential) or a *material*
(a dielectric region meshed conformingly with the air around it). All solids and the domain
go through one OCC `fragment`, so every interface is shared by the tetrahedra on both sides:

    pieces = fragment(domain, solids)
    piece from a conductor            -> removed, its faces labelled with the conductor's name
    piece from materials only         -> the last-listed material (a later solid wins overlaps)
    piece from the domain only        -> "air"
    piece outside the domain          -> removed (parts of a cable beyond the cut, say)

Faces of the domain's outer boundary are labelled by a caller's `classify(centre, bbox)` ("wall",
"open", "symmetry", ...), which is how the field model says where the walls are.

Mesh size: `size_min_m` at the surfaces of the solids marked `fine` growing linearly to
`size_max_m` at `grow_distance_m` from them (gmsh Distance + Threshold fields), and at most
2πR/`curvature_points` on a surface of curvature radius R, so a thin probe gets its circumference
resolved. A solid that is not `fine` (a scene's cables, metres of them) gets that curvature size
on its surface instead of `size_min_m`, growing at the same rate: at 3.5 mm everywhere, a rect
window's fifteen cables made 15 M tetrahedra. The contact under the probe stays fine, being
next to the probe.

gmsh is a process-wide singleton: every build is initialize / try / finally finalize, with the
terminal output off and the threads bounded.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from tendonplan.config import Checked, checked, ge, gt, le
from tendonplan.errors import UserInputError

AIR = "air"
MAX_THREADS = 2  # the machines this runs on have two cores; more threads only contend
# One meshing thread by default: HXT's parallel insertion gives another mesh at every run (the
# coax's max error 0.0066-0.0085 V over four builds and 0.0107 V in one failed test run; an arm
# pose's peak field 4 002-4 026 kV/m over four), and the same inputs must give the same field
# check. Two threads mesh an arm pose in 15.6-17.4 s, one in 20.0-21.2 s.
MESH_THREADS = 1
_TET, _TRIANGLE = 4, 2  # gmsh element type ids
# Points per surface direction of a Distance field: 40 on the fine surfaces (the size there is
# what the coax test holds); 20 on coarse ones, whose sizes are 2-5 cm and whose metres of
# jacket made the field's look-ups 45 % of a scene pose's meshing at 40.
SAMPLING, SAMPLING_COARSE = 40, 20


class FieldMeshError(UserInputError):
    """gmsh cannot build the geometry or the mesh; the message names the part."""


# --- shapes ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Cylinder:
    """A right circular cylinder from p0_m to p1_m (axis end points, m) of radius_m."""

    p0_m: tuple[float, float, float]
    p1_m: tuple[float, float, float]
    radius_m: float


@dataclass(frozen=True)
class Sphere:
    centre_m: tuple[float, float, float]
    radius_m: float


@dataclass(frozen=True)
class Box:
    """An oriented box: centre (m), rotation (columns: the box's axes in the world), half sides (m).
    The identity rotation gives an axis-aligned box."""

    centre_m: tuple[float, float, float]
    half_m: tuple[float, float, float]
    rotation: tuple[tuple[float, float, float], ...] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0),
                                                        (0.0, 0.0, 1.0))


Shape = Cylinder | Sphere | Box


@dataclass(frozen=True)
class Solid:
    """A shape in the problem: `name` is its region (a material) or its electrode (conductor)."""

    shape: Shape
    name: str
    conductor: bool = False
    fine: bool = True  # its surface gets size_min_m; else sized by its distance to fine ones


@dataclass(frozen=True)
class MeshSizing(Checked):
    """Element sizes (m): fine at the solids' surfaces, coarse far from them."""

    size_min_m: float = checked(0.0035, gt(0.0), le(10.0))
    size_max_m: float = checked(0.3, gt(0.0), le(100.0))
    grow_distance_m: float = checked(2.0, gt(0.0), le(100.0))  # size_min_m -> size_max_m over this
    curvature_points: int = checked(16, ge(0), le(360))  # elements per 2π of curvature; 0 = off
    threads: int = checked(MESH_THREADS, ge(1), le(64))  # > 1: faster, not reproducible


@dataclass
class FieldMesh:
    """A conforming tetrahedral mesh: points (N, 3) m, tets (M, 4), each tet's region index into
    `regions`, and the labelled boundary triangles (K, 3) per conductor or outer-face label."""

    points_m: np.ndarray
    tets: np.ndarray
    tet_region: np.ndarray
    regions: list[str]
    boundary: dict[str, np.ndarray]
    mesh_s: float = 0.0
    sizing: MeshSizing | None = None
    notes: list[str] = field(default_factory=list)

    def region_mask(self, name: str) -> np.ndarray:
        """Mask of the tets of region `name` (all False if it has none)."""
        if name not in self.regions:
            return np.zeros(len(self.tets), dtype=bool)
        return self.tet_region == self.regions.index(name)


Classifier = Callable[[np.ndarray, np.ndarray], str]


# --- building ------------------------------------------------------------------------------


def build_mesh(domain: Shape, solids: Sequence[Solid], classify: Classifier,
               sizing: MeshSizing | None = None) -> FieldMesh:
    """Mesh `domain` (air) with `solids` in it (module docstring); `classify(centre_m, bbox_m)`
    names each face of the outer boundary (bbox as xmin, ymin, zmin, xmax, ymax, zmax)."""
    import gmsh

    sizing = sizing or MeshSizing()
    start = time.perf_counter()
    gmsh.initialize(argv=[], readConfigFiles=False, interruptible=False)
    try:
        _options(gmsh, sizing)
        gmsh.model.add("field")
        gmsh.logger.start()
        mesh = _build(gmsh, domain, solids, classify, sizing)
    finally:
        gmsh.logger.stop()
        gmsh.finalize()
    mesh.mesh_s = time.perf_counter() - start
    mesh.sizing = sizing
    return mesh


def _options(gmsh, sizing: MeshSizing) -> None:
    set_ = gmsh.option.setNumber
    set_("General.Terminal", 0)
    set_("General.Verbosity", 2)
    set_("General.NumThreads", sizing.threads)
    set_("Mesh.MaxNumThreads1D", sizing.threads)
    set_("Mesh.MaxNumThreads2D", sizing.threads)
    set_("Mesh.MaxNumThreads3D", sizing.threads)
    set_("Mesh.Algorithm3D", 10)  # HXT: the parallel Delaunay mesher, several times faster here
    set_("Mesh.MeshSizeMin", sizing.size_min_m)
    set_("Mesh.MeshSizeMax", sizing.size_max_m)
    set_("Mesh.MeshSizeFromPoints", 0)
    set_("Mesh.MeshSizeExtendFromBoundary", 0)  # the background field alone sets the sizes
    set_("Mesh.MeshSizeFromCurvature", sizing.curvature_points)
    # How exactly the 1D mesher integrates 1/size along a curve (default 1e-9): 1e-3 places
    # the nodes as well for a mesh, and took a scene pose's curves from 6.4 s to 0.7 s.
    set_("Mesh.LcIntegrationPrecision", 1e-3)
    set_("Mesh.Optimize", 1)


def _build(gmsh, domain: Shape, solids: Sequence[Solid], classify: Classifier,
           sizing: MeshSizing) -> FieldMesh:
    occ = gmsh.model.occ
    domain_tag = _add_shape(gmsh, domain, "the air domain")
    tags = [_add_shape(gmsh, s.shape, s.name) for s in solids]
    try:
        _, children = occ.fragment([(3, domain_tag)], [(3, t) for t in tags])
    except Exception as exc:  # gmsh raises a bare Exception with its last error
        raise FieldMeshError(f"gmsh cannot intersect the geometry ({_short(exc)})") from None
    occ.synchronize()
    owners: dict[int, list[int]] = {}  # piece -> inputs (-1: the domain, k: solids[k])
    for k, pieces in enumerate(children):
        for _, piece in pieces:
            owners.setdefault(piece, []).append(k - 1)
    kind = {piece: _piece_kind(src, solids) for piece, src in owners.items()}
    conductor_faces = _conductor_faces(gmsh, kind)
    face_size = _face_sizes(gmsh, owners, solids, sizing)
    drop = [(3, p) for p, k in kind.items() if k[0] in ("conductor", "outside")]
    kept = {p: k[1] for p, k in kind.items() if k[0] == "region"}
    if not kept:
        raise FieldMeshError("nothing of the air domain is left after removing the conductors")
    occ.remove(drop, recursive=False)
    occ.synchronize()
    _drop_orphans(gmsh, kept)
    labels = _label_faces(gmsh, kept, conductor_faces, classify)
    _size_field(gmsh, sizing, {f: h for f, h in face_size.items() if f in labels})
    _generate(gmsh, kept, labels, solids)
    return _extract(gmsh, kept, labels)


def _add_shape(gmsh, shape: Shape, name: str) -> int:
    """The OCC volume of one shape; a degenerate one is refused naming it."""
    occ = gmsh.model.occ
    try:
        if isinstance(shape, Cylinder):
            p0, p1 = np.asarray(shape.p0_m, float), np.asarray(shape.p1_m, float)
            d = p1 - p0
            if np.linalg.norm(d) <= 0.0 or shape.radius_m <= 0.0:
                raise ValueError("zero length or radius")
            return occ.addCylinder(*p0, *d, shape.radius_m)
        if isinstance(shape, Sphere):
            if shape.radius_m <= 0.0:
                raise ValueError("zero radius")
            return occ.addSphere(*shape.centre_m, shape.radius_m)
        half = np.asarray(shape.half_m, float)
        if (half <= 0.0).any():
            raise ValueError("a side of zero length")
        tag = occ.addBox(*(-half), *(2 * half))
        R, c = np.asarray(shape.rotation, float), np.asarray(shape.centre_m, float)
        affine = [*np.hstack([R, c[:, None]]).ravel().tolist(), 0.0, 0.0, 0.0, 1.0]
        occ.affineTransform([(3, tag)], affine)
        return tag
    except (ValueError, Exception) as exc:
        raise FieldMeshError(f"gmsh cannot build {name} ({_short(exc)})") from None


def _piece_kind(sources: list[int], solids: Sequence[Solid]) -> tuple[str, str]:
    """("conductor", name), ("region", name) or ("outside", "") for one fragment piece."""
    conductors = sorted({solids[k].name for k in sources if k >= 0 and solids[k].conductor})
    if len(conductors) > 1:
        raise FieldMeshError(f"electrodes {' and '.join(conductors)} overlap: two potentials "
                             "on one conductor (is the pose touching what it must not?)")
    if conductors:
        return "conductor", conductors[0]
    if -1 not in sources:
        return "outside", ""
    materials = [solids[k].name for k in sources if k >= 0]
    return "region", materials[-1] if materials else AIR


def _conductor_faces(gmsh, kind: dict[int, tuple[str, str]]) -> dict[int, str]:
    """Face tag -> conductor name, for every face of a conductor piece."""
    faces: dict[int, str] = {}
    for piece, (what, name) in kind.items():
        if what == "conductor":
            for _, f in gmsh.model.getBoundary([(3, piece)], oriented=False):
                faces[abs(f)] = name
    return faces


def _drop_orphans(gmsh, kept: dict[int, str]) -> None:
    """Remove faces no kept volume uses (of conductors outside the air): they would be meshed."""
    used = {abs(f) for p in kept for _, f in gmsh.model.getBoundary([(3, p)], oriented=False)}
    orphans = [(2, s) for _, s in gmsh.model.getEntities(2) if s not in used]
    if orphans:
        gmsh.model.occ.remove(orphans, recursive=True)
        gmsh.model.occ.synchronize()


def _label_faces(gmsh, kept: dict[int, str], conductor_faces: dict[int, str],
                 classify: Classifier) -> dict[int, str | None]:
    """Each face of the kept volumes: its conductor, its outer label, or None (an interface)."""
    count: dict[int, int] = {}
    for p in kept:
        for _, f in gmsh.model.getBoundary([(3, p)], oriented=False):
            count[abs(f)] = count.get(abs(f), 0) + 1
    labels: dict[int, str | None] = {}
    for f, n in count.items():
        if f in conductor_faces:
            labels[f] = conductor_faces[f]
        elif n == 1:
            centre = np.asarray(gmsh.model.occ.getCenterOfMass(2, f))
            labels[f] = classify(centre, np.asarray(gmsh.model.getBoundingBox(2, f)))
        else:
            labels[f] = None
    return labels


def _face_sizes(gmsh, owners: dict[int, list[int]], solids: Sequence[Solid],
                sizing: MeshSizing) -> dict[int, float]:
    """Each face of a solid's piece (taken before conductors are removed) with the element size
    on it: `size_min_m` if a `fine` solid made the piece, else the smallest curvature size of
    the solids that did."""
    sizes: dict[int, float] = {}
    for piece, src in owners.items():
        made = [solids[k] for k in src if k >= 0]
        if not made:
            continue
        h = min(_surface_size(s, sizing) for s in made)
        for _, f in gmsh.model.getBoundary([(3, piece)], oriented=False):
            sizes[abs(f)] = min(h, sizes.get(abs(f), h))
    return sizes


def _surface_size(solid: Solid, sizing: MeshSizing) -> float:
    """`size_min_m` on a fine solid; on another, 2πR/curvature_points of its rounded surface
    (the curvature sizing sets that on the surface anyway) within [size_min_m, size_max_m]."""
    radius = getattr(solid.shape, "radius_m", None)
    if solid.fine or radius is None or sizing.curvature_points == 0:
        return sizing.size_min_m if solid.fine else sizing.size_max_m
    return float(np.clip(2 * math.pi * radius / sizing.curvature_points, sizing.size_min_m,
                         sizing.size_max_m))


def _size_field(gmsh, sizing: MeshSizing, face_size: dict[int, float]) -> None:
    """The background size: from each face's size, growing at one rate, (size_max_m −
    size_min_m) / grow_distance_m, to size_max_m: one Distance + Threshold per surface size,
    their minimum. The volume next to a coarse surface must be as coarse as it, not coarser
    (big tetrahedra on small triangles are slivers: HXT then spent 97 % of 200 s failing to
    improve 86 k of them), and no finer (that is the fine mesh everywhere again)."""
    fields = gmsh.model.mesh.field
    by_size: dict[float, list[int]] = {}
    for f, h in face_size.items():
        by_size.setdefault(h, []).append(f)
    rate = (sizing.size_max_m - sizing.size_min_m) / sizing.grow_distance_m
    thresholds = []
    for h, faces in sorted(by_size.items()):
        if h >= sizing.size_max_m:
            continue
        dist = fields.add("Distance")
        fields.setNumbers(dist, "SurfacesList", sorted(faces))
        fields.setNumber(dist, "Sampling", SAMPLING if h <= sizing.size_min_m else SAMPLING_COARSE)
        thr = fields.add("Threshold")
        fields.setNumber(thr, "InField", dist)
        fields.setNumber(thr, "SizeMin", h)
        fields.setNumber(thr, "SizeMax", sizing.size_max_m)
        fields.setNumber(thr, "DistMin", 0.0)
        fields.setNumber(thr, "DistMax", (sizing.size_max_m - h) / rate)
        thresholds.append(thr)
    if not thresholds:
        return
    background = thresholds[0]
    if len(thresholds) > 1:
        background = fields.add("Min")
        fields.setNumbers(background, "FieldsList", thresholds)
    fields.setAsBackgroundMesh(background)


def _generate(gmsh, kept: dict[int, str], labels: dict[int, str | None],
              solids: Sequence[Solid]) -> None:
    for name in sorted(set(kept.values())):
        gmsh.model.addPhysicalGroup(3, [p for p, n in kept.items() if n == name], name=name)
    try:
        gmsh.model.mesh.generate(3)
    except Exception as exc:
        raise FieldMeshError(f"gmsh cannot mesh {_culprit(gmsh, exc, kept, labels)} "
                             f"({_short(exc)})") from None


def _culprit(gmsh, exc: Exception, kept: dict[int, str], labels: dict[int, str | None]) -> str:
    """The part a gmsh error names (by surface or volume tag), as the caller named it."""
    text = " ".join(gmsh.logger.get()[-20:]) + " " + str(exc)
    for pattern, table in ((r"[Ss]urface (\d+)", labels), (r"[Vv]olume (\d+)", kept)):
        for tag in re.findall(pattern, text):
            name = table.get(int(tag))
            if name:
                return f"the surface of {name}" if table is labels else f"the {name} region"
    return "the geometry"


def _short(exc: Exception) -> str:
    return str(exc).strip().splitlines()[-1][:200] if str(exc).strip() else type(exc).__name__


def _extract(gmsh, kept: dict[int, str], labels: dict[int, str | None]) -> FieldMesh:
    tags, coords, _ = gmsh.model.mesh.getNodes()
    index = np.full(int(tags.max()) + 1, -1, dtype=np.int64)
    index[tags.astype(np.int64)] = np.arange(len(tags))
    points = coords.reshape(-1, 3)
    regions = sorted(set(kept.values()), key=lambda n: (n != AIR, n))
    tets, owner = [], []
    for piece, name in kept.items():
        nodes = _elements(gmsh, 3, piece, _TET, 4)
        tets.append(index[nodes])
        owner.append(np.full(len(nodes), regions.index(name)))
    boundary: dict[str, list[np.ndarray]] = {}
    for face, label in labels.items():
        if label is not None:
            boundary.setdefault(label, []).append(index[_elements(gmsh, 2, face, _TRIANGLE, 3)])
    t = np.vstack(tets)
    used, inverse = np.unique(t, return_inverse=True)  # drop nodes of removed parts
    renumber = np.full(len(points), -1, dtype=np.int64)
    renumber[used] = np.arange(len(used))
    faces = {k: renumber[np.vstack(v)] for k, v in boundary.items()}
    if any((f < 0).any() for f in faces.values()):
        raise FieldMeshError("gmsh returned boundary triangles off the volume mesh")
    return FieldMesh(points[used], inverse.reshape(t.shape), np.concatenate(owner), regions, faces)


def _elements(gmsh, dim: int, tag: int, etype: int, nper: int) -> np.ndarray:
    types, _, nodes = gmsh.model.mesh.getElements(dim, tag)
    for t, n in zip(types, nodes, strict=True):
        if t == etype:
            return n.astype(np.int64).reshape(-1, nper)
    return np.zeros((0, nper), dtype=np.int64)


# --- helpers for callers --------------------------------------------------------------------


def box_face_classifier(lo_m: np.ndarray, hi_m: np.ndarray, labels: dict[str, str],
                        tol_m: float = 1e-6) -> Classifier:
    """A classifier for an axis-aligned box domain: a face on the plane x = lo is "-x", etc.;
    `labels` maps those six names to the label to give ("wall", "open", "symmetry")."""

    def classify(centre: np.ndarray, bbox: np.ndarray) -> str:
        for axis, letter in enumerate("xyz"):
            flat = abs(bbox[3 + axis] - bbox[axis]) <= tol_m * 10 + 1e-9
            if flat and abs(centre[axis] - lo_m[axis]) <= tol_m + 1e-9 * max(1.0, abs(lo_m[axis])):
                return labels[f"-{letter}"]
            if flat and abs(centre[axis] - hi_m[axis]) <= tol_m + 1e-9 * max(1.0, abs(hi_m[axis])):
                return labels[f"+{letter}"]
        return labels.get("other", "outer")

    return classify
