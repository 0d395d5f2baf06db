"""Built-in parametric tunnels: `rect` (2.5 m x 1.8 m box section) and `shield` (circular lining).

Everything is laid out in tunnel coordinates (s along the centre line, l across it, left
positive, z up from the floor) and mapped into the scene frame through the centre line, so a
bend in the tunnel bends the lining, the racks and the cables alike.

Racks stand on both walls: a bracket station every `spacing_m` (first one half a spacing in),
three tiers of brackets, one flat three-phase circuit per tier. In `rect` each station is a post
against the wall; the right wall's middle tier is spare until the top circuit drops into it
(the drop), and the outer phase of the left middle circuit carries a joint sleeve, bent away
from its neighbour over the joint bay so the sleeve stays open on every side (the bend).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from tendonplan.config import (
    LENGTH,
    MAX_LENGTH_M,
    MAX_TUNNEL_M,
    Checked,
    ParamError,
    Rule,
    above,
    atomic_path,
    checked,
    each,
    fits_memory,
    ge,
    gt,
    le,
    load_dataclass,
    min_items,
    rules,
)
from tendonplan.errors import ConfigError
from tendonplan.scene.cables import Cable, CableJoint
from tendonplan.scene.scan import save_mesh
from tendonplan.scene.scene import (
    Corridor,
    GeometrySpec,
    SceneError,
    SceneSpec,
    scene_mesh_with_cables,
    write_scene,
)

KINDS = ("rect", "shield")
# Sample spacing (m) of the tight S-bends of cables, and of the tunnel's wide plan bend (its
# chord error stays under 1 mm for bend radii above 8 m).
CURVE_STEP_M = 0.05
ARC_STEP_M = 0.25
PHASES = "ABC"
SHIELD_PROFILE_POINTS = 65  # points of the shield lining's arc
BOX_TRIANGLES = 12  # a post or a bracket
# Peak memory per structure triangle of building and writing a tunnel (the mesh, the cables'
# tubes, the PLY and GLB exports): 0.6-1.2 KiB measured for 1-3 km tunnels; twice that, to be safe.
BYTES_PER_TRIANGLE = 2048
_FRACTION: tuple[Rule, ...] = (ge(0.0), le(1.0))
_TUNNEL_LENGTH: tuple[Rule, ...] = (gt(0.0), le(MAX_TUNNEL_M))


@dataclass(frozen=True)
class RackParams(Checked):
    """Wall racks and the circuits on them (m, kV): stations, bracket tiers, cable layout."""

    # brackets one spacing apart must not overlap
    spacing_m: float = checked(1.0, *LENGTH, above("bracket_width_m"))
    bracket_depth_m: float = checked(0.8, *LENGTH)  # from the wall; must carry the outer phase (validate)
    bracket_width_m: float = checked(0.05, *LENGTH)  # along the tunnel
    bracket_thickness_m: float = checked(0.05, *LENGTH)
    # bracket top surfaces
    tier_heights_m: tuple[float, ...] = field(default=(0.45, 0.85, 1.25),
                                              metadata=rules(min_items(1), each(*LENGTH)))
    cable_radius_m: float = checked(0.06, *LENGTH)
    cable_spacing_m: float = checked(0.2, *LENGTH)  # centre to centre
    wall_gap_m: float = checked(0.2, *LENGTH)  # wall to the centre of the nearest cable
    voltage_kv: float = checked(220.0, ge(0.0), le(1200.0))  # 1100 kV: the highest in service

    def stations(self, length_m: float) -> np.ndarray:
        """Positions s of the bracket stations along the tunnel."""
        return np.arange(self.spacing_m / 2, length_m, self.spacing_m)

    def validate(self, outer_offset_m: float = 0.0) -> None:
        """Refuse layouts whose cables would not rest on the brackets or touch each other."""
        r, tiers = self.cable_radius_m, self.tier_heights_m
        if self.cable_spacing_m < 2 * r or self.wall_gap_m < r:
            raise SceneError(f"cable_spacing_m >= {2 * r} and wall_gap_m >= {r} are needed so "
                             "cables clear each other and the wall")
        reach = self.wall_gap_m + 2 * self.cable_spacing_m + outer_offset_m + r
        if self.bracket_depth_m < reach:
            raise SceneError(f"bracket_depth_m={self.bracket_depth_m} does not carry the outer "
                             f"phase: needs >= {reach:.3f} m (wall_gap_m + 2 cable_spacing_m "
                             "+ bay offset + cable_radius_m)")
        gaps = np.diff(tiers)
        if len(tiers) == 0 or (gaps <= 2 * r + self.bracket_thickness_m).any():
            raise SceneError(f"tier_heights_m={list(tiers)} must rise with gaps > "
                             f"{2 * r + self.bracket_thickness_m:.3f} m")


def _triangles(length: float, rack: RackParams, posts: int, arc_length: float,
               profile_points: int) -> float:
    """Structure triangles of a tunnel: a post and a bracket per tier at every station on both
    walls, and the lining swept through its samples (the ends and the arc's)."""
    boxes = 2 * (length / rack.spacing_m) * (len(rack.tier_heights_m) + posts)
    return BOX_TRIANGLES * boxes + 2 * profile_points * (2 + arc_length / ARC_STEP_M)


def _memory(triangles: float, rack: RackParams) -> tuple[float, str]:
    """Bytes and what they hold; the rack (built, so checked, already) sets the station count."""
    return (triangles * BYTES_PER_TRIANGLE,
            f"{triangles:.3g} structure triangles at rack.spacing_m = {rack.spacing_m!r}")


def _rect_memory(p: RectTunnelParams) -> tuple[float, str]:
    return _memory(_triangles(p.length_m, p.rack, 1, 0.0, 4), p.rack)


def _shield_memory(p: ShieldTunnelParams) -> tuple[float, str]:
    return _memory(_triangles(p.length_m, p.rack, 0, p.length_m / 2, SHIELD_PROFILE_POINTS), p.rack)




def _inside_lining(depth: float, p: ShieldTunnelParams) -> str | None:
    radius = p.diameter_m / 2
    return None if depth < radius else f"must be < diameter_m / 2 = {radius!r} (the lining's radius)"


def _bend_keeps_lining(angle_deg: float, p: ShieldTunnelParams) -> str | None:
    """The bend's centre-line radius must exceed the lining's, or its inner side folds over."""
    if angle_deg == 0.0:
        return None
    radius = (p.length_m / 2) / math.radians(abs(angle_deg))
    if radius > p.diameter_m / 2:
        return None
    return (f"bends the centre line to a radius of {radius:.3g} m over length_m / 2, inside the "
            f"lining (diameter_m / 2 = {p.diameter_m / 2!r})")


@dataclass(frozen=True)
class RectTunnelParams(Checked):
    """The rectangular tunnel (m): section, racks, and where its drop and joint bay are."""

    length_m: float = checked(10.0, *_TUNNEL_LENGTH, fits_memory(_rect_memory))
    width_m: float = checked(2.5, *LENGTH)
    height_m: float = checked(1.8, *LENGTH)
    post_section_m: float = checked(0.06, *LENGTH)  # square posts against the wall, one per station
    rack: RackParams = field(default_factory=RackParams)
    # fraction of the length, snapped to the middle of a bracket span
    drop_at: float = checked(0.6, *_FRACTION)
    drop_length_m: float = checked(0.8, *LENGTH)
    # fraction of the length, snapped to the middle of a bracket span
    joint_at: float = checked(0.3, *_FRACTION)
    joint_length_m: float = checked(0.9, *LENGTH)  # fits between two brackets
    joint_radius_m: float = checked(0.125, *LENGTH)
    # the jointed phase moves this far from its neighbour
    joint_bay_offset_m: float = checked(0.1, ge(0.0), le(MAX_LENGTH_M))
    bend_length_m: float = checked(0.8, *LENGTH)  # each S-bend of the drop and of the joint bay
    corridor_half_width_m: float = checked(0.25, *LENGTH)


@dataclass(frozen=True)
class ShieldTunnelParams(Checked):
    """The circular shield tunnel (m, deg): lining, floor fill, a plan bend in its middle half."""

    length_m: float = checked(10.0, *_TUNNEL_LENGTH, fits_memory(_shield_memory))
    diameter_m: float = checked(3.0, *LENGTH)
    # invert fill: the floor lies this far above the lining bottom
    floor_depth_m: float = checked(0.4, gt(0.0), _inside_lining)
    # turn over the middle half of the length (left positive)
    bend_angle_deg: float = checked(15.0, ge(-180.0), le(180.0), _bend_keeps_lining)
    rack: RackParams = field(default_factory=RackParams)
    corridor_half_width_m: float = checked(0.25, *LENGTH)


@dataclass
class BuiltScene:
    """A built-in scene: structure mesh (no cables), cables and carrier corridor."""

    name: str
    structure: trimesh.Trimesh
    cables: tuple[Cable, ...]
    corridor: Corridor

    def write(self, directory: str | Path) -> Path:
        """DIR/scene.toml, the mesh with cables as tunnel.ply and tunnel.glb, and cables.toml."""
        directory = Path(directory)
        full = scene_mesh_with_cables(self.structure, self.cables)
        for name in ("tunnel.ply", "tunnel.glb"):
            with atomic_path(directory / name) as tmp:
                save_mesh(full, tmp, Path(name).suffix)
        spec = SceneSpec(self.name, GeometrySpec(mesh="tunnel.ply"), "cables.toml", self.corridor)
        return write_scene(directory, spec, self.cables)


# --- centre line --------------------------------------------------------------------------


@dataclass(frozen=True)
class _Centreline:
    """Straight, then a circular arc turning by `angle` (rad, left positive), then straight."""

    length: float
    arc_start: float = 0.0
    arc_length: float = 0.0
    angle: float = 0.0

    def frame(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Plan position (n, 2) and unit left normal (n, 2) at arc lengths s."""
        s = np.asarray(s, dtype=float)
        u = np.clip(s - self.arc_start, 0.0, self.arc_length)
        heading = self.angle * u / self.arc_length if self.arc_length else np.zeros_like(s)
        if self.angle:
            radius = self.arc_length / self.angle
            arc = np.stack([radius * np.sin(heading), radius * (1 - np.cos(heading))], axis=-1)
        else:
            arc = np.stack([u, np.zeros_like(u)], axis=-1)
        before = np.minimum(s, self.arc_start)
        after = np.maximum(s - self.arc_start - self.arc_length, 0.0)
        t = np.stack([np.cos(heading), np.sin(heading)], axis=-1)
        xy = np.stack([before, np.zeros_like(s)], axis=-1) + arc + after[..., None] * t
        return xy, np.stack([-t[..., 1], t[..., 0]], axis=-1)

    def to_scene(self, s: np.ndarray, lat: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Tunnel coordinates (s, l, z) to scene points (n, 3)."""
        xy, normal = self.frame(s)
        return np.column_stack([xy + np.asarray(lat)[..., None] * normal, z])

    def samples(self, extra: Sequence[tuple[float, float]] = ()) -> np.ndarray:
        """Stations s: the ends, dense in the arc and in each (start, end) interval of `extra`."""
        parts = [np.array([0.0, self.length])]
        arc = (self.arc_start, self.arc_start + self.arc_length, ARC_STEP_M)
        for a, b, step in [arc, *((a, b, CURVE_STEP_M) for a, b in extra)]:
            if b > a:
                parts.append(np.linspace(a, b, max(2, math.ceil((b - a) / step) + 1)))
        s = np.unique(np.concatenate(parts))
        return s[(s >= 0) & (s <= self.length)]


# --- builders -----------------------------------------------------------------------------


def build_scene(kind: str, length_m: float | None = None, params: Path | None = None) -> BuiltScene:
    """The built-in scene `kind` with its defaults, a params TOML and/or a length override."""
    if kind not in KINDS:
        raise SceneError(f"unknown built-in scene {kind!r}; choose one of {', '.join(KINDS)}")
    cls = RectTunnelParams if kind == "rect" else ShieldTunnelParams
    p = load_dataclass(cls, params) if params else cls()
    if length_m is not None:
        try:
            p = dataclasses.replace(p, length_m=length_m)
        except ParamError as exc:
            raise ConfigError(f"--length: {exc}") from None
    return rect_tunnel(p) if isinstance(p, RectTunnelParams) else shield_tunnel(p)


def rect_tunnel(p: RectTunnelParams) -> BuiltScene:
    """The rectangular tunnel with racks on both walls, a drop, a joint bay and its bends."""
    rack = p.rack
    rack.validate(p.joint_bay_offset_m)
    if p.length_m < 4 * rack.spacing_m:
        raise SceneError(f"length_m={p.length_m} is too short for the drop and the joint bay: "
                         f"needs >= {4 * rack.spacing_m} m")
    drop = _mid_span(p.drop_at * p.length_m, rack, p.length_m)
    joint = _mid_span(p.joint_at * p.length_m, rack, p.length_m)
    _fits_span("drop_length_m", p.drop_length_m, rack)
    _fits_span("bend_length_m", p.bend_length_m, rack)
    _fits_span("joint_length_m", p.joint_length_m, rack)
    line = _Centreline(p.length_m)
    half_w = p.width_m / 2
    if rack.tier_heights_m[-1] + 2 * rack.cable_radius_m >= p.height_m:
        raise SceneError(f"top tier {rack.tier_heights_m[-1]} m leaves no room under the ceiling "
                         f"at height_m={p.height_m}")

    def wall(z: np.ndarray | float) -> np.ndarray:
        return np.full_like(np.asarray(z, dtype=float), half_w)

    profile = np.array([[-half_w, 0.0], [half_w, 0.0], [half_w, p.height_m], [-half_w, p.height_m]])
    parts = [_sweep(line, line.samples(), profile)]
    for side in (1.0, -1.0):
        for s in rack.stations(p.length_m):
            parts.append(_box(line, s, p.post_section_m, side * half_w,
                              side * (half_w - p.post_section_m), 0.0, p.height_m))
        parts += _brackets(line, rack, wall, side)

    bay = (joint - rack.spacing_m, joint + rack.spacing_m)
    drop_span = (drop - p.drop_length_m / 2, drop + p.drop_length_m / 2)
    bends = [(c - p.bend_length_m / 2, c + p.bend_length_m / 2) for c in bay]
    tiers = rack.tier_heights_m
    cables = []
    for side, code in ((1.0, "L"), (-1.0, "R")):
        for t, tier_z in enumerate(tiers):
            if side < 0 and t == 1:
                continue  # the spare tier, filled only by the drop
            dropping = side < 0 and t == len(tiers) - 1 and len(tiers) > 1
            for j in range(3):
                jointed = side > 0 and t == 1 and j == 2
                s = line.samples([drop_span] if dropping else bends if jointed else [])
                gap = np.full_like(s, rack.wall_gap_m + j * rack.cable_spacing_m)
                z = np.full_like(s, tier_z + rack.cable_radius_m)
                if dropping:
                    z += (tiers[1] - tier_z) * _blend(s, *drop_span)
                if jointed:
                    gap += p.joint_bay_offset_m * (_blend(s, *bends[0]) - _blend(s, *bends[1]))
                xyz = line.to_scene(s, side * (wall(z) - gap), z)
                joints = ()
                if jointed:
                    at = _arc_length_at(xyz, s, joint)
                    joints = (CableJoint(at, p.joint_length_m, p.joint_radius_m),)
                cables.append(Cable(f"{code}{t + 1}-{PHASES[j]}", _points(xyz), rack.cable_radius_m,
                                    rack.voltage_kv, joints))
    return BuiltScene("rect", trimesh.util.concatenate(parts), tuple(cables),
                      _corridor(line, p.corridor_half_width_m))


def shield_tunnel(p: ShieldTunnelParams) -> BuiltScene:
    """The circular shield tunnel with a flat floor, a plan bend and racks on both sides."""
    rack = p.rack
    rack.validate()
    radius = p.diameter_m / 2
    centre_z = radius - p.floor_depth_m  # floor_depth_m < radius: ShieldTunnelParams checks it
    top = rack.tier_heights_m[-1] + 2 * rack.cable_radius_m
    if rack.tier_heights_m[0] - rack.bracket_thickness_m <= 0 or top >= centre_z + radius:
        raise SceneError(f"tier_heights_m={list(rack.tier_heights_m)} must lie inside the lining")
    line = _Centreline(p.length_m, p.length_m / 4, p.length_m / 2, math.radians(p.bend_angle_deg))

    def wall(z: np.ndarray | float) -> np.ndarray:
        return np.sqrt(np.maximum(radius**2 - (np.asarray(z, dtype=float) - centre_z) ** 2, 0.0))

    floor_half = float(wall(0.0))
    phi0 = math.atan2(-centre_z, floor_half)
    phi = np.linspace(phi0, math.pi - phi0, SHIELD_PROFILE_POINTS)
    arc = np.column_stack([radius * np.cos(phi), centre_z + radius * np.sin(phi)])
    parts = [_sweep(line, line.samples(), arc)]
    for side in (1.0, -1.0):
        parts += _brackets(line, rack, wall, side)
    cables = []
    s = line.samples()
    for side, code in ((1.0, "L"), (-1.0, "R")):
        for t, tier_z in enumerate(rack.tier_heights_m):
            z = np.full_like(s, tier_z + rack.cable_radius_m)
            for j in range(3):
                lat = side * (wall(z) - rack.wall_gap_m - j * rack.cable_spacing_m)
                cables.append(Cable(f"{code}{t + 1}-{PHASES[j]}", _points(line.to_scene(s, lat, z)),
                                    rack.cable_radius_m, rack.voltage_kv))
    return BuiltScene("shield", trimesh.util.concatenate(parts), tuple(cables),
                      _corridor(line, p.corridor_half_width_m))


def _brackets(line: _Centreline, rack: RackParams, wall: Callable[[float], np.ndarray],
              side: float) -> list[trimesh.Trimesh]:
    """One bracket per station and tier, from inside the wall out to bracket_depth_m."""
    out = []
    for s in rack.stations(line.length):
        for top in rack.tier_heights_m:
            bottom = top - rack.bracket_thickness_m
            root = float(max(wall(top), wall(bottom))) + 0.02  # embedded in the wall
            tip = float(wall(top)) - rack.bracket_depth_m
            out.append(_box(line, s, rack.bracket_width_m, side * root, side * tip, bottom, top))
    return out


def _mid_span(s: float, rack: RackParams, length: float) -> float:
    """The middle of the bracket span nearest to s (stations sit at odd half spacings)."""
    k = round(s / rack.spacing_m)
    k = min(max(k, 2), math.floor(length / rack.spacing_m) - 2)
    return k * rack.spacing_m


def _fits_span(name: str, length: float, rack: RackParams) -> None:
    free = rack.spacing_m - rack.bracket_width_m
    if length > free:
        raise SceneError(f"{name}={length:.3f} must fit between two brackets ({free:.3f} m)")


def _blend(s: np.ndarray, a: float, b: float) -> np.ndarray:
    """Smooth step from 0 before a to 1 after b (half a cosine: no kink at the ends)."""
    u = np.clip((s - a) / (b - a), 0.0, 1.0)
    return (1 - np.cos(math.pi * u)) / 2


def _arc_length_at(xyz: np.ndarray, s: np.ndarray, at: float) -> float:
    length = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xyz, axis=0), axis=1))])
    return float(np.interp(at, s, length))


