"""A conservative numpy screen in front of the exact coal collision check: link spheres against
distance fields of the cropped scene, capsules for self pairs, coal for whatever it cannot clear.

Spheres. Every robot geometry is replaced by spheres whose union contains it, built from its
`robot.shapes.bounding_cylinder` (radius r, half-length h about an axis, swept by ρ). Across the
axis, the disc of radius r is covered by its centre alone (planar radius t = r), or, when r
exceeds `cell_m`, by the centres c_j of the k × k squares of side 2r/k tiling [−r, r]² that meet
the disc (t = √2 r/k, half a square's diagonal; k ≤ 3). Along it, n = ⌈h / (t + ρ)⌉ slabs of
half-thickness s = h/n are centred at u_i = −h + (2i + 1) s, so every u ∈ [−h, h] lies within s of
some u_i. A point of the cylinder is then within √(s² + t²) of a centre (u_i, c_j), and a point
of the swept shape within R = √(s² + t²) + ρ: the balls of radius R about those centres cover it.
Centres are fixed to the geometry's joint and placed by `BatchKinematics` for a whole batch.

Fields. Per carrier pose, a grid (spacing `spacing_m`) over the cube of half-side
`CollisionWorld.reach_m` about the base origin, in the base frame, holds f = min(d, cap) for the
distance d to the structure and, separately, to the cables. The structure is the coal object
the world checks at that pose: for a mesh (coal tests its triangles) f is exact, the minimum of
the in-projection plane distances of the faces and the distances to the edges (`mesh_field`);
for an OcTree it is the distance to the nearest leaf centre less half that leaf's diagonal. The
cables are capsules holding every listed cable's tube mesh (`cable_capsules`). In each case
f(n) ≤ d(n), exactly or from below.

Lower bound. d is 1-Lipschitz, so for a sphere centre x and any grid node n (the nearest one,
clamped into the grid), d(x) ≥ d(n) − |x − n| ≥ f(n) − |x − n|. A geometry keeps its margin m to a
scene part if d(x) > R + m for each of its spheres; the two fields and their margins (the probe
link's to cables is smaller) enter as one slack field min(f_s − m_s, f_c − m_c) per margin pair.
A state's scene pairs are clear if every sphere has f(n) − m − R − `SLACK_M` > |x − n| (SLACK_M
absorbs float32 rounding and coal's tolerance); cap = R_max + m_max + spacing is enough for a
capped node to clear any sphere near it, so no value above cap is ever needed. Spheres on the
base joint never move: coal checks those geometries once per pose (`base_collides`).

Verdict. A state is FREE if every sphere clears the scene and every self pair's capsules are
farther apart than their radii and the pair's margin (`SelfScreen`). Otherwise coal checks the
pairs the screen could not clear, and only those (`CollisionWorld.collides_pairs`): the pairs of
each geometry with a sphere that failed against the scene parts, and each self pair that failed.
A state collides iff one of its pairs does, and the other pairs are proved clear, so
`FastCollisionTerm` gives coal's verdict on every state; one pair costs coal about 7 µs against
about 50 µs for all 41 of the paper arm in `rect`.

Compiled. With the planner's state kernel (`plan.validity.StateKernel`) the kernel writes the
joint poses and `screen.c` does the rest in one C loop (`fast_collision_compiled`): the same
bounds in double precision, plus the other corners of a sphere's grid cell where the nearest
node does not clear it (each corner's bound holds as the nearest node's does; near a surface the
best of them is tighter), and segment distances only for self pairs whose bounding spheres meet.
"""

from __future__ import annotations

import itertools
import math
from collections import OrderedDict
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin
from scipy.spatial import cKDTree

from tendonplan.plan.fast_collision_compiled import CompiledScreen, ScreenLayout, pose_outputs, screen_rows
from tendonplan.plan.validity import CollisionTerm, CompiledOutputs, StateBatch
from tendonplan.robot.batch import BatchState, cross
from tendonplan.robot.selfcollision import (
    _capsule_bound,
    coal_transform,
    segment_distances,
)
from tendonplan.robot.shapes import BoundingCylinder, bounding_cylinder
from tendonplan.robot.symbolic import RobotExpressions
from tendonplan.scene.cables import Cable, tube
from tendonplan.scene.collision import CarrierPose, CollisionWorld

SPACING_M = 0.02
CELL_M = 0.03  # planar cover radius aimed at; thin links (radius below it) use their axis
MAX_SQUARES = 3  # across a fat link's bounding cylinder, itself loose: finer buys little
SLACK_M = 1e-5  # float32 rounding (1e-7 m per value) and coal's tolerance: far below any gap
FIELD_EDGE_M = 0.25  # segments are cut to this: their grid boxes stay close to them
INSIDE_TOL_M = 1e-9  # a node projecting this close outside a face still takes its plane distance
COPLANAR_TOL = 1e-9  # |n1 × n2| of two faces counted as one plane
PAIR_CHUNK = 1 << 16  # (node, primitive) pairs evaluated per numpy block: stays in cache
CHUNK = 2048  # states per screen block: its (3, spheres, states) arrays stay in cache
POSES_CACHED = 4


