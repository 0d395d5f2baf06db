"""The independent checker: a timed trajectory re-validated densely, on code paths of its own.

It shares nothing with what it checks beyond the robot file (architecture.md): Pinocchio is called
directly on a copy of the robot's model (FK, Jacobians, RNEA), the scene is queried with coal
objects built here (the structure mesh as a BVH or its voxels as an OcTree; every jacket and
sleeve as cylinders with balls at the inner vertices, the exact round tube rather than the
planner's polygonal ones, which hold it), and the statics
are written here as torques and solved with HiGHS. It never calls BatchKinematics, CableSet,
the tension solver, CollisionWorld, CasADi, OMPL or toppra. Its arm (kinematics, anchors,
statics) is in plan/check_arm.py, its clearance term in plan/check_clearance.py, and checking a file as its
metadata records it in plan/check_file.py.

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

Between samples. The tensions are checked at the samples, and the clearance's grid does not
help them: where a cable block loses rank (the paper arm's elbow cables at α = ±90°, whose moment
arm is ∝ cos α) no tension holds a load, and the band about it can be narrower than one sample's
step (0.6° at a tilted stop of the 10 m `rect`; a sample at 1 rad/s steps 0.57°). A's rows lose
rank only where every r × r minor vanishes, so wherever a minor (over the Hadamard bound of A's
rows: rounding below 1e-9 counts as 0) has opposite signs at two samples, its root on the straight
segment between them is found (regula falsi) and the LP asks there whether any tensions in the box
balance the dynamics, at q̇ and the two accelerations interpolated from the samples. The minors
are the checker's own: it knows no cable blocks, and a cable wholly inside a moved subtree makes
its blocks' products appear in them. A sign change is missed only where an even number of factors
of every minor change sign between the same two samples, or a minor has two roots there.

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

import math
from dataclasses import asdict, dataclass, field
from enum import StrEnum
from typing import TYPE_CHECKING, Any

import numpy as np

from tendonplan.errors import ConfigError, UserInputError
from tendonplan.plan.check_arm import Arm, BalanceMinors, lp_margin, min_residual
from tendonplan.plan.check_clearance import Clearance, motion_levers
from tendonplan.scene.collision import CarrierPose, ClearanceParams, check_carrier_pose

if TYPE_CHECKING:
    from tendonplan.report.trajectory import Trajectory
    from tendonplan.robot import Robot
    from tendonplan.scene.scene import Scene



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
            values = {k: recorded_number(table[k], f"limits.{k}") for k in LIMIT_KEYS}
            tip = None if force is None else tuple(recorded_number(v, "tip_force_n") for v in force)
            k = meta.get("cable_stiffness_n_per_m")
            stiffness = None if k is None else recorded_number(k, "cable_stiffness_n_per_m")
            return cls(**values, tip_force_n=tip, cable_stiffness_n_per_m=stiffness)  # type: ignore[arg-type]
        except (ConfigError, TypeError) as exc:
            raise UserInputError(f"{where}: {exc}") from None


def recorded_number(value: Any, name: str) -> float:
    """A number read from a trajectory's metadata (a bool is not one), else a ConfigError naming it."""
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
    critical_states: int = 0  # states between samples where a minor of the balance vanishes

    @property
    def ok(self) -> bool:
        return not self.violations

    def terms(self) -> set[str]:
        return {v.term for v in self.violations}

    def to_json(self) -> dict[str, Any]:
        return {"ok": self.ok, "violations": [v.to_json() for v in self.violations],
                "samples": self.samples, "states_checked": self.states_checked,
                "critical_states": self.critical_states}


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
    arm = Arm(robot, mount, force)
    world = None if scene is None else Clearance(arm, robot, scene, mount, clearance or ClearanceParams())
    out = _Collector()
    _check_coordinates(robot, traj, limits, params, out)
    states = _check_states(arm, world, robot, traj, limits, params, out)
    critical = _check_cables(arm, traj, limits, params, out, robot) if arm.m else 0
    return CheckReport(out.violations(), len(traj.t_s), states, critical)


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


def _check_states(arm: Arm, world: Clearance | None, robot: Robot, traj: Trajectory,
                  limits: TrajectoryLimits, params: CheckParams, out: _Collector) -> int:
    """Clearance and σmin at every sample and between samples every `step_m` of travel."""
    levers = motion_levers(arm.model, list(robot.collision_model.geometryObjects))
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


def _check_cables(arm: Arm, traj: Trajectory, limits: TrajectoryLimits, params: CheckParams,
                  out: _Collector, robot: Robot) -> int:
    """Lengths, speeds, accelerations, motor commands, tension box and equilibrium; the number
    of critical states between samples."""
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
    return _check_equilibrium(arm, traj, limits, params, out, robot.name)


