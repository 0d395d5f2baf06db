"""Self-collision of a robot's own collision geometry, batched: numpy broad phase, coal narrow phase.

Which pairs are tested (derived from the URDF; nothing is hand-listed), `self_pair_rule`:

* geometries of one rigid body (links joined by fixed joints, which Pinocchio merges into the body of
  one joint) are never tested: their relative pose does not depend on q;
* geometries of *adjacent links* are not tested: links whose path in the URDF's link tree passes
  only through links without geometry (the paper arm's universal-joint links u1..u3 carry none, so
  a 3-DOF joint's fixed and moving platforms are adjacent; so are the upper arm and the
  intermediate link across the elbow);
* pairs in contact at the reference pose (q = 0 clipped into the limits) are left out as touching
  by design, like a shaft through a joint centre (the paper arm's intermediate link and wrist shaft;
  two Panda links whose meshes overlap at rest). They are listed with that reason, never silent;
* every other pair is tested, e.g. the upper arm against the wrist's fixed platform, which a
  folded elbow can bring together although both sit on bodies joined by one joint.

Broad phase (culls only, never decides a collision): each geometry is bounded by a capsule (segment
and radius) fixed to its joint, the hull of its `robot.shapes.bounding_cylinder`. A pair is a
candidate when the capsules' bounding spheres overlap and then the segment-segment distance is
below the radii's sum plus `margin_m`, all in numpy over the batch from `BatchKinematics`
placements. Candidates go to coal's exact `collide`.
"""

from __future__ import annotations

import itertools
import weakref
from collections import deque
from collections.abc import Collection
from dataclasses import dataclass
from typing import TYPE_CHECKING

import coal
import numpy as np
import pinocchio as pin

from tendonplan.robot.batch import DEFAULT_CHUNK, BatchKinematics, BatchState
from tendonplan.robot.shapes import bounding_cylinder

if TYPE_CHECKING:
    from tendonplan.robot.model import Robot

BROAD_MARGIN_M = 1e-6  # slack on the capsule test so that rounding never culls a touching pair
SAME_BODY = "same rigid body"
ADJACENT = "adjacent links"
TOUCHING = "touching at the reference pose"


@dataclass(frozen=True)
class CollisionPair:
    """Two geometry objects (indices into the robot's GeometryModel) that are tested."""

    first: int
    second: int
    names: tuple[str, str]


@dataclass(frozen=True)
class ExcludedPair:
    """A pair of geometry objects left out of the test, with the rule that excludes it."""

    names: tuple[str, str]
    reason: str  # SAME_BODY, ADJACENT or TOUCHING
    links: tuple[str, str]


@dataclass
class BroadPhaseStats:
    """How many (sample, pair) tests each phase saw, summed since the last `check` (or reset)."""

    samples: int = 0
    pair_tests: int = 0
    sphere_candidates: int = 0
    capsule_candidates: int = 0
    narrow_calls: int = 0
    collisions: int = 0


@dataclass(frozen=True)
class _Bound:
    joint: int
    a: np.ndarray  # (3,) segment start in the joint frame
    b: np.ndarray  # (3,) segment end in the joint frame
    radius: float


def self_pair_rule(model: pin.Model, collision_model: pin.GeometryModel, reference_q_urdf: np.ndarray,
                   contact_margin_m: float = 0.0) -> tuple[list[CollisionPair], list[ExcludedPair]]:
    """The geometry pairs to test for self-collision and the ones left out, with why (module doc).

    A pair counts as touching at the reference pose when coal finds it closer than
    `contact_margin_m` there (the clearance the caller will demand of it).
    """
    geoms = list(collision_model.geometryObjects)
    links = [geometry_link(model, g) for g in geoms]
    adjacent = _adjacent_links(model, collision_model)
    data, gdata = model.createData(), pin.GeometryData(collision_model)
    pin.updateGeometryPlacements(model, data, collision_model, gdata, reference_q_urdf)
    request = coal.CollisionRequest()
    request.security_margin = contact_margin_m
    pairs: list[CollisionPair] = []
    excluded: list[ExcludedPair] = []
    for i, k in itertools.combinations(range(len(geoms)), 2):
        names, pair_links = (geoms[i].name, geoms[k].name), (links[i], links[k])
        if geoms[i].parentJoint == geoms[k].parentJoint:
            excluded.append(ExcludedPair(names, SAME_BODY, pair_links))
        elif frozenset(pair_links) in adjacent:
            excluded.append(ExcludedPair(names, ADJACENT, pair_links))
        elif coal.collide(geoms[i].geometry, coal_transform(gdata.oMg[i]), geoms[k].geometry,
                          coal_transform(gdata.oMg[k]), request, coal.CollisionResult()):
            excluded.append(ExcludedPair(names, TOUCHING, pair_links))
        else:
            pairs.append(CollisionPair(i, k, names))
    return pairs, excluded


