"""The IK's independent re-check: what makes an answer "solved", callable without the NLP.

Pinocchio FK for the reach and the probe axis, the SVD of the tip Jacobian for σmin, the exact
statics test (robot/statics.py) for the tensions; the scene is the IKSolver's coal check.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from tendonplan.errors import UserInputError
from tendonplan.plan.ik_params import IKParams
from tendonplan.robot.model import Robot
from tendonplan.robot.statics import balance_system

STATUSES = ("solved", "unreachable", "singular", "tension-infeasible", "collision", "solver-failure")
# N·m (relative above 1 N·m of load): how well an answer's own tensions must balance the load.
STATICS_TOL_N_M = 1e-6
MAX_TIP_FORCE_N = 1e6  # per component: far past any sensor's push, well inside the float range
CONE_SLACK_DEG = 1e-3


UNDIAGNOSED = "not diagnosed"  # how a failure's reason starts when solve(diagnose=False)


@dataclass(frozen=True)
class IKResult:
    """What the IK did for one target: the status, why, and the numbers behind it."""

    status: str
    reason: str
    q: np.ndarray | None = None  # rad, the robot's coordinates (best pose found, also on failure)
    tensions: np.ndarray | None = None  # N, the max-margin distribution of the exact statics test
    sigma_min: float = math.nan
    position_error: float = math.nan  # m
    angle_error_deg: float = math.nan
    tension_margin_n: float = math.nan
    solve_ms: float = math.nan
    starts: int = 0
    iterations: int = 0

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"unknown IK status {self.status!r}")

    @property
    def solved(self) -> bool:
        return self.status == "solved"

    def to_json(self) -> dict[str, Any]:
        def vec(v: np.ndarray | None) -> list[float] | None:
            return None if v is None else [float(x) for x in v]

        return {
            "status": self.status,
            "reason": self.reason,
            "q": vec(self.q),
            "tensions": vec(self.tensions),
            "sigma_min": self.sigma_min,
            "position_error": self.position_error,
            "angle_error_deg": self.angle_error_deg,
            "tension_margin_n": self.tension_margin_n,
            "solve_ms": self.solve_ms,
            "starts": self.starts,
            "iterations": self.iterations,
        }


@dataclass(frozen=True)
class _Check:
    """The independent re-check of one configuration against one target."""

    q: np.ndarray
    position_error: float
    angle_error_deg: float
    sigma_min: float
    tensions: np.ndarray | None
    margin_n: float
    tension_reason: str
    colliding: bool = False  # the exact coal check of the scene (False without a scene)
    acceptance_deg: float = 0.0  # the target's acceptance cone, which the angle is judged by


@dataclass(frozen=True)
class _Target:
    position: np.ndarray
    approach: np.ndarray
    force: np.ndarray
    # The sensor's acceptance cone: the probe axis within this angle of the approach reaches the
    # viewpoint (0: the axis on the approach, within the IK's angle tolerance).
    acceptance_deg: float = 0.0
    # A sub-box of the joint limits (lower, upper; rad) the answer must lie in, or None.
    joint_box: tuple[np.ndarray, np.ndarray] | None = None


def _target_of(target: Any, approach: Any, force: Any, acceptance_deg: float = 0.0) -> _Target:
    """A target from user input: 3 finite numbers each, a non-zero approach (made unit), and an
    acceptance cone in [0°, 90°)."""

    def vec(v: Any, name: str) -> np.ndarray:
        a = np.asarray(v, dtype=float).reshape(-1)
        if a.shape != (3,) or not np.all(np.isfinite(a)):
            raise UserInputError(f"{name} must be 3 finite numbers, got {v!r}")
        return a

    d = vec(approach, "approach")
    scale = float(np.max(np.abs(d)))
    if scale == 0.0:
        raise UserInputError(f"approach must be a non-zero direction, got {approach!r}")
    d = d / scale  # first to a largest component of 1: no overflow (1e300) or underflow (1e-320)
    F = np.zeros(3) if force is None else vec(force, "force")
    magnitude = float(np.max(np.abs(F)))
    if magnitude > MAX_TIP_FORCE_N:
        raise UserInputError(f"force {magnitude:g} N on the probe tip is beyond any sensor's load "
                             f"(at most {MAX_TIP_FORCE_N:g} N per component)")
    if not 0.0 <= acceptance_deg < 90.0:  # also refuses NaN
        raise UserInputError(f"acceptance_deg must be in [0, 90) degrees, got {acceptance_deg!r}")
    return _Target(vec(target, "target"), d / np.linalg.norm(d), F, float(acceptance_deg))


def angle_limit_deg(prm: IKParams, acceptance_deg: float) -> float:
    """The largest probe-axis angle that reaches a target: the cone, or the IK's tolerance when
    the cone is narrower. The cone is an NLP inequality that IPOPT meets to its constraint
    tolerance, ~1e-6 in cos θ, a few 1e-4° at 15°: CONE_SLACK_DEG lets that through."""
    return max(prm.angle_tol_deg, acceptance_deg + CONE_SLACK_DEG) if acceptance_deg else prm.angle_tol_deg


def _measure(robot: Robot, q: np.ndarray, tgt: _Target) -> _Check:
    """The re-check's numbers, independent of the NLP: Pinocchio FK, the SVD of J, the exact
    statics test under the target's force (its max-margin tensions). The scene is left out."""
    state = robot.state(q)
    err = float(np.linalg.norm(state.tip_position - tgt.position))
    cos = float(np.clip(state.probe_axis @ tgt.approach, -1.0, 1.0))
    T, margin, reason = None, math.inf, ""
    if robot.cables is not None:
        res = robot.tension_solver.solve(*balance_system(robot, state, tgt.force))
        T, margin, reason = res.tensions, res.margin_n, res.reason
    return _Check(q, err, math.degrees(math.acos(cos)), state.sigma_min, T, margin, reason,
                  acceptance_deg=tgt.acceptance_deg)


