"""Scenes: `scene.toml` (geometry file, carrier corridor, cables file) and the loaded scene.

Scene frame: x along the tunnel axis from its start, y across (left positive, 0 on the centre
line), z up from the floor; metres.

    name = "rect"
    cables = "cables.toml"           # [[cable]] id, points, radius_m, voltage_kv, [[cable.joint]]
    [geometry]
    mesh = "tunnel.ply"              # or cloud = "cloud.ply"
    voxel_m = 0.02                   # cloud voxel (OcTree leaf) size
    cable_mask_m = 0.02              # scan points this far outside a listed jacket are that cable
    [corridor]
    centerline = [[0.0, 0.0], [10.0, 0.0]]
    half_width_m = 0.25
    mast_min_m = 0.4
    mast_max_m = 1.0

A bare scan (mesh or cloud file) is a scene too: its cables come from `cables.toml` or
`cables.json` beside it (or a named file), its corridor runs along x through the middle of it.
With no cables file beside it, the cables are found in the scan itself (`scene.extract`), and
load_scene says so on stderr: every command that takes a scene then works from a scan alone.
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import tomli_w
import trimesh

from tendonplan.config import atomic_path, from_mapping, read_toml, write_text_atomic
from tendonplan.errors import ConfigError, UserInputError
from tendonplan.scene.cables import Cable, cables_mesh, near_cables
from tendonplan.scene.scan import (
    CloudStats,
    LidarParams,
    ScanError,
    is_mesh_file,
    load_mesh,
    save_cloud_ply,
    simulate_lidar,
    voxelize_cloud,
)

CABLES_FORMAT = (
    "a TOML file with one [[cable]] table per cable: id = \"L1-A\", "
    "points = [[x, y, z], ...] (centre line, scene frame, m), radius_m = 0.06, voltage_kv = 220, "
    "optional [[cable.joint]] s_m, length_m, radius_m; or the same as JSON {\"cable\": [...]}"
)
CABLE_FILE_NAMES = ("cables.toml", "cables.json")


POSE_TOL_M = 1e-9  # a pose on the corridor's edge is in it, whatever the rounding


class SceneError(UserInputError):
    """A scene cannot be used as given; the message names the file, the key and the value."""


@dataclass(frozen=True)
class GeometrySpec:
    """The scene's obstacle geometry: one mesh or one point cloud file (paths relative)."""

    mesh: str | None = None
    cloud: str | None = None
    voxel_m: float = 0.02
    cable_mask_m: float = 0.02

    def __post_init__(self) -> None:
        if (self.mesh is None) == (self.cloud is None):
            raise ValueError("give exactly one of mesh = \"FILE\" or cloud = \"FILE\"")
        if self.voxel_m <= 0.0:
            raise ValueError(f"voxel_m must be > 0, got {self.voxel_m}")
        if self.cable_mask_m < 0.0:
            raise ValueError(f"cable_mask_m must be >= 0, got {self.cable_mask_m}")