def _cable_speeds(arm: Arm, traj: Trajectory, eps: float) -> np.ndarray:
    """L̇ (N, m) by central differences of our L(q) along q̇: (L(q + ε q̇) − L(q − ε q̇)) / 2ε."""
    return np.array([(arm.lengths(q + eps * dq) - arm.lengths(q - eps * dq)) / (2 * eps)
                     for q, dq in zip(traj.q, traj.dq, strict=True)])


def _check_equilibrium(arm: Arm, traj: Trajectory, limits: TrajectoryLimits, params: CheckParams,
                       out: _Collector, robot_name: str) -> int:
    """The exported tensions against the dynamics; the LP only where they fail (else they are the
    witness that some tensions hold the arm), and at the critical states between samples."""
    balance = arm.balance
    assert balance is not None
    t, q, dq, T = traj.t_s, traj.q, traj.dq, traj.tensions_n
    lo, hi = _accel_bounds(t, dq)
    tmin, tmax = limits.tension_min_n, limits.tension_max_n
    tol = params.equilibrium_tol_nm
    matrices = []
    for k in range(len(t)):
        A, tip, (b_lo, b_hi) = balance.at(q[k], dq[k], [lo[k], hi[k]])
        matrices.append(A)
        d = b_hi - b_lo
        e = A @ T[k] + tip - b_lo
        residual, lam = min_residual(e, d)
        row = int(np.argmax(np.abs(e - lam * d)))
        if residual > tol:
            out.add(k, t[k], Term.EQUILIBRIUM, "the exported tensions do not hold the arm", residual,
                    tol, "N·m", residual - tol, f"worst row {balance.rows_names[row]}")
        in_box = np.all((T[k] >= tmin - params.limit_tol) & (T[k] <= tmax + params.limit_tol))
        if residual <= tol and in_box:
            continue
        _any_tensions(out, k, float(t[k]), "", A, b_lo - tip, d, limits, params)
    return _check_between_samples(arm, traj, np.array(matrices), (lo, hi), limits, params, out,
                                  robot_name)


def _check_between_samples(arm: Arm, traj: Trajectory, matrices: np.ndarray,
                           accel: tuple[np.ndarray, np.ndarray], limits: TrajectoryLimits,
                           params: CheckParams, out: _Collector, robot_name: str) -> int:
    """The LP at every root of a minor of the balance between two samples (module docstring,
    "Between samples"); the number of such states."""
    balance = arm.balance
    assert balance is not None
    minors = BalanceMinors(matrices.shape[1], matrices.shape[2], robot_name)
    t, q, dq = traj.t_s, traj.q, traj.dq

    def between(k: int, s: float) -> list[np.ndarray]:
        return [(1 - s) * x[k] + s * x[k + 1] for x in (t, q, dq, *accel)]

    def minors_at(k: int, s: float) -> np.ndarray:
        _, qs, dqs, _, _ = between(k, s)
        return minors(balance.at(qs, dqs, [])[0][None])[0]

    roots = minors.crossings(minors(matrices), minors_at)
    for k, s, cables in roots:
        ts, qs, dqs, lo, hi = between(k, s)
        A, tip, (b_lo, b_hi) = balance.at(qs, dqs, [lo, hi])
        names = ", ".join(arm.cable_names[c] for c in cables)
        where = (f" between samples {k} and {k + 1}, where the balance's minor over cables {names} "
                 "vanishes")
        _any_tensions(out, k, float(ts), where, A, b_lo - tip, b_hi - b_lo, limits, params)
    return len(roots)


def _any_tensions(out: _Collector, k: int, t: float, where: str, A: np.ndarray, rhs: np.ndarray,
                  d: np.ndarray, limits: TrajectoryLimits, params: CheckParams) -> None:
    """HiGHS: whether any tensions in the box give A T = rhs + λ d for some λ in [0, 1]; a
    violation where none do (`where` says which state, after "no tensions hold the arm")."""
    tmin, tmax = limits.tension_min_n, limits.tension_max_n
    margin, why = lp_margin(A, rhs, d, tmin, tmax)
    if margin is None:
        lsq = float(np.abs(A @ np.linalg.lstsq(A, rhs, rcond=None)[0] - rhs).max())
        out.add(k, t, Term.TENSION_INFEASIBLE, f"no tensions hold the arm{where}: the balance has no "
                "solution at any tensions (value: its least-squares residual)", lsq, 0.0, "N·m",
                math.inf, f"HiGHS: {why}")
    else:
        out.below(k, t, Term.TENSION_INFEASIBLE, f"no tensions hold the arm{where}: best margin inside "
                  f"[{tmin:g}, {tmax:g}] N", margin, 0.0, "N", params.limit_tol)
