"""Cables to inspect: centre-line polylines with a jacket radius, as tubes for meshes and masks."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import cKDTree

# Sides of the polygon that approximates a jacket in meshes (16 keeps the facet error < 2 %).
TUBE_SIDES = 16


@dataclass(frozen=True)
class CableJoint:
    """A cable joint: a thicker coaxial sleeve centred at arc length s_m along the cable (m)."""

    s_m: float
    length_m: float = 1.0
    radius_m: float = 0.125

    def __post_init__(self) -> None:
        if self.length_m <= 0.0 or self.radius_m <= 0.0:
            raise ValueError(f"joint at s_m={self.s_m}: length_m and radius_m must be > 0")


@dataclass(frozen=True)
class Cable:
    """A cable to inspect: id, centre line (scene frame, m), outer jacket radius (m), voltage (kV)."""

    id: str
    points: tuple[tuple[float, ...], ...]
    radius_m: float
    voltage_kv: float = 220.0
    joint: tuple[CableJoint, ...] = ()

    def __post_init__(self) -> None:
        if not self.id:
            raise ValueError("cable id must not be empty")
        if self.radius_m <= 0.0:
            raise ValueError(f"cable {self.id!r}: radius_m must be > 0, got {self.radius_m}")
        xyz = np.asarray(self.points, dtype=float)
        if xyz.ndim != 2 or xyz.shape[1] != 3 or len(xyz) < 2:
            raise ValueError(f"cable {self.id!r}: points must be at least two [x, y, z] triples")
        if not np.isfinite(xyz).all():
            raise ValueError(f"cable {self.id!r}: points must be finite")
        seg = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
        if (seg < 1e-9).any():
            i = int(np.argmin(seg))
            raise ValueError(f"cable {self.id!r}: points {i} and {i + 1} coincide")
        total = float(seg.sum())
        for j in self.joint:
            if j.s_m - j.length_m / 2 < 0.0 or j.s_m + j.length_m / 2 > total:
                raise ValueError(
                    f"cable {self.id!r}: joint at s_m={j.s_m} (length {j.length_m}) "
                    f"runs off the cable (length {total:.3f} m)"
                )

    @property
    def xyz(self) -> np.ndarray:
        """Centre line as an (n, 3) array."""
        return np.asarray(self.points, dtype=float)

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(np.diff(self.xyz, axis=0), axis=1).sum())

    def tubes(self) -> list[tuple[np.ndarray, float]]:
        """The cable body and each joint sleeve as (centre-line polyline, radius)."""
        out = [(self.xyz, self.radius_m)]
        out += [(sub_polyline(self.xyz, j.s_m - j.length_m / 2, j.s_m + j.length_m / 2), j.radius_m)
                for j in self.joint]
        return out


def sub_polyline(xyz: np.ndarray, s0: float, s1: float) -> np.ndarray:
    """The part of polyline `xyz` between arc lengths s0 < s1, end points interpolated."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xyz, axis=0), axis=1))])
    inner = (s > s0) & (s < s1)
    ends = [np.array([np.interp(v, s, xyz[:, k]) for k in range(3)]) for v in (s0, s1)]
    return np.vstack([ends[0], xyz[inner], ends[1]])


def tube(xyz: np.ndarray, radius: float, sides: int = TUBE_SIDES) -> trimesh.Trimesh:
    """A closed tube around polyline `xyz` that contains the round jacket of `radius`.

    The polygon is circumscribed and each ring is widened by the miter factor at a bend, so the
    mesh never lies inside the true surface: clearances measured against it err on the safe side.
    """
    n = len(xyz)
    seg = np.diff(xyz, axis=0)
    seg /= np.linalg.norm(seg, axis=1, keepdims=True)
    tangents = np.vstack([seg[:1], seg[:-1] + seg[1:], seg[-1:]])
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    # cos of half the turn at each vertex: the ring in the bisector plane must be 1/cos wider.
    half_cos = np.ones(n)
    half_cos[1:-1] = np.sqrt(np.clip((1.0 + np.einsum("ij,ij->i", seg[:-1], seg[1:])) / 2, 1e-6, 1))
    ring_r = radius / math.cos(math.pi / sides) / half_cos
    # Parallel transport of a normal along the line keeps the rings from twisting.
    normals = np.empty((n, 3))
    ref = np.eye(3)[int(np.argmin(np.abs(tangents[0])))]
    normals[0] = np.cross(tangents[0], ref)
    for i in range(n):
        v = normals[i - 1] if i else normals[0]
        v = v - tangents[i] * (v @ tangents[i])
        normals[i] = v / np.linalg.norm(v)
    binormals = np.cross(tangents, normals)
    phi = 2 * math.pi * np.arange(sides) / sides
    rings = xyz[:, None, :] + ring_r[:, None, None] * (
        np.cos(phi)[None, :, None] * normals[:, None, :] + np.sin(phi)[None, :, None] * binormals[:, None, :]
    )
    vertices = np.vstack([rings.reshape(-1, 3), xyz[[0, -1]]])
    i = np.arange(n - 1)[:, None] * sides
    j = np.arange(sides)[None, :]
    a, b = i + j, i + (j + 1) % sides
    c, d = a + sides, b + sides
    faces = [np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)]
    start, end = n * sides, n * sides + 1
    jj = np.arange(sides)
    faces.append(np.stack([np.full(sides, start), (jj + 1) % sides, jj], -1))
    last = (n - 1) * sides
    faces.append(np.stack([np.full(sides, end), last + jj, last + (jj + 1) % sides], -1))
    return trimesh.Trimesh(vertices, np.vstack(faces), process=False)


def cables_mesh(cables: tuple[Cable, ...] | list[Cable]) -> tuple[trimesh.Trimesh, np.ndarray]:
    """All cable tubes and joint sleeves in one mesh, and the index of the cable of each face."""
    parts, owner = [], []
    for k, cable in enumerate(cables):
        for xyz, radius in cable.tubes():
            mesh = tube(xyz, radius)
            parts.append(mesh)
            owner.append(np.full(len(mesh.faces), k))
    return trimesh.util.concatenate(parts), np.concatenate(owner)


def near_cables(points: np.ndarray, cables: tuple[Cable, ...] | list[Cable], margin: float) -> np.ndarray:
    """Mask of the points within `margin` outside some cable's jacket (or inside it)."""
    mask = np.zeros(len(points), dtype=bool)
    if not len(points):
        return mask
    tree = cKDTree(points)
    for cable in cables:
        for xyz, radius in cable.tubes():
            reach = radius / math.cos(math.pi / TUBE_SIDES) + margin
            for a, b in itertools.pairwise(xyz):
                half = np.linalg.norm(b - a) / 2
                idx = np.asarray(tree.query_ball_point((a + b) / 2, half + reach), dtype=np.intp)
                if idx.size:
                    mask[idx[segment_distance(points[idx], a, b) <= reach]] = True
    return mask


def segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of each point to the segment a-b."""
    ab = b - a
    t = np.clip((points - a) @ ab / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1)
