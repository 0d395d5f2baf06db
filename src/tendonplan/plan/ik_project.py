"""A Newton projection of a given start onto the tip target: the IK's first, cheap try.

The stops stage hands the IK collision-free valid samples of the capability map near a viewpoint
(plan/stops_screen.py): each is a few centimetres from the target, its probe axis already in the
acceptance cone, within limits, non-singular and tension-feasible. The minimum-norm damped
Gauss–Newton step

    dq = Jᵀ (J Jᵀ + λ² I)⁻¹ e,    e = p* − tip(q),

(J the tip's 3 × n position Jacobian, Pinocchio) moves such a sample onto the target while
changing q as little as possible, so it mostly keeps what made the sample valid. The IK then
judges the result exactly as it judges an IPOPT answer (`IKSolver._check`: FK, the cone, limits,
σmin, the exact statics, coal against the scene with its clearances), and only a pose that passes
spares the IPOPT runs. The projection is not an optimiser: its answer satisfies the constraints
but does not maximise the tension margin the NLP maximises, and a start it cannot move onto the
target in a few steps is left to IPOPT.
"""

from __future__ import annotations

import numpy as np

from tendonplan.robot.model import Robot

DAMPING = 1e-3  # λ (m): far below the σmin the IK requires (0.07), so the steps are Newton's
STEPS = 8  # quadratic convergence from a few centimetres needs 3-4; a start still off is IPOPT's
TOL_FACTOR = 1e-3  # the projection stops within this share of the IK's position tolerance


def project_tip(robot: Robot, q0: np.ndarray, target: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                tol_m: float) -> np.ndarray | None:
    """q near q0, within [lower, upper], whose tip is within TOL_FACTOR · tol_m of `target`
    (world, m, the robot's mount), or None when the steps do not get there."""
    q = np.clip(np.asarray(q0, dtype=float), lower, upper)
    goal = TOL_FACTOR * tol_m
    for _ in range(STEPS):
        state = robot.state(q)
        e = target - state.tip_position
        if np.linalg.norm(e) <= goal:
            return q
        J = state.position_jacobian()
        q = np.clip(q + J.T @ np.linalg.solve(J @ J.T + DAMPING**2 * np.eye(3), e), lower, upper)
    return q if np.linalg.norm(target - robot.tip_position(q)) <= goal else None
