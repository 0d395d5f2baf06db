"""Distance fields of a cropped scene on a grid in the arm's base frame, for the collision screen.

A grid (spacing `spacing`) holds f = min(d, cap) at its nodes for the distance d to one scene
part. For a mesh (coal tests its triangles) f is exact: the minimum of the in-projection plane
distances of the faces and the distances to the edges (`mesh_field`); for an OcTree it is the
distance to the nearest leaf centre less half that leaf's diagonal (`structure_field`); the
cables are capsules holding every listed cable's tube mesh (`cable_capsules`, `cables_field`).
In each case f(n) ≤ d(n), exactly or from below, and d is 1-Lipschitz, which is all the screen
(`plan/fast_collision.py`) relies on.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin
from scipy.spatial import cKDTree

from tendonplan.robot.batch import cross
from tendonplan.scene.cables import Cable, tube

FIELD_EDGE_M = 0.25  # segments are cut to this: their grid boxes stay close to them
INSIDE_TOL_M = 1e-9  # a node projecting this close outside a face still takes its plane distance
COPLANAR_TOL = 1e-9  # |n1 × n2| of two faces counted as one plane
PAIR_CHUNK = 1 << 16  # (node, primitive) pairs evaluated per numpy block: stays in cache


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
