"""Scans: meshes and point clouds read from disk, point clouds cleaned and voxelised in chunks.

Point clouds are streamed `CHUNK` points at a time (memory maps for binary files, line batches
for text), so a cloud of tens of millions of points never sits in memory as float64; only the
set of occupied voxels grows.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from tendonplan.config import (
    LENGTH,
    MAX_TUNNEL_M,
    Checked,
    above,
    checked,
    fits_memory,
    ge,
    gt,
    le,
    lt,
    memory_complaint,
)
from tendonplan.errors import UserInputError

CHUNK = 1 << 20
MESH_SUFFIXES = (".ply", ".obj", ".stl", ".glb", ".gltf")
CLOUD_SUFFIXES = (".ply", ".pcd", ".xyz", ".csv", ".txt", ".npy")
# Where the scanner stood for each point, as PLY vertex properties or PCD fields: range noise
# lies along the rays, and the cable fits use them (scene/extract_fit.py). A registered scan
# keeps its stations; a mobile one, its trajectory. NaN where a point's origin is not known.
ORIGIN_FIELDS = ("origin_x", "origin_y", "origin_z")
# Voxel keys pack three 21-bit signed indices into one int64 (±1e6 voxels per axis).
_KEY_BITS = 21
_KEY_OFFSET = 1 << (_KEY_BITS - 1)


class ScanError(UserInputError):
    """A mesh or point-cloud file cannot be used; the message names the file and what is wrong."""


@dataclass(frozen=True)
class CloudStats:
    """What cleaning and voxelising a cloud did: counts in, dropped, voxels out."""

    points_read: int
    non_finite_dropped: int
    voxels: int
    voxel_m: float


def is_mesh_file(path: Path) -> bool:
    """True for mesh formats; a PLY counts as a mesh only if it declares faces."""
    suffix = path.suffix.lower()
    if suffix == ".ply":
        return _ply_header(path).face_count > 0
    return suffix in MESH_SUFFIXES


# --- meshes -------------------------------------------------------------------------------


def load_mesh(path: Path) -> trimesh.Trimesh:
    """A triangle mesh from PLY, OBJ, STL, GLB or GLTF; degenerate faces removed, errors named."""
    _check_file(path, MESH_SUFFIXES, "mesh")
    try:
        loaded = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for corrupt files
        raise ScanError(f"{path}: cannot read mesh: {exc}") from None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise ScanError(f"{path}: the mesh has no triangles (a point cloud? list it as `cloud`)")
    return clean_mesh(loaded, str(path))


def clean_mesh(mesh: trimesh.Trimesh, where: str) -> trimesh.Trimesh:
    """Drop faces with non-finite vertices or zero area; refuse a mesh with none left."""
    v = np.asarray(mesh.vertices, dtype=float)
    f = np.asarray(mesh.faces, dtype=np.int64)
    ok = np.isfinite(v).all(axis=1)[f].all(axis=1)
    tri = v[f[ok]]
    area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1) / 2
    keep = np.flatnonzero(ok)[area > 1e-12]
    if keep.size == 0:
        raise ScanError(f"{where}: degenerate mesh: all {len(f)} triangles have zero area "
                        "or non-finite vertices")
    return trimesh.Trimesh(v, f[keep], process=False)


def save_mesh(mesh: trimesh.Trimesh, path: Path, suffix: str | None = None) -> None:
    """Write a mesh in the format `suffix` (default: the path's) names: .ply (binary), .glb, ..."""
    mesh.export(str(path), file_type=(suffix or path.suffix).lower().lstrip("."))


# --- point clouds -------------------------------------------------------------------------


def voxelize_cloud(path: Path, voxel_m: float) -> tuple[np.ndarray, CloudStats]:
    """Centres of the voxels of side `voxel_m` holding at least one finite point of the cloud."""
    _check_file(path, CLOUD_SUFFIXES, "point cloud")
    if not (voxel_m > 0 and math.isfinite(voxel_m)):
        raise ScanError(f"{path}: voxel_m must be a positive number, got {voxel_m}")
    read = dropped = 0
    keys: list[np.ndarray] = []
    pending = 0
    for chunk in read_cloud_chunks(path):
        read += len(chunk)
        finite = np.isfinite(chunk).all(axis=1)
        dropped += int(len(chunk) - finite.sum())
        idx = np.floor(chunk[finite] / voxel_m).astype(np.int64)
        if idx.size and np.abs(idx).max() >= _KEY_OFFSET:
            raise ScanError(f"{path}: coordinates beyond ±{_KEY_OFFSET * voxel_m:.0f} m; "
                            "is the cloud in metres?")
        k = np.unique(_pack(idx))
        keys.append(k)
        pending += k.size
        if pending > 8 * CHUNK:  # merge now and then so duplicates across chunks do not pile up
            keys, pending = [np.unique(np.concatenate(keys))], 0
    if read == 0:
        raise ScanError(f"{path}: empty point cloud (no points)")
    if read == dropped:
        raise ScanError(f"{path}: all {read} points are NaN or infinite")
    unique = np.unique(np.concatenate(keys))
    centres = (_unpack(unique) + 0.5) * voxel_m
    return centres, CloudStats(read, dropped, len(centres), voxel_m)


def _pack(idx: np.ndarray) -> np.ndarray:
    u = (idx + _KEY_OFFSET).astype(np.int64)
    return (u[:, 0] << (2 * _KEY_BITS)) | (u[:, 1] << _KEY_BITS) | u[:, 2]


def _unpack(keys: np.ndarray) -> np.ndarray:
    mask = (1 << _KEY_BITS) - 1
    cols = [(keys >> (2 * _KEY_BITS)) & mask, (keys >> _KEY_BITS) & mask, keys & mask]
    return np.stack(cols, axis=1) - _KEY_OFFSET


def read_cloud_chunks(path: Path, with_origins: bool = False) -> Iterator[np.ndarray]:
    """The cloud's x, y, z as float64 arrays of at most CHUNK rows (NaNs kept). With
    `with_origins`, a PLY or PCD file that records its points' scanner origins (ORIGIN_FIELDS)
    gives six columns, x, y, z and the origin's; other files still give three."""
    suffix = path.suffix.lower()
    if suffix == ".npy":
        yield from _npy_chunks(path)
    elif suffix == ".ply":
        yield from _ply_chunks(path, with_origins)
    elif suffix == ".pcd":
        yield from _pcd_chunks(path, with_origins)
    else:
        yield from _text_chunks(path)


def _fields(path: Path, names: list[str], with_origins: bool) -> tuple[str, ...]:
    """x, y, z, and the origin's fields when asked for and present; some of them only is an error."""
    xyz = ("x", "y", "z")
    have = [f for f in ORIGIN_FIELDS if f in names]
    if with_origins and have and len(have) < len(ORIGIN_FIELDS):
        missing = ", ".join(f for f in ORIGIN_FIELDS if f not in names)
        raise ScanError(f"{path}: the scanner origins need {', '.join(ORIGIN_FIELDS)}; {missing} missing")
    return xyz + ORIGIN_FIELDS if with_origins and have else xyz


def _npy_chunks(path: Path) -> Iterator[np.ndarray]:
    try:
        arr = np.load(path, mmap_mode="r", allow_pickle=False)
    except (ValueError, OSError) as exc:
        raise ScanError(f"{path}: not a readable .npy array ({exc})") from None
    if arr.ndim != 2 or arr.shape[1] < 3 or arr.dtype.kind not in "fiu":
        raise ScanError(f"{path}: expected a numeric (N, 3) array, got {arr.dtype} {arr.shape}")
    for i in range(0, len(arr), CHUNK):
        yield np.asarray(arr[i:i + CHUNK, :3], dtype=float)


def _text_chunks(path: Path, offset: int = 0, columns: tuple[int, ...] = (0, 1, 2),
                 rows: int | None = None) -> Iterator[np.ndarray]:
    """Up to `rows` whitespace- or comma-separated rows from byte `offset`; a non-numeric first
    row of a bare text file (offset 0) is its header. Fewer than the `rows` a header promises
    is a truncated file, refused like a truncated binary one."""
    with path.open("rb") as fh:
        fh.seek(offset)
        lines_in = itertools.islice((raw.decode("utf-8", "replace") for raw in fh if raw.strip()),
                                    rows)
        first, seen = True, 0
        while True:
            lines = [ln.replace(",", " ") for ln in itertools.islice(lines_in, CHUNK)]
            if first and offset == 0 and lines and not _is_numeric_row(lines[0]):
                lines = lines[1:]
            first = False
            if not lines:
                break
            seen += len(lines)
            try:
                yield np.loadtxt(lines, usecols=columns, ndmin=2, dtype=float)
            except ValueError as exc:
                raise ScanError(f"{path}: bad row in the point data: {exc}") from None
    if rows is not None and seen < rows:
        raise ScanError(f"{path}: file is truncated: header promises {rows} points, "
                        f"file has {seen} rows of point data")


def _is_numeric_row(line: str) -> bool:
    try:
        [float(v) for v in line.split()[:3]]
    except ValueError:
        return False
    return True


@dataclass(frozen=True)
class _PlyHeader:
    fmt: str
    header_bytes: int
    vertex_count: int
    face_count: int
    vertex_dtype: np.dtype
    before_vertex: bool  # another element precedes the vertices


_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2",
              "int16": "i2", "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4",
              "uint": "u4", "uint32": "u4", "float": "f4", "float32": "f4", "double": "f8",
              "float64": "f8"}


