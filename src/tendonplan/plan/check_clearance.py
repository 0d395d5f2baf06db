"""The independent checker's clearance term: the robot's geometry against the scene and itself.

Coal objects of its own (plan/check.py, module docstring): the structure near the base as a BVH
of its mesh or an OcTree of its voxels, every jacket and sleeve as cylinders with balls at the
inner vertices, the robot's collision geometry placed by Pinocchio on the checker's own model.
Bounding spheres cull the pairs that cannot be within their gap; coal decides the rest. Also the
bounds the dense grid needs: how far any geometry point moves per unit of each coordinate.

The culls against the scene keep a distance from an earlier state (`KeptDistances`): the
distance from a point to a set is 1-Lipschitz, so a geometry's bounding ball that was D from the
structure (or from every tube) with its centre at c₀ is at least D − |c − c₀| from it with the
centre at c. While that bound clears the gap, nothing is asked; otherwise the ball's distance is
taken afresh at c (coal's for the structure, which must then clear the gap by
`STRUCTURE_SLACK_M`, above coal's distance tolerance; the closed form for the tubes), and the
geometry itself goes to coal only if that is within the gap. On a dense grid a geometry moves
millimetres a state: on the demo job's trajectories 7.6 % of the geometry states needed a
distance afresh (`benchmarks/checker.py` counts them), where every one did before.
"""

from __future__ import annotations

import itertools
import math
from typing import TYPE_CHECKING, Any

import coal
import numpy as np
import pinocchio as pin

from tendonplan.config import MAX_LENGTH_M
from tendonplan.robot.joints import joint_kind
from tendonplan.robot.selfcollision import geometry_link, self_pair_rule, tip_link
from tendonplan.scene.collision import ClearanceParams

if TYPE_CHECKING:
    from tendonplan.plan.check_arm import Arm
    from tendonplan.robot import Robot
    from tendonplan.scene.scene import Scene

STRUCTURE_SLACK_M = 1e-5  # a kept distance must clear the gap by this: coal's distances are ~1e-6 m


def coal_transform(M: pin.SE3) -> coal.Transform3s:
    return coal.Transform3s(M.rotation, M.translation)