@dataclass(frozen=True)
class Corridor:
    """Where the carrier may stop: within half_width_m of the centre line (x, y), mast range (m)."""

    centerline: tuple[tuple[float, ...], ...]
    half_width_m: float = 0.25
    mast_min_m: float = 0.4
    mast_max_m: float = 1.0

    def __post_init__(self) -> None:
        xy = np.asarray(self.centerline, dtype=float)
        if xy.ndim != 2 or xy.shape[1] != 2 or len(xy) < 2:
            raise ValueError("centerline must be at least two [x, y] pairs")
        if self.half_width_m < 0.0:
            raise ValueError(f"half_width_m must be >= 0, got {self.half_width_m}")
        if not 0.0 <= self.mast_min_m <= self.mast_max_m:
            raise ValueError(f"need 0 <= mast_min_m <= mast_max_m, got {self.mast_min_m}, "
                             f"{self.mast_max_m}")

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(np.diff(np.asarray(self.centerline), axis=0), axis=1).sum())

    def pose_violation(self, x: float, y: float, z: float) -> str | None:
        """Why the carrier cannot hold the arm base at (x, y) with the mast at z, or None.

        The corridor is the band within half_width_m of the centre line, cut square at its two
        ends (the carrier does not drive past them); the mast runs from mast_min_m to mast_max_m.
        """
        if not all(math.isfinite(v) for v in (x, y, z)):
            return f"carrier pose ({x}, {y}, {z}) is not finite"
        if not self.mast_min_m - POSE_TOL_M <= z <= self.mast_max_m + POSE_TOL_M:
            return (f"mast height {z:g} m is outside the carrier's range "
                    f"{self.mast_min_m:g}..{self.mast_max_m:g} m")
        offset, beyond = self._locate(np.array([x, y]))
        if beyond > POSE_TOL_M:
            return f"carrier at ({x:g}, {y:g}) is {beyond:.3g} m beyond the end of the corridor"
        if offset > self.half_width_m + POSE_TOL_M:
            return (f"carrier at ({x:g}, {y:g}) is {offset - self.half_width_m:.3g} m outside the "
                    f"corridor (half width {self.half_width_m:g} m about its centre line)")
        return None

    def _locate(self, p: np.ndarray) -> tuple[float, float]:
        """Distance from p to the centre line, and how far p lies past its start or end (m)."""
        xy = np.asarray(self.centerline, dtype=float)
        a, d = xy[:-1], np.diff(xy, axis=0)
        length2 = np.maximum((d * d).sum(axis=1), 1e-300)
        t = ((p - a) * d).sum(axis=1) / length2
        gap = a + np.clip(t, 0.0, 1.0)[:, None] * d - p
        gaps = np.hypot(gap[:, 0], gap[:, 1])  # no overflow for absurd poses (1e300 m)
        k = int(np.argmin(gaps))
        length = math.sqrt(length2[k])
        past = 0.0
        if k == 0 and t[0] < 0.0:
            past = -t[0] * length
        if k == len(d) - 1 and t[-1] > 1.0:
            past = (t[-1] - 1.0) * length
        if past == 0.0:
            return float(gaps[k]), 0.0
        # Past an end the gap includes the overshoot; the offset is across the end segment's line
        # (a cross product, not a difference of squares, so huge poses do not overflow).
        r = p - a[k]
        return abs(float(r[0] * d[k, 1] - r[1] * d[k, 0])) / length, float(past)


@dataclass(frozen=True)
class SceneSpec:
    """The contents of scene.toml."""

    name: str
    geometry: GeometrySpec
    cables: str = "cables.toml"
    corridor: Corridor | None = None


