"""The collision screen over the whole scene at once, for many carrier poses, proving collisions too.

The stops stage checks a few dozen of a capability map's samples at each of thousands of carrier
poses (plan/stops_screen.py). Fields cropped to each pose (plan/fast_collision.py) cost 0.24-0.36 s
a pose, more than its checks; and most of those samples collide (86 % of 11 911 on the 4 m `rect`,
every cable, the default preset), which a lower bound cannot prove, so coal decided nearly all of
them: 1.1-1.3x faster than coal alone on the same samples without the proofs below, 2.4x with
them (`benchmarks/stops_screen.py`).

Scene frame. The fields of the whole scene are built once, on a grid over its bounding box in the
scene frame (2.3 s for the 4 m `rect`, 5-8 s for the 10 m, the cables' exact field the most), and
the base-frame sphere centres are placed there by the carrier pose. The whole scene holds every
crop the world makes, so its field bounds the distance to a crop from below as well; every scene
pair's margin counts, active at the pose or not (a part with nothing near the pose has a large
slack there, and coal skips inactive pairs). Centres outside the box take a node on its face,
which still bounds.

Proofs of collision. Coal tests a robot shape against the triangles of a mesh: a pair collides
when some triangle comes within the pair's margin m. The structure's field of a mesh is exact at
the nodes, u(n) = d(n) below its cap (plan/distance_fields.py); the cables get one more field, the
exact distance to their tube meshes (`mesh_field`, capped at the largest margin and a spacing).
Both are distances to the triangles themselves, so for any point x and node n, d(x) ≤ u(n) +
|x − n| (d is 1-Lipschitz). Points of each robot shape (`robot.shapes.points_in`, about
`PROOF_SPACING_M` apart) are placed with the state; if one of shape g's points has u(n) + |x − n|
< m − PROOF_SLACK_M for a part g is paired with at this pose, coal would call that pair colliding,
and so the state. Nodes at the cap (no distance known) prove nothing; nor does a scanned scene's
structure, whose OcTree field is a bound from below only. A crop holds every triangle within
the arm's reach and margins of the base (and a whole-scene world all of them), so the triangle
near x is one coal tests. What is proved
neither free nor colliding goes to coal as before: the verdict is still coal's on every state.
"""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin

from tendonplan.plan.collision_spheres import CELL_M, SphereModel
from tendonplan.plan.distance_fields import Grid, cables_field, mesh_field, structure_field
from tendonplan.plan.fast_collision import (
    CHUNK,
    PARTS,
    SPACING_M,
    FastCollisionTerm,
    JointPoints,
    PoseScreen,
    SlackFields,
    base_collides,
    scene_margins,
)
from tendonplan.plan.validity import CompiledOutputs, StateBatch
from tendonplan.robot.shapes import points_in
from tendonplan.robot.symbolic import RobotExpressions
from tendonplan.scene.collision import CollisionWorld

PROOF_SPACING_M = 0.06  # between proof points: 94 % of colliding samples proved, as at 2 cm, 4x cheaper
PROOF_SLACK_M = 1e-4  # float32 rounding and coal's tolerance, on the side of leaving it to coal


def scene_fields(world: CollisionWorld, spheres: SphereModel, spacing_m: float
                 ) -> tuple[SlackFields, list[np.ndarray | None]]:
    """The slack fields of the world's whole scene, in the scene frame, and per scene part its
    field of exact distances to its triangles (float32, +inf where not known), or None where the
    part proves nothing (module docstring)."""
    grid = scene_grid(world, spacing_m)
    identity = pin.SE3.Identity()
    objects = [world.whole_part(k)[0] for k in (world.structure_id, world.cables_id)]
    lower: dict[int, np.ndarray] = {}

    def field_of(part: int, cap: float) -> np.ndarray | None:
        obj = objects[part]
        if obj is None:
            return None
        if part == 1:
            lower[1] = cables_field(grid, world.scene.cables, identity, cap)
        else:
            lower[0] = structure_field(grid, pin.GeometryObject("structure", 0, 0, identity, obj), cap)
        return lower[part]

    fields = SlackFields(grid, spheres, scene_margins(world, every_pair=True), field_of)
    exact: list[np.ndarray | None] = []
    for part, obj in enumerate(objects):
        if not isinstance(obj, coal.BVHModelBase):
            exact.append(None)  # nothing, or an OcTree: its field is a bound from below only
            continue
        if part == 0:  # a mesh's field is exact below its cap already
            f, cap = lower[0], fields.cap
        else:  # the cables' is a bound from below (capsules): their triangles' own distances
            cap = max(world.margins) + grid.spacing  # a node farther than this proves no pair
            faces = np.array([[t[0], t[1], t[2]] for t in map(obj.tri_indices, range(obj.num_tris))],
                             np.intp).reshape(-1, 3)
            f = mesh_field(grid, np.asarray(obj.vertices(), float), faces, cap)
        exact.append(np.where(f < cap, f, np.inf).astype(np.float32))
    return fields, exact