def segment_point_distances(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(P, S) distances from each point p (P, 3) to each segment a-b (S, 3)."""
    ab = b - a
    ap = p[:, None, :] - a[None]
    t = np.clip((ap * ab).sum(axis=2) / np.maximum((ab * ab).sum(axis=1), 1e-300), 0.0, 1.0)
    return np.linalg.norm(ap - t[..., None] * ab, axis=2)


def _aligned_z(direction: np.ndarray) -> np.ndarray:
    """A rotation taking +Z to the unit vector `direction` (a cylinder's axis)."""
    z = direction
    helper = np.eye(3)[int(np.argmin(np.abs(z)))]
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


class Clearance:
    """The robot's collision geometry against the scene and itself, with coal objects of our own."""

    def __init__(self, arm: Arm, robot: Robot, scene: Scene, mount: pin.SE3,
                 params: ClearanceParams) -> None:
        self.arm = arm
        self.params = params
        self.gmodel = robot.collision_model
        self.gdata = pin.GeometryData(self.gmodel)
        geoms = list(self.gmodel.geometryObjects)
        self.links = [geometry_link(arm.model, g) for g in geoms]
        probe = tip_link(arm.model, set(self.links), arm.tip)
        self.cable_margin = np.array([params.probe_standoff_m - params.probe_tolerance_m if link == probe
                                      else params.clearance_m for link in self.links]).reshape(-1)
        self.sphere = []  # per geometry: centre in its placement frame, radius (for culling)
        for g in geoms:
            g.geometry.computeLocalAABB()
            self.sphere.append((np.array(g.geometry.aabb_center), float(g.geometry.aabb_radius)))
        self._radii = np.array([r for _, r in self.sphere]).reshape(-1)
        self._balls = [coal.Sphere(r) for _, r in self.sphere]
        self._structure_kept, self._tubes_kept = KeptDistances(len(geoms)), KeptDistances(len(geoms))
        base_T_scene = mount.inverse()
        self.scene_tf = coal_transform(base_T_scene)
        reach = _reach(arm.model, geoms) + max(params.clearance_m, params.probe_standoff_m)
        self.structure = _structure(scene, mount.translation, reach)
        self._tubes(scene, base_T_scene, reach)
        reference = arm.E @ np.clip(np.zeros(arm.E.shape[1]), robot.lower, robot.upper)
        pairs, _ = self_pair_rule(arm.model, self.gmodel, reference, params.self_clearance_m)
        self.self_pairs = [(p.first, p.second) for p in pairs]
        self._self_i = np.array([i for i, _ in self.self_pairs], int)
        self._self_k = np.array([k for _, k in self.self_pairs], int)
        self._requests: dict[float, coal.CollisionRequest] = {}

    def _tubes(self, scene: Scene, base_T_scene: pin.SE3, reach: float) -> None:
        """Every jacket and joint sleeve as the round tube it is, in the base frame: a cylinder
        per segment of its centre line and a ball at each inner vertex (which holds the round
        bend). The ends are flat: a capsule per segment, as before, reached a sleeve's radius
        beyond each end of the sleeve (12.5 cm on rect's L2-C), stricter than the scene's
        sleeve and than the planner's world, so the checker refused a dwell there that both
        call clear. (Each primitive is also kept as a segment with a radius for the cull.) Only
        the primitives within `reach` of the base origin are kept: no geometry point is farther."""
        ends, parts, owner = [], [], []
        R, p = base_T_scene.rotation, base_T_scene.translation
        for cable in scene.cables:
            for xyz, radius in cable.tubes():
                pts = xyz @ R.T + p
                for a, b in itertools.pairwise(pts):
                    length = float(np.linalg.norm(b - a))
                    parts.append((coal.Cylinder(radius, length),
                                 coal.Transform3s(_aligned_z((b - a) / length), (a + b) / 2)))
                    ends.append((a, b, radius))
                    owner.append(cable.id)
                for v in pts[1:-1]:
                    parts.append((coal.Sphere(radius), coal.Transform3s(np.eye(3), v)))
                    ends.append((v, v, radius))
                    owner.append(cable.id)
        a = np.array([e[0] for e in ends]).reshape(-1, 3)
        b = np.array([e[1] for e in ends]).reshape(-1, 3)
        r = np.array([e[2] for e in ends])
        near = np.flatnonzero(segment_point_distances(a, b, np.zeros((1, 3)))[0] - r <= reach)
        self.tube_a, self.tube_b, self.tube_r = a[near], b[near], r[near]
        self.tubes, self.tube_owner = [parts[k] for k in near], [owner[k] for k in near]

    def _request(self, margin: float) -> coal.CollisionRequest:
        req = self._requests.get(margin)
        if req is None:
            req = self._requests[margin] = coal.CollisionRequest()
            req.security_margin = margin
        return req

    def failures(self) -> list[tuple[str, float, float]]:
        """(subject, distance m, required m) of every pair closer than its gap, after kinematics."""
        arm = self.arm
        pin.updateGeometryPlacements(arm.model, arm.data, self.gmodel, self.gdata)
        oMg = self.gdata.oMg
        geoms = self.gmodel.geometryObjects
        placed: dict[int, tuple[Any, coal.Transform3s]] = {}

        def obj(i: int) -> tuple[Any, coal.Transform3s]:  # coal's view of geometry i, when asked
            if i not in placed:
                placed[i] = (geoms[i].geometry, coal_transform(oMg[i]))
            return placed[i]

        worst: dict[str, tuple[float, float]] = {}

        def note(subject: str, o1: Any, o2: Any, required: float) -> None:
            if coal.collide(*o1, *o2, self._request(required), coal.CollisionResult()):
                d = coal.distance(*o1, *o2, coal.DistanceRequest(), coal.DistanceResult())
                if subject not in worst or d - required < worst[subject][0] - worst[subject][1]:
                    worst[subject] = (float(d), required)

        # Bounding spheres cull the pairs that cannot be within their gap (a proof, not a guess):
        # coal sees only the rest.
        centres = np.array([M.act(c) for M, (c, _) in zip(oMg, self.sphere, strict=True)])
        radii = self._radii
        near_structure, near_tubes = self._near_structure(centres), self._near_tubes(centres)
        for i, link in enumerate(self.links):
            if near_structure[i]:
                note(f"{link} to structure", obj(i), (self.structure, self.scene_tf), self.params.clearance_m)
            margin = float(self.cable_margin[i])
            for k in near_tubes.get(i, []):
                note(f"{link} to cable {self.tube_owner[k]}", obj(i), self.tubes[k], margin)
        gap = self.params.self_clearance_m
        I, K = self._self_i, self._self_k
        apart = np.linalg.norm(centres[I] - centres[K], axis=1) - radii[I] - radii[K]
        for i, k in zip(I[apart <= gap + 1e-9].tolist(), K[apart <= gap + 1e-9].tolist(), strict=True):
            note(f"{self.links[i]} to {self.links[k]}", obj(i), obj(k), gap)
        return [(s, d, r) for s, (d, r) in worst.items()]

    def _near_structure(self, centres: np.ndarray) -> np.ndarray:
        """Per geometry, whether coal must test it against the structure: its bounding ball at
        `centres` is not proved farther than the gap (module docstring)."""
        near = np.zeros(len(centres), bool)
        if self.structure is None:
            return near
        clear = self.params.clearance_m + STRUCTURE_SLACK_M
        for i in self._structure_kept.stale(centres, clear).tolist():
            here = coal.Transform3s(np.eye(3), centres[i])
            gap = coal.distance(self._balls[i], here, self.structure, self.scene_tf, coal.DistanceRequest(),
                                coal.DistanceResult())
            self._structure_kept.keep(i, centres[i], gap)
            near[i] = not gap > clear
        return near

    def _near_tubes(self, centres: np.ndarray) -> dict[int, list[int]]:
        """Per geometry, the tubes coal must test it against: those its bounding ball at `centres`
        is not proved farther from than its gap, the closed form asked only where the kept
        distance does not prove them all (module docstring)."""
        clear = self.cable_margin + 1e-9
        stale = self._tubes_kept.stale(centres, clear) if len(self.tube_r) else np.zeros(0, int)
        if not len(stale):
            return {}
        gaps = (segment_point_distances(self.tube_a, self.tube_b, centres[stale])
                - self.tube_r[None] - self._radii[stale][:, None])
        out = {}
        for row, i in enumerate(stale.tolist()):
            self._tubes_kept.keep(i, centres[i], float(gaps[row].min()))
            near = np.flatnonzero(gaps[row] <= clear[i])
            if len(near):
                out[i] = near.tolist()
        return out


class KeptDistances:
    """Per geometry, a lower bound of its bounding ball's distance to a fixed set and where the
    ball's centre was when it was taken; by the 1-Lipschitz bound (module docstring) it holds,
    less the centre's travel, wherever the centre goes."""

    def __init__(self, n: int) -> None:
        self.at = np.full((n, 3), np.nan)  # NaN until taken: never proves anything
        self.gap = np.full(n, np.nan)

    def stale(self, centres: np.ndarray, clear: float | np.ndarray) -> np.ndarray:
        """The geometries whose kept bound, moved to `centres`, does not exceed `clear`."""
        bound = self.gap - np.linalg.norm(centres - self.at, axis=1)
        return np.flatnonzero(~(bound > clear))

    def keep(self, i: int, centre: np.ndarray, gap: float) -> None:
        self.at[i], self.gap[i] = centre, gap


def motion_levers(model: pin.Model, geoms: list[pin.GeometryObject]) -> np.ndarray:
    """Per URDF coordinate, an upper bound on how far any geometry point moves per unit of it.

    A revolute joint moves a point by at most its distance from the joint origin, bounded by the
    chain's joint offsets to the geometry plus the geometry's bounding sphere; a prismatic joint
    moves it by one metre per metre.
    """
    out = np.zeros(model.nv)
    for j in range(1, model.njoints):
        kind = joint_kind(model.joints[j])[0]
        v = model.joints[j].idx_v
        if kind == "prismatic":
            out[v] = 1.0
            continue
        for g in geoms:
            if j not in model.supports[g.parentJoint]:
                continue
            chain = list(model.supports[g.parentJoint])
            out[v] = max(out[v], _chain_bound(model, chain[chain.index(j) + 1 :], g))
    return out


def _chain_bound(model: pin.Model, joints: list[int], g: pin.GeometryObject) -> float:
    """An upper bound on the distance from the origin of the joint before `joints` to any point
    of `g`, at any q: the joints' offsets (and prismatic travels) plus g's bounding sphere."""
    total = 0.0
    for k in joints:
        total += float(np.linalg.norm(model.jointPlacements[k].translation))
        if joint_kind(model.joints[k])[0] == "prismatic":
            i = model.joints[k].idx_q
            travel = max(abs(model.lowerPositionLimit[i]), abs(model.upperPositionLimit[i]))
            total += travel if math.isfinite(travel) else MAX_LENGTH_M  # unlimited: no arm is longer
    g.geometry.computeLocalAABB()
    sphere = np.linalg.norm(g.placement.act(np.array(g.geometry.aabb_center)))
    return total + float(sphere) + float(g.geometry.aabb_radius)


def _reach(model: pin.Model, geoms: list[pin.GeometryObject]) -> float:
    """An upper bound on the distance from the base origin to any geometry point, any q."""
    return max((_chain_bound(model, list(model.supports[g.parentJoint])[1:], g) for g in geoms),
               default=0.0)


def _structure(scene: Scene, centre: np.ndarray, radius: float) -> coal.CollisionGeometry | None:
    """The scene's structure near the base as one coal object in the scene frame (None if none)."""
    if scene.mesh is not None:
        v = np.asarray(scene.mesh.vertices, float)
        faces = np.asarray(scene.mesh.faces)
        tri = v[faces]
        lo, hi = tri.min(axis=1), tri.max(axis=1)
        near = np.linalg.norm(np.clip(centre, lo, hi) - centre, axis=1) <= radius
        if not near.any():
            return None
        used, inverse = np.unique(faces[near], return_inverse=True)
        bvh = coal.BVHModelOBBRSS()
        bvh.beginModel(int(near.sum()), len(used))
        bvh.addVertices(np.ascontiguousarray(v[used]))
        bvh.addTriangles(np.ascontiguousarray(inverse.reshape(-1, 3), dtype=np.int64))
        bvh.endModel()
        return bvh
    points = np.asarray(scene.voxels, float)
    near = np.linalg.norm(points - centre, axis=1) <= radius + scene.voxel_m
    if not near.any():
        return None
    return coal.makeOctree(np.ascontiguousarray(points[near]), scene.voxel_m)
