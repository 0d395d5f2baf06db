"""The independent checker: a timed trajectory re-validated densely, on code paths of its own.

It shares nothing with what it checks beyond the robot file (architecture.md): Pinocchio is called
directly on a copy of the robot's model (FK, Jacobians, RNEA), the scene is queried with coal
objects built here (the structure mesh as a BVH or its voxels as an OcTree; every jacket and
sleeve as cylinders with balls at the inner vertices, the exact round tube rather than the
planner's polygonal ones, which hold it), and the statics
are written here as torques and solved with HiGHS. It never calls BatchKinematics, CableSet,
the tension solver, CollisionWorld, CasADi, OMPL or toppra.

Terms (name: what is checked, unit):

    limits               q within the coordinate limits at every sample (rad)
    joint_speed          |q̇| at every sample (rad/s)
    joint_accel          |Δq̇/Δt| over every interval (rad/s²)
    motion               q follows the integral of q̇ (rad)
    clearance            every link to structure and cables, the probe to jackets, link to link,
                         at every sample and between samples every `step_m` of workspace travel (m)
    sigma                σmin of the tip's position Jacobian, same states (m/rad)
    tension              exported T within [T_min, T_max] (N)
    equilibrium          the exported T produce the forces the dynamics need (N·m)
    tension_infeasible   no T in the box holds the arm at all (N: the best margin, < 0)
    cable_length         exported L equal L(q) (m)
    cable_speed          |L̇| within the cable speed limit (m/s), L̇ by central differences of L(q)
    cable_speed_record   exported dL equal L̇ (m/s)
    cable_accel          |ΔL̇/Δt| over every interval (m/s²)
    motor_command        exported Lcmd equal L − T/k (m)

Accelerations. The CSV has no q̈. A difference quotient Δq̇/Δt is the mean of q̈ over its interval,
so a quotient above a limit is a true violation, never an artefact of differencing. q must be the
integral of q̇: with |q̈| ≤ A on an interval of length h, |Δq − h (q̇₀ + q̇₁)/2| ≤ A h²/4, so a
larger gap means q and q̇ disagree (e.g. time compressed without scaling q̇) or q̈ broke its limit.
At a sample, the true q̈ lies between the quotients of the intervals on either side (to first
order; at the two ends between the one-sided quotient and the second-order extrapolation), and
q̈ enters the dynamics linearly: the exported tensions must balance the dynamics at some q̈ on that
segment, and the LP looks for any tensions in the box that do.

Equilibrium is written about each ball joint's centre (three revolutes about one point; in paper
coordinates the statics are blind at θb = 0): the cables' moment on the moved subtree plus the tip
force's moment equal the moment the joint must transmit, the angular part of RNEA's joint wrench
f[j₁] (Pinocchio at E q, E q̇, E q̈ under the mount's gravity). Every other coordinate balances its
generalized force, Eᵀ of the URDF joints' powers of the cable and tip forces, against Eᵀ τ_RNEA.
A cable pulls each of its anchors towards its neighbours along the cable: T (u_next − u_prev).
A cable that wraps a sheave (the routing's `wraps`) is longer by the arc r (θ0 + s q), taken here
from the URDF joint the sheave turns with (q = e q_urdf, e = ±1); its tension is a couple between
that joint's parent and child bodies, −s e r T about the joint's axis: it drives that joint alone,
and a ball's moved subtree feels it only if the subtree holds one of the two bodies but not both.

Violations are merged per run: consecutive states that fail one term on one subject (a
coordinate, a cable, a pair of bodies) are one violation, reported at its worst state with the run
in its detail. None is dropped.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Any

import coal
import numpy as np
import pinocchio as pin
from scipy.optimize import linprog

from tendonplan.config import MAX_LENGTH_M
from tendonplan.errors import ConfigError, UserInputError
from tendonplan.robot.joints import joint_kind
from tendonplan.robot.model import STANDARD_GRAVITY
from tendonplan.robot.selfcollision import geometry_link, self_pair_rule
from tendonplan.scene.collision import CarrierPose, ClearanceParams, check_carrier_pose

if TYPE_CHECKING:
    from tendonplan.report.trajectory import Trajectory
    from tendonplan.robot import Robot
    from tendonplan.scene.scene import Scene

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class Term(StrEnum):
    LIMITS = "limits"
    JOINT_SPEED = "joint_speed"
    JOINT_ACCEL = "joint_accel"
    MOTION = "motion"
    CLEARANCE = "clearance"
    SIGMA = "sigma"
    TENSION = "tension"
    EQUILIBRIUM = "equilibrium"
    TENSION_INFEASIBLE = "tension_infeasible"
    CABLE_LENGTH = "cable_length"
    CABLE_SPEED = "cable_speed"
    CABLE_SPEED_RECORD = "cable_speed_record"
    CABLE_ACCEL = "cable_accel"
    MOTOR_COMMAND = "motor_command"


@dataclass(frozen=True)
class CheckParams:
    """The checker's own grid and tolerances (they are rounding allowances, not safety margins)."""

    step_m: float = 0.005  # workspace travel of any link point between two checked states
    equilibrium_tol_nm: float = 1e-3  # residual of the torque balance, N·m (N for a prismatic joint)
    length_tol_m: float = 1e-6  # exported L against L(q)
    speed_tol_m_s: float = 1e-6  # exported dL against L̇
    command_tol_m: float = 1e-9  # exported Lcmd against L − T/k
    fd_step_s: float = 1e-6  # L̇ = (L(q + ε q̇) − L(q − ε q̇)) / 2ε
    limit_tol: float = 1e-9  # slack on every limit, in its own unit: float rounding only

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"CheckParams.{name} must be a finite number > 0, got {value!r}")


