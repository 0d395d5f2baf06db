"""The collision world: a robot's collision geometry placed by Pinocchio FK against a scene in coal.

The scene enters as two coal objects: the structure (a BVH over the mesh triangles, or an
OcTree over the scan voxels) and the listed cables (one BVH over their tubes). Culling works at
two levels. Per carrier pose, only the triangles and voxels within the robot's reach (plus
`REPORT_RANGE_M`) are kept, unless the world holds the whole scene (`whole_scene`); per state,
the bounding-volume hierarchies skip every triangle or voxel whose box is farther from a link
than its margin. Long triangles (walls, straight cable runs) would make boxes that contain the
whole tunnel, so meshes are first split to edges of at most `MAX_EDGE_M`. Every pair,
link-structure, link-cables and non-adjacent link-link, carries its own security margin, so a
state check is one `pin.computeCollisions` call: FK, placements and all pairs in C++.

The carrier pose moves the scene, not the robot: the scene objects are placed at base_T_scene
and FK runs in the base frame as Pinocchio builds it.
"""

from __future__ import annotations

import itertools
import math
from collections import OrderedDict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import coal
import numpy as np
import pinocchio as pin
import trimesh
from trimesh.remesh import subdivide_to_size

from tendonplan.errors import UserInputError
from tendonplan.robot.selfcollision import TOUCHING, geometry_link, self_pair_rule, tip_link
from tendonplan.robot.shapes import reach_bound
from tendonplan.scene.cables import Cable, cables_mesh, segment_distance
from tendonplan.scene.scene import Scene

if TYPE_CHECKING:
    from tendonplan.robot import Robot

STRUCTURE = "structure"
CABLES = "cables"
MAX_EDGE_M = 1.0
# Scene parts farther than this beyond the robot's reach are dropped at each carrier pose, so
# distances up to it are exact; beyond it they are lower bounds of nothing (reported as such).
REPORT_RANGE_M = 0.5
# Cropped scene parts kept per source (_StructureSource), by their estimated resident size: coal
# 3.0.3 measured here at 557 bytes a triangle of an OBBRSS BVH and 52 a point of an OcTree
# (a 2 cm scan's crop at one stop: ~6 MiB; a mesh's: ~1 MiB), rounded up.
CROP_CACHE_BYTES = 256 * 2**20
BVH_BYTES_PER_TRIANGLE = 600
OCTREE_BYTES_PER_POINT = 64


