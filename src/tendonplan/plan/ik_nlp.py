"""The IK's NLP, built once per IKSolver: CasADi expressions over (q, t, s), IPOPT over them.

The NLP of plan/ik.py, written in the arm's base frame with gravity in that frame a parameter,
so that one NLP (one compiled library, cached on disk) serves every carrier pose. The variables
are the coordinates q and, with cables, the tensions t (scaled by T_max) and their common margin
s; the parameters are the target, the basis (u, w) of d⊥, the approach d, the tip force, the seed
posture, the closest-reach weight, gravity and, with a scene, the clearance planes
(plan/ik_clearance.py). The approach is two equalities uᵀz = wᵀz = 0 with (u, w) an orthonormal
basis of d⊥ (plus dᵀz ≥ 0): full rank, unlike z = d; a sensor with an acceptance cone of
half-angle θ has the one inequality dᵀz ≥ cos θ in their place. The singular-value bound is exact
and smooth: a symmetric 3×3 matrix is PSD iff its trace, the sum of its 2×2 principal minors and
its determinant are ≥ 0 (Descartes' rule on the characteristic polynomial). A robot without
cables simply has no statics rows.

The constraint rows come in named groups (`IKProblem.rows`), so that a start or the diagnosis
(plan/ik_diagnose.py) relaxes a group through its bounds alone, without building anything again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import pinocchio as pin

from tendonplan.compiled import c_compiler, compiled_library, generated_source
from tendonplan.plan.ik_clearance import OBSTACLES, ClearanceRows
from tendonplan.plan.ik_params import IKParams
from tendonplan.robot.model import Robot
from tendonplan.robot.symbolic import base_frame_expressions

_CFLAGS = "-O1 -fPIC -shared"


@dataclass(frozen=True)
class _TensionTerms:
    groups: dict[str, tuple[ca.SX, float, float]]
    variables: list[ca.SX]
    lower: list[float]
    upper: list[float]
    margin_objective: ca.SX
    regulariser: ca.SX
    scale: float  # N per unit of t: T_max


def perpendicular_basis(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.eye(3)[int(np.argmin(np.abs(d)))]
    u = np.cross(d, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(d, u)


def _singular_rows(J: ca.SX, sigma: float) -> ca.SX:
    """σmin(J) ≥ σ as J Jᵀ - σ² I ⪰ 0: its trace, sum of 2×2 principal minors and det ≥ 0."""
    M = ca.mtimes(J, J.T) - sigma**2 * ca.SX.eye(3)
    minors2 = sum(M[i, i] * M[j, j] - M[i, j] ** 2 for i, j in ((0, 1), (0, 2), (1, 2)))
    return ca.vertcat(ca.trace(M), 10.0 * minors2, 100.0 * ca.det(M))


class IKProblem:
    """The NLP of one IKSolver: IPOPT (`solver`, compiled when it could be), the bounds of the
    variables and of the constraint rows, the rows of each constraint group, and with a scene the
    clearance rows' plane slots (`clearance`)."""

    def __init__(self, robot: Robot, params: IKParams, scene: bool) -> None:
        """Build the NLP for `robot` in its base frame (its mount plays no part); `scene` adds
        the clearance rows."""
        prm, n = params, robot.nq
        m = len(robot.cables) if robot.cables is not None else 0
        base_g = ca.SX.sym("g", 3)  # gravity in the base frame: the carrier's tilt
        ex = base_frame_expressions(robot, base_g)
        # Plane slots per section: the structure and the cables, once per round.
        self.clearance = (
            ClearanceRows(robot, ex.model, prm.section_length_m, OBSTACLES * prm.clearance_rounds)
            if scene
            else None
        )
        P = ca.SX.sym("p", 3 + 3 + 3 + 3 + 3 + n + 2)
        target, u, w, d, F = (P[3 * i : 3 * i + 3] for i in range(5))
        q_seed, reach_weight, axis_weight = P[15 : 15 + n], P[15 + n], P[16 + n]
        P = ca.vertcat(P, base_g)
        # The closest-reach diagnosis (reach_weight 1) minimises the task error (1 mm ~ 1°)
        # instead of constraining it, and drops the other terms. The angle counts (axis_weight
        # 1) only when the axis rows are relaxed: with an acceptance cone they hold it in the
        # cone and only the tip's distance counts, since weighing the angle from the cone's axis
        # would trade millimetres for degrees the cone allows.
        keep = 1.0 - reach_weight
        z = ex.tip_rotation[:, 2]
        rng_q = np.maximum(robot.upper - robot.lower, 1e-6)
        task_error = (ca.sumsqr(ex.tip_position - target) / 1e-6
                      + axis_weight * (1.0 - ca.dot(d, z)) / 1.5e-4)
        objective = keep * prm.posture_weight * ca.sumsqr((ex.q - q_seed) / rng_q)
        objective += reach_weight * task_error
        groups: dict[str, tuple[ca.SX, float, float]] = {
            "position": (ex.tip_position - target, 0.0, 0.0),
            "axis": (ca.vertcat(ca.dot(u, z), ca.dot(w, z)), 0.0, 0.0),
            "axis_sign": (ca.dot(d, z), 0.0, math.inf),
        }
        x_parts, lbx, ubx = [ex.q], list(robot.lower), list(robot.upper)
        self.tension_scale = math.nan  # N per unit of the tensions t (with cables only)
        if m:
            tension = _tension_terms(robot, prm, m, ex, F)
            self.tension_scale = tension.scale
            objective += keep * tension.margin_objective + tension.regulariser
            groups |= tension.groups
            x_parts += tension.variables
            lbx += tension.lower
            ubx += tension.upper
        groups["sigma"] = (_singular_rows(ex.position_jacobian, prm.sigma_required), 0.0, math.inf)
        if self.clearance is not None:
            groups["clearance"] = (self.clearance.rows, 0.0, math.inf)
            P = ca.vertcat(P, self.clearance.params)
        self.lbx, self.ubx = np.array(lbx), np.array(ubx)
        self._make_solver(prm, ca.vertcat(*x_parts), P, objective, groups)

    def _make_solver(self, prm: IKParams, x: ca.SX, P: ca.SX, objective: ca.SX,
                     groups: dict[str, tuple[ca.SX, float, float]]) -> None:
        """Stack the constraint groups (rows named for the diagnosis), then build IPOPT once."""
        g_parts, lbg, ubg, self.rows = [], [], [], {}
        for name, (expr, lo, hi) in groups.items():
            start = sum(e.numel() for e in g_parts)
            self.rows[name] = slice(start, start + expr.numel())
            g_parts.append(expr)
            lbg += [lo] * expr.numel()
            ubg += [hi] * expr.numel()
        self.lbg, self.ubg = np.array(lbg), np.array(ubg)
        opts = {
            "print_time": False,
            "error_on_fail": False,
            "ipopt": {
                "print_level": 0,
                "sb": "yes",
                "tol": prm.ipopt_tol,
                "acceptable_tol": 1e-4,
                "mu_init": 1e-3,  # seeds are close: start the barrier low
                "max_iter": prm.max_iter,
                "max_wall_time": prm.max_solve_s,
                **prm.extra,
            },
        }
        nlp = ca.nlpsol(
            "tension_ik", "ipopt", {"x": x, "p": P, "f": objective, "g": ca.vertcat(*g_parts)}, opts
        )
        library = _compiled(nlp) if prm.compile else None
        self.compiled = library is not None
        self.solver = ca.nlpsol("tension_ik", "ipopt", str(library), opts) if library else nlp