def coal_transform(M: pin.SE3) -> coal.Transform3s:
    return coal.Transform3s(M.rotation, M.translation)


def geometry_link(model: pin.Model, geom: pin.GeometryObject) -> str:
    """The URDF link a geometry object belongs to."""
    return model.frames[_body_frame(model, geom.parentFrame)].name


def tip_link(model: pin.Model, links: Collection[str], frame: int) -> str | None:
    """The link carrying `frame`: the first BODY frame up the frame tree from it that is one of
    `links` (those with collision geometry); None if the tree's root is reached first."""
    while True:
        f = model.frames[frame]
        if f.type == pin.FrameType.BODY and f.name in links:
            return f.name
        if frame == 0:
            return None
        frame = f.parentFrame


def _body_frame(model: pin.Model, frame: int) -> int:
    """The BODY frame (link) a frame belongs to: itself, or the first BODY above it."""
    if model.frames[frame].type == pin.FrameType.BODY:
        return frame
    return _parent_link(model, frame)


def _parent_link(model: pin.Model, frame: int) -> int:
    """The first BODY frame above `frame` (0 for the universe)."""
    seen = {frame}
    f = model.frames[frame].parentFrame
    while f != 0 and f not in seen:
        if model.frames[f].type == pin.FrameType.BODY:
            return f
        seen.add(f)
        f = model.frames[f].parentFrame
    if f == 0:
        return 0
    # A broken chain: buildReducedModel leaves the frames of locked joints as their own parents.
    # Such a link is rigidly fixed to its joint's body: the last intact BODY frame on that joint.
    joint = model.frames[frame].parentJoint
    intact = [k for k in range(frame) if model.frames[k].type == pin.FrameType.BODY
              and model.frames[k].parentJoint == joint and not _broken(model, k)]
    return intact[-1] if intact else 0


def _broken(model: pin.Model, frame: int) -> bool:
    seen = {frame}
    f = model.frames[frame].parentFrame
    while f != 0:
        if f in seen:
            return True
        seen.add(f)
        f = model.frames[f].parentFrame
    return False


def _adjacent_links(model: pin.Model, collision_model: pin.GeometryModel) -> set[frozenset[str]]:
    """Link pairs with geometry whose kinematic path runs only through links without geometry."""
    parent: dict[int, int] = {}
    for f in range(1, model.nframes):
        if model.frames[f].type == pin.FrameType.BODY:
            parent[f] = _parent_link(model, f)
    neighbours: dict[int, set[int]] = {0: set(), **{f: set() for f in parent}}
    for child, par in parent.items():
        neighbours[child].add(par)
        neighbours[par].add(child)
    with_geometry = {_body_frame(model, g.parentFrame) for g in collision_model.geometryObjects}
    out: set[frozenset[str]] = set()
    for start in with_geometry:
        seen, todo = {start}, deque([start])
        while todo:
            for nxt in neighbours[todo.popleft()] - seen:
                seen.add(nxt)
                if nxt in with_geometry:
                    out.add(frozenset((model.frames[start].name, model.frames[nxt].name)))
                else:
                    todo.append(nxt)
    return out


def _capsule_bound(geom: pin.GeometryObject) -> _Bound:
    """Capsule containing the shape (the hull of its bounding cylinder), in its joint's frame."""
    cyl = bounding_cylinder(geom.geometry)
    a_loc, b_loc = cyl.segment()
    M = geom.placement
    return _Bound(int(geom.parentJoint), M.rotation @ a_loc + M.translation,
                  M.rotation @ b_loc + M.translation, cyl.radius + cyl.sweep)