def _points(xyz: np.ndarray) -> tuple[tuple[float, ...], ...]:
    """Polyline vertices, dropping those that lie on the line through their neighbours."""
    keep = [0]
    for i in range(1, len(xyz) - 1):
        a, b = xyz[keep[-1]], xyz[i + 1]
        ab = b - a
        t = np.clip((xyz[i] - a) @ ab / (ab @ ab), 0.0, 1.0)
        if np.linalg.norm(xyz[i] - a - t * ab) > 1e-5:
            keep.append(i)
    keep.append(len(xyz) - 1)
    return tuple(tuple(float(v) for v in p) for p in xyz[keep])


def _sweep(line: _Centreline, s: np.ndarray, profile: np.ndarray) -> trimesh.Trimesh:
    """The closed cross-section `profile` (l, z) swept along the centre line."""
    m = len(profile)
    ss = np.repeat(s, m)
    pts = line.to_scene(ss, np.tile(profile[:, 0], len(s)), np.tile(profile[:, 1], len(s)))
    i = np.arange(len(s) - 1)[:, None] * m
    k = np.arange(m)[None, :]
    a, b = i + k, i + (k + 1) % m
    faces = np.concatenate([np.stack([a, b, b + m], -1).reshape(-1, 3),
                            np.stack([a, b + m, a + m], -1).reshape(-1, 3)])
    return trimesh.Trimesh(pts, faces, process=False)


def _box(line: _Centreline, s: float, width: float, l0: float, l1: float, z0: float,
         z1: float) -> trimesh.Trimesh:
    """A box centred at station s, spanning l0..l1 across and z0..z1 up."""
    unit = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    v = np.asarray(unit.vertices) + 0.5
    local_s = s + (v[:, 0] - 0.5) * width
    lat = l0 + v[:, 1] * (l1 - l0)
    z = z0 + v[:, 2] * (z1 - z0)
    faces = np.asarray(unit.faces)
    if (l1 - l0) < 0:  # mirrored box: flip faces to keep normals outward
        faces = faces[:, ::-1]
    return trimesh.Trimesh(line.to_scene(local_s, lat, z), faces, process=False)


def _corridor(line: _Centreline, half_width: float) -> Corridor:
    xy, _ = line.frame(line.samples())
    return Corridor(tuple(tuple(float(v) for v in p) for p in xy), half_width)