def _ply_header(path: Path) -> _PlyHeader:
    _check_file(path, (".ply",), "PLY")
    with path.open("rb") as fh:
        if fh.readline().strip() != b"ply":
            raise ScanError(f"{path}: not a PLY file (no 'ply' magic line)")
        fmt, element, counts, props = "", None, {}, []
        first_element = None
        while True:
            raw = fh.readline()
            if not raw:
                raise ScanError(f"{path}: PLY header has no end_header")
            words = raw.decode("ascii", "replace").split()
            if not words:
                continue
            if words[0] == "format":
                fmt = words[1]
            elif words[0] == "element":
                element = words[1]
                counts[element] = int(words[2])
                first_element = first_element or element
            elif words[0] == "property" and element == "vertex":
                if words[1] == "list":
                    raise ScanError(f"{path}: list properties on vertices are not supported")
                if words[1] not in _PLY_TYPES:
                    raise ScanError(f"{path}: unknown PLY property type {words[1]!r}")
                props.append((words[2], _PLY_TYPES[words[1]]))
            elif words[0] == "end_header":
                break
        header_bytes = fh.tell()
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise ScanError(f"{path}: unknown PLY format {fmt!r}")
    names = [n for n, _ in props]
    if counts.get("vertex", 0) and not {"x", "y", "z"} <= set(names):
        raise ScanError(f"{path}: PLY vertices lack x, y, z properties (have {', '.join(names)})")
    endian = ">" if fmt == "binary_big_endian" else "<"
    dtype = np.dtype([(n, endian + t) for n, t in props])
    return _PlyHeader(fmt, header_bytes, counts.get("vertex", 0), counts.get("face", 0), dtype,
                      first_element not in (None, "vertex"))


