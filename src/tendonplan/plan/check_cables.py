"""The independent checker's cable and statics terms (plan/check.py, module docstring): lengths,
speeds, accelerations and motor commands of the cables, the tension box, the exported tensions
against the dynamics, and whether any tensions hold the arm between samples where a minor of its
balance vanishes."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from tendonplan.plan.check_arm import Arm, BalanceMinors, lp_margin, min_residuals
from tendonplan.plan.check_report import CheckParams, Collector, Term, TrajectoryLimits

if TYPE_CHECKING:
    from tendonplan.report.trajectory import Trajectory
    from tendonplan.robot import Robot


def _accel_bounds(t: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per sample, two accelerations the true q̈ lies between (plan/check.py, module docstring)."""
    quotient = np.diff(dq, axis=0) / np.diff(t)[:, None]
    lo = np.vstack([quotient[:1], quotient])
    hi = np.vstack([quotient, quotient[-1:]])
    if len(t) >= 3:
        ends = np.gradient(dq, t, axis=0, edge_order=2)
        hi[0], hi[-1] = ends[0], ends[-1]
    return lo, hi


def check_cables(arm: Arm, traj: Trajectory, limits: TrajectoryLimits, params: CheckParams,
                 out: Collector, robot: Robot) -> int:
    """Lengths, speeds, accelerations, motor commands, tension box and equilibrium; the number
    of critical states between samples."""
    t, q = traj.t_s, traj.q
    speed = _cable_speeds(arm, traj, params.fd_step_s)
    k_stiff = limits.cable_stiffness_n_per_m or robot.tension.stiffness_n_per_m
    T, tol = traj.tensions_n, params.limit_tol
    L = arm.lengths_many(q)
    command = traj.cable_lengths_m - T / k_stiff
    accel = np.diff(speed, axis=0) / np.diff(t)[:, None]
    mid = t[:-1] + np.diff(t) / 2
    for i, name in enumerate(arm.cable_names):
        out.above_each(t, Term.CABLE_LENGTH, name, np.abs(traj.cable_lengths_m[:, i] - L[:, i]),
                       params.length_tol_m, "m", 0.0)
        out.above_each(t, Term.CABLE_SPEED, name, np.abs(speed[:, i]), limits.cable_speed_m_s, "m/s", tol)
        out.above_each(t, Term.CABLE_SPEED_RECORD, name, np.abs(traj.cable_speeds_m_s[:, i] - speed[:, i]),
                       params.speed_tol_m_s, "m/s", 0.0)
        out.above_each(t, Term.MOTOR_COMMAND, name, np.abs(traj.motor_lengths_m[:, i] - command[:, i]),
                       params.command_tol_m, "m", 0.0)
        out.within_each(t, Term.TENSION, name, T[:, i], limits.tension_min_n, limits.tension_max_n, "N", tol)
        out.above_each(mid, Term.CABLE_ACCEL, name, np.abs(accel[:, i]), limits.cable_accel_m_s2, "m/s²",
                       tol)
    return _check_equilibrium(arm, traj, limits, params, out, robot.name)


def _cable_speeds(arm: Arm, traj: Trajectory, eps: float) -> np.ndarray:
    """L̇ (N, m) by central differences of our L(q) along q̇: (L(q + ε q̇) − L(q − ε q̇)) / 2ε."""
    return (arm.lengths_many(traj.q + eps * traj.dq) - arm.lengths_many(traj.q - eps * traj.dq)) / (2 * eps)


def _check_equilibrium(arm: Arm, traj: Trajectory, limits: TrajectoryLimits, params: CheckParams,
                       out: Collector, robot_name: str) -> int:
    """The exported tensions against the dynamics; the LP only where they fail (else they are the
    witness that some tensions hold the arm), and at the critical states between samples."""
    balance = arm.balance
    assert balance is not None
    t, q, dq, T = traj.t_s, traj.q, traj.dq, traj.tensions_n
    lo, hi = _accel_bounds(t, dq)
    tmin, tmax = limits.tension_min_n, limits.tension_max_n
    tol = params.equilibrium_tol_nm
    matrices, tips, (b_lo, b_hi) = balance.at_many(q, dq, [lo, hi])
    d = b_hi - b_lo
    e = np.einsum("nrm,nm->nr", matrices, T) + tips - b_lo
    residuals, lams = min_residuals(e, d)
    in_box = np.all((T >= tmin - params.limit_tol) & (T <= tmax + params.limit_tol), axis=1)
    for k in np.flatnonzero((residuals > tol) | ~in_box).tolist():
        residual = float(residuals[k])
        if residual > tol:
            row = int(np.argmax(np.abs(e[k] - lams[k] * d[k])))
            out.add(k, t[k], Term.EQUILIBRIUM, "the exported tensions do not hold the arm", residual,
                    tol, "N·m", residual - tol, f"worst row {balance.rows_names[row]}")
        _any_tensions(out, k, float(t[k]), "", matrices[k], b_lo[k] - tips[k], d[k], limits, params)
    return _check_between_samples(arm, traj, matrices, (lo, hi), limits, params, out,
                                  robot_name)


def _check_between_samples(arm: Arm, traj: Trajectory, matrices: np.ndarray,
                           accel: tuple[np.ndarray, np.ndarray], limits: TrajectoryLimits,
                           params: CheckParams, out: Collector, robot_name: str) -> int:
    """The LP at every root of a minor of the balance between two samples (plan/check.py,
    module docstring, "Between samples"); the number of such states."""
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


def _any_tensions(out: Collector, k: int, t: float, where: str, A: np.ndarray, rhs: np.ndarray,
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
