"""Damped Newton steps of the tip onto a point, and the IK's first, cheap try built on them.

`tip_steps` moves q so that the tip reaches a target point, with its orientation kept near a
given rotation or left free: the position first, by damped least squares on the tip's position Jacobian
(Pinocchio), the orientation in that task's null space, and a coordinate the step would push
out of its limits held where it is. The routes' retreats (plan/route.py) back the probe out
along its axis with it; IK answers sit on joint limits, where holding the orientation exactly
would need them to move out: at the demo job's third stop, 2 of its 4 viewpoints could not back
out 1 cm so, and with both tasks weighted in one least squares the tip missed the line by 4 mm.

`project_tip` is the IK's projected start (`[ik] projected_starts`): the stops stage hands the
IK a seed (the previous answer at the stop) and collision-free valid samples of the capability
map near the viewpoint (plan/stops_screen.py), each a few centimetres from the target with its
probe axis in the acceptance cone. The least-norm position steps move such a start onto the
target while changing q as little as possible, so it mostly keeps what made it valid. The IK then judges
the result exactly as it judges an IPOPT answer (`IKSolver._check`: FK, the cone, limits, σmin,
the exact statics, coal against the scene with its clearances), and only a pose that passes
spares the IPOPT runs. The projection is not an optimiser: its answer satisfies the constraints
but does not maximise the tension margin the NLP maximises, and a start it cannot move onto the
target in a few steps is left to IPOPT.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from tendonplan.robot.model import Robot

POSITION_DAMPING_M2 = 1e-8  # λ² of the position task's damped least squares
ORIENTATION_DAMPING_RAD2 = 1e-3  # λ² of the orientation task's, in the position's null space
STEPS = 8  # quadratic convergence from a few centimetres needs 3-4; a start still off is IPOPT's
TOL_FACTOR = 1e-3  # the projection stops within this share of the IK's position tolerance


def tip_steps(arm: Robot, q: np.ndarray, target: np.ndarray, rotation: np.ndarray | None, lower: np.ndarray,
              upper: np.ndarray, iterations: int) -> np.ndarray:
    """q after `iterations` steps moving the tip (world, the robot's mount) to `target` with its
    orientation near `rotation` (None: the position task alone, the least-norm step), within
    [lower, upper] (module docstring)."""
    n = arm.nq
    for _ in range(iterations):
        state = arm.state(q)
        tip = state.world_T_tip
        e_p = target - tip.translation
        J = state.tip_jacobian()
        free = np.ones(n, bool)
        dq = np.zeros(n)
        for _ in range(n):  # hold the coordinates the step would push out of their limits
            Jp, Jo = J[:3, free], J[3:, free]
            Jp_pinv = Jp.T @ np.linalg.inv(Jp @ Jp.T + POSITION_DAMPING_M2 * np.eye(3))
            step = Jp_pinv @ e_p
            if rotation is not None:
                e_o = pin.log3(rotation @ tip.rotation.T)
                null = np.eye(int(free.sum())) - Jp_pinv @ Jp
                JoN = Jo @ null
                step = step + null @ (JoN.T @ np.linalg.solve(
                    JoN @ JoN.T + ORIENTATION_DAMPING_RAD2 * np.eye(3), e_o - Jo @ step))
            dq = np.zeros(n)
            dq[free] = step
            out = free & ((q + dq < lower) | (q + dq > upper))
            if not out.any():
                break
            free &= ~out
        q = np.clip(q + dq, lower, upper)
    return q


def project_tip(robot: Robot, q0: np.ndarray, target: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                tol_m: float) -> np.ndarray | None:
    """q near q0, within [lower, upper], with its tip within TOL_FACTOR · tol_m of `target`
    (world, m, the robot's mount), by the least-norm position steps (the axis is left to drift:
    holding it would move q further from the start), or None when STEPS steps do not get there."""
    q = np.clip(np.asarray(q0, dtype=float), lower, upper)
    goal = TOL_FACTOR * tol_m
    for _ in range(STEPS):
        if np.linalg.norm(target - robot.tip_position(q)) <= goal:
            return q
        q = tip_steps(robot, q, target, None, lower, upper, 1)
    return q if np.linalg.norm(target - robot.tip_position(q)) <= goal else None