def _ply_chunks(path: Path, with_origins: bool = False) -> Iterator[np.ndarray]:
    head = _ply_header(path)
    if head.vertex_count == 0:
        return
    if head.before_vertex:
        raise ScanError(f"{path}: the vertex element must come first in the PLY file")
    names = list(head.vertex_dtype.names or ())
    fields = _fields(path, names, with_origins)
    if head.fmt == "ascii":
        cols = tuple(names.index(f) for f in fields)
        yield from _text_chunks(path, head.header_bytes, cols, head.vertex_count)
        return
    yield from _binary_chunks(path, head.header_bytes, head.vertex_dtype, head.vertex_count, fields)


def _binary_chunks(path: Path, offset: int, dtype: np.dtype, count: int,
                   fields: tuple[str, ...]) -> Iterator[np.ndarray]:
    size = path.stat().st_size
    if offset + count * dtype.itemsize > size:
        raise ScanError(f"{path}: file is truncated: header promises {count} points of "
                        f"{dtype.itemsize} bytes, file has {size - offset} bytes of data")
    data = np.memmap(path, dtype=dtype, mode="r", offset=offset, shape=(count,))
    for i in range(0, count, CHUNK):
        part = data[i:i + CHUNK]
        yield np.stack([part[f].astype(float) for f in fields], axis=1)