def _tension_terms(robot: Robot, prm: IKParams, m: int, ex: Any, F: ca.SX) -> _TensionTerms:
    """Tensions t of the m cables (scaled by T_max) and the common margin s: statics rows, bounds,
    objective."""
    lim = robot.tension
    scale = lim.max_n  # tensions enter scaled to O(1)
    t, s = ca.SX.sym("t", m), ca.SX.sym("s")
    # Statics rows in units of the largest gravity torque at rest, so they are O(1).
    torque_scale = _torque_scale(robot)
    # The rows of `balance_system` (ball joints as torques about their centres), so the
    # NLP and the exact re-check agree at θb = 0, where the coordinate rows go blind.
    statics = (
        ca.mtimes(ex.balance_jacobian.T, scale * t) - ex.balance_load - ca.mtimes(ex.balance_force, F)
    )
    half = (lim.max_n - lim.min_n) / 2.0
    return _TensionTerms(
        groups={
            "statics": (statics / torque_scale, 0.0, 0.0),
            "margin": (ca.vertcat(t - lim.min_n / scale - s, lim.max_n / scale - t - s), 0.0, math.inf),
        },
        variables=[t, s],
        lower=[0.0] * m + [prm.tension_margin_n / scale],
        upper=[1.0] * m + [half / scale],
        margin_objective=-prm.margin_weight * s * scale / half,
        # A small pull to mid-range fixes T in the null space of J_Lᵀ (better conditioning).
        regulariser=1e-3 * ca.sumsqr(t - (lim.max_n + lim.min_n) / (2.0 * scale)),
        scale=scale,
    )


def _compiled(nlp: ca.Function) -> Path | None:
    """The NLP's functions as C, compiled once into a shared library cached by source hash.

    Compiled evaluation roughly halves an IPOPT iteration; without a C compiler (or on any
    build error) the interpreted functions are used instead.
    """
    if c_compiler() is None:
        return None
    source = generated_source(nlp, "tension_ik", dependencies=True)
    return compiled_library(source, "tension_ik", "ik", _CFLAGS)


def _torque_scale(robot: Robot) -> float:
    """The largest gravity torque at q = 0 over gravity along ±x, ±y, ±z of the base frame (N·m,
    at least 1): the statics rows' unit, the same for every carrier pose, so one NLP serves all."""
    model = robot.model.copy()
    data = model.createData()
    q0 = robot.E @ np.zeros(robot.nq)
    g = np.linalg.norm(model.gravity.linear)
    worst = 1.0
    for axis in np.vstack((np.eye(3), -np.eye(3))):
        model.gravity = pin.Motion(g * axis, np.zeros(3))
        worst = max(worst, float(np.abs(robot.E.T @ pin.computeGeneralizedGravity(model, data, q0)).max()))
    return worst
