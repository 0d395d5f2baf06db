"""The independent checker: a timed trajectory re-validated densely, on code paths of its own.

It shares nothing with what it checks beyond the robot file (architecture.md): Pinocchio is called
directly on a copy of the robot's model (FK, Jacobians, RNEA), the scene is queried with coal
objects built here (the structure mesh as a BVH or its voxels as an OcTree; every jacket and
sleeve as cylinders with balls at the inner vertices, the exact round tube rather than the
planner's polygonal ones, which hold it), and the statics
are written here as torques and solved with HiGHS. It never calls BatchKinematics, CableSet,
the tension solver, CollisionWorld, CasADi, OMPL or toppra. Its arm (kinematics, anchors,
statics) is in plan/check_arm.py, its clearance term in plan/check_clearance.py, its cable and
statics terms in plan/check_cables.py, its terms, limits and report in plan/check_report.py, and
checking a file as its metadata records it in plan/check_file.py.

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
from typing import TYPE_CHECKING

import numpy as np

from tendonplan.errors import UserInputError
from tendonplan.plan.check_arm import Arm
from tendonplan.plan.check_cables import check_cables
from tendonplan.plan.check_clearance import Clearance, motion_levers
from tendonplan.plan.check_report import (  # the checker's public names, here as before
    LIMIT_KEYS,
    CheckParams,
    CheckReport,
    Collector,
    Term,
    TrajectoryLimits,
    Violation,
    recorded_number,
)
from tendonplan.scene.collision import CarrierPose, ClearanceParams, check_carrier_pose

if TYPE_CHECKING:
    from tendonplan.report.trajectory import Trajectory
    from tendonplan.robot import Robot
    from tendonplan.scene.scene import Scene

__all__ = ["LIMIT_KEYS", "CheckParams", "CheckReport", "Term", "TrajectoryLimits", "Violation",
           "check_trajectory", "recorded_number"]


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
    out = Collector()
    _check_coordinates(robot, traj, limits, params, out)
    states = _check_states(arm, world, robot, traj, limits, params, out)
    critical = check_cables(arm, traj, limits, params, out, robot) if arm.m else 0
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
                       out: Collector) -> None:
    """Limits and speeds at the samples, accelerations and the integral of q̇ over the intervals."""
    t, q, dq, tol = traj.t_s, traj.q, traj.dq, params.limit_tol
    h = np.diff(t)
    mid = t[:-1] + h / 2
    accel = np.diff(dq, axis=0) / h[:, None]
    # With |q̈| ≤ A, the trapezoid's error over an interval is at most A h²/4.
    gap = np.abs(np.diff(q, axis=0) - h[:, None] * (dq[1:] + dq[:-1]) / 2)
    allowed = limits.joint_accel_rad_s2 * h**2 / 4
    for j, name in enumerate(robot.coordinate_names):
        out.within_each(t, Term.LIMITS, name, q[:, j], robot.lower[j], robot.upper[j], "rad", tol)
        out.above_each(t, Term.JOINT_SPEED, name, np.abs(dq[:, j]), limits.joint_speed_rad_s, "rad/s", tol)
        out.above_each(mid, Term.JOINT_ACCEL, name, np.abs(accel[:, j]), limits.joint_accel_rad_s2,
                       "rad/s²", tol)
        out.above_each(mid, Term.MOTION, f"{name}: q is not the integral of dq", gap[:, j], allowed, "rad",
                       tol)


def _check_states(arm: Arm, world: Clearance | None, robot: Robot, traj: Trajectory,
                  limits: TrajectoryLimits, params: CheckParams, out: Collector) -> int:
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