def _pcd_chunks(path: Path, with_origins: bool = False) -> Iterator[np.ndarray]:
    header: dict[str, list[str]] = {}
    with path.open("rb") as fh:
        while True:
            raw = fh.readline()
            if not raw:
                raise ScanError(f"{path}: PCD header has no DATA line")
            words = raw.decode("ascii", "replace").split()
            if not words or words[0].startswith("#"):
                continue
            header[words[0].upper()] = words[1:]
            if words[0].upper() == "DATA":
                break
        offset = fh.tell()
    try:
        fields = header["FIELDS"]
        sizes = [int(v) for v in header["SIZE"]]
        types = header["TYPE"]
        counts = [int(v) for v in header.get("COUNT", ["1"] * len(fields))]
        points = int(header["POINTS"][0])
        mode = header["DATA"][0].lower()
    except (KeyError, IndexError, ValueError) as exc:
        raise ScanError(f"{path}: malformed PCD header ({exc})") from None
    if not {"x", "y", "z"} <= set(fields):
        raise ScanError(f"{path}: PCD fields lack x, y, z (have {', '.join(fields)})")
    wanted = _fields(path, fields, with_origins)
    if mode == "ascii":
        # Columns count fields with COUNT > 1 several times.
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        cols = tuple(int(starts[fields.index(a)]) for a in wanted)
        yield from _text_chunks(path, offset, cols, points)
    elif mode == "binary":
        kinds = {"F": "f", "I": "i", "U": "u"}
        try:
            dtype = np.dtype([(f, f"<{kinds[t]}{s}", (c,)) if c > 1 else (f, f"<{kinds[t]}{s}")
                              for f, s, t, c in zip(fields, sizes, types, counts, strict=True)])
        except (KeyError, TypeError, ValueError) as exc:
            raise ScanError(f"{path}: unsupported PCD field types ({exc})") from None
        yield from _binary_chunks(path, offset, dtype, points, wanted)
    else:
        raise ScanError(f"{path}: PCD DATA {mode!r} is not supported; save it as ascii or binary")


def save_cloud_ply(points: np.ndarray, path: Path) -> None:
    """Write points (n, 3), or (n, 6) with each point's scanner origin, as a binary
    little-endian PLY of float32 x, y, z (and ORIGIN_FIELDS); NaN rows kept."""
    pts = np.ascontiguousarray(points, dtype="<f4")
    names = ("x", "y", "z") + (ORIGIN_FIELDS if pts.shape[1] == 6 else ())
    if pts.ndim != 2 or pts.shape[1] != len(names):
        raise ValueError(f"points must be (n, 3) or (n, 6), got {pts.shape}")
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"element vertex {len(pts)}\n" + "".join(f"property float {n}\n" for n in names)
              + "end_header\n").encode("ascii")
    with path.open("wb") as fh:
        fh.write(header)
        fh.write(pts.tobytes())


def _check_file(path: Path, suffixes: tuple[str, ...], what: str) -> None:
    if path.suffix.lower() not in suffixes:
        raise ScanError(f"{path}: unknown {what} format {path.suffix!r}; "
                        f"supported: {', '.join(suffixes)}")
    if not path.is_file():
        raise ScanError(f"{path}: file not found")
    try:
        with path.open("rb"):
            pass
    except OSError as exc:
        raise ScanError(f"{path}: cannot read ({exc.strerror})") from None


# --- simulated LiDAR ----------------------------------------------------------------------


# Peak memory of a simulated scan: per ray of one station (directions, hits, ranges, the ray
# caster's copies), 256 B measured, and per point kept (float64 x, y, z in the station list and
# again stacked, then float32 for the PLY), 60 B; rounded up.
RAY_SCRATCH_BYTES = 320
POINT_BYTES = 64


def _scan_memory(p: LidarParams, stations: int = 1, origins: bool = False) -> tuple[float, str]:
    rays = p.rays_per_station()
    point = POINT_BYTES * (2 if origins else 1)  # the origins double each point's columns
    return rays * (RAY_SCRATCH_BYTES + stations * point), f"{stations} station(s) of {rays:.3g} rays"


