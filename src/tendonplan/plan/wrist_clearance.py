"""Can the probe and the wrist keep their clearance at a viewpoint at all, from any carrier stop?

A viewpoint fixes the tip position p and, within the acceptance cone, the probe axis: whatever the
stop and the joints, the tip frame's +Z lies within θ of the approach d (θ the IK's angle limit,
plan/ik_verdict.py `angle_limit_deg`), its roll about that axis is free, and the tip is within the
IK's position tolerance ε of p. Everything rigidly fixed to the tip frame (for the paper arm: the
probe rod, the wrist's moving platform and its shaft, all on the joint that carries the tip) is
then placed by the tip pose alone. Each of these shapes must keep its gap from the scene in any
valid configuration: the probe its margin to cables (standoff less tolerance) and `clearance_m`
to the structure, every other link `clearance_m` to both (scene/collision.py). When no tip pose
in the set lets them, no stop can reach the viewpoint, and the IK need not be asked.

The proof. Write the tip rotation as R = F · S(α, φ) · Rz(ψ): F a fixed frame whose +Z is d,
S(α, φ) the turn by α ∈ [0, θ] about the horizontal axis (−sin φ, cos φ, 0) of F, ψ the roll;
every rotation with its +Z within θ of d has this form. A cell of (α, φ, ψ) with centre
(α_c, φ_c, ψ_c) holds rotations at most

    D = Δα + ω(α_c, Δφ) + Δψ,   cos(ω/2) = 1 − sin²(α_c/2)(1 − cos Δφ)

from its centre's (Δ the half-widths; the geodesic metric of SO(3) is bi-invariant, so the
three steps α → α_c, φ → φ_c, ψ → ψ_c add up; ω is the angle between two turns by α_c about
axes Δφ apart). A point x of the body (tip frame) then moves by at most
2|x| sin((Δα + ω)/2) + 2 r(x) sin(Δψ/2), r(x) its distance from the tip axis (the roll turns about
it), plus ε for the tip's own offset. With ρ_k and r_k the farthest any point of shape k lies
from the tip and from the tip axis, every distance of shape k in the cell is at most its distance
at the centre plus δ_k = 2ρ_k sin((Δα + ω)/2) + 2r_k sin(Δψ/2) + ε (distances are 1-Lipschitz in
rigid motion). So a cell is empty of valid poses when some shape's distance at the centre is
below its requirement by more than δ_k, and the viewpoint is blocked when every cell is. Cells
that are neither provably empty nor clear at their centre are halved along their largest
contribution to the slack, down to `resolution_deg`; one such cell left, one centre that keeps
every gap, or the per-viewpoint sample budget spent, and the viewpoint passes. A body that is
round about the tip axis (the straight probe: a coaxial rod and disc) needs no roll.

The shapes fixed to the tip frame are read from the robot in plan/wrist_body.py: only cylinders,
capsules and spheres, other shapes are left out, and a robot with none fixed to its tip frame (a
Panda's hand is a mesh) passes every viewpoint. Their distances to the cables and the structure,
exact or from above (a larger distance only weakens the test, never makes it wrong), are
plan/wrist_distances.py.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import coal
import numpy as np

from tendonplan.config import Checked, checked, ge, gt, integer, le
from tendonplan.plan.ik_verdict import angle_limit_deg
from tendonplan.plan.targets import Viewpoint
from tendonplan.plan.wrist_body import TipBody
from tendonplan.plan.wrist_distances import (
    VIEWPOINT_BATCH,
    WristObstacles,
    _cylinder_segment_distance,
    point_segment_distance,
)
from tendonplan.presets import Preset
from tendonplan.robot.model import Robot
from tendonplan.scene.collision import STRUCTURE, ClearanceParams
from tendonplan.scene.scene import Scene

# Beyond the IK's own position tolerance: coal's GJK and the collision check's rounding (m).
DISTANCE_EPS_M = 1e-5
POSE_CHUNK = 16384  # poses measured together


@dataclass(frozen=True)
class WristParams(Checked):
    """How finely the test searches the cone and the roll, and how long it may."""

    resolution_deg: float = checked(0.5, gt(0.0), le(10.0))  # cells of this rotation radius are not split
    max_samples: int = checked(6000, integer, ge(1), le(10**7))  # per viewpoint; past it, it passes
    # along a clipped cable segment: the bracket shrinks to 0.618^20 ≈ 7e-5 of it
    golden_steps: int = checked(20, integer, ge(1), le(200))


class WristStatus(StrEnum):
    CLEAR = "clear"  # some tip pose in the cone keeps every gap
    UNPROVEN = "unproven"  # neither shown clear nor shown blocked at the resolution or the budget
    BLOCKED = "blocked"  # proved: no tip pose in the cone keeps the gaps
    UNCHECKED = "unchecked"  # no shape fixed to the tip frame that the test can read


@dataclass(frozen=True)
class WristVerdict:
    """One viewpoint's answer: whether it passes, and the best tip pose the search tried."""

    status: WristStatus
    best_distance_m: float  # at the best pose tried: the binding shape's distance ...
    required_m: float  # ... and the gap it must keep
    shape: str  # the binding shape (TipShape.describe's name)
    obstacle: str  # "cable <id>" or "structure"
    samples: int  # tip poses tried

    @property
    def passed(self) -> bool:
        return self.status is not WristStatus.BLOCKED

    def reason(self, cone_deg: float) -> str:
        if self.status is not WristStatus.BLOCKED:
            return ""
        return (f"no probe axis within {cone_deg:.3g}° of the approach (and no roll about it) lets the "
                f"parts fixed to the tip keep their clearance, from any stop: at best {self.shape} is "
                f"{self.best_distance_m * 1e3:.3g} mm from {self.obstacle}, {self.required_m * 1e3:.3g} mm "
                f"needed ({self.samples} tip poses tried)")

    def to_json(self) -> dict[str, Any]:
        return {"status": str(self.status), "passed": self.passed, "best_distance_m": self.best_distance_m,
                "required_m": self.required_m, "shape": self.shape, "obstacle": self.obstacle,
                "samples": self.samples}