@dataclass
class Scene:
    """A loaded scene: structure obstacles (mesh or voxels, listed cables cut out), cables, corridor."""

    name: str
    source: Path
    kind: Literal["mesh", "cloud"]
    cables: tuple[Cable, ...]
    corridor: Corridor
    mesh: trimesh.Trimesh | None = None
    voxels: np.ndarray | None = None
    voxel_m: float = 0.0
    cloud_stats: CloudStats | None = None
    removed_as_cable: int = 0
    warnings: list[str] = field(default_factory=list)
    cables_source: str = ""  # the cables file, or "found in the scan"

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) lower and upper corners of the structure (voxel boxes included)."""
        if self.mesh is not None:
            return np.asarray(self.mesh.bounds, dtype=float)
        assert self.voxels is not None
        half = self.voxel_m / 2
        return np.array([self.voxels.min(axis=0) - half, self.voxels.max(axis=0) + half])

    def summary(self) -> dict[str, Any]:
        """What `scene show` prints: bounds, sizes, cables, corridor, warnings."""
        out: dict[str, Any] = {
            "name": self.name,
            "source": str(self.source),
            "kind": self.kind,
            "bounds_m": {"min": self.bounds[0], "max": self.bounds[1]},
        }
        if self.mesh is not None:
            out["triangles"] = len(self.mesh.faces)
        else:
            assert self.voxels is not None and self.cloud_stats is not None
            out["points"] = {"read": self.cloud_stats.points_read,
                             "non_finite_dropped": self.cloud_stats.non_finite_dropped,
                             "voxels": self.cloud_stats.voxels, "voxel_m": self.voxel_m}
        out["removed_as_cable"] = self.removed_as_cable
        out["cables_source"] = self.cables_source
        out["cables"] = [{"id": c.id, "length_m": round(c.length_m, 4), "radius_m": c.radius_m,
                          "voltage_kv": c.voltage_kv, "joints": len(c.joint)} for c in self.cables]
        out["corridor"] = asdict(self.corridor)
        out["warnings"] = self.warnings
        return out


# --- loading ------------------------------------------------------------------------------


def load_scene(path: str | Path, cables: str | Path | None = None) -> Scene:
    """A scene from scene.toml, or from a bare mesh/cloud file with a cables file beside it.

    A bare scan with no cables file beside it (and no `cables` given) has its cables found in
    it by `extract.extract_cables`, with a line on stderr before and after saying so.
    """
    path = Path(path)
    if path.suffix.lower() == ".toml":
        if cables is not None:
            raise SceneError(f"{path}: the scene file names its cables file; drop --cables")
        spec = from_mapping(SceneSpec, read_toml(path), str(path))
        base = path.parent
        geometry = spec.geometry
        cables_path: Path | None = base / spec.cables
        name, corridor = spec.name, spec.corridor
    else:
        if not path.is_file():
            raise SceneError(f"{path}: file not found")
        kind = "mesh" if is_mesh_file(path) else "cloud"
        geometry = GeometrySpec(**{kind: path.name})
        base, name, corridor = path.parent, path.stem, None
        cables_path = Path(cables) if cables else _cables_beside(path)
    if cables_path is None:
        cable_list, source = found_cables(path), "found in the scan"
    else:
        cable_list, source = load_cables(cables_path), str(cables_path)
    if geometry.mesh is not None:
        scene = _mesh_scene(name, base / geometry.mesh, cable_list, geometry, corridor)
    else:
        assert geometry.cloud is not None
        scene = _cloud_scene(name, base / geometry.cloud, cable_list, geometry, corridor)
    scene.cables_source = source
    scene.warnings += _outside_warnings(scene)
    return scene


def _cables_beside(scan: Path) -> Path | None:
    for name in CABLE_FILE_NAMES:
        if (scan.parent / name).is_file():
            return scan.parent / name
    return None


NO_CABLES_HINT = (f"put {' or '.join(CABLE_FILE_NAMES)} beside it or pass --cables FILE: "
                  f"{CABLES_FORMAT}")
# Cables found in a bare scan, by (path, size, mtime): commands that load one scene twice in a
# process (show, then check) extract once.
_FOUND: dict[tuple[str, int, int], tuple[Cable, ...]] = {}


def found_cables(scan: Path) -> tuple[Cable, ...]:
    """The cables `extract` finds in a bare scan (default parameters and voltage), announced on
    stderr; a scan too sparse or with no cables in it is refused with what to do instead."""
    from tendonplan.scene.extract import (
        ExtractParams,
        NoCablesFound,
        ScanTooSparse,
        check_density,
        extract_cables,
        load_scan_points,
    )

    stat = scan.stat()
    key = (str(scan.resolve()), stat.st_size, stat.st_mtime_ns)
    if key in _FOUND:
        return _FOUND[key]
    params = ExtractParams()
    points, _ = load_scan_points(scan, params)
    try:
        check_density(points, params, str(scan))
    except ScanTooSparse as exc:
        raise SceneError(f"{scan}: a scan alone has no cables to inspect, and finding them failed: "
                         f"{str(exc).removeprefix(f'{scan}: ')}; {NO_CABLES_HINT}") from None
    print(f"tendonplan: {scan}: no cables file beside it; finding the cables in the scan "
          f"(`tendonplan scene cables {scan.name} -o cables.toml` keeps them, and is faster next time)",
          file=sys.stderr)
    try:
        found = extract_cables(points, params, where=str(scan))
    except NoCablesFound as exc:
        raise NoCablesFound(f"{exc}; a scan alone has no cables to inspect: {NO_CABLES_HINT}") from None
    print(f"tendonplan: {scan}: found {len(found.cables)} cable(s) ({', '.join(c.id for c in found.cables)}) "
          f"in {found.wall_s:.1f} s, {len(found.unsure)} place(s) unsure; voltage {found.voltage_kv:g} kV "
          "assumed", file=sys.stderr)
    _FOUND[key] = found.cables
    return found.cables


def _mesh_scene(name: str, path: Path, cables: tuple[Cable, ...], geometry: GeometrySpec,
                corridor: Corridor | None) -> Scene:
    mesh = load_mesh(path)
    # Triangles wholly within the mask of a listed cable are that cable: the collision world
    # models listed cables exactly from their centre lines, so the probe rule can apply to them.
    on_cable = near_cables(np.asarray(mesh.vertices), cables, geometry.cable_mask_m)
    cut = on_cable[mesh.faces].all(axis=1)
    if cut.all():
        raise ScanError(f"{path}: every triangle lies on a listed cable; no structure is left")
    structure = trimesh.Trimesh(mesh.vertices, mesh.faces[~cut], process=False)
    structure.remove_unreferenced_vertices()
    return Scene(name, path, "mesh", cables, corridor or _default_corridor(structure.bounds),
                 mesh=structure, removed_as_cable=int(cut.sum()))


def _cloud_scene(name: str, path: Path, cables: tuple[Cable, ...], geometry: GeometrySpec,
                 corridor: Corridor | None) -> Scene:
    centres, stats = voxelize_cloud(path, geometry.voxel_m)
    # A voxel centre lies up to half a voxel diagonal from the points that filled it.
    margin = geometry.cable_mask_m + geometry.voxel_m * math.sqrt(3) / 2
    on_cable = near_cables(centres, cables, margin)
    if on_cable.all():
        raise ScanError(f"{path}: every point lies on a listed cable; no structure is left")
    structure = centres[~on_cable]
    return Scene(name, path, "cloud", cables, corridor or _default_corridor(
        np.array([structure.min(axis=0), structure.max(axis=0)])), voxels=structure,
        voxel_m=geometry.voxel_m, cloud_stats=stats, removed_as_cable=int(on_cable.sum()))


def _default_corridor(bounds: np.ndarray) -> Corridor:
    """Along x through the middle of the scan, at the default mast heights."""
    y = float((bounds[0, 1] + bounds[1, 1]) / 2)
    return Corridor(((float(bounds[0, 0]), y), (float(bounds[1, 0]), y)))


def first_point_outside(scene: Scene, cable: Cable, tol_m: float = 1e-6) -> int | None:
    """The index of the first centre-line point of `cable` outside the scene's bounds, or None."""
    lo, hi = scene.bounds
    out = ((cable.xyz < lo - tol_m) | (cable.xyz > hi + tol_m)).any(axis=1)
    return int(np.flatnonzero(out)[0]) if out.any() else None