@dataclass(frozen=True)
class LidarParams(Checked):
    """A simulated tunnel LiDAR: stations along the corridor, a spherical ray grid, noise (m, deg)."""

    # a scan station is a stop of the carrier: a centimetre apart at the closest
    station_spacing_m: float = checked(1.0, ge(0.01), le(MAX_TUNNEL_M))
    height_m: float = checked(0.9, *LENGTH)  # above the floor
    azimuth_step_deg: float = checked(0.5, gt(0.0), le(360.0))
    elevation_min_deg: float = checked(-85.0, ge(-90.0), le(90.0))
    elevation_max_deg: float = checked(85.0, above("elevation_min_deg"), le(90.0))
    # the last of the ray grid's fields: one station's rays must fit in memory
    elevation_step_deg: float = checked(0.5, gt(0.0), le(180.0), fits_memory(
        _scan_memory, "azimuth_step_deg", "elevation_min_deg", "elevation_max_deg"))
    max_range_m: float = checked(30.0, gt(0.0), le(1000.0))  # long-range LiDARs reach ~1 km
    range_noise_m: float = checked(0.005, ge(0.0), le(1.0))  # standard deviation along the ray
    # fraction of returns lost; written as NaN rows like an organised cloud
    dropout: float = checked(0.02, ge(0.0), lt(1.0))
    seed: int = checked(0, ge(0))  # numpy's generators refuse negative seeds

    def rays_per_station(self) -> int:
        """How many rays `directions()` makes (up to float rounding), without making them."""
        az = math.ceil(360.0 / self.azimuth_step_deg)
        el = math.floor((self.elevation_max_deg - self.elevation_min_deg + 1e-9)
                        / self.elevation_step_deg) + 1
        return az * el

    def directions(self) -> np.ndarray:
        """Unit ray directions of one station, (n, 3)."""
        az = np.radians(np.arange(0.0, 360.0, self.azimuth_step_deg))
        el = np.radians(np.arange(self.elevation_min_deg, self.elevation_max_deg + 1e-9,
                                  self.elevation_step_deg))
        a, e = np.meshgrid(az, el, indexing="ij")
        return np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1).reshape(-1, 3)


def simulate_lidar(mesh: trimesh.Trimesh, stations: np.ndarray, params: LidarParams,
                   origins: bool = False) -> np.ndarray:
    """Points a LiDAR at each station (n, 3) would return from `mesh`: first hits (occlusion),
    range noise, the max range, and dropouts as NaN rows; with `origins`, (n, 6): each point
    and the station that saw it. A scan that would not fit in memory is refused before the
    first ray."""
    complaint = memory_complaint(*_scan_memory(params, len(stations), origins))
    if complaint is not None:
        raise ScanError(f"simulated scan (stations x rays) {complaint}; raise station_spacing_m, "
                        "azimuth_step_deg or elevation_step_deg")
    caster = _ray_caster(mesh)
    rng = np.random.default_rng(params.seed)
    directions = params.directions()
    out = []
    for origin in stations:
        starts = np.broadcast_to(origin, directions.shape)
        hits, ray, _ = caster.intersects_location(starts, directions, multiple_hits=False)
        rng_m = np.linalg.norm(hits - origin, axis=1)
        keep = rng_m <= params.max_range_m
        rng_m = rng_m[keep] + rng.normal(0.0, params.range_noise_m, keep.sum())
        points = origin + directions[ray[keep]] * rng_m[:, None]
        points[rng.random(len(points)) < params.dropout] = np.nan
        out.append(np.column_stack([points, np.broadcast_to(origin, points.shape)]) if origins else points)
    return np.vstack(out)


def _ray_caster(mesh: trimesh.Trimesh) -> Any:
    """Embree when installed (millions of rays per second), else trimesh's pure-numpy caster."""
    try:
        from trimesh.ray.ray_pyembree import RayMeshIntersector
    except ImportError:
        from trimesh.ray.ray_triangle import RayMeshIntersector
    return RayMeshIntersector(mesh)