def _judge(robot: Robot, prm: IKParams, c: _Check) -> tuple[str, str]:
    """Reach, limits, σmin and tensions of a measured pose, the scene left out."""
    angle_limit = angle_limit_deg(prm, c.acceptance_deg)
    if c.position_error > prm.position_tol_m or c.angle_error_deg > angle_limit:
        return "unreachable", (
            f"pose misses the target by {c.position_error * 1000:.3g} mm and "
            f"{c.angle_error_deg:.3g}° (tolerances {prm.position_tol_m * 1000:g} mm, "
            f"{angle_limit:.4g}°)"
        )
    violations = robot.limit_violations(c.q, tol=1e-9)
    if violations:
        return "unreachable", f"joint limit: {violations[0]}"
    if c.sigma_min < prm.sigma_required - 1e-6:
        return "singular", (
            f"σmin = {c.sigma_min:.4g} < {prm.sigma_required:g} "
            f"(threshold {prm.sigma_threshold:g} + margin {prm.sigma_margin:g})"
        )
    if c.margin_n < prm.tension_margin_n - 1e-6:
        # Six digits: a margin just short of the requirement must not print as equal to it.
        reason = c.tension_reason or f"tension margin {c.margin_n:.6g} N"
        return "tension-infeasible", (f"{reason}; required margin {prm.tension_margin_n:g} N")
    return "solved", ""


def _judge_tensions(robot: Robot, q: np.ndarray, tensions: Any, force: np.ndarray,
                    prm: IKParams) -> tuple[str, str]:
    """Whether an answer's own tensions balance the load under `force` and keep the margin."""
    m = len(robot.cables) if robot.cables is not None else 0
    T = np.asarray(tensions, dtype=float).reshape(-1)
    if T.shape != (m,) or not np.all(np.isfinite(T)):
        raise UserInputError(f"tensions must be {m} finite numbers (N), got {tensions!r}")
    if not m:
        return "solved", ""
    J_L, rhs = balance_system(robot, robot.state(q), force)
    residual = float(np.abs(J_L.T @ T - rhs).max())
    if residual > STATICS_TOL_N_M * max(1.0, float(np.abs(rhs).max())):
        return "tension-infeasible", (
            f"the answer's tensions do not balance the load: |J_Lᵀ T - rhs| = {residual:.3g} N·m "
            f"(tolerance {STATICS_TOL_N_M:g} N·m)"
        )
    lim = robot.tension
    margins = np.minimum(T - lim.min_n, lim.max_n - T)
    worst = int(np.argmin(margins))
    if margins[worst] < prm.tension_margin_n - 1e-6:
        return "tension-infeasible", (
            f"the answer's tensions leave cable {worst + 1} at {T[worst]:.6g} N, "
            f"{margins[worst]:.3g} N inside [{lim.min_n:g}, {lim.max_n:g}] N; "
            f"required margin {prm.tension_margin_n:g} N"
        )
    return "solved", ""


def pose_verdict(
    robot: Robot,
    q: np.ndarray,
    tensions: np.ndarray | None,
    target: np.ndarray | list[float],
    approach: np.ndarray | list[float],
    force: np.ndarray | list[float] | None = None,
    params: IKParams | None = None,
    acceptance_deg: float = 0.0,
) -> tuple[str, str]:
    """The independent re-check that IKSolver runs on every IPOPT answer, callable on its own.

    Judges a candidate answer q for a probe target (world, m), approach (world, any length),
    tip force (world, N) and acceptance cone (the probe axis may be `acceptance_deg` off the
    approach) from q alone, whatever the NLP claimed: FK reach and probe axis (a reversed probe
    misses by 180°), joint limits, σmin against threshold + margin, and the exact statics test
    under `force` (the max-margin tensions must keep the tension margin). If the answer carries
    tensions of its own (e.g. the NLP's), they must also balance that load to STATICS_TOL_N_M
    and keep the margin. The scene is left out (IKSolver adds its coal check).
    Returns (status, reason): "solved" and "", or a failure status of STATUSES and why.
    """
    prm = params or IKParams()
    q = robot.check_q(q)
    tgt = _target_of(target, approach, force, acceptance_deg)
    status, reason = _judge(robot, prm, _measure(robot, q, tgt))
    if status == "solved" and tensions is not None:
        return _judge_tensions(robot, q, tensions, tgt.force, prm)
    return status, reason