LIMIT_KEYS = ("joint_speed_rad_s", "joint_accel_rad_s2", "cable_speed_m_s", "cable_accel_m_s2",
              "tension_min_n", "tension_max_n", "sigma_min", "tension_margin_n")


@dataclass(frozen=True)
class TrajectoryLimits:
    """The limits a trajectory must keep, as its metadata records them (SI units)."""

    joint_speed_rad_s: float
    joint_accel_rad_s2: float
    cable_speed_m_s: float
    cable_accel_m_s2: float
    tension_min_n: float
    tension_max_n: float
    sigma_min: float  # the singular threshold plus its margin
    tension_margin_n: float = 0.0  # the timing stage's margin; the checker holds the hard box
    tip_force_n: tuple[float, float, float] | None = None  # world frame, on the tip
    cable_stiffness_n_per_m: float | None = None

    def __post_init__(self) -> None:
        for name in LIMIT_KEYS:
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0.0:
                raise ConfigError(f"limits.{name} must be a finite number >= 0, got {value!r}")
        for name in ("joint_speed_rad_s", "joint_accel_rad_s2", "cable_speed_m_s", "cable_accel_m_s2"):
            if getattr(self, name) <= 0.0:
                raise ConfigError(f"limits.{name} must be > 0, got {getattr(self, name)!r}")
        if not self.tension_max_n > self.tension_min_n:
            raise ConfigError(f"limits: tension_max_n {self.tension_max_n!r} must be > tension_min_n "
                              f"{self.tension_min_n!r}")
        if self.tip_force_n is not None and (len(self.tip_force_n) != 3
                                             or not all(map(math.isfinite, self.tip_force_n))):
            raise ConfigError(f"tip_force_n must be 3 finite numbers (N) or null, got {self.tip_force_n!r}")
        k = self.cable_stiffness_n_per_m
        if k is not None and not (math.isfinite(k) and k > 0.0):
            raise ConfigError(f"cable_stiffness_n_per_m must be a finite number > 0, got {k!r}")

    @classmethod
    def from_metadata(cls, meta: dict[str, Any], where: str) -> TrajectoryLimits:
        """The limits of a trajectory's JSON: its "limits" table, "tip_force_n" and the stiffness."""
        table = meta.get("limits")
        if not isinstance(table, dict):
            raise UserInputError(f"{where}: no 'limits' table; the checker needs {', '.join(LIMIT_KEYS)}")
        missing = [k for k in LIMIT_KEYS if k not in table]
        if missing:
            raise UserInputError(f"{where}: limits: missing {', '.join(missing)}")
        force = meta.get("tip_force_n")
        try:
            values = {k: _number(table[k], f"limits.{k}") for k in LIMIT_KEYS}
            tip = None if force is None else tuple(_number(v, "tip_force_n") for v in force)
            k = meta.get("cable_stiffness_n_per_m")
            stiffness = None if k is None else _number(k, "cable_stiffness_n_per_m")
            return cls(**values, tip_force_n=tip, cable_stiffness_n_per_m=stiffness)  # type: ignore[arg-type]
        except (ConfigError, TypeError) as exc:
            raise UserInputError(f"{where}: {exc}") from None