# --- sphere model ---------------------------------------------------------------------------


@dataclass(frozen=True)
class SphereModel:
    """Spheres covering every robot geometry (module docstring), fixed to the geometry's joint."""

    geometry: np.ndarray  # (S,) robot geometry index
    joint: np.ndarray  # (S,) joint index
    centre: np.ndarray  # (S, 3) in the joint frame
    radius: np.ndarray  # (S,)


def cover_cylinder(cyl: BoundingCylinder, cell_m: float) -> tuple[np.ndarray, float]:
    """Centres (M, 3) in the shape frame and the common radius of spheres covering `cyl`: a
    k × k square cover across (k ≤ MAX_SQUARES; k = 1 is the axis alone) and axial slabs no
    thicker than t + ρ, so that R ≤ √2 (t + ρ)."""
    r = cyl.radius
    k = 1 if r <= cell_m else min(math.ceil(math.sqrt(2.0) * r / cell_m), MAX_SQUARES)
    t = r if k == 1 else math.sqrt(2.0) * r / k
    if k == 1:
        planar = np.zeros((1, 2))
    else:
        c = -r + (np.arange(k) + 0.5) * (2.0 * r / k)
        planar = np.stack(np.meshgrid(c, c, indexing="ij"), -1).reshape(-1, 2)
        # Keep the squares that meet the disc: their nearest point to the axis is within r.
        nearest = np.maximum(np.abs(planar) - r / k, 0.0)
        planar = planar[np.hypot(nearest[:, 0], nearest[:, 1]) <= r]
    across = t + cyl.sweep  # a capsule (r = 0) is as thick as its sweep
    n = max(1, math.ceil(cyl.half_length / (across if across > 0.0 else cell_m)))
    s = cyl.half_length / n
    u = -cyl.half_length + (2.0 * np.arange(n) + 1.0) * s
    e1, e2 = _normal_pair(cyl.axis)
    centres = (cyl.centre + u[:, None, None] * cyl.axis + planar[None, :, :1] * e1
               + planar[None, :, 1:] * e2).reshape(-1, 3)
    return centres, math.hypot(s, t) + cyl.sweep


