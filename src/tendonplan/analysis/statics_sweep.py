"""Statics at one pose: joint torques for a tip force, the paper's Figure 8 sweep, probe deflection.

Joint torques: τ = Jᵀ F (paper coordinates, F the force on the probe tip in the world frame).

Figure 8 (change of each cable's length against an end load m = 0.1..1 kg): at the fixed pose q the
tip carries F = (0, 0, -m g); the max-margin tension distribution T(m) solves
J_Lᵀ T = -∇V + Jᵀ F within the tension limits (`TensionSolver`), each cable stretches T_i / k, and
the change of length is ΔL_i(m) = (T_i(m) - T_i(0)) / k, from the gravity-only state. This is the
stretch the motors must reel in when they re-distribute the tension for the new load.

Probe deflection from cable compliance, the other reading (motors held still): the cables act as
springs on the coordinates, K_q = k J_Lᵀ J_L, so a load increment F moves the coordinates by
δq = K_q⁻¹ Jᵀ F and the tip by δx = J δq; the passive tension change is k J_L δq. Assumptions: small
displacements (linear), straight massless cables of equal stiffness k, and neither the geometric
stiffness of the pre-tension (∂J_Lᵀ/∂q · T) nor the gravity Hessian; rigid links and joints.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from tendonplan.errors import UserInputError
from tendonplan.robot.model import STANDARD_GRAVITY
from tendonplan.robot.statics import balance_system

if TYPE_CHECKING:
    from tendonplan.robot.model import Robot

# The paper's pose for Figure 8 is lost in the text copy; this is the contract's third reference
# row (arm-model.md): tension-feasible with the defaults, σmin = 0.250 (far from singular).
FIG8_POSE_DEG = (-50.0, 55.0, -25.0, -60.0, 20.0, -35.0, 50.0)
FIG8_LOADS_KG = tuple(round(0.1 * i, 1) for i in range(1, 11))
SINGULAR_STIFFNESS_RCOND = 1e-12  # K_q with a smaller reciprocal condition number holds no load


@dataclass(frozen=True)
class StaticsSweepParams:
    """End-load sweep (Figure 8) settings; stiffness None takes the robot's routing value."""

    pose_deg: tuple[float, ...] = FIG8_POSE_DEG
    loads_kg: tuple[float, ...] = FIG8_LOADS_KG
    stiffness_n_per_m: float | None = None


@dataclass
class StaticsSweep:
    """Tensions, cable-length changes and probe deflection against the end load at one pose."""

    q: np.ndarray  # (n,)
    loads_kg: np.ndarray  # (L,)
    stiffness_n_per_m: float
    joint_torques: np.ndarray  # (L, n), τ = Jᵀ F of the end load alone
    baseline_tensions_n: np.ndarray  # (m,), gravity only
    tensions_n: np.ndarray  # (L, m), max-margin distribution
    feasible: np.ndarray  # (L,) bool
    margin_n: np.ndarray  # (L,)
    delta_length_m: np.ndarray  # (L, m), (T(m) - T(0)) / k
    deflection_m: np.ndarray  # (L, 3), tip δx from cable compliance (world)
    joint_deflection_rad: np.ndarray  # (L, n)
    passive_delta_tension_n: np.ndarray  # (L, m), k J_L δq
    cable_names: list[str]
    coordinate_names: list[str]

    def summary(self) -> dict[str, object]:
        slope = np.polyfit(self.loads_kg, self.delta_length_m, 1)[0] if len(self.loads_kg) > 1 else None
        return {
            "pose_rad": self.q,
            "pose_deg": np.degrees(self.q),
            "loads_kg": self.loads_kg,
            "stiffness_n_per_m": self.stiffness_n_per_m,
            "cables": self.cable_names,
            "coordinates": self.coordinate_names,
            "feasible": self.feasible,
            "all_feasible": bool(self.feasible.all()),
            "margin_n": self.margin_n,
            "baseline_tensions_n": self.baseline_tensions_n,
            "tensions_n": self.tensions_n,
            "delta_length_m": self.delta_length_m,
            "delta_length_slope_m_per_kg": slope,
            "max_abs_delta_length_m": float(np.abs(self.delta_length_m).max()),
            "joint_torques_nm": self.joint_torques,
            "deflection_m": self.deflection_m,
            "deflection_norm_m": np.linalg.norm(self.deflection_m, axis=1),
            "joint_deflection_rad": self.joint_deflection_rad,
            "passive_delta_tension_n": self.passive_delta_tension_n,
        }