@dataclass(frozen=True)
class ClearanceParams:
    """Required gaps (m): every link to cables and structure, the probe to jackets, link to link."""

    clearance_m: float = 0.05
    probe_standoff_m: float = 0.03
    # how far inside its standoff any point of the probe may come: the IK's position tolerance
    # (1 mm), the rim of a probe tilted in its acceptance cone (radius × sin θ: 8 mm × sin 15° =
    # 2.1 mm) and the facet of the collision world's 16-sided tubes (2.5 mm on a 0.12 m sleeve)
    probe_tolerance_m: float = 0.006
    self_clearance_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("clearance_m", "probe_standoff_m", "probe_tolerance_m", "self_clearance_m"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class CarrierPose:
    """The arm base in the scene frame: x, y (m), yaw about +Z (rad), mast height z (m), and the
    mast head's tilt about the carrier's forward axis (rad);
    scene_T_base = Trans(x, y, z) · Rz(yaw) · Rx(tilt)."""

    x: float
    y: float
    yaw: float = 0.0
    z: float = 0.4
    tilt: float = 0.0

    @classmethod
    def parse(cls, text: str, deg: bool = False, default_z: float = 0.4) -> CarrierPose:
        """`X,Y,YAW`, `X,Y,YAW,Z` or `X,Y,YAW,Z,TILT`; YAW and TILT in degrees if `deg`."""
        parts = text.split(",")
        if len(parts) not in (3, 4, 5):
            raise UserInputError(f"--base {text!r}: expected X,Y,YAW or X,Y,YAW,Z or X,Y,YAW,Z,TILT")
        try:
            values = [float(p) for p in parts]
        except ValueError:
            raise UserInputError(f"--base {text!r}: not all numbers") from None
        if not all(math.isfinite(v) for v in values):
            raise UserInputError(f"--base {text!r}: values must be finite")
        if len(values) == 3:
            values.append(default_z)
        if deg:
            values[2] = math.radians(values[2])
            if len(values) == 5:
                values[4] = math.radians(values[4])
        return cls(*values)

    def se3(self) -> pin.SE3:
        """scene_T_base."""
        rotation = pin.utils.rotate("z", self.yaw) @ pin.utils.rotate("x", self.tilt)
        return pin.SE3(rotation, np.array([self.x, self.y, self.z]))


class CarrierPoseError(UserInputError):
    """A carrier pose the carrier cannot take: outside the scene's corridor or its mast range."""


def check_carrier_pose(scene: Scene, pose: CarrierPose) -> None:
    """Refuse a pose outside `scene`'s corridor or mast range, with the reason."""
    reason = scene.corridor.pose_violation(pose.x, pose.y, pose.z)
    if reason is not None:
        raise CarrierPoseError(f"carrier pose of scene {scene.name!r}: {reason}")


@dataclass(frozen=True)
class LinkClearance:
    """A link's smallest distance to the scene (m), the gap it must keep, and to what."""

    distance_m: float
    required_m: float
    nearest: str


@dataclass(frozen=True)
class CheckResult:
    """One state checked in full: collision, colliding pairs, clearance per link."""

    collision: bool
    pairs: list[tuple[str, str]]
    min_clearance_m: float
    clearances: dict[str, LinkClearance]

    def as_dict(self) -> dict[str, object]:
        return {
            "collision": self.collision,
            "pairs": [list(p) for p in self.pairs],
            "min_clearance": self.min_clearance_m,
            "clearances": {k: {"distance_m": v.distance_m, "required_m": v.required_m,
                               "nearest": v.nearest} for k, v in self.clearances.items()},
        }


class CollisionWorld:
    """A robot's links against one scene and themselves, at a carrier pose; built once, reused."""

    def __init__(
        self,
        model: pin.Model,
        collision_model: pin.GeometryModel,
        scene: Scene,
        *,
        coordinate_map: np.ndarray | None = None,
        tip_frame: str | None = None,
        probe_link: str | None = None,
        params: ClearanceParams | None = None,
        allowed_self_pairs: Iterable[tuple[str, str]] = (),
        reference_q: np.ndarray | None = None,
        whole_scene: bool = False,
    ) -> None:
        """`coordinate_map` E maps planning coordinates to joint values (q_model = E q).

        `whole_scene`: each scene part is one coal object of the whole scene, placed at every
        pose, instead of a crop to the robot's reach built at each new pose (and kept, up to
        CROP_CACHE_BYTES). The same verdicts, and distances (to coal's 1e-6 m) wherever they are
        within the report range; a penetration depth (coal's estimate from the triangles it meets
        first) may differ, and so may which of nearly equal points coal names as a witness (the
        IK's clearance rows start from them: on the 10 m `rect` 387 of 12 056 answers moved, most
        by 1e-15 rad, no verdict). For a solver moved over hundreds of poses in no order, as in
        the stops stage, where building crops (about 18 ms each on `rect`) costs more than the
        larger tree's queries.

        The probe link is `probe_link`, else the link carrying `tip_frame`; it alone may come to
        the standoff of a cable jacket. Self pairs follow `robot.selfcollision.self_pair_rule` at
        `reference_q` (default 0) with the self clearance as contact margin, minus the link pairs
        named in `allowed_self_pairs`.
        """
        self.model = model
        self.data = model.createData()
        self.scene = scene
        self.params = params or ClearanceParams()
        self.whole_scene = whole_scene
        self.E = np.eye(model.nq) if coordinate_map is None else np.asarray(coordinate_map, float)
        if self.E.shape[0] != model.nq:
            raise ValueError(f"coordinate_map has {self.E.shape[0]} rows, the model nq={model.nq}")
        self.geom = pin.GeometryModel()
        self.link_of: list[str] = []  # per robot geometry
        for g in collision_model.geometryObjects:
            self.geom.addGeometryObject(g.copy())
            self.link_of.append(geometry_link(model, g))
        self.links = list(dict.fromkeys(self.link_of))
        self.robot_geom = collision_model
        self.probe_link = self._probe_link(probe_link, tip_frame)
        self.reach_m = reach_bound(model, collision_model)
        self._structure = _StructureSource(scene)
        self._cables = _StructureSource.for_cables(scene)
        placeholder = coal.Sphere(1e-6)  # replaced by the cropped scene at each set_base
        for name in (STRUCTURE, CABLES):
            self.geom.addGeometryObject(pin.GeometryObject(name, 0, 0, pin.SE3.Identity(),
                                                           placeholder))
        self.structure_id, self.cables_id = self.geom.ngeoms - 2, self.geom.ngeoms - 1
        allowed = {frozenset(p) for p in allowed_self_pairs}
        unknown = sorted({n for p in allowed for n in p} - set(self.links))
        if unknown:
            raise UserInputError(f"allowed_self_pairs: no link(s) {', '.join(unknown)} with "
                                 f"collision geometry; links are {', '.join(self.links)}")
        self.pairs: list[tuple[int, int]] = []
        self.margins: list[float] = []
        self._add_scene_pairs()
        q_ref = np.zeros(self.E.shape[1]) if reference_q is None else np.asarray(reference_q, float)
        self.touching = self._add_self_pairs(allowed, q_ref)
        start = scene.corridor.centerline[0]
        self.set_base(CarrierPose(start[0], start[1], 0.0, scene.corridor.mast_min_m))

    @classmethod
    def for_robot(cls, robot: Robot, scene: Scene, **kwargs: Any) -> CollisionWorld:
        """The world for a tendonplan Robot: its geometry, coordinate map and tip frame; the
        reference pose for touching links is q = 0 clipped into the limits."""
        kwargs.setdefault("tip_frame", robot.tip_frame)
        kwargs.setdefault("reference_q", np.clip(np.zeros(robot.nq), robot.lower, robot.upper))
        return cls(robot.model, robot.collision_model, scene, coordinate_map=robot.E, **kwargs)

    @classmethod
    def on_carrier(cls, robot: Robot, scene: Scene, pose: CarrierPose, **kwargs: Any
                   ) -> tuple[Robot, CollisionWorld]:
        """The robot mounted at the carrier pose and its world there: one pose for both, so the
        IK's world frame and the collision check's cannot disagree."""
        world = cls.for_robot(robot, scene, **kwargs)
        world.set_base(pose)
        return robot.with_mount(pose.se3()), world

    # --- set-up ---------------------------------------------------------------------------

    def _probe_link(self, probe_link: str | None, tip_frame: str | None) -> str | None:
        if probe_link is not None:
            if probe_link not in self.links:
                raise UserInputError(f"probe link {probe_link!r} has no collision geometry; "
                                     f"links are {', '.join(self.links)}")
            return probe_link
        if tip_frame is None:
            return None
        if not self.model.existFrame(tip_frame):
            raise UserInputError(f"tip frame {tip_frame!r} is not a frame of the model")
        return tip_link(self.model, self.links, self.model.getFrameId(tip_frame))

    def _add_scene_pairs(self) -> None:
        p = self.params
        # A polygonal tube holds the round jacket (it lies outside by at most the facet), so a
        # gap to the tube is a gap to the jacket at least as wide: the same margins as the
        # independent checker's round capsules, never less. probe_tolerance_m covers the facet
        # (ClearanceParams), so a probe at the standoff still counts as free.
        probe_margin = max(p.probe_standoff_m - p.probe_tolerance_m, 0.0)
        for i, link in enumerate(self.link_of):
            self._pair(i, self.structure_id, p.clearance_m)
            self._pair(i, self.cables_id, probe_margin if link == self.probe_link else p.clearance_m)

    def _add_self_pairs(self, allowed: set[frozenset[str]], q_ref: np.ndarray) -> list[tuple[str, str]]:
        """Add the self pairs; return the link pairs left out because they touch at q_ref."""
        margin = self.params.self_clearance_m
        pairs, excluded = self_pair_rule(self.model, self.robot_geom, self.E @ q_ref, margin)
        for pair in pairs:
            if frozenset((self.link_of[pair.first], self.link_of[pair.second])) not in allowed:
                self._pair(pair.first, pair.second, margin)
        return sorted({e.links for e in excluded if e.reason == TOUCHING})

    def _pair(self, i: int, j: int, margin: float) -> None:
        self.geom.addCollisionPair(pin.CollisionPair(i, j))
        self.pairs.append((i, j))
        self.margins.append(margin)

    # --- queries --------------------------------------------------------------------------

    def set_base(self, pose: CarrierPose) -> None:
        """Put the arm base at `pose`: crop the scene to the robot's reach, place it in the base frame.

        A pose outside the scene's corridor or mast range raises CarrierPoseError: the arm cannot
        be there, so no verdict about it may be given.
        """
        check_carrier_pose(self.scene, pose)
        self.base = pose
        centre = np.array([pose.x, pose.y, pose.z])
        radius = self.reach_m + max(self.margins) + REPORT_RANGE_M
        base_T_scene = pose.se3().inverse()
        present = {}
        for k, source in ((self.structure_id, self._structure), (self.cables_id, self._cables)):
            obj = source.whole()[0] if self.whole_scene else source.crop(centre, radius)
            present[k] = obj is not None
            if obj is not None:
                self.geom.geometryObjects[k].geometry = obj
            self.geom.geometryObjects[k].placement = base_T_scene
        # Pair functors hold the geometry pointers, so the data is rebuilt with the new objects.
        self.geom_data = pin.GeometryData(self.geom)
        for k, ((_, j), margin) in enumerate(zip(self.pairs, self.margins, strict=True)):
            self.geom_data.collisionRequests[k].security_margin = margin
            if not present.get(j, True):
                self.geom_data.deactivateCollisionPair(k)
        self._present = present

    def whole_part(self, k: int) -> tuple[coal.CollisionGeometry | None, np.ndarray, np.ndarray]:
        """Scene object k (structure_id or cables_id) uncropped, in the scene frame, with its
        bounding box (lo, hi): a superset of every crop `set_base` makes of it."""
        if k not in (self.structure_id, self.cables_id):
            raise ValueError(f"geometry {k} is not a scene part")
        return (self._structure if k == self.structure_id else self._cables).whole()

    def collides(self, q: np.ndarray) -> bool:
        """True if any pair is closer than its margin at coordinates q (stops at the first)."""
        return bool(pin.computeCollisions(self.model, self.data, self.geom, self.geom_data,
                                          self.E @ np.asarray(q, dtype=float), True))

    def collides_pairs(self, q: np.ndarray, pairs: Sequence[int]) -> bool:
        """collides() over the pairs `pairs` (indices into `self.pairs`) alone: for a caller that
        has proved every other pair clear. Inactive pairs (a scene part absent here) are skipped."""
        pin.updateGeometryPlacements(self.model, self.data, self.geom, self.geom_data,
                                     self.E @ np.asarray(q, dtype=float))
        active = self.geom_data.activeCollisionPairs
        return any(active[k] and pin.computeCollision(self.geom, self.geom_data, k) for k in map(int, pairs))

    def collides_many(self, Q: np.ndarray, bases: Sequence[CarrierPose] | None = None) -> np.ndarray:
        """collides() for each row of Q (n, nq), optionally each at its own carrier pose.

        A new pose costs a crop of the scene (milliseconds); keep rows of one pose together.
        """
        Qm = np.ascontiguousarray(np.atleast_2d(np.asarray(Q, dtype=float)) @ self.E.T)
        if bases is not None and len(bases) != len(Qm):
            raise ValueError(f"{len(bases)} carrier poses for {len(Qm)} configurations")
        out = np.empty(len(Qm), dtype=bool)
        saved = self.base
        for k, qm in enumerate(Qm):
            if bases is not None and bases[k] != self.base:
                self.set_base(bases[k])
            out[k] = pin.computeCollisions(self.model, self.data, self.geom, self.geom_data,
                                           qm, True)
        if self.base != saved:
            self.set_base(saved)
        return out

    def check(self, q: np.ndarray) -> CheckResult:
        """All colliding pairs and each link's smallest distance to the scene, at q."""
        qm = self.E @ np.asarray(q, dtype=float)
        pin.computeCollisions(self.model, self.data, self.geom, self.geom_data, qm, False)
        pin.computeDistances(self.model, self.data, self.geom, self.geom_data, qm)
        pairs: list[tuple[str, str]] = []
        best: dict[str, LinkClearance] = {}
        for k, (i, j) in enumerate(self.pairs):
            if not self._present.get(j, True):
                continue
            dist = self.geom_data.distanceResults[k]
            margin = self.margins[k]
            other = self._name(j, dist)
            if self.geom_data.collisionResults[k].isCollision() and (self.link_of[i], other) not in pairs:
                pairs.append((self.link_of[i], other))
            if j >= self.structure_id:  # scene pair: keep the one nearest its margin per link
                link = self.link_of[i]
                d = float(dist.min_distance)
                if link not in best or d - margin < best[link].distance_m - best[link].required_m:
                    best[link] = LinkClearance(d, margin, other)
        clearances = {link: best.get(link, LinkClearance(math.inf, self.params.clearance_m, ""))
                      for link in self.links}
        min_clear = min(c.distance_m for c in clearances.values())
        return CheckResult(bool(pairs), pairs, min_clear, clearances)

    def _name(self, j: int, dist: coal.DistanceResult) -> str:
        """What the second object of a pair is: the structure, a cable by id, or a link."""
        if j == self.structure_id:
            return STRUCTURE
        if j == self.cables_id:
            point = self.base.se3().act(np.asarray(dist.getNearestPoint2()))
            return f"cable {self.scene.cables[nearest_cable(point, self.scene.cables)].id}"
        return self.link_of[j]

    @property
    def self_pairs(self) -> list[tuple[str, str]]:
        """The link pairs tested for self-collision (non-adjacent, not touching, not allowed)."""
        return sorted({tuple(sorted((self.link_of[i], self.link_of[j])))  # type: ignore[misc]
                       for i, j in self.pairs if j < self.structure_id})


class _StructureSource:
    """The full scene part (mesh split to short edges, or voxels) that set_base crops from.

    The last crops are kept by centre and radius, up to CROP_CACHE_BYTES of them: a stops run
    moves one solver over hundreds of candidate stops at a few dozen positions (every yaw and
    tilt of a position has its crop), in no order, and building the BVH was a sixth of a design
    confirmation's time."""

    def __init__(self, scene: Scene, mesh: trimesh.Trimesh | None = None) -> None:
        self.voxel_m = scene.voxel_m
        # centre and radius -> (crop, its estimated bytes), the least recently used first
        self._crops: OrderedDict[tuple[float, ...], tuple[coal.CollisionGeometry | None, int]] = OrderedDict()
        self._crop_bytes = 0
        self._whole: tuple[coal.CollisionGeometry | None, np.ndarray, np.ndarray] | None = None
        self.points: np.ndarray | None = None
        self.vertices: np.ndarray | None = None
        mesh = mesh if mesh is not None else scene.mesh
        if mesh is not None:
            self.vertices, self.faces = subdivide_to_size(np.asarray(mesh.vertices, dtype=float),
                                                          np.asarray(mesh.faces), MAX_EDGE_M)
            tri = self.vertices[self.faces]
            self.lo, self.hi = tri.min(axis=1), tri.max(axis=1)
        else:
            self.points = np.ascontiguousarray(scene.voxels, dtype=float)

    @classmethod
    def for_cables(cls, scene: Scene) -> _StructureSource:
        return cls(scene, cables_mesh(scene.cables)[0])

    def whole(self) -> tuple[coal.CollisionGeometry | None, np.ndarray, np.ndarray]:
        """The whole part as one coal object and its bounding box (lo, hi), or (None, 0, 0) when
        it is empty; built on first use, then kept."""
        if self._whole is None:
            self._whole = self._build_whole()
        return self._whole

    def _build_whole(self) -> tuple[coal.CollisionGeometry | None, np.ndarray, np.ndarray]:
        if self.vertices is not None:
            if not len(self.faces):
                return None, np.zeros(3), np.zeros(3)
            return bvh_model(self.vertices, self.faces), self.lo.min(axis=0), self.hi.max(axis=0)
        assert self.points is not None
        if not len(self.points):
            return None, np.zeros(3), np.zeros(3)
        half = self.voxel_m  # an OcTree leaf holding a point lies within a voxel of it
        return (coal.makeOctree(self.points, self.voxel_m), self.points.min(axis=0) - half,
                self.points.max(axis=0) + half)

    def crop(self, centre: np.ndarray, radius: float) -> coal.CollisionGeometry | None:
        """A coal object of the parts within `radius` of `centre`, or None if there are none."""
        key = (*map(float, centre), float(radius))
        if key in self._crops:
            self._crops.move_to_end(key)
            return self._crops[key][0]
        obj, size = self._crop(centre, radius)
        self._crops[key] = (obj, size)
        self._crop_bytes += size
        while self._crop_bytes > CROP_CACHE_BYTES and len(self._crops) > 1:
            _, (_, dropped) = self._crops.popitem(last=False)
            self._crop_bytes -= dropped
        return obj

    def _crop(self, centre: np.ndarray, radius: float) -> tuple[coal.CollisionGeometry | None, int]:
        """The crop and its estimated bytes."""
        if self.vertices is not None:
            near = np.linalg.norm(np.clip(centre, self.lo, self.hi) - centre, axis=1) <= radius
            if not near.any():
                return None, 0
            used, faces = np.unique(self.faces[near], return_inverse=True)
            bvh = bvh_model(self.vertices[used], faces.reshape(-1, 3))
            return bvh, BVH_BYTES_PER_TRIANGLE * int(near.sum())
        assert self.points is not None
        near = np.linalg.norm(self.points - centre, axis=1) <= radius + self.voxel_m
        if not near.any():
            return None, 0
        points = np.ascontiguousarray(self.points[near])
        return coal.makeOctree(points, self.voxel_m), OCTREE_BYTES_PER_POINT * len(points)


def nearest_cable(point: np.ndarray, cables: Sequence[Cable]) -> int:
    """Index of the cable whose jacket (or joint sleeve) is nearest to `point` (scene frame)."""
    gaps = [min(float(segment_distance(point[None], a, b)[0]) - r
                for xyz, r in c.tubes() for a, b in itertools.pairwise(xyz)) for c in cables]
    return int(np.argmin(gaps))


def bvh_model(vertices: np.ndarray, faces: np.ndarray) -> coal.BVHModelOBBRSS:
    """A coal OBBRSS BVH over a triangle mesh."""
    bvh = coal.BVHModelOBBRSS()
    bvh.beginModel(len(faces), len(vertices))
    bvh.addVertices(np.ascontiguousarray(vertices, dtype=float))
    bvh.addTriangles(np.ascontiguousarray(faces, dtype=np.int64))
    bvh.endModel()
    return bvh