def _normal_pair(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors completing `axis` to an orthonormal frame."""
    e1 = np.cross(axis, np.eye(3)[int(np.argmin(np.abs(axis)))])
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(axis, e1)


def sphere_model(collision_model: pin.GeometryModel, cell_m: float = CELL_M) -> SphereModel:
    """Cover each geometry's bounding cylinder with spheres, placed in its joint's frame."""
    parts = []
    for g, obj in enumerate(collision_model.geometryObjects):
        local, radius = cover_cylinder(bounding_cylinder(obj.geometry), cell_m)
        M = obj.placement
        parts.append((g, obj.parentJoint, local @ M.rotation.T + M.translation, radius))
    return SphereModel(np.concatenate([np.full(len(c), g) for g, _, c, _ in parts]),
                       np.concatenate([np.full(len(c), j) for _, j, c, _ in parts]),
                       np.concatenate([c for _, _, c, _ in parts]),
                       np.concatenate([np.full(len(c), r) for _, _, c, r in parts]))


# --- distance fields ------------------------------------------------------------------------


@dataclass(frozen=True)
class Grid:
    """Nodes origin + i·spacing, i ∈ [0, shape) per axis, in the base frame."""

    origin: np.ndarray
    spacing: float
    shape: tuple[int, int, int]

    @classmethod
    def cube(cls, half_side: float, spacing: float) -> Grid:
        n = math.ceil(2.0 * half_side / spacing) + 1
        return cls(np.full(3, -half_side), spacing, (n, n, n))

    @property
    def size(self) -> int:
        return self.shape[0] * self.shape[1] * self.shape[2]

    def nodes(self, index: np.ndarray) -> np.ndarray:
        return self.origin + index * self.spacing

    def flat(self, ix: np.ndarray, iy: np.ndarray, iz: np.ndarray) -> np.ndarray:
        return (ix * self.shape[1] + iy) * self.shape[2] + iz

    def nearest(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Flat index of a grid node next to each point X (3, ...) and the squared distance from
        the point to it. Indices are clamped into the grid (any node gives a valid bound); a
        non-finite point gets a NaN distance, which clears nothing."""
        shape = (3,) + (1,) * (X.ndim - 1)
        u = (X - self.origin.reshape(shape).astype(X.dtype)) * X.dtype.type(1.0 / self.spacing)
        with np.errstate(invalid="ignore"):
            i = (u + X.dtype.type(0.5)).astype(np.intp)
        np.clip(i, 0, (np.array(self.shape) - 1).reshape(shape), out=i)
        u -= i
        gap2 = np.einsum("i...,i...->...", u, u) * X.dtype.type(self.spacing**2)
        return self.flat(*i), gap2


def _expand(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(item, k) for every k < counts[item], item by item."""
    item = np.repeat(np.arange(len(counts)), counts)
    return item, np.arange(len(item)) - np.repeat(np.cumsum(counts) - counts, counts)


def _blocks(pairs: np.ndarray) -> Iterator[slice]:
    """Consecutive items holding about PAIR_CHUNK (node, item) pairs each: small enough for the
    block's arrays to stay in cache."""
    ends = np.cumsum(pairs)
    start = 0
    while start < len(pairs):
        stop = max(start + 1, int(np.searchsorted(ends, ends[start] - pairs[start] + PAIR_CHUNK)))
        yield slice(start, stop)
        start = stop


def _index_range(grid: Grid, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First and last node index per axis (clamped into the grid) of the boxes [lo, hi] (M, 3)."""
    first = np.maximum(np.ceil((lo - grid.origin) / grid.spacing).astype(np.intp), 0)
    last = np.minimum(np.floor((hi - grid.origin) / grid.spacing).astype(np.intp), np.array(grid.shape) - 1)
    return first, last


def _node_blocks(grid: Grid, lo: np.ndarray, hi: np.ndarray) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """(item, node index (N, 3)) for every grid node in each item's box [lo, hi] (M, 3)."""
    first, last = _index_range(grid, lo, hi)
    counts = np.maximum(last - first + 1, 0)
    for sl in _blocks(counts.prod(axis=1)):
        item, local = _expand(counts[sl].prod(axis=1))
        item += sl.start
        cy, cz = counts[item, 1], counts[item, 2]
        yield item, first[item] + np.stack([local // (cy * cz), (local // cz) % cy, local % cz], axis=1)


def _dot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.einsum("ni,ni->n", u, v)


def _point_segment(ap: np.ndarray, ab: np.ndarray) -> np.ndarray:
    """Distance of the points a + ap to the segments a → a + ab, row by row (N, 3); ab = 0 allowed."""
    denom = _dot(ab, ab)
    t = np.clip(_dot(ap, ab) / np.where(denom > 0.0, denom, 1.0), 0.0, 1.0)
    gap = ap - t[:, None] * ab
    return np.sqrt(_dot(gap, gap))


def pieces(a: np.ndarray, b: np.ndarray, piece_m: float = FIELD_EDGE_M
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Segments a → b (M, 3) cut into pieces of at most piece_m, so that the grid boxes of
    oblique ones stay close to them: (starts, ends, the segment of each piece)."""
    n = np.maximum(np.ceil(np.linalg.norm(b - a, axis=1) / piece_m).astype(np.intp), 1)
    seg = np.repeat(np.arange(len(a)), n)
    k = (np.arange(len(seg)) - np.repeat(np.cumsum(n) - n, n))[:, None]
    step = ((b - a) / n[:, None])[seg]
    return a[seg] + k * step, a[seg] + (k + 1) * step, seg


def segments_into(field: np.ndarray, grid: Grid, a: np.ndarray, b: np.ndarray, radius: np.ndarray,
                  cap: float) -> None:
    """field = min(field, distance to the segments a → b (M, 3) less their radii (M,)) at every
    node within cap of one; other nodes already hold at most cap."""
    pad = (radius + cap)[:, None]
    for k, index in _node_blocks(grid, np.minimum(a, b) - pad, np.maximum(a, b) + pad):
        p = grid.nodes(index)
        np.minimum.at(field, grid.flat(*index.T), _point_segment(p - a[k], b[k] - a[k]) - radius[k])


def faces_into(field: np.ndarray, grid: Grid, tri: np.ndarray, cap: float) -> None:
    """field = min(field, distance to the plane of each triangle) at the nodes within cap of the
    plane that project inside the triangle: there that is the distance to it.

    Per face, the grid's columns along the axis w nearest its normal are cut to the interval of
    w where the node lies within cap of the plane and on the inner side of all three edges
    (each condition is linear in w), so only those nodes are visited. The edge conditions are
    relaxed by INSIDE_TOL_M against rounding: a plane distance never exceeds the distance to the
    triangle, so extra nodes are harmless and none on a shared edge is lost.
    """
    unit = _unit(cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]))
    first, last = _index_range(grid, tri.min(axis=1) - cap, tri.max(axis=1) + cap)
    keep = unit.any(axis=1) & (last >= first).all(axis=1)  # a degenerate face is its edges
    tri, unit, first, last = tri[keep], unit[keep], first[keep], last[keep]
    faces = _FaceColumns(tri, unit, cap, first, last)
    for sl in _blocks(faces.columns * 4):  # a column holds a few of the face's nodes on average
        f, index = faces.nodes(grid, sl)
        d = np.abs(_dot(grid.nodes(index) - tri[f, 0], unit[f]))
        np.minimum.at(field, grid.flat(*index.T), d)


class _FaceColumns:
    """Each face's grid columns along the axis w nearest its normal, with its five half-spaces
    m · x ≥ h (two bound the slab within cap of the plane, three the edges) split into the
    column's coordinates u, v and its height w."""

    def __init__(self, tri: np.ndarray, unit: np.ndarray, cap: float, first: np.ndarray,
                 last: np.ndarray) -> None:
        a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
        inward = [_unit(cross(unit, e)) for e in (b - a, c - b, a - c)]
        m = np.stack([unit, -unit, *inward], axis=1)  # (F, 5, 3)
        self.h = np.stack([_dot(unit, a) - cap, -_dot(unit, a) - cap,
                           *(_dot(n, v) - INSIDE_TOL_M for n, v in zip(inward, (a, b, c), strict=True))], 1)
        w = np.argmax(np.abs(unit), axis=1)
        self.axes = np.stack([(w + 1) % 3, (w + 2) % 3, w], axis=1)  # u, v, w per face
        self.m = np.take_along_axis(m, self.axes[:, None, :], axis=2)  # (F, 5, 3) in u, v, w
        self.first = np.take_along_axis(first, self.axes, axis=1)
        self.last = np.take_along_axis(last, self.axes, axis=1)
        span = self.last - self.first + 1
        self.span_v = span[:, 1]
        self.columns = span[:, 0] * span[:, 1]

    def nodes(self, grid: Grid, faces: slice) -> tuple[np.ndarray, np.ndarray]:
        """(face, node index (N, 3)) of the nodes meeting all five half-spaces, faces `faces`."""
        f, local = _expand(self.columns[faces])
        f += faces.start
        iu = self.first[f, 0] + local // self.span_v[f]
        iv = self.first[f, 1] + local % self.span_v[f]
        axes = self.axes[f]
        xu = grid.origin[axes[:, 0]] + iu * grid.spacing
        xv = grid.origin[axes[:, 1]] + iv * grid.spacing
        m = self.m[f]
        rest = self.h[f] - m[:, :, 0] * xu[:, None] - m[:, :, 1] * xv[:, None]  # m_w x_w ≥ rest
        slope = m[:, :, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            bound = rest / slope
        lo = np.where(slope > 0.0, bound, -np.inf).max(axis=1)
        hi = np.where(slope < 0.0, bound, np.inf).min(axis=1)
        # A half-space with m_w = 0 holds on the whole column or nowhere on it.
        hi[((slope == 0.0) & (rest > 0.0)).any(axis=1)] = -np.inf
        o_w = grid.origin[axes[:, 2]]
        lo_i = np.maximum(np.ceil((np.maximum(lo, o_w - 1.0) - o_w) / grid.spacing), self.first[f, 2])
        hi_i = np.minimum(np.floor((np.maximum(hi, o_w - 1.0) - o_w) / grid.spacing), self.last[f, 2])
        col, k = _expand(np.maximum(hi_i - lo_i + 1, 0).astype(np.intp))
        index = np.empty((len(col), 3), np.intp)
        rows = np.arange(len(col))
        for j, value in enumerate((iu[col], iv[col], lo_i[col].astype(np.intp) + k)):
            index[rows, axes[col, j]] = value
        return f[col], index


def _unit(v: np.ndarray) -> np.ndarray:
    """Rows of v scaled to length 1 (zero rows stay zero)."""
    length = np.linalg.norm(v, axis=1, keepdims=True)
    return np.divide(v, length, out=np.zeros_like(v), where=length > 0.0)


def mesh_edges(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """The mesh's edges (E, 2) less those inside a flat region: shared by exactly two coplanar
    faces on opposite sides of it.

    The nearest point of a mesh lies inside a face (the node projects there), or on an edge
    or a vertex. Near a point of a flat edge, or a vertex all of whose edges are flat, the two
    faces cover the plane, so the node projects into one of them: those edges add nothing.
    """
    tri = vertices[faces]
    normal = _unit(cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]))
    # Each face's three edges as (vertex, vertex, face, opposite vertex).
    ends = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    opposite = faces[:, [2, 0, 1]].reshape(-1)
    face = np.repeat(np.arange(len(faces)), 3)
    edges, inverse, count = np.unique(ends, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    flat = np.zeros(len(edges), bool)
    two = np.flatnonzero(count[inverse] == 2)
    two = two[np.argsort(inverse[two], kind="stable")].reshape(-1, 2)  # the two faces of each
    f1, f2 = face[two[:, 0]], face[two[:, 1]]
    e = edges[inverse[two[:, 0]]]
    a, b = vertices[e[:, 0]], vertices[e[:, 1]]
    across = cross(normal[f1], b - a)  # in the plane, perpendicular to the edge
    side1 = _dot(vertices[opposite[two[:, 0]]] - a, across)
    side2 = _dot(vertices[opposite[two[:, 1]]] - a, across)
    coplanar = (np.linalg.norm(cross(normal[f1], normal[f2]), axis=1) < COPLANAR_TOL) & \
        normal[f1].any(axis=1) & normal[f2].any(axis=1)
    flat[inverse[two[:, 0]]] = coplanar & (side1 * side2 < 0.0)
    return edges[~flat]


def mesh_field(grid: Grid, vertices: np.ndarray, faces: np.ndarray, cap: float) -> np.ndarray:
    """min(distance to the triangle mesh, cap) at every node, exact (module docstring): the
    minimum over the faces' in-projection plane distances and the non-flat edges' distances
    (`mesh_edges`)."""
    field = np.full(grid.size, cap)
    faces_into(field, grid, vertices[faces], cap)
    edges = mesh_edges(vertices, faces)
    a, b, _ = pieces(vertices[edges[:, 0]], vertices[edges[:, 1]])
    segments_into(field, grid, a, b, np.zeros(len(a)), cap)
    return field


def cable_capsules(cables: Sequence[Cable]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Capsules (a, b, radius) in the scene frame containing the cables' collision mesh.

    Each tube (a cable body or a joint sleeve) is meshed as `scene.cables.tube` meshes it for the
    world; every triangle is assigned the centre-line segment nearest to all three of its
    vertices, and the tube's radius is the largest such vertex distance: a capsule is convex, so
    each triangle lies in the capsule of its segment.
    """
    parts = []
    for cable in cables:
        for xyz, r in cable.tubes():
            mesh = tube(xyz, r)
            v = np.asarray(mesh.vertices)
            # dist[v, s]: vertex v to segment s.
            dist = np.stack([_point_segment(v - s0, np.broadcast_to(s1 - s0, v.shape))
                             for s0, s1 in itertools.pairwise(xyz)], axis=1)
            radius = float(dist[np.asarray(mesh.faces)].max(axis=1).min(axis=1).max())
            parts.append((xyz[:-1], xyz[1:], np.full(len(xyz) - 1, radius)))
    if not parts:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
    a, b, radius = (np.concatenate([p[i] for p in parts]) for i in range(3))
    return a, b, radius


def box_field(grid: Grid, centres: np.ndarray, sizes: np.ndarray, cap: float) -> np.ndarray:
    """min(distance to the nearest box centre − half its diagonal, cap) at every node: below the
    distance to the union of the cubes (centres (B, 3), edge lengths (B,))."""
    field = np.full(grid.size, cap)
    nodes = grid.nodes(np.stack(np.unravel_index(np.arange(grid.size), grid.shape), axis=1))
    for size in np.unique(sizes):  # one tree per leaf size (pruned octree nodes are larger)
        half_diag = math.sqrt(3.0) / 2.0 * float(size)
        d, _ = cKDTree(centres[sizes == size]).query(nodes, distance_upper_bound=cap + half_diag,
                                                     workers=-1)
        np.minimum(field, d - half_diag, out=field)  # inf (nothing within reach) leaves cap
    return field


def structure_field(grid: Grid, obj: pin.GeometryObject, cap: float) -> np.ndarray:
    """The field of the world's structure object (a BVH mesh or an OcTree) at its placement."""
    shape, M = obj.geometry, obj.placement
    if isinstance(shape, coal.OcTree):
        boxes = np.array([list(b) for b in shape.toBoxes()]).reshape(-1, 6)
        return box_field(grid, boxes[:, :3] @ M.rotation.T + M.translation, boxes[:, 3], cap)
    if not isinstance(shape, coal.BVHModelBase):
        raise TypeError(f"no distance field for a scene object of type {type(shape).__name__}")
    faces = np.array([[t[0], t[1], t[2]] for t in map(shape.tri_indices, range(shape.num_tris))],
                     dtype=np.intp).reshape(-1, 3)
    vertices = np.asarray(shape.vertices(), float) @ M.rotation.T + M.translation
    return mesh_field(grid, vertices, faces, cap)


def cables_field(grid: Grid, cables: Sequence[Cable], base_T_scene: pin.SE3, cap: float) -> np.ndarray:
    """The field of every listed cable (a superset of the world's cropped cables object)."""
    a, b, radius = cable_capsules(cables)
    R, t = base_T_scene.rotation, base_T_scene.translation
    a, b, seg = pieces(a @ R.T + t, b @ R.T + t)
    field = np.full(grid.size, cap)
    segments_into(field, grid, a, b, radius[seg], cap)
    return field


# --- the screen at one carrier pose ---------------------------------------------------------


def base_collides(world: CollisionWorld) -> bool:
    """Whether a geometry on the base joint (which no q moves) is within its margin of the
    scene: coal's exact verdict, once per pose; if so every state collides."""
    for (i, j), margin, active in zip(world.pairs, world.margins, world.geom_data.activeCollisionPairs,
                                      strict=True):
        g = world.geom.geometryObjects[i]
        if j in (world.structure_id, world.cables_id) and active and g.parentJoint == 0:
            scene = world.geom.geometryObjects[j]
            request = coal.CollisionRequest()
            request.security_margin = margin
            if coal.collide(g.geometry, coal_transform(g.placement), scene.geometry,
                            coal_transform(scene.placement), request, coal.CollisionResult()):
                return True
    return False


def scene_margins(world: CollisionWorld) -> np.ndarray:
    """(G, 2) per robot geometry its margin to the structure and to the cables; inf where the
    world tests no such pair (an object absent at this pose deactivates its pairs)."""
    out = np.full((len(world.link_of), 2), np.inf)
    column = {world.structure_id: 0, world.cables_id: 1}
    for (i, j), margin, active in zip(world.pairs, world.margins,
                                      world.geom_data.activeCollisionPairs, strict=True):
        if j in column and active:
            out[i, column[j]] = margin
    return out


PARTS = 2  # scene parts with a field: the structure, then the cables


class PoseScreen:
    """The slack fields of one carrier pose (module docstring): per scene part, one per margin.

    The parts are kept apart so that a sphere that fails against one of them sends only that
    part's pair to coal."""

    def __init__(self, world: CollisionWorld, spheres: SphereModel, grid: Grid) -> None:
        margins = scene_margins(world)
        # A capped node must still clear the largest sphere with its margin from anywhere within
        # √3/2 spacing of it (its nearest points): a spacing's worth is enough.
        largest = margins[np.isfinite(margins)].max(initial=0.0)
        self.cap = float(spheres.radius.max() + largest + grid.spacing)
        self.grid = grid
        fields = [self._field(world, k) for k in (world.structure_id, world.cables_id)]
        # One flat array of every (part, margin class) field; offset[part, sphere] is where the
        # sphere's field for that part starts. Rounding to float32 may raise a value by half an
        # ulp (1e-8 m); SLACK_M absorbs it.
        slack, self.offset = [], np.zeros((PARTS, len(spheres.radius)), np.intp)
        for part, f in enumerate(fields):
            classes, klass = np.unique(margins[spheres.geometry, part], return_inverse=True)
            self.offset[part] = (len(slack) + klass.ravel()) * self.grid.size
            slack.extend(self._slack(f, m) for m in classes)
        self.slack = np.concatenate(slack).astype(np.float32)
        self.radius = (spheres.radius + SLACK_M).astype(np.float32)
        self._which: np.ndarray | None = None
        self._terms: tuple[np.ndarray, np.ndarray] = (self.offset[:, :0, None], self.radius[:0, None])
        self.base_collides = base_collides(world)
        self.compiled: CompiledScreen | None = None  # screen.c over these fields, made on first use

    def _field(self, world: CollisionWorld, k: int) -> np.ndarray | None:
        """The field of scene object k, or None when the world tests nothing against it here."""
        if not any(active and j == k for (_, j), active
                   in zip(world.pairs, world.geom_data.activeCollisionPairs, strict=True)):
            return None
        obj = world.geom.geometryObjects[k]
        if k == world.cables_id:
            return cables_field(self.grid, world.scene.cables, obj.placement, self.cap)
        return structure_field(self.grid, obj, self.cap)

    def _slack(self, f: np.ndarray | None, margin: float) -> np.ndarray:
        """field − margin; +inf where the part constrains nothing (no field, or no such pair)."""
        if f is None or not np.isfinite(margin):
            return np.full(self.grid.size, np.inf)
        return f - margin

    def clear(self, X: np.ndarray, which: np.ndarray) -> np.ndarray:
        """Whether each sphere `which` (S,) at centres X (3, S, K) provably keeps its margin to
        each scene part (PARTS, S, K): slack(n) − R > |x − n|, compared squared."""
        return self.clear_at(*self.grid.nearest(X), which)

    def clear_at(self, flat: np.ndarray, gap2: np.ndarray, which: np.ndarray) -> np.ndarray:
        """The same from each centre's nearest node `flat` (S, K) and squared distance to it."""
        offset, radius = self._sphere_terms(which)
        room = self.slack[flat + offset] - radius
        return (room > 0.0) & (room * room > gap2)

    def _sphere_terms(self, which: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(offsets (PARTS, S, 1), radii (S, 1)) of the spheres `which`, kept for the last `which`
        (a term always asks about its moving spheres)."""
        if self._which is not which:
            self._which, self._terms = which, (self.offset[:, which, None], self.radius[which, None])
        return self._terms


# --- points on joints, self pairs ----------------------------------------------------------


class JointPoints:
    """Points fixed to joints, placed for a block of states at once, in `order` (grouped by joint,
    so each joint's points fill one slice); `position[k]` is where point k lands."""

    def __init__(self, joint: np.ndarray, local: np.ndarray) -> None:
        self.order = np.argsort(joint, kind="stable")
        self.position = np.argsort(self.order)
        self.joint, self.local = joint[self.order], np.asarray(local, float)[self.order]
        cuts = np.flatnonzero(np.diff(joint[self.order])) + 1
        # Per joint: its slice of the output and its points (m, 3) in float32.
        self.groups = [(int(joint[self.order[a]]), slice(int(a), int(b)),
                        local[self.order[a:b]].astype(np.float32))
                       for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(joint)], strict=True)]

    def place(self, st: BatchState, rows: slice) -> np.ndarray:
        """Base-frame positions (3, M, K) for the states `rows` of `st`, in float32: a block's
        arithmetic stays in cache and its rounding (1e-7 m) lies far inside SLACK_M."""
        K = rows.stop - rows.start
        X = np.empty((3, len(self.order), K), np.float32)
        for j, out, C in self.groups:
            if j == 0:  # the universe: the base frame itself
                X[:, out, :] = C.T[:, :, None]
                continue
            R = st.R[j][rows].reshape(K, 9).T.astype(np.float32)  # (9, K): row a of R is 3a..3a+2
            p = st.p[j][rows].T.astype(np.float32)
            for a in range(3):
                np.add(C @ R[3 * a : 3 * a + 3], p[a], out=X[a, out, :])
        return X


class SelfScreen:
    """The world's self pairs as capsules (hulls of the bounding cylinders) with their margins:
    a pair is clear when the capsules' bounding spheres, or else their segments, are farther
    apart than the radii and the margin. `collides_many` is coal's exact check of these pairs
    alone, for states whose scene pairs are already cleared."""

    def __init__(self, world: CollisionWorld) -> None:
        pairs = [(i, j, m) for (i, j), m in zip(world.pairs, world.margins, strict=True)
                 if j < world.structure_id]
        self.pair_ids = np.array([k for k, (_, j) in enumerate(world.pairs) if j < world.structure_id], int)
        self.first = np.array([i for i, _, _ in pairs], int)
        self.second = np.array([j for _, j, _ in pairs], int)
        margin = np.array([m for _, _, m in pairs])
        bounds = [_capsule_bound(g) for g in world.robot_geom.geometryObjects]
        joint = self.capsule_joint = np.array([b.joint for b in bounds], int)
        a, b = np.array([b.a for b in bounds]).reshape(-1, 3), np.array([b.b for b in bounds]).reshape(-1, 3)
        self.capsule_a, self.capsule_b = a, b  # in the joint frame
        # Midpoints, then first ends, then second ends, all as points on their joints.
        self.points = JointPoints(np.tile(joint, 3), np.concatenate([(a + b) / 2.0, a, b]))
        G = len(bounds)
        self.mid, self.a, self.b = (self.points.position[k * G : (k + 1) * G] for k in range(3))
        radius = np.array([b.radius for b in bounds])
        half = np.linalg.norm(b - a, axis=1) / 2.0
        self.reach = radius[self.first] + radius[self.second] + margin + SLACK_M
        self.sphere_reach = half[self.first] + half[self.second] + self.reach
        self.sphere_reach2 = (self.sphere_reach**2).astype(np.float32)[:, None]

    def clear(self, points: np.ndarray) -> np.ndarray:
        """(P, K): whether each self pair provably clears, `points` (3, M, K) the placed capsule
        points of K states (JointPoints order)."""
        K = points.shape[-1]
        clear = np.ones((len(self.first), K), bool)
        if not len(self.first):
            return clear
        i, j = self.first, self.second
        gap = points[:, self.mid[i]] - points[:, self.mid[j]]
        pair, row = np.nonzero(np.einsum("i...,i...->...", gap, gap) <= self.sphere_reach2)
        if len(pair):
            ends = [points[:, end[g[pair]], row].T.astype(float)
                    for g in (i, j) for end in (self.a, self.b)]
            close = segment_distances(*ends) <= self.reach[pair]
            clear[pair[close], row[close]] = False
        return clear


# --- the term -------------------------------------------------------------------------------


@dataclass
class ScreenStats:
    """States seen by valid_many, and how each was decided."""

    states: int = 0
    by_screen: int = 0  # proved free, or the pose's base geometry collides (all states do)
    coal_states: int = 0  # states with a pair left to coal
    coal_pairs: int = 0  # pairs coal was asked about (at most every pair of those states)

    @property
    def screen_fraction(self) -> float:
        return self.by_screen / self.states if self.states else 0.0


class FastCollisionTerm(CollisionTerm):
    """CollisionTerm's verdict, sooner: the sphere and capsule screen clears what it can, coal
    decides the rest (module docstring); `stats` counts how."""

    name = "collision"

    def __init__(self, world: CollisionWorld, spacing_m: float = SPACING_M, cell_m: float = CELL_M,
                 poses_cached: int = POSES_CACHED) -> None:
        if spacing_m <= 0.0 or cell_m <= 0.0:
            raise ValueError(f"spacing_m and cell_m must be > 0, got {spacing_m}, {cell_m}")
        super().__init__(world)
        self.spacing_m = spacing_m
        self.grid = Grid.cube(world.reach_m, spacing_m)  # in the base frame: the same at every pose
        self.spheres = sphere_model(world.robot_geom, cell_m)
        self.self_screen = SelfScreen(world)
        self.poses_cached = poses_cached
        self._poses: OrderedDict[CarrierPose, PoseScreen] = OrderedDict()
        # Spheres on the base joint never move: base_collides decides them once per pose.
        moving = np.flatnonzero(self.spheres.joint != 0)
        self.centres = JointPoints(self.spheres.joint[moving], self.spheres.centre[moving])
        self._moving = moving[self.centres.order]  # the spheres in placement order
        # Which world pair coal must check when a sphere (in placement order) or a self pair is
        # not cleared: the sphere's geometry against each scene part (-1: no such pair), or that
        # self pair. Pairs are unique, so each (part, sphere) opens at most one.
        geometry = self.spheres.geometry[self._moving]
        self._sphere_pair = np.full((PARTS, len(self._moving)), -1, np.intp)
        for k, (i, j) in enumerate(world.pairs):
            for part, scene_id in enumerate((world.structure_id, world.cables_id)):
                if j == scene_id:
                    self._sphere_pair[part, geometry == i] = k
        self._scene_pairs = np.array([j >= world.structure_id for _, j in world.pairs], bool)
        self.layout = ScreenLayout(geometry, self.centres.joint, self.centres.local,
                                   self.spheres.radius[self._moving], self._sphere_pair,
                                   self.self_screen, len(world.pairs), SLACK_M)
        self.stats = ScreenStats()
        self.pose_screen()  # the fields of the world's pose now: a first query should not pay for them

    def pose_screen(self) -> PoseScreen:
        """The screen at the world's current carrier pose (built on first use, then cached)."""
        pose = self.world.base
        screen = self._poses.get(pose)
        if screen is None:
            screen = self._poses[pose] = PoseScreen(self.world, self.spheres, self.grid)
            while len(self._poses) > self.poses_cached:
                self._poses.popitem(last=False)
        self._poses.move_to_end(pose)
        return screen

    def compiled_outputs(self, ex: RobotExpressions) -> CompiledOutputs | None:
        """The base-frame poses of the joints that carry spheres or capsules, for screen.c
        (`fast_collision_compiled`); None where it cannot be built (the numpy path then)."""
        if screen_rows() is None:
            return None
        return CompiledOutputs(pose_outputs(ex, self.layout.joints))

    def proofs(self, batch: StateBatch, screen: PoseScreen | None = None) -> tuple[np.ndarray, np.ndarray]:
        """numpy's proofs: (PARTS, S, K) which moving spheres provably keep their margin to each
        scene part and (P, K) which self pairs provably clear, per state of the batch (at a pose
        whose base is free)."""
        screen, K, st = screen or self.pose_screen(), len(batch.Q), batch.placements
        parts = []
        for start in range(0, K, CHUNK):
            rows = slice(start, min(start + CHUNK, K))
            parts.append((screen.clear(self.centres.place(st, rows), self._moving),
                          self.self_screen.clear(self.self_screen.points.place(st, rows))))
        if len(parts) == 1:
            return parts[0]
        return (np.concatenate([p[0] for p in parts], axis=-1),
                np.concatenate([p[1] for p in parts], axis=-1))

    def open_pairs(self, batch: StateBatch, screen: PoseScreen) -> tuple[np.ndarray, np.ndarray]:
        """(free (K,), open (K, world pairs)): the states every proof clears, and per state the
        pairs no proof covers (module docstring, "Verdict"); screen.c's when the kernel serves
        this term, else numpy's."""
        poses = batch.compiled(self)
        if poses is not None:
            if screen.compiled is None:
                screen.compiled = CompiledScreen(self.layout, screen, self._moving)
            return screen.compiled(poses)
        scene, own = self.proofs(batch, screen)
        free = scene.all(axis=(0, 1)) & own.all(axis=0)
        open_ = np.zeros((len(free), len(self.world.pairs)), bool)
        rows = np.flatnonzero(~free)
        for part in range(PARTS):
            sphere, row = np.nonzero(~scene[part][:, rows])
            pair = self._sphere_pair[part, sphere]
            open_[rows[row[pair >= 0]], pair[pair >= 0]] = True
        self_pair, row = np.nonzero(~own[:, rows])
        open_[rows[row], self.self_screen.pair_ids[self_pair]] = True
        return free, open_

    def screen(self, batch: StateBatch) -> tuple[np.ndarray, np.ndarray]:
        """(scene, all) (K,) masks: where every scene pair is proved clear, and where every pair
        is (self pairs too)."""
        K, screen = len(batch.Q), self.pose_screen()
        if screen.base_collides or K == 0:
            return np.zeros(K, bool), np.zeros(K, bool)
        free, open_ = self.open_pairs(batch, screen)
        return ~open_[:, self._scene_pairs].any(axis=1), free

    def valid_many(self, batch: StateBatch) -> np.ndarray:
        K, screen = len(batch.Q), self.pose_screen()
        self.stats.states += K
        if screen.base_collides:  # coal's verdict on every state at this pose
            self.stats.by_screen += K
            return np.zeros(K, bool)
        if K == 0:
            return np.zeros(0, bool)
        free, open_ = self.open_pairs(batch, screen)
        valid = free.copy()
        self.stats.by_screen += int(valid.sum())
        rows = np.flatnonzero(~free)
        # Each such row's open pairs as a list slice: one nonzero for all rows, not one per row.
        hit_row, hit_pair = np.nonzero(open_[rows])
        ends = np.searchsorted(hit_row, np.arange(1, len(rows) + 1)).tolist()
        open_lists = hit_pair.tolist()
        for k, row in enumerate(rows.tolist()):  # in row order
            pairs = open_lists[ends[k - 1] if k else 0 : ends[k]]
            self.stats.coal_states += 1
            self.stats.coal_pairs += len(pairs)
            valid[row] = not self.world.collides_pairs(batch.Q[row], pairs)
            if batch.first_only and not valid[row]:
                valid[row:] = False  # undecided past the first collision (StateBatch.first_only)
                break
        return valid