def _outside_warnings(scene: Scene) -> list[str]:
    lo, hi = scene.bounds
    outside = [c.id for c in scene.cables if first_point_outside(scene, c) is not None]
    if not outside:
        return []
    return [f"{scene.source}: centre lines of cable(s) {', '.join(outside)} leave the scan bounds "
            f"{np.round(lo, 3).tolist()} .. {np.round(hi, 3).tolist()}; check the cables file "
            "is in the scan's frame"]


# --- cables file --------------------------------------------------------------------------


def load_cables(path: Path) -> tuple[Cable, ...]:
    """Cables from TOML ([[cable]] tables) or JSON ({"cable": [...]}); ids must be unique."""
    if not path.is_file():
        raise SceneError(f"{path}: cables file not found; provide {CABLES_FORMAT}")
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError) as exc:
            raise SceneError(f"{path}: cannot read ({exc})") from None
        except json.JSONDecodeError as exc:
            raise SceneError(f"{path}: malformed JSON: {exc}") from None
    else:
        data = read_toml(path)
    if not isinstance(data, dict) or set(data) != {"cable"} or not isinstance(data["cable"], list):
        raise SceneError(f"{path}: expected {CABLES_FORMAT}")
    if not data["cable"]:
        raise SceneError(f"{path}: no cables listed; expected {CABLES_FORMAT}")
    bad = [i for i, c in enumerate(data["cable"]) if not isinstance(c, dict)]
    if bad:
        raise SceneError(f"{path}: cable[{bad[0]}] is not a table; expected {CABLES_FORMAT}")
    cables = tuple(from_mapping(Cable, c, f"{path} cable[{i}]") for i, c in enumerate(data["cable"]))
    ids = [c.id for c in cables]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise SceneError(f"{path}: duplicate cable id(s) {', '.join(dup)}")
    return cables