def joint_torques(robot: Robot, q: np.ndarray, force_world: np.ndarray) -> np.ndarray:
    """τ = Jᵀ(q) F: the generalized force (N·m per rad) of a tip force F (world, N)."""
    return robot.state(np.asarray(q, float)).position_jacobian().T @ np.asarray(force_world, float)


def compliance_deflection(robot: Robot, q: np.ndarray, force_world: np.ndarray, stiffness_n_per_m: float
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tip deflection δx (3,), coordinate deflection δq (n,) and passive ΔT (m,) for a load F.

    K_q = k J_Lᵀ J_L, δq = K_q⁻¹ Jᵀ F, δx = J δq (module docstring). NaN when K_q is singular (a
    motion no cable resists).
    """
    if robot.cables is None:
        raise UserInputError(f"robot {robot.name!r} has no cables")
    state = robot.state(np.asarray(q, float))
    J = state.position_jacobian()
    J_L = robot.cables.jacobian(state)
    K = stiffness_n_per_m * (J_L.T @ J_L)
    if 1.0 / np.linalg.cond(K) < SINGULAR_STIFFNESS_RCOND:
        nan = np.full(robot.nq, np.nan)
        return np.full(3, np.nan), nan, np.full(len(robot.cables), np.nan)
    dq = np.linalg.solve(K, J.T @ np.asarray(force_world, float))
    return J @ dq, dq, stiffness_n_per_m * (J_L @ dq)


def cable_stretch_sweep(robot: Robot, params: StaticsSweepParams) -> StaticsSweep:
    """The Figure 8 sweep at `params.pose_deg` (see the module docstring for the formulas)."""
    if robot.cables is None or robot.tension is None:
        raise UserInputError(f"robot {robot.name!r} has no cables: the statics sweep needs a routing")
    q = robot.check_q(np.radians(params.pose_deg), "--pose")
    bad = robot.limit_violations(q)
    if bad:
        raise UserInputError(f"--pose: {bad[0]}")
    loads = np.asarray(params.loads_kg, float)
    if loads.size == 0 or not np.all(np.isfinite(loads)) or np.any(loads < 0.0):
        raise UserInputError(f"--loads-kg: need non-negative finite masses, got {params.loads_kg}")
    k = robot.tension.stiffness_n_per_m if params.stiffness_n_per_m is None else params.stiffness_n_per_m
    if not (math.isfinite(k) and k > 0.0):
        raise UserInputError(f"--stiffness must be > 0 N/m, got {k}")
    state = robot.state(q)
    solver = robot.tension_solver

    def tensions(force: np.ndarray) -> tuple[bool, float, np.ndarray]:
        res = solver.solve(*balance_system(robot, state, force))
        T = res.tensions if res.tensions is not None else np.full(len(robot.cables), np.nan)
        return res.feasible, res.margin_n, T

    _, _, T0 = tensions(np.zeros(3))
    forces = np.outer(loads, [0.0, 0.0, -STANDARD_GRAVITY])
    rows = [tensions(F) for F in forces]
    T = np.array([r[2] for r in rows])
    deflections = [compliance_deflection(robot, q, F, k) for F in forces]
    J = state.position_jacobian()
    return StaticsSweep(
        q=q, loads_kg=loads, stiffness_n_per_m=float(k),
        joint_torques=forces @ J, baseline_tensions_n=T0, tensions_n=T,
        feasible=np.array([r[0] for r in rows]), margin_n=np.array([r[1] for r in rows]),
        delta_length_m=(T - T0) / k,
        deflection_m=np.array([d[0] for d in deflections]),
        joint_deflection_rad=np.array([d[1] for d in deflections]),
        passive_delta_tension_n=np.array([d[2] for d in deflections]),
        cable_names=list(robot.cables.names), coordinate_names=list(robot.coordinate_names),
    )