def _number(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{name} must be a number, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class Violation:
    """One run of states failing a term: its worst state's time and value, the limit it broke."""

    t_s: float
    term: str
    value: float
    limit: float
    unit: str
    detail: str = ""

    def to_json(self) -> dict[str, Any]:
        return {"t_s": self.t_s, "term": self.term, "value": _finite(self.value),
                "limit": _finite(self.limit), "unit": self.unit, "detail": self.detail}


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


@dataclass(frozen=True)
class CheckReport:
    """Every violation (empty when safe), how many samples and how many states were checked."""

    violations: list[Violation]
    samples: int
    states_checked: int

    @property
    def ok(self) -> bool:
        return not self.violations

    def terms(self) -> set[str]:
        return {v.term for v in self.violations}

    def to_json(self) -> dict[str, Any]:
        return {"ok": self.ok, "violations": [v.to_json() for v in self.violations],
                "samples": self.samples, "states_checked": self.states_checked}


# --- collecting violations ---------------------------------------------------------------------


@dataclass
class _Run:
    last: int
    t_first: float
    t_last: float
    count: int
    excess: float
    worst: Violation


@dataclass
class _Collector:
    """Failures state by state, merged into runs per (term, subject)."""

    _open: dict[tuple[str, str], _Run] = field(default_factory=dict)
    _done: list[tuple[_Run, str]] = field(default_factory=list)

    def add(self, index: int, t: float, term: Term, subject: str, value: float, limit: float,
            unit: str, excess: float, note: str = "") -> None:
        """A failing state; `index` orders the states of one term's grid, `excess` ranks them,
        `note` describes this state (kept if it is the run's worst)."""
        key = (str(term), subject)
        worst = Violation(float(t), str(term), float(value), float(limit), unit, note)
        run = self._open.get(key)
        if run is not None and index == run.last + 1:
            run.last, run.t_last, run.count = index, float(t), run.count + 1
            if excess > run.excess:
                run.excess, run.worst = excess, worst
            return
        if run is not None:
            self._done.append((run, subject))
        self._open[key] = _Run(index, float(t), float(t), 1, excess, worst)

    def violations(self) -> list[Violation]:
        out = []
        for run, subject in [*self._done, *((r, k[1]) for k, r in self._open.items())]:
            span = "" if run.count == 1 else (f"; {run.count} states from t = {run.t_first:.6g} "
                                              f"to {run.t_last:.6g} s")
            w = run.worst
            note = f" ({w.detail})" if w.detail else ""
            out.append(Violation(w.t_s, w.term, w.value, w.limit, w.unit, subject + note + span))
        return sorted(out, key=lambda v: (v.t_s, v.term, v.detail))

    def above(self, index: int, t: float, term: Term, subject: str, value: float, limit: float,
              unit: str, tol: float) -> None:
        """Record `value` if it exceeds `limit` by more than `tol`."""
        if value > limit + tol:
            self.add(index, t, term, subject, value, limit, unit, value - limit)

    def below(self, index: int, t: float, term: Term, subject: str, value: float, limit: float,
              unit: str, tol: float) -> None:
        """Record `value` if it falls short of `limit` by more than `tol`."""
        if value < limit - tol:
            self.add(index, t, term, subject, value, limit, unit, limit - value)


# --- kinematics and statics of our own ---------------------------------------------------------


class _Arm:
    """Pinocchio on a copy of the robot's model, gravity of the mount; anchors from the robot file."""

    def __init__(self, robot: Robot, mount: pin.SE3, tip_force_world: np.ndarray | None) -> None:
        self.model = pin.Model(robot.model)
        # Gravity acts along world -Z; the model computes in its base frame.
        self.model.gravity = pin.Motion(mount.rotation.T @ np.array([0.0, 0.0, -STANDARD_GRAVITY]),
                                        np.zeros(3))
        self.data = self.model.createData()
        self.E = robot.E
        self.names = list(robot.coordinate_names)
        self.tip = self.model.getFrameId(robot.tip_frame)
        self.tip_joint = int(self.model.frames[self.tip].parentJoint)
        self.force = None if tip_force_world is None else mount.rotation.T @ tip_force_world
        cables = robot.routing.cables if robot.routing is not None and robot.cables is not None else []
        self.cable_names = [c.name for c in cables]
        self.m = len(cables)
        anchors = [(self.model.getFrameId(a.frame), np.array(a.xyz, float), c)
                   for c, cable in enumerate(cables) for a in cable.anchors]
        self.anchor_frame = np.array([f for f, _, _ in anchors], int)
        self.anchor_xyz = np.array([x for _, x, _ in anchors], float).reshape(-1, 3)
        self.anchor_cable = np.array([c for _, _, c in anchors], int)
        self.anchor_joint = [int(self.model.frames[int(f)].parentJoint) for f in self.anchor_frame]
        # Each frame is read once per state; anchors index into the frames they are fixed to.
        self._frames = sorted({int(f) for f in self.anchor_frame})
        self._slot = np.array([self._frames.index(int(f)) for f in self.anchor_frame], int)
        self._has_next = np.append(self.anchor_cable[1:] == self.anchor_cable[:-1], False)
        self._has_prev = np.insert(self.anchor_cable[1:] == self.anchor_cable[:-1], 0, False)
        self.one_hot = np.eye(max(self.m, 1))[self.anchor_cable][:, : self.m]  # (A, m)
        self.sheaves = [_sheave(self.model, self.E, self.names, c, w)
                        for c, cable in enumerate(cables) for w in cable.wraps]
        self.balance = _Balance(self, robot) if self.m else None

    def qu(self, q: np.ndarray) -> np.ndarray:
        return self.E @ q

    def kinematics(self, q: np.ndarray) -> None:
        """Joint placements, world-frame joint Jacobians and frame placements at q."""
        pin.computeJointJacobians(self.model, self.data, self.qu(q))
        pin.updateFramePlacements(self.model, self.data)

    def sigma_min(self) -> float:
        """σmin of the tip's 3×n position Jacobian in q (after `kinematics`)."""
        J = pin.getFrameJacobian(self.model, self.data, self.tip, LWA).reshape(6, -1)[:3] @ self.E
        return float(np.linalg.svd(J, compute_uv=False)[-1])

    def anchors(self) -> np.ndarray:
        """Anchor positions (A, 3) in the base frame from the current frame placements."""
        oMf = self.data.oMf
        R = np.array([oMf[f].rotation for f in self._frames]).reshape(-1, 3, 3)
        p = np.array([oMf[f].translation for f in self._frames]).reshape(-1, 3)
        s = self._slot
        return np.einsum("aij,aj->ai", R[s], self.anchor_xyz) + p[s]

    def lengths_from(self, x: np.ndarray) -> np.ndarray:
        seg = np.linalg.norm(x[1:] - x[:-1], axis=1)[self._has_next[:-1]]
        return np.bincount(self.anchor_cable[:-1][self._has_next[:-1]], seg, minlength=self.m)

    def lengths(self, q: np.ndarray) -> np.ndarray:
        qu = self.qu(q)
        pin.framesForwardKinematics(self.model, self.data, qu)
        L = self.lengths_from(self.anchors())
        for sh in self.sheaves:
            L[sh.cable] += sh.radius_m * (sh.angle_at_zero_rad + sh.sign * sh.factor * qu[sh.idx_q])
        return L

    def pulls(self, x: np.ndarray) -> np.ndarray:
        """(A, 3): the force on each anchor per newton of its cable's tension, u_next − u_prev."""
        d = x[1:] - x[:-1]
        u = d / np.maximum(np.linalg.norm(d, axis=1), 1e-300)[:, None]
        f = np.zeros_like(x)
        f[self._has_next] += u[self._has_next[:-1]]
        f[self._has_prev] -= u[self._has_prev[1:]]
        return f


@dataclass(frozen=True)
class _Sheave:
    """A cable's arc on a sheave that turns with one URDF joint (its value is `factor`·q_k)."""

    cable: int
    joint: int
    idx_q: int
    idx_v: int
    factor: float  # ±1: q_k = factor · q_urdf[idx_q]
    sign: float
    radius_m: float
    angle_at_zero_rad: float

    def torque_per_n(self) -> float:
        """N·m per newton on the joint's child (the parent gets the opposite): −∂arc/∂q_urdf."""
        return -self.sign * self.factor * self.radius_m


def _sheave(model: pin.Model, E: np.ndarray, names: list[str], cable: int, wrap: Any) -> _Sheave:
    """The sheave of one routing wrap: the URDF joint that coordinate alone drives."""
    k = names.index(wrap.coordinate)
    [row] = np.flatnonzero(E[:, k])  # the Robot refused a coordinate driving more than one joint
    joint = next(j for j in range(1, model.njoints) if model.joints[j].idx_q == row)
    return _Sheave(cable, joint, int(row), int(model.joints[joint].idx_v), float(E[row, k]),
                   float(wrap.sign), float(wrap.radius_m), float(wrap.angle_at_zero_rad))


class _Balance:
    """The rows of the dynamics' balance: A T + tip = required(q̈), ball rows about their centres."""

    def __init__(self, arm: _Arm, robot: Robot) -> None:
        model = arm.model
        self.arm = arm
        self.balls = []
        for ball in robot.ball_joints:
            moved = np.isin(arm.anchor_joint, list(ball.moved))
            self.balls.append((ball.joints[0], list(ball.coords), moved, arm.tip_joint in ball.moved))
        self.ball_joints = [ball.moved for ball in robot.ball_joints]
        in_ball = {c for _, coords, _, _ in self.balls for c in coords}
        self.free = [i for i in range(len(arm.names)) if i not in in_ball]
        # Which anchors (and the tip) each URDF joint moves: its subtree.
        nv = model.nv
        self.v_of_joint = {j: model.joints[j].idx_v for j in range(1, model.njoints)}
        self.moves = np.zeros((nv, len(arm.anchor_joint)))
        self.moves_tip = np.zeros(nv)
        for j, v in self.v_of_joint.items():
            self.moves[v] = [j in model.supports[a] for a in arm.anchor_joint]
            self.moves_tip[v] = j in model.supports[arm.tip_joint]
        self.rows_names = ([f"{model.names[j1]} ball {axis}" for j1, _, _, _ in self.balls
                            for axis in "xyz"] + [arm.names[i] for i in self.free])

    def at(self, q: np.ndarray, dq: np.ndarray, accelerations: list[np.ndarray]
           ) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
        """(A, tip, [required at each q̈]) at one state: A T + tip = required is the balance."""
        self.arm.kinematics(q)
        A, tip = self._supplied()
        # RNEA's wrenches are local; Pinocchio's rnea does not update oMi, so turn them by these.
        rotations = [self.arm.data.oMi[j1].rotation.copy() for j1, _, _, _ in self.balls]
        return A, tip, [self._required(q, dq, ddq, rotations) for ddq in accelerations]

    def _required(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, rotations: list[np.ndarray]
                  ) -> np.ndarray:
        """What the joints must transmit for the motion (RNEA): ball moments, then Eᵀ τ rows."""
        arm = self.arm
        tau = pin.rnea(arm.model, arm.data, arm.qu(q), arm.E @ dq, arm.E @ ddq).copy()
        out = [R @ arm.data.f[j1].angular for R, (j1, _, _, _) in zip(rotations, self.balls, strict=True)]
        return np.concatenate([*out, arm.E[:, self.free].T @ tau])

    def _supplied(self) -> tuple[np.ndarray, np.ndarray]:
        """(A (rows, m), tip (rows,)) after `_Arm.kinematics`: what unit tensions and the tip give."""
        arm, data = self.arm, self.arm.data
        x = arm.anchors()
        f = arm.pulls(x)
        tip_x = data.oMf[arm.tip].translation
        force = arm.force if arm.force is not None else np.zeros(3)
        couples = self._sheave_couples()  # per sheave, world torque (3,) on its joint's child
        blocks, tips = [], []
        for (j1, _, moved, tip_moved), joints in zip(self.balls, self.ball_joints, strict=True):
            c = data.oMi[j1].translation
            arms = np.cross(x - c, f) * moved[:, None]
            block = arms.T @ arm.one_hot
            for sh, couple in zip(arm.sheaves, couples, strict=True):
                # the child's torque counts if the subtree holds the child, the parent's if the parent
                held = (sh.joint in joints) - (int(arm.model.parents[sh.joint]) in joints)
                block[:, sh.cable] += held * couple
            blocks.append(block)
            tips.append(np.cross(tip_x - c, force) if tip_moved else np.zeros(3))
        # A joint's power under a force F at x: v₀·F + ω·(x × F), (v₀; ω) its world Jacobian column.
        S = data.J  # (6, nv)
        wrench = np.hstack([f, np.cross(x, f)])  # (A, 6)
        per_joint = (S.T @ wrench.T) * self.moves @ arm.one_hot  # (nv, m)
        for sh in arm.sheaves:  # a couple between parent and child powers its own joint only
            per_joint[sh.idx_v, sh.cable] += sh.torque_per_n()
        tip_power = (S.T @ np.concatenate([force, np.cross(tip_x, force)])) * self.moves_tip
        E_free = arm.E[:, self.free]
        A = np.vstack([*blocks, E_free.T @ per_joint])
        tip = np.concatenate([*tips, E_free.T @ tip_power])
        return A, tip


    def _sheave_couples(self) -> list[np.ndarray]:
        """Per sheave, the world torque (3,) per newton on its joint's child, about its axis."""
        arm, out = self.arm, []
        for sh in arm.sheaves:
            axis = arm.data.oMi[sh.joint].rotation @ joint_kind(arm.model.joints[sh.joint])[1]
            out.append(sh.torque_per_n() * axis)
        return out


def _min_residual(e: np.ndarray, d: np.ndarray) -> tuple[float, float]:
    """min over λ in [0, 1] of max_i |e_i − λ d_i| and its λ (exact: a convex piecewise-linear
    function of λ is least at a breakpoint or an end)."""
    i, j = np.triu_indices(len(e), 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        cand = np.concatenate([[0.0, 1.0], e / d, (e[i] - e[j]) / (d[i] - d[j]),
                               (e[i] + e[j]) / (d[i] + d[j])])
    cand = cand[np.isfinite(cand) & (cand >= 0.0) & (cand <= 1.0)]
    values = np.abs(e[None, :] - cand[:, None] * d[None, :]).max(axis=1)
    k = int(np.argmin(values))
    return float(values[k]), float(cand[k])


def _lp_margin(A: np.ndarray, b_lo: np.ndarray, d: np.ndarray, tmin: float, tmax: float
               ) -> tuple[float | None, str]:
    """HiGHS: the largest common margin t of T_min + t ≤ T ≤ T_max − t with A T = b_lo + λ d for
    some λ in [0, 1], or None and HiGHS's word when it finds none (the balance has no solution)."""
    m = A.shape[1]
    # x = [T (m), λ, t]; maximise t.
    c = np.zeros(m + 2)
    c[-1] = -1.0
    eye = np.eye(m)
    A_ub = np.block([[-eye, np.zeros((m, 1)), np.ones((m, 1))], [eye, np.zeros((m, 1)), np.ones((m, 1))]])
    b_ub = np.concatenate([np.full(m, -tmin), np.full(m, tmax)])
    A_eq = np.hstack([A, -d[:, None], np.zeros((len(d), 1))])
    bounds = [(None, None)] * m + [(0.0, 1.0), (None, (tmax - tmin) / 2)]
    res = linprog(c, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_lo, bounds=bounds, method="highs")
    return (float(res.x[-1]), "") if res.status == 0 else (None, str(res.message))


# --- clearance of our own ----------------------------------------------------------------------


def _tf(M: pin.SE3) -> coal.Transform3s:
    return coal.Transform3s(M.rotation, M.translation)


def _segment_point_distances(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> np.ndarray:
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


class _Clearance:
    """The robot's collision geometry against the scene and itself, with coal objects of our own."""

    def __init__(self, arm: _Arm, robot: Robot, scene: Scene, mount: pin.SE3,
                 params: ClearanceParams) -> None:
        self.arm = arm
        self.params = params
        self.gmodel = robot.collision_model
        self.gdata = pin.GeometryData(self.gmodel)
        geoms = list(self.gmodel.geometryObjects)
        self.links = [geometry_link(arm.model, g) for g in geoms]
        probe = _probe_link(arm.model, arm.tip, set(self.links))
        self.cable_margin = [params.probe_standoff_m - params.probe_tolerance_m if link == probe
                             else params.clearance_m for link in self.links]
        self.sphere = []  # per geometry: centre in its placement frame, radius (for culling)
        for g in geoms:
            g.geometry.computeLocalAABB()
            self.sphere.append((np.array(g.geometry.aabb_center), float(g.geometry.aabb_radius)))
        base_T_scene = mount.inverse()
        self.scene_tf = _tf(base_T_scene)
        reach = _reach(arm.model, geoms) + max(params.clearance_m, params.probe_standoff_m)
        self.structure = _structure(scene, mount.translation, reach)
        self._tubes(scene, base_T_scene)
        reference = arm.E @ np.clip(np.zeros(arm.E.shape[1]), robot.lower, robot.upper)
        pairs, _ = self_pair_rule(arm.model, self.gmodel, reference, params.self_clearance_m)
        self.self_pairs = [(p.first, p.second) for p in pairs]
        self._requests: dict[float, coal.CollisionRequest] = {}

    def _tubes(self, scene: Scene, base_T_scene: pin.SE3) -> None:
        """Every jacket and joint sleeve as the round tube it is, in the base frame: a cylinder
        per segment of its centre line and a ball at each inner vertex (which holds the round
        bend). The ends are flat: a capsule per segment, as before, reached a sleeve's radius
        beyond each end of the sleeve (12.5 cm on rect's L2-C), stricter than the scene's
        sleeve and than the planner's world, so the checker refused a dwell there that both
        call clear. (Each primitive is also kept as a segment with a radius for the cull.)"""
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
        self.tube_a = np.array([e[0] for e in ends]).reshape(-1, 3)
        self.tube_b = np.array([e[1] for e in ends]).reshape(-1, 3)
        self.tube_r = np.array([e[2] for e in ends])
        self.tubes, self.tube_owner = parts, owner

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
        placed = [(g.geometry, _tf(M)) for g, M in zip(self.gmodel.geometryObjects, self.gdata.oMg,
                                                       strict=True)]
        worst: dict[str, tuple[float, float]] = {}

        def note(subject: str, o1: Any, o2: Any, required: float) -> None:
            if coal.collide(*o1, *o2, self._request(required), coal.CollisionResult()):
                d = coal.distance(*o1, *o2, coal.DistanceRequest(), coal.DistanceResult())
                if subject not in worst or d - required < worst[subject][0] - worst[subject][1]:
                    worst[subject] = (float(d), required)

        # Bounding spheres cull the pairs that cannot be within their gap (a proof, not a guess):
        # coal sees only the rest.
        centres = np.array([M.act(c) for M, (c, _) in zip(self.gdata.oMg, self.sphere, strict=True)])
        radii = np.array([r for _, r in self.sphere])
        to_tubes = (_segment_point_distances(self.tube_a, self.tube_b, centres)
                    - self.tube_r[None] - radii[:, None])
        for i, obj in enumerate(placed):
            link = self.links[i]
            if self.structure is not None:
                note(f"{link} to structure", obj, (self.structure, self.scene_tf), self.params.clearance_m)
            margin = self.cable_margin[i]
            for k in np.flatnonzero(to_tubes[i] <= margin + 1e-9):
                note(f"{link} to cable {self.tube_owner[k]}", obj, self.tubes[k], margin)
        gap = self.params.self_clearance_m
        for i, k in self.self_pairs:
            if float(np.linalg.norm(centres[i] - centres[k])) - radii[i] - radii[k] <= gap + 1e-9:
                note(f"{self.links[i]} to {self.links[k]}", placed[i], placed[k], gap)
        return [(s, d, r) for s, (d, r) in worst.items()]


def _probe_link(model: pin.Model, tip: int, links: set[str]) -> str | None:
    """The link carrying the tip frame: the first BODY frame with geometry up from it."""
    frame = tip
    while True:
        f = model.frames[frame]
        if f.type == pin.FrameType.BODY and f.name in links:
            return f.name
        if frame == 0:
            return None
        frame = f.parentFrame


def _levers(model: pin.Model, geoms: list[pin.GeometryObject]) -> np.ndarray:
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


# --- the check ---------------------------------------------------------------------------------


def check_trajectory(robot: Robot, scene: Scene | None, base: CarrierPose | None, traj: Trajectory,
                     limits: TrajectoryLimits, clearance: ClearanceParams | None = None,
                     params: CheckParams | None = None) -> CheckReport:
    """Re-validate `traj` of `robot` (unmounted; `base` places it in `scene`, else its own mount).

    Args:
        robot: the robot the trajectory drives; its coordinates and cables must match the CSV's.
        scene: the scene to keep clear of, or None (no clearance term).
        base: the carrier pose in the scene (refused outside its corridor), or None.
        traj: the samples.
        limits: the limits the trajectory must keep.
        clearance: the gaps (default ClearanceParams()).
        params: the checker's grid and tolerances.
    """
    params = params or CheckParams()
    _check_input(robot, traj)
    if scene is not None and base is not None:
        check_carrier_pose(scene, base)
    mount = base.se3() if base is not None else robot.mount
    force = None if limits.tip_force_n is None else np.array(limits.tip_force_n, float)
    arm = _Arm(robot, mount, force)
    world = None if scene is None else _Clearance(arm, robot, scene, mount, clearance or ClearanceParams())
    out = _Collector()
    _check_coordinates(robot, traj, limits, params, out)
    states = _check_states(arm, world, robot, traj, limits, params, out)
    if arm.m:
        _check_cables(arm, traj, limits, params, out, robot)
    return CheckReport(out.violations(), len(traj.t_s), states)


def _check_input(robot: Robot, traj: Trajectory) -> None:
    m = len(robot.cables) if robot.cables is not None else 0
    if traj.n_coordinates != robot.nq or traj.n_cables != m:
        raise UserInputError(f"trajectory has {traj.n_coordinates} coordinates and {traj.n_cables} "
                             f"cables; robot {robot.name!r} has {robot.nq} and {m}")
    arrays = (traj.t_s, traj.q, traj.dq, traj.cable_lengths_m, traj.cable_speeds_m_s,
              traj.tensions_n, traj.motor_lengths_m)
    if len(traj.t_s) < 2 or any(len(a) != len(traj.t_s) for a in arrays):
        raise UserInputError("trajectory: at least 2 samples, every array one row per sample")
    if not all(np.isfinite(a).all() for a in arrays) or not np.all(np.diff(traj.t_s) > 0):
        raise UserInputError("trajectory: every number finite and t increasing")


def _check_coordinates(robot: Robot, traj: Trajectory, limits: TrajectoryLimits, params: CheckParams,
                       out: _Collector) -> None:
    """Limits and speeds at the samples, accelerations and the integral of q̇ over the intervals."""
    t, q, dq, tol = traj.t_s, traj.q, traj.dq, params.limit_tol
    h = np.diff(t)
    mid = t[:-1] + h / 2
    accel = np.diff(dq, axis=0) / h[:, None]
    # With |q̈| ≤ A, the trapezoid's error over an interval is at most A h²/4.
    gap = np.abs(np.diff(q, axis=0) - h[:, None] * (dq[1:] + dq[:-1]) / 2)
    allowed = limits.joint_accel_rad_s2 * h**2 / 4
    for j, name in enumerate(robot.coordinate_names):
        for k in range(len(t)):
            out.below(k, t[k], Term.LIMITS, name, q[k, j], robot.lower[j], "rad", tol)
            out.above(k, t[k], Term.LIMITS, name, q[k, j], robot.upper[j], "rad", tol)
            out.above(k, t[k], Term.JOINT_SPEED, name, abs(dq[k, j]), limits.joint_speed_rad_s,
                      "rad/s", tol)
        for k in range(len(h)):
            out.above(k, mid[k], Term.JOINT_ACCEL, name, abs(accel[k, j]), limits.joint_accel_rad_s2,
                      "rad/s²", tol)
            out.above(k, mid[k], Term.MOTION, f"{name}: q is not the integral of dq", gap[k, j],
                      allowed[k], "rad", tol)


def _check_states(arm: _Arm, world: _Clearance | None, robot: Robot, traj: Trajectory,
                  limits: TrajectoryLimits, params: CheckParams, out: _Collector) -> int:
    """Clearance and σmin at every sample and between samples every `step_m` of travel."""
    levers = _levers(arm.model, list(robot.collision_model.geometryObjects))
    t, q = traj.t_s, traj.q
    index = 0
    for k in range(len(t)):
        n = 1 if k == len(t) - 1 else max(1, math.ceil(
            float(np.abs(arm.E @ (q[k + 1] - q[k])) @ levers) / params.step_m))
        for s in np.arange(n) / n:
            qs = q[k] if s == 0.0 else (1 - s) * q[k] + s * q[k + 1]
            ts = t[k] if s == 0.0 else (1 - s) * t[k] + s * t[k + 1]
            arm.kinematics(qs)
            out.below(index, ts, Term.SIGMA, "tip position Jacobian", arm.sigma_min(), limits.sigma_min,
                      "m/rad", params.limit_tol)
            for subject, d, required in world.failures() if world is not None else []:
                out.add(index, ts, Term.CLEARANCE, subject, d, required, "m", required - d)
            index += 1
    return index


def _accel_bounds(t: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per sample, two accelerations the true q̈ lies between (module docstring)."""
    quotient = np.diff(dq, axis=0) / np.diff(t)[:, None]
    lo = np.vstack([quotient[:1], quotient])
    hi = np.vstack([quotient, quotient[-1:]])
    if len(t) >= 3:
        ends = np.gradient(dq, t, axis=0, edge_order=2)
        hi[0], hi[-1] = ends[0], ends[-1]
    return lo, hi


def _check_cables(arm: _Arm, traj: Trajectory, limits: TrajectoryLimits, params: CheckParams,
                  out: _Collector, robot: Robot) -> None:
    """Lengths, speeds, accelerations, motor commands, tension box and equilibrium."""
    t, q = traj.t_s, traj.q
    speed = _cable_speeds(arm, traj, params.fd_step_s)
    k_stiff = limits.cable_stiffness_n_per_m or robot.tension.stiffness_n_per_m
    names = arm.cable_names
    for k in range(len(t)):
        L = arm.lengths(q[k])
        command = traj.cable_lengths_m[k] - traj.tensions_n[k] / k_stiff
        for i, name in enumerate(names):
            out.above(k, t[k], Term.CABLE_LENGTH, name, abs(traj.cable_lengths_m[k, i] - L[i]),
                      params.length_tol_m, "m", 0.0)
            out.above(k, t[k], Term.CABLE_SPEED, name, abs(speed[k, i]), limits.cable_speed_m_s, "m/s",
                      params.limit_tol)
            out.above(k, t[k], Term.CABLE_SPEED_RECORD, name,
                      abs(traj.cable_speeds_m_s[k, i] - speed[k, i]), params.speed_tol_m_s, "m/s", 0.0)
            out.above(k, t[k], Term.MOTOR_COMMAND, name, abs(traj.motor_lengths_m[k, i] - command[i]),
                      params.command_tol_m, "m", 0.0)
            out.below(k, t[k], Term.TENSION, name, traj.tensions_n[k, i], limits.tension_min_n, "N",
                      params.limit_tol)
            out.above(k, t[k], Term.TENSION, name, traj.tensions_n[k, i], limits.tension_max_n, "N",
                      params.limit_tol)
    h = np.diff(t)
    accel = np.diff(speed, axis=0) / h[:, None]
    for k in range(len(h)):
        for i, name in enumerate(names):
            out.above(k, t[k] + h[k] / 2, Term.CABLE_ACCEL, name, abs(accel[k, i]),
                      limits.cable_accel_m_s2, "m/s²", params.limit_tol)
    _check_equilibrium(arm, traj, limits, params, out)


def _cable_speeds(arm: _Arm, traj: Trajectory, eps: float) -> np.ndarray:
    """L̇ (N, m) by central differences of our L(q) along q̇: (L(q + ε q̇) − L(q − ε q̇)) / 2ε."""
    return np.array([(arm.lengths(q + eps * dq) - arm.lengths(q - eps * dq)) / (2 * eps)
                     for q, dq in zip(traj.q, traj.dq, strict=True)])


def _check_equilibrium(arm: _Arm, traj: Trajectory, limits: TrajectoryLimits, params: CheckParams,
                       out: _Collector) -> None:
    """The exported tensions against the dynamics; the LP only where they fail (else they are the
    witness that some tensions hold the arm)."""
    balance = arm.balance
    assert balance is not None
    t, q, dq, T = traj.t_s, traj.q, traj.dq, traj.tensions_n
    lo, hi = _accel_bounds(t, dq)
    tmin, tmax = limits.tension_min_n, limits.tension_max_n
    tol = params.equilibrium_tol_nm
    for k in range(len(t)):
        A, tip, (b_lo, b_hi) = balance.at(q[k], dq[k], [lo[k], hi[k]])
        d = b_hi - b_lo
        e = A @ T[k] + tip - b_lo
        residual, lam = _min_residual(e, d)
        row = int(np.argmax(np.abs(e - lam * d)))
        if residual > tol:
            out.add(k, t[k], Term.EQUILIBRIUM, "the exported tensions do not hold the arm", residual,
                    tol, "N·m", residual - tol, f"worst row {balance.rows_names[row]}")
        in_box = np.all((T[k] >= tmin - params.limit_tol) & (T[k] <= tmax + params.limit_tol))
        if residual <= tol and in_box:
            continue
        margin, why = _lp_margin(A, b_lo - tip, d, tmin, tmax)
        if margin is None:
            lsq = float(np.abs(A @ np.linalg.lstsq(A, b_lo - tip, rcond=None)[0] - (b_lo - tip)).max())
            out.add(k, t[k], Term.TENSION_INFEASIBLE, "no tensions hold the arm: the balance has no "
                    "solution at any tensions (value: its least-squares residual)", lsq, 0.0, "N·m",
                    math.inf, f"HiGHS: {why}")
        else:
            out.below(k, t[k], Term.TENSION_INFEASIBLE, "no tensions hold the arm: best margin inside "
                      f"[{tmin:g}, {tmax:g}] N", margin, 0.0, "N", params.limit_tol)


# --- from a trajectory's metadata ---------------------------------------------------------------


@dataclass(frozen=True)
class RecordedSetup:
    """What a trajectory's JSON says made it: robot, scene, carrier pose, limits and gaps."""

    robot: Robot
    scene: Scene | None
    base: CarrierPose | None
    limits: TrajectoryLimits
    clearance: ClearanceParams


def recorded_setup(traj: Trajectory, where: str, scene_path: str | Path | None = None,
                   base_text: str | None = None) -> RecordedSetup:
    """Rebuild robot, scene and pose from the metadata; `scene_path`/`base_text` override them.

    `base_text` is `X,Y,YAW[,Z[,TILT]]` (radians); a pose outside the scene's corridor is refused.
    """
    from tendonplan.cli.common import robot_from_record
    from tendonplan.scene.scene import load_scene

    meta = traj.metadata
    if not meta:
        raise UserInputError(f"{where}: no metadata JSON beside the CSV; the checker needs the "
                             "robot, limits and scene it records")
    if "robot" not in meta:
        raise UserInputError(f"{where}: no 'robot' record")
    robot = robot_from_record(meta["robot"], where)
    limits = TrajectoryLimits.from_metadata(meta, where)
    clearance = _clearance(meta.get("clearance"), where)
    recorded = meta.get("scene")
    if recorded is not None and not isinstance(recorded, str):
        raise UserInputError(f"{where}: 'scene' must be a path or null, got {recorded!r}")
    path = scene_path if scene_path is not None else recorded
    scene = None if path is None else load_scene(path)
    if base_text is not None:
        if scene is None:
            raise UserInputError("--base places the carrier in a scene; give --scene too (the "
                                 "trajectory records none)")
        base: CarrierPose | None = CarrierPose.parse(base_text, default_z=scene.corridor.mast_min_m)
    else:
        base = _recorded_base(meta.get("base"), where)
        if base is None and scene is not None:
            start = scene.corridor.centerline[0]
            base = CarrierPose(start[0], start[1], 0.0, scene.corridor.mast_min_m)
    if scene is not None and base is not None:
        check_carrier_pose(scene, base)
    return RecordedSetup(robot, scene, base, limits, clearance)


def _clearance(record: Any, where: str) -> ClearanceParams:
    if record is None:
        return ClearanceParams()
    if not isinstance(record, dict):
        raise UserInputError(f"{where}: 'clearance' must be a table of ClearanceParams fields")
    try:
        return ClearanceParams(**{k: _number(v, f"clearance.{k}") for k, v in record.items()})
    except (TypeError, ValueError) as exc:
        raise UserInputError(f"{where}: clearance: {exc}") from None


def _recorded_base(record: Any, where: str) -> CarrierPose | None:
    if record is None:
        return None
    if not isinstance(record, dict):
        raise UserInputError(f"{where}: 'base' must be a table x, y, yaw, z, tilt or null")
    try:
        values = {k: _number(v, f"base.{k}") for k, v in record.items()}
        pose = CarrierPose(**values)
    except (TypeError, ConfigError) as exc:
        raise UserInputError(f"{where}: base: {exc}") from None
    if not all(map(math.isfinite, asdict(pose).values())):
        raise UserInputError(f"{where}: base: values must be finite, got {record!r}")
    return pose


def check_file(csv_path: str | Path, scene_path: str | Path | None = None, base_text: str | None = None,
               params: CheckParams | None = None) -> CheckReport:
    """Read a trajectory CSV (and its JSON) and check it as its metadata records it."""
    from tendonplan.report.trajectory import read_trajectory

    traj = read_trajectory(csv_path)
    setup = recorded_setup(traj, str(Path(csv_path).with_suffix(".json")), scene_path, base_text)
    return check_trajectory(setup.robot, setup.scene, setup.base, traj, setup.limits, setup.clearance,
                            params)