def cables_toml(cables: tuple[Cable, ...] | list[Cable]) -> str:
    """The cables file text for `cables`."""
    rows = []
    for c in cables:
        row: dict[str, Any] = {"id": c.id, "radius_m": c.radius_m, "voltage_kv": c.voltage_kv,
                               "points": [[round(v, 6) for v in p] for p in c.points]}
        if c.joint:
            row["joint"] = [asdict(j) for j in c.joint]
        rows.append(row)
    return tomli_w.dumps({"cable": rows})


def write_scene(directory: Path, spec: SceneSpec, cables: tuple[Cable, ...] | list[Cable]) -> Path:
    """Write DIR/scene.toml and its cables file (atomically); the geometry file is the caller's."""
    if spec.corridor is None:
        raise ConfigError("write_scene: a written scene needs its corridor")
    write_text_atomic(directory / spec.cables, cables_toml(cables))
    data = {"name": spec.name, "cables": spec.cables,
            "geometry": {k: v for k, v in asdict(spec.geometry).items() if v is not None},
            "corridor": asdict(spec.corridor)}
    return write_text_atomic(directory / "scene.toml", tomli_w.dumps(data))


def scene_mesh_with_cables(structure: trimesh.Trimesh, cables: tuple[Cable, ...]) -> trimesh.Trimesh:
    """The structure and the cable tubes as one mesh, as a scanner or a viewer sees the tunnel."""
    return trimesh.util.concatenate([structure, cables_mesh(cables)[0]])


def scan_scene_name(scene: Scene) -> str:
    """The name of the scene a simulated scan of `scene` writes."""
    return f"{scene.name}-scan"


def corridor_stations(corridor: Corridor, spacing_m: float, height_m: float) -> np.ndarray:
    """Scan stations (n, 3) along the corridor's centre line, every spacing_m from half a spacing in."""
    xy = np.asarray(corridor.centerline, dtype=float)
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    at = np.arange(spacing_m / 2, s[-1], spacing_m)
    return np.column_stack([np.interp(at, s, xy[:, 0]), np.interp(at, s, xy[:, 1]),
                            np.full(len(at), height_m)])


def simulate_scene_scan(scene: Scene, params: LidarParams | None = None,
                        heights_m: tuple[float, ...] | None = None, origins: bool = False) -> np.ndarray:
    """The points (n, 3) of a simulated LiDAR scan of a mesh scene, from stations along its corridor
    at params.height_m, or at each of `heights_m` in turn (a mast moved up between passes: one
    height level with a tier sees only the outer cable of it). With `origins`, (n, 6): each
    point and the station that saw it; the points are the same either way."""
    params = params or LidarParams()
    if scene.kind != "mesh":
        raise SceneError(f"{scene.source}: a simulated scan needs a mesh scene, this one is a cloud")
    # The scanner sees the tunnel as built, cables included: scan the file, not the cut scene.
    mesh = load_mesh(scene.source)
    parts = []
    for k, h in enumerate(heights_m or (params.height_m,)):
        stations = corridor_stations(scene.corridor, params.station_spacing_m, h)
        parts.append(simulate_lidar(mesh, stations, replace(params, height_m=h, seed=params.seed + k),
                                    origins))
    return np.vstack(parts)


def write_scan_scene(scene: Scene, directory: Path, params: LidarParams | None = None,
                     voxel_m: float = GeometrySpec.voxel_m) -> Path:
    """Scan a mesh scene with the simulated LiDAR from stations along its corridor; write
    DIR/scene.toml (its cloud voxelised at voxel_m), DIR/cloud.ply (each point with its station,
    as a real scan records it) and the same cables."""
    points = simulate_scene_scan(scene, params, origins=True)
    with atomic_path(directory / "cloud.ply") as tmp:
        save_cloud_ply(points, tmp)
    spec = SceneSpec(scan_scene_name(scene), GeometrySpec(cloud="cloud.ply", voxel_m=voxel_m), "cables.toml",
                     scene.corridor)
    return write_scene(directory, spec, scene.cables)