def scene_grid(world: CollisionWorld, spacing_m: float) -> Grid:
    """A grid over the bounding box of the world's whole scene (both parts), in its frame."""
    boxes = [(lo, hi) for obj, lo, hi in (world.whole_part(k) for k in (world.structure_id, world.cables_id))
             if obj is not None]
    lo = np.min([b[0] for b in boxes], axis=0) if boxes else np.zeros(3)
    hi = np.max([b[1] for b in boxes], axis=0) if boxes else np.zeros(3)
    n = np.ceil((hi - lo) / spacing_m).astype(int) + 1
    return Grid(lo, spacing_m, (int(n[0]), int(n[1]), int(n[2])))


class SceneCollisionTerm(FastCollisionTerm):
    """FastCollisionTerm over the whole scene's fields in the scene frame, with proofs of
    collision (module docstring): coal's verdict on every state; numpy's path only (screen.c
    takes base-frame joint poses)."""

    def __init__(self, world: CollisionWorld, spacing_m: float = SPACING_M, cell_m: float = CELL_M,
                 proof_spacing_m: float = PROOF_SPACING_M) -> None:
        self.proof_spacing_m = proof_spacing_m
        super().__init__(world, spacing_m, cell_m)

    def _grid(self) -> Grid:
        """The scene's fields and the robot shapes' proof points, built once (the base class asks
        for its grid once, when its spheres are known)."""
        self.fields, self.exact = scene_fields(self.world, self.spheres, self.spacing_m)
        parts = [(g, obj.parentJoint, points_in(obj.geometry, self.proof_spacing_m), obj.placement)
                 for g, obj in enumerate(self.world.robot_geom.geometryObjects)]
        geometry = np.concatenate([np.full(len(P), g, np.intp) for g, _, P, _ in parts])
        joint = np.concatenate([np.full(len(P), j, np.intp) for _, j, P, _ in parts])
        local = np.concatenate([P @ M.rotation.T + M.translation for _, _, P, M in parts])
        self.proof_points = JointPoints(joint, local)
        self._proof_geometry = geometry[self.proof_points.order]  # in placement order
        return self.fields.grid

    def _new_pose_screen(self) -> PoseScreen:
        screen = PoseScreen(self.fields, base_collides(self.world), self.world.base.se3())
        # (PARTS, points): the margin a point must come within to prove its pair, at this pose
        # (inf where the pose tests no such pair: coal would skip it)
        margin = scene_margins(self.world)[self._proof_geometry].T - PROOF_SLACK_M
        screen.proof_margin = margin.astype(np.float32)
        return screen

    def compiled_outputs(self, ex: RobotExpressions) -> CompiledOutputs | None:
        return None

    def _proved(self, batch: StateBatch, screen: PoseScreen) -> np.ndarray:
        K, st = len(batch.Q), batch.placements
        proved = np.zeros(K, bool)
        margin = screen.proof_margin
        assert margin is not None
        for start in range(0, K, CHUNK):
            rows = slice(start, min(start + CHUNK, K))
            flat, gap2 = self.grid.nearest(screen.in_grid(self.proof_points.place(st, rows)))
            gap = np.sqrt(gap2)
            for part in range(PARTS):
                exact = self.exact[part]
                if exact is not None:
                    proved[rows] |= ((exact[flat] + gap) < margin[part][:, None]).any(axis=0)
        return proved


__all__ = ["PROOF_SLACK_M", "PROOF_SPACING_M", "SceneCollisionTerm", "scene_fields", "scene_grid"]