@dataclass
class WristClearance:
    """The test over many viewpoints: one verdict each, the body it read, its cost."""

    verdicts: list[WristVerdict]
    body: TipBody
    cone_deg: float
    seconds: float

    @property
    def passed(self) -> np.ndarray:
        return np.array([v.passed for v in self.verdicts], dtype=bool)

    def summary(self) -> dict[str, Any]:
        counts: dict[str, int] = {}
        for v in self.verdicts:
            counts[str(v.status)] = counts.get(str(v.status), 0) + 1
        n = max(1, len(self.verdicts))
        return {"viewpoints": len(self.verdicts), "by_status": dict(sorted(counts.items())),
                "cone_deg": self.cone_deg, "seconds": self.seconds,
                "ms_per_viewpoint": 1e3 * self.seconds / n, "body": self.body.describe()}


# --- the search ------------------------------------------------------------------------------


@dataclass
class _Cells:
    """Cells of (α, φ, ψ) per viewpoint: their lower corners and widths (rad)."""

    v: np.ndarray  # (N,) viewpoint index
    lo: np.ndarray  # (N, 3) α, φ, ψ
    width: np.ndarray  # (N, 3)

    def centres(self) -> np.ndarray:
        return self.lo + 0.5 * self.width

    def contributions(self) -> np.ndarray:
        """(N, 3): each parameter's share of the cell's rotation radius D (module docstring)."""
        half = 0.5 * self.width
        alpha_c = self.lo[:, 0] + half[:, 0]
        cos_half = 1.0 - np.sin(0.5 * alpha_c) ** 2 * (1.0 - np.cos(np.minimum(half[:, 1], math.pi)))
        omega = 2.0 * np.arccos(np.clip(cos_half, -1.0, 1.0))
        return np.column_stack([half[:, 0], omega, half[:, 2]])

    def split(self, keep: np.ndarray, weights: np.ndarray) -> _Cells:
        """The kept cells halved along their largest contribution to the slack (D's parts times
        what a turn of each moves the body by)."""
        k = np.argmax(self.contributions()[keep] * weights, axis=1)
        lo, width, v = self.lo[keep], self.width[keep].copy(), self.v[keep]
        rows = np.arange(len(k))
        width[rows, k] *= 0.5
        upper = lo.copy()
        upper[rows, k] += width[rows, k]
        return _Cells(np.concatenate([v, v]), np.concatenate([lo, upper]), np.concatenate([width, width]))