def segment_distances(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Distances between segments [p1, q1] and [p2, q2], each (..., 3); degenerate segments allowed.

    Ericson, Real-Time Collision Detection, 5.1.9 (closest points of two segments), vectorised.
    """
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = np.einsum("...i,...i->...", d1, d1)
    e = np.einsum("...i,...i->...", d2, d2)
    f = np.einsum("...i,...i->...", d2, r)
    c = np.einsum("...i,...i->...", d1, r)
    b = np.einsum("...i,...i->...", d1, d2)
    tiny = 1e-18
    denom = a * e - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        # s on segment 1 minimising the distance to the line of segment 2 (any s if parallel).
        s = np.where(denom > tiny * np.maximum(a * e, tiny), np.clip((b * f - c * e) / denom, 0, 1), 0.0)
        s = np.where(a > tiny, s, 0.0)
        t = np.where(e > tiny, (b * s + f) / e, 0.0)
        # Clamp t to [0, 1] and recompute s for the clamped t.
        t_lo, t_hi = t < 0.0, t > 1.0
        s = np.where(t_lo, np.where(a > tiny, np.clip(-c / a, 0, 1), 0.0), s)
        s = np.where(t_hi, np.where(a > tiny, np.clip((b - c) / a, 0, 1), 0.0), s)
        t = np.clip(t, 0.0, 1.0)
    gap = (p1 + d1 * s[..., None]) - (p2 + d2 * t[..., None])
    return np.sqrt(np.einsum("...i,...i->...", gap, gap))


class SelfCollision:
    """Self-collision checker of one robot: pair list from the URDF, capsule broad phase, coal exact."""

    def __init__(self, robot: Robot, margin_m: float = BROAD_MARGIN_M) -> None:
        self.robot = robot
        self.kinematics = BatchKinematics(robot)
        self.margin_m = margin_m
        self.stats = BroadPhaseStats()
        self._geoms = list(robot.collision_model.geometryObjects)
        reference = robot.E @ np.clip(np.zeros(robot.nq), robot.lower, robot.upper)
        self.pairs, self.excluded = self_pair_rule(robot.model, robot.collision_model, reference)
        bounds = [_capsule_bound(g) for g in self._geoms]
        self._joint = np.array([bd.joint for bd in bounds], int)
        self._a = np.array([bd.a for bd in bounds]).reshape(-1, 3)
        self._b = np.array([bd.b for bd in bounds]).reshape(-1, 3)
        self._radius = np.array([bd.radius for bd in bounds])
        self._ia = np.array([p.first for p in self.pairs], int)
        self._ib = np.array([p.second for p in self.pairs], int)
        self._mid = 0.5 * (self._a + self._b)
        self._sphere_r = 0.5 * np.linalg.norm(self._b - self._a, axis=1) + self._radius
        self._request = coal.CollisionRequest()
        self._result = coal.CollisionResult()

    # --- batch ------------------------------------------------------------------------------

    def check(self, Q: np.ndarray, chunk: int = DEFAULT_CHUNK) -> np.ndarray:
        """True where configuration Q[i] (N, n) is in self-collision; `stats` counts this call."""
        self.stats = BroadPhaseStats()
        Q = np.atleast_2d(np.asarray(Q, float))
        return np.concatenate([self.check_state(self.kinematics.placements(Q[s : s + chunk]))
                               for s in range(0, len(Q), chunk)] or [np.zeros(0, bool)])

    def check_state(self, st: BatchState) -> np.ndarray:
        """Self-collision (N,) for placements from `BatchKinematics.placements`; adds to `stats`."""
        N = len(st.q)
        hit = np.zeros(N, bool)
        if not self.pairs:
            self.stats.samples += N
            return hit
        # Sphere test on the capsules' centres: (G, N, 3), one 2-D GEMM per geometry.
        mid = np.stack([st.p[j] + st.R[j].reshape(-1, 3).dot(m).reshape(N, 3)
                        for j, m in zip(self._joint, self._mid, strict=True)])
        d = mid[self._ia] - mid[self._ib]
        reach = self._sphere_r[self._ia] + self._sphere_r[self._ib] + self.margin_m
        close = np.einsum("pni,pni->pn", d, d) <= (reach**2)[:, None]
        stats = self.stats
        stats.samples += N
        stats.pair_tests += N * len(self.pairs)
        stats.sphere_candidates += int(close.sum())
        candidates: list[tuple[np.ndarray, int, int]] = []
        for k in np.flatnonzero(close.any(axis=1)):
            # Capsule (segment-segment) test on this pair's surviving samples only.
            rows = np.flatnonzero(close[k])
            g1, g2 = self._ia[k], self._ib[k]
            ends = []
            for g in (g1, g2):
                Rg, pg = st.R[self._joint[g]][rows], st.p[self._joint[g]][rows]
                ends += [pg + Rg @ self._a[g], pg + Rg @ self._b[g]]
            near = segment_distances(*ends) <= self._radius[g1] + self._radius[g2] + self.margin_m
            candidates.append((rows[near], g1, g2))
        stats.capsule_candidates += sum(len(rows) for rows, _, _ in candidates)
        for rows, g1, g2 in candidates:
            for row in rows:
                if hit[row]:
                    continue  # one contact decides the sample
                stats.narrow_calls += 1
                hit[row] = self._collide(g1, g2, st.R, st.p, row)
        stats.collisions += int(hit.sum())
        return hit

    def _placement(self, g: int, R: list[np.ndarray], p: list[np.ndarray], row: int) -> coal.Transform3s:
        M = self._geoms[g].placement
        j = self._joint[g]
        Rj, pj = R[j][row], p[j][row]
        return coal.Transform3s(Rj @ M.rotation, pj + Rj @ M.translation)

    def _collide(self, g1: int, g2: int, R: list[np.ndarray], p: list[np.ndarray], row: int) -> bool:
        self._result.clear()
        return bool(coal.collide(self._geoms[g1].geometry, self._placement(g1, R, p, row),
                                 self._geoms[g2].geometry, self._placement(g2, R, p, row),
                                 self._request, self._result))

    # --- one configuration ------------------------------------------------------------------

    def pair_distances(self, q: np.ndarray) -> np.ndarray:
        """coal distance (m) of every tested pair at q, in `pairs` order; ≤ 0 when in contact."""
        st = self.kinematics.placements(np.asarray(q, float)[None])
        request, out = coal.DistanceRequest(), np.empty(len(self.pairs))
        for k, pair in enumerate(self.pairs):
            result = coal.DistanceResult()
            out[k] = coal.distance(self._geoms[pair.first].geometry,
                                   self._placement(pair.first, st.R, st.p, 0),
                                   self._geoms[pair.second].geometry,
                                   self._placement(pair.second, st.R, st.p, 0), request, result)
        return out

    def colliding_pairs(self, q: np.ndarray) -> list[CollisionPair]:
        """The tested pairs in contact at q (exact, no broad phase)."""
        st = self.kinematics.placements(np.asarray(q, float)[None])
        return [pair for pair in self.pairs if self._collide(pair.first, pair.second, st.R, st.p, 0)]

    @property
    def touching(self) -> list[ExcludedPair]:
        """Pairs left out because they touch at the reference pose (by design, or bad geometry)."""
        return [e for e in self.excluded if e.reason == TOUCHING]


_CHECKERS: weakref.WeakKeyDictionary[Robot, SelfCollision] = weakref.WeakKeyDictionary()


def self_collision_checker(robot: Robot) -> SelfCollision:
    """The robot's SelfCollision, built once per Robot object."""
    checker = _CHECKERS.get(robot)
    if checker is None:
        checker = _CHECKERS[robot] = SelfCollision(robot)
    return checker


def self_collision(robot: Robot, Q: np.ndarray) -> np.ndarray:
    """True where configuration Q[i] (N, n) of `robot` is in self-collision (exact, coal)."""
    return self_collision_checker(robot).check(Q)
