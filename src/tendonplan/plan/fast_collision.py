"""A conservative numpy screen in front of the exact coal collision check: link spheres against
distance fields of the cropped scene, capsules for self pairs, coal for whatever it cannot clear.

Spheres. The robot's geometries as spheres whose union holds each (plan/collision_spheres.py),
fixed to the geometry's joint and placed by `BatchKinematics` for a whole batch.

Fields. Per carrier pose, a grid (spacing `spacing_m`) over the cube of half-side
`CollisionWorld.reach_m` about the base origin, in the base frame, holds f = min(d, cap) for the
distance d to the structure and, separately, to the cables, with f(n) ≤ d(n) at every node
(`plan/distance_fields.py`).

Scene frame. plan/fast_collision_scene.py builds the fields of the whole scene once instead, and
proves collisions too.

Lower bound. d is 1-Lipschitz, so for a sphere centre x and any grid node n (the nearest one,
clamped into the grid), d(x) ≥ d(n) − |x − n| ≥ f(n) − |x − n|. A geometry keeps its margin m to a
scene part if d(x) > R + m for each of its spheres (R: its radius); the two fields and their
margins (the probe link's to cables is smaller) enter as one slack field min(f_s − m_s, f_c − m_c)
per margin pair.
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

from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin

from tendonplan.plan.collision_spheres import CELL_M, SphereModel, sphere_model
from tendonplan.plan.distance_fields import Grid, cables_field, structure_field
from tendonplan.plan.fast_collision_compiled import CompiledScreen, ScreenLayout, pose_outputs, screen_rows
from tendonplan.plan.validity import CollisionTerm, CompiledOutputs, StateBatch
from tendonplan.robot.batch import BatchState
from tendonplan.robot.selfcollision import (
    _capsule_bound,
    coal_transform,
    segment_distances,
)
from tendonplan.robot.symbolic import RobotExpressions
from tendonplan.scene.collision import CarrierPose, CollisionWorld

SPACING_M = 0.02
SLACK_M = 1e-5  # float32 rounding (1e-7 m per value) and coal's tolerance: far below any gap
CHUNK = 2048  # states per screen block: its (3, spheres, states) arrays stay in cache
POSES_CACHED = 4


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


def scene_margins(world: CollisionWorld, every_pair: bool = False) -> np.ndarray:
    """(G, 2) per robot geometry its margin to the structure and to the cables; inf where the
    world tests no such pair (an object absent at this pose deactivates its pairs, unless
    `every_pair`: then the pairs count whatever the pose)."""
    out = np.full((len(world.link_of), 2), np.inf)
    column = {world.structure_id: 0, world.cables_id: 1}
    for (i, j), margin, active in zip(world.pairs, world.margins,
                                      world.geom_data.activeCollisionPairs, strict=True):
        if j in column and (active or every_pair):
            out[i, column[j]] = margin
    return out


PARTS = 2  # scene parts with a field: the structure, then the cables
FieldOf = Callable[[int, float], np.ndarray | None]  # (part, cap) -> its field, None: nothing to test


class SlackFields:
    """The slack fields on one grid (module docstring): per scene part, one per margin class.

    The parts are kept apart so that a sphere that fails against one of them sends only that
    part's pair to coal."""

    def __init__(self, grid: Grid, spheres: SphereModel, margins: np.ndarray, field_of: FieldOf) -> None:
        # A capped node must still clear the largest sphere with its margin from anywhere within
        # √3/2 spacing of it (its nearest points): a spacing's worth is enough.
        largest = margins[np.isfinite(margins)].max(initial=0.0)
        self.cap = float(spheres.radius.max() + largest + grid.spacing)
        self.grid = grid
        fields = [field_of(part, self.cap) for part in range(PARTS)]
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

    def _slack(self, f: np.ndarray | None, margin: float) -> np.ndarray:
        """field − margin; +inf where the part constrains nothing (no field, or no such pair)."""
        if f is None or not np.isfinite(margin):
            return np.full(self.grid.size, np.inf)
        return f - margin

    def clear(self, X: np.ndarray, which: np.ndarray) -> np.ndarray:
        """Whether each sphere `which` (S,) at centres X (3, S, K), in the grid's frame, provably
        keeps its margin to each scene part (PARTS, S, K): slack(n) − R > |x − n|, compared squared."""
        flat, gap2 = self.grid.nearest(X)
        offset, radius = self._sphere_terms(which)
        room = self.slack[flat + offset] - radius
        return (room > 0.0) & (room * room > gap2)

    def _sphere_terms(self, which: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(offsets (PARTS, S, 1), radii (S, 1)) of the spheres `which`, kept for the last `which`
        (a term always asks about its moving spheres)."""
        if self._which is not which:
            self._which, self._terms = which, (self.offset[:, which, None], self.radius[which, None])
        return self._terms


class PoseScreen:
    """The screen at one carrier pose: slack fields, and whether the base itself collides.

    Fields built for the pose (`of_pose`) are in the base frame; the whole scene's
    (plan/fast_collision_scene.py) are in the scene frame, and `scene_T_base` places the
    base-frame sphere centres there."""

    def __init__(self, fields: SlackFields, base_collides: bool, scene_T_base: pin.SE3 | None = None) -> None:
        self.fields, self.base_collides = fields, base_collides
        self.grid, self.slack, self.offset, self.radius, self.cap = (
            fields.grid, fields.slack, fields.offset, fields.radius, fields.cap)
        self._place = None if scene_T_base is None else (
            scene_T_base.rotation.astype(np.float32), scene_T_base.translation.astype(np.float32)[:, None])
        self.compiled: CompiledScreen | None = None  # screen.c over these fields, made on first use
        # (PARTS, proof points) margins for proofs of collision (plan/fast_collision_scene.py)
        self.proof_margin: np.ndarray | None = None

    @classmethod
    def of_pose(cls, world: CollisionWorld, spheres: SphereModel, grid: Grid) -> PoseScreen:
        """The fields of the scene as the world crops it at its pose, on `grid` in the base frame."""

        def field_of(part: int, cap: float) -> np.ndarray | None:
            k = (world.structure_id, world.cables_id)[part]
            if not any(active and j == k for (_, j), active
                       in zip(world.pairs, world.geom_data.activeCollisionPairs, strict=True)):
                return None  # the world tests nothing against it here
            obj = world.geom.geometryObjects[k]
            if k == world.cables_id:
                return cables_field(grid, world.scene.cables, obj.placement, cap)
            return structure_field(grid, obj, cap)

        return cls(SlackFields(grid, spheres, scene_margins(world), field_of), base_collides(world))

    def in_grid(self, X: np.ndarray) -> np.ndarray:
        """Points X (3, ...) of the base frame in the grid's frame."""
        if self._place is None:
            return X
        R, t = self._place
        return (R @ X.reshape(3, -1) + t).reshape(X.shape)

    def clear(self, X: np.ndarray, which: np.ndarray) -> np.ndarray:
        """SlackFields.clear for centres X (3, S, K) in the base frame."""
        return self.fields.clear(self.in_grid(X), which)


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
    proved_colliding: int = 0  # of those, proved to collide (plan/fast_collision_scene.py)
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
        self.spheres = sphere_model(world.robot_geom, cell_m)
        self.grid = self._grid()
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
            screen = self._poses[pose] = self._new_pose_screen()
            while len(self._poses) > self.poses_cached:
                self._poses.popitem(last=False)
        self._poses.move_to_end(pose)
        return screen

    def _grid(self) -> Grid:
        """The fields' grid: in the base frame, the same at every pose."""
        return Grid.cube(self.world.reach_m, self.spacing_m)

    def _new_pose_screen(self) -> PoseScreen:
        """The screen at the world's pose: the scene as the world crops it there."""
        return PoseScreen.of_pose(self.world, self.spheres, self.grid)

    def _proved(self, batch: StateBatch, screen: PoseScreen) -> np.ndarray | None:
        """(K,) states of the batch proved to collide without coal, or None: this term proves
        none (plan/fast_collision_scene.py does)."""
        return None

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
        if screen.base_collides:  # coal's verdict on every state at this pose
            self.stats.states += K
            self.stats.by_screen += K
            return np.zeros(K, bool)
        if K == 0:
            return np.zeros(0, bool)
        verdicts = _Verdicts(self, batch, screen)
        valid = verdicts.free.copy()
        self.stats.states += int(valid.sum())
        self.stats.by_screen += int(valid.sum())
        for row in np.flatnonzero(~verdicts.free).tolist():  # in row order
            valid[row] = verdicts(row)
            if batch.first_only and not valid[row]:
                valid[row:] = False  # undecided past the first collision (StateBatch.first_only)
                break
        return valid

    def first_free(self, batch: StateBatch, groups: Sequence[slice], keep: int) -> list[np.ndarray]:
        """Per group of the batch's rows, the first `keep` rows that are collision-free by
        coal's verdict, in row order: the screen's proofs for the whole batch at once, coal for
        a row's open pairs only when the row is reached (the rows after a group's keep-th free
        one are not decided)."""
        screen = self.pose_screen()
        if screen.base_collides:  # coal's verdict on every state at this pose
            self.stats.states += len(batch.Q)
            self.stats.by_screen += len(batch.Q)
            return [np.zeros(0, np.intp) for _ in groups]
        verdicts = _Verdicts(self, batch, screen) if len(batch.Q) else None
        out = []
        for group in groups:
            found: list[int] = []
            for row in range(group.start, group.stop):
                assert verdicts is not None
                if verdicts(row):
                    found.append(row)
                    if len(found) == keep:
                        break
            out.append(np.array(found, np.intp))
        return out


class _Verdicts:
    """Coal's verdict (free?) on the rows of a batch, row by row as asked: the screen's proofs,
    free or colliding, for every row at once; coal for the open pairs of a row that neither
    proves (module docstring, "Verdict"). Each row asked is counted in the term's `stats`."""

    def __init__(self, term: FastCollisionTerm, batch: StateBatch, screen: PoseScreen) -> None:
        self.term, self.Q = term, batch.Q
        self.free, self.open = term.open_pairs(batch, screen)
        proved = term._proved(batch, screen)
        self.proved = np.zeros(len(self.free), bool) if proved is None else proved & ~self.free

    def __call__(self, row: int) -> bool:
        stats = self.term.stats
        stats.states += 1
        if self.free[row] or self.proved[row]:
            stats.by_screen += 1
            stats.proved_colliding += int(self.proved[row])
            return bool(self.free[row])
        pairs = np.flatnonzero(self.open[row])
        stats.coal_states += 1
        stats.coal_pairs += len(pairs)
        return not self.term.world.collides_pairs(self.Q[row], pairs)