def _frames(approaches: np.ndarray) -> np.ndarray:
    """(V, 3, 3) rotations whose third column is each unit approach."""
    d = approaches / np.linalg.norm(approaches, axis=1, keepdims=True)
    helper = np.where(np.abs(d[:, [0]]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    u = np.cross(helper, d)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return np.stack([u, np.cross(d, u), d], axis=2)


def _rotations(frames: np.ndarray, params: np.ndarray) -> np.ndarray:
    """F · S(α, φ) · Rz(ψ) per row of (α, φ, ψ) (module docstring)."""
    a, phi, psi = params.T
    axis = np.column_stack([-np.sin(phi), np.cos(phi), np.zeros_like(phi)])
    K = np.zeros((len(a), 3, 3))
    K[:, 0, 2], K[:, 1, 2] = axis[:, 1], -axis[:, 0]
    K[:, 2, 0], K[:, 2, 1] = -axis[:, 1], axis[:, 0]
    S = np.eye(3) + np.sin(a)[:, None, None] * K + (1.0 - np.cos(a))[:, None, None] * (K @ K)
    c, s = np.cos(psi), np.sin(psi)
    Rz = np.zeros((len(a), 3, 3))
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = c, -s, s, c, 1.0
    return frames @ S @ Rz


class _Search:
    """The branch and bound of every viewpoint at once, level by level (module docstring).

    Each pose has two margins per shape (distance less requirement): to the cables (column 2k)
    and to the structure (2k + 1), and what each is measured to (a cable index, or -1)."""

    def __init__(self, body: TipBody, world: WristObstacles, positions: np.ndarray, approaches: np.ndarray,
                 cone_rad: float, required: tuple[np.ndarray, float], position_tol_m: float,
                 params: WristParams) -> None:
        self.body, self.world, self.P, self.params = body, world, positions, params
        self.F = _frames(approaches)
        self.cone = cone_rad
        self.req_cable, self.req_structure = required
        self.rho = np.array([s.reach_m for s in body.shapes])
        self.rho_axis = np.array([s.axis_reach_m for s in body.shapes])
        self.kills = np.zeros(len(body.shapes), dtype=int)
        # what a turn of each parameter moves the body by, per radian: it decides where to split
        self.weights = np.array([self.rho.max(), self.rho.max(), self.rho_axis.max()])
        self.slack0 = position_tol_m + DISTANCE_EPS_M
        V = len(positions)
        self.status = np.full(V, WristStatus.UNPROVEN, dtype=object)
        self.open = np.ones(V, dtype=bool)
        self.samples = np.zeros(V, dtype=int)
        self.best = np.full(V, -np.inf)  # the best pose's smallest margin
        self.best_column = np.full(V, -1)
        self.best_obstacle = np.full(V, -2)
        self._req, self._res = coal.DistanceRequest(), coal.DistanceResult()

    def run(self) -> None:
        V = len(self.P)
        roll = 1 if self.body.symmetric else 8
        # The approach itself first: most viewpoints are clear there and need nothing more.
        psi = np.linspace(0.0, 2 * math.pi, roll, endpoint=False)
        v0 = np.repeat(np.arange(V), roll)
        self._in_chunks(v0, np.column_stack([np.zeros(len(v0)), np.zeros(len(v0)), np.tile(psi, V)]),
                        np.zeros((len(v0), 2)))
        n_alpha = max(1, math.ceil(math.degrees(self.cone) / 4.0))
        lo, width = _grid([(0.0, self.cone, n_alpha), (0.0, 2 * math.pi, 6),
                           (0.0, 2 * math.pi, 1 if self.body.symmetric else 8)])
        if self.body.symmetric:
            width[:, 2] = 0.0  # the roll changes nothing: no ψ term in D
        # A batch of viewpoints at a time keeps the open cells (at most max_samples each) in memory.
        open_v = np.flatnonzero(self.open)
        for start in range(0, len(open_v), VIEWPOINT_BATCH):
            batch = open_v[start:start + VIEWPOINT_BATCH]
            cells = _Cells(np.repeat(batch, len(lo)), np.tile(lo, (len(batch), 1)),
                           np.tile(width, (len(batch), 1)))
            while len(cells.v):
                cells = self._level(cells)
        self.status[self.open] = WristStatus.BLOCKED  # every cell of theirs was shown empty

    def _level(self, cells: _Cells) -> _Cells:
        """Evaluate the cells' centres, settle what they settle, return the cells still open."""
        keep = self.open[cells.v]
        cells = _Cells(cells.v[keep], cells.lo[keep], cells.width[keep])
        parts = cells.contributions()
        D = parts.sum(axis=1)
        turns = np.column_stack([parts[:, 0] + parts[:, 1], parts[:, 2]])
        alive = self._in_chunks(cells.v, cells.centres(), turns)
        fine = alive & (D <= math.radians(self.params.resolution_deg))
        self._settle(np.unique(cells.v[fine]), WristStatus.UNPROVEN)
        alive &= self.open[cells.v]
        children = 2 * np.bincount(cells.v[alive], minlength=len(self.P))
        self._settle(np.flatnonzero(children + self.samples > self.params.max_samples), WristStatus.UNPROVEN)
        alive &= self.open[cells.v]
        return cells.split(alive, self.weights)

    def _in_chunks(self, v: np.ndarray, params: np.ndarray, turns: np.ndarray) -> np.ndarray:
        """`_evaluate` a bounded number of poses at a time (its arrays are poses × segments); a
        viewpoint settled by one chunk is skipped in the next."""
        alive = np.zeros(len(v), dtype=bool)
        for start in range(0, len(v), POSE_CHUNK):
            part = slice(start, start + POSE_CHUNK)
            todo = np.flatnonzero(self.open[v[part]]) + start
            if len(todo):
                alive[todo] = self._evaluate(v[todo], params[todo], turns[todo])
        return alive

    def _settle(self, vs: np.ndarray, status: WristStatus) -> None:
        vs = vs[self.open[vs]]
        self.status[vs] = status
        self.open[vs] = False

    def _evaluate(self, v: np.ndarray, params: np.ndarray, turns: np.ndarray) -> np.ndarray:
        """Measure the shapes at the poses (viewpoint v, params); settle the viewpoints with a pose
        clear of every gap; return which cells may hold a valid pose. `turns` (N, 2): the cell's
        rotation radius without the roll (Δα + ω) and its roll half-width Δψ."""
        R = _rotations(self.F[v], params)
        slack = (2.0 * self.rho[None, :] * np.sin(0.5 * np.minimum(turns[:, [0]], math.pi))
                 + 2.0 * self.rho_axis[None, :] * np.sin(0.5 * np.minimum(turns[:, [1]], math.pi))
                 + self.slack0)
        np.add.at(self.samples, v, 1)
        margins = np.full((len(v), 2 * len(self.body.shapes)), np.inf)
        obstacle = np.full(margins.shape, -1)
        alive = np.ones(len(v), dtype=bool)
        for k in np.argsort(-self.kills, kind="stable"):  # the shapes that settle most, first
            rows = np.flatnonzero(alive)
            dead = self._cables(int(k), v[rows], R[rows], slack[rows, k], rows, margins, obstacle)
            alive[rows[dead]] = False
            self.kills[k] += dead.sum()
        unknown = self._structure(v, R, slack, margins, alive)
        self._record(v, margins, obstacle)
        clear = alive & ~unknown & (margins >= 0.0).all(axis=1)
        self._settle(np.unique(v[clear]), WristStatus.CLEAR)
        return alive

    def _cables(self, k: int, v: np.ndarray, R: np.ndarray, slack: np.ndarray, rows: np.ndarray,
                margins: np.ndarray, obstacle: np.ndarray) -> np.ndarray:
        """Shape k's margins to the cables at the given rows; which of them it shows empty.

        Per (pose, segment) pair the distance from the shape's centre less its circumradius
        bounds the margin from below; only pairs where that is short are measured (the others
        cannot empty the cell, nor keep a pose from being clear)."""
        seg = self.world.segments[k]
        i, j = np.nonzero(seg.valid[v])  # pose, segment: sorted by pose
        if not len(i):
            return np.zeros(len(v), dtype=bool)
        s = self.body.shapes[k]
        centre, axis = self.P[v] + R @ s.centre, R @ s.axis
        a, b, r = seg.a[v[i], j], seg.b[v[i], j], seg.r[v[i], j]
        m = point_segment_distance(centre[i], a, b) - s.circumradius_m - r - self.req_cable[k]
        short = np.flatnonzero(m < 0.0)
        m[short] = (_cylinder_segment_distance(s, centre[i[short]], axis[i[short]], a[short], b[short],
                                               self.params.golden_steps) - r[short] - self.req_cable[k])
        order = np.lexsort((m, i))  # by pose, then margin: each pose's first is its nearest cable
        first = order[np.r_[True, i[order][1:] != i[order][:-1]]]
        margins[rows[i[first]], 2 * k] = m[first]
        obstacle[rows[i[first]], 2 * k] = seg.cable[v[i[first]], j[first]]
        dead = np.zeros(len(v), dtype=bool)
        dead[i[first]] = m[first] + slack[i[first]] < 0.0
        return dead

    def _structure(self, v: np.ndarray, R: np.ndarray, slack: np.ndarray, margins: np.ndarray,
                   alive: np.ndarray) -> np.ndarray:
        """coal's distances of the open cells to the structure, only where one could settle
        something: empty the cell, or clear a pose whose cable margins are all met. Returns the
        poses left with a structure margin unknown (and possibly short)."""
        lower = self.world.structure_m[v][:, None] - self.rho[None, :] - self.req_structure  # margin ≥ this
        candidate = (margins[:, 0::2] >= 0.0).all(axis=1)
        short = lower < 0.0
        need = short & ((lower + slack < 0.0) | candidate[:, None])
        need &= (alive & self.open[v])[:, None]
        unknown = (short & ~need).any(axis=1)
        margins[:, 1::2] = np.where(short, margins[:, 1::2], lower)
        identity = coal.Transform3s()
        for i in np.flatnonzero(need.any(axis=1)):
            for k in np.flatnonzero(need[i]):
                s = self.body.shapes[k]
                place = coal.Transform3s(R[i] @ s.tip_T_shape.rotation,
                                         self.P[v[i]] + R[i] @ s.tip_T_shape.translation)
                self._res.clear()
                d = coal.distance(s.geometry, place, self.world.structure, identity, self._req, self._res)
                margins[i, 2 * k + 1] = d - self.req_structure
                if margins[i, 2 * k + 1] + slack[i, k] < 0.0:
                    alive[i] = False
                    break
        return unknown

    def _record(self, v: np.ndarray, margins: np.ndarray, obstacle: np.ndarray) -> None:
        """Keep, per viewpoint, the pose whose smallest margin is the largest yet."""
        j = np.argmin(margins, axis=1)
        rows = np.arange(len(v))
        worst = margins[rows, j]
        order = np.lexsort((worst, v))  # by viewpoint, then margin: each group's last is its best
        last = np.flatnonzero(np.r_[v[order][1:] != v[order][:-1], True]) if len(v) else np.zeros(0, int)
        idx = order[last]
        vv = v[idx]
        better = np.isfinite(worst[idx]) & (worst[idx] > self.best[vv])
        idx, vv = idx[better], vv[better]
        self.best[vv] = worst[idx]
        self.best_column[vv] = j[idx]
        self.best_obstacle[vv] = obstacle[idx, j[idx]]

    def verdict(self, i: int, cable_ids: Sequence[str]) -> WristVerdict:
        column = int(self.best_column[i])
        if column < 0:
            return WristVerdict(self.status[i], math.inf, 0.0, "", "", int(self.samples[i]))
        k = column // 2
        req = float(self.req_cable[k] if column % 2 == 0 else self.req_structure)
        what = STRUCTURE if column % 2 else f"cable {cable_ids[int(self.best_obstacle[i])]}"
        return WristVerdict(self.status[i], float(self.best[i]) + req, req, self.body.shapes[k].name, what,
                            int(self.samples[i]))


def _grid(ranges: Sequence[tuple[float, float, int]]) -> tuple[np.ndarray, np.ndarray]:
    """Lower corners and widths of the product grid of (start, stop, n) ranges."""
    axes = [start + (stop - start) * np.arange(n) / n for start, stop, n in ranges]
    lo = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(ranges))
    width = np.array([(stop - start) / n for start, stop, n in ranges])
    return lo, np.tile(width, (len(lo), 1))


def wrist_clearance(robot: Robot, scene: Scene, positions: np.ndarray, approaches: np.ndarray, *,
                    cone_deg: float, clearance: ClearanceParams, position_tol_m: float,
                    params: WristParams | None = None) -> WristClearance:
    """The test of every viewpoint (tip position, approach; scene frame, m) at once.

    cone_deg: the largest angle of the probe axis from the approach that reaches a viewpoint
    (the IK's, `angle_limit_deg`); position_tol_m: how far the tip may be from it."""
    t0 = time.perf_counter()
    params = params or WristParams()
    body = TipBody.of_robot(robot)
    P = np.asarray(positions, dtype=float).reshape(-1, 3)
    D = np.asarray(approaches, dtype=float).reshape(-1, 3)
    if not body.shapes or not len(P):
        verdicts = [WristVerdict(WristStatus.UNCHECKED, math.inf, 0.0, "", "", 0)] * len(P)
        return WristClearance(verdicts, body, cone_deg, time.perf_counter() - t0)
    probe_margin = max(clearance.probe_standoff_m - clearance.probe_tolerance_m, 0.0)
    req_cable = np.array([probe_margin if s.probe else clearance.clearance_m for s in body.shapes])
    # Beyond this from the tip nothing can come within any requirement of shape k.
    reach = (np.array([s.reach_m for s in body.shapes]) + position_tol_m
             + max(clearance.clearance_m, probe_margin) + DISTANCE_EPS_M)
    world = WristObstacles(scene, P, reach)
    search = _Search(body, world, P, D, math.radians(cone_deg), (req_cable, clearance.clearance_m),
                     position_tol_m, params)
    search.run()
    verdicts = [search.verdict(i, world.cable_ids) for i in range(len(P))]
    return WristClearance(verdicts, body, cone_deg, time.perf_counter() - t0)


def check_viewpoints(robot: Robot, scene: Scene, viewpoints: Sequence[Viewpoint], preset: Preset,
                     params: WristParams | None = None) -> WristClearance:
    """`wrist_clearance` for the stops stage's viewpoints with the preset's cone, IK tolerances
    and clearances."""
    cone = angle_limit_deg(preset.ik, preset.probe.acceptance_deg)
    P = np.array([vp.position for vp in viewpoints]).reshape(-1, 3)
    D = np.array([vp.approach for vp in viewpoints]).reshape(-1, 3)
    return wrist_clearance(robot, scene, P, D, cone_deg=cone, clearance=preset.clearance,
                           position_tol_m=preset.ik.position_tol_m, params=params)
