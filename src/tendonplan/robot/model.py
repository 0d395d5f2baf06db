"""Robot: a Pinocchio model seen through the robot's actuated coordinates.

Planning works in the actuated coordinates q (for the paper arm q = [θm1, θr1, θb1, α, θm2, θr2,
θb2]); Pinocchio works in URDF joint values. The map between them is linear and constant,
`q_urdf = E q`, so Jacobians convert as `J_q = J_urdf E` and generalized forces as
`τ_q = Eᵀ τ_urdf` (arm-model.md, "URDF with equivalent joints").
"""

from __future__ import annotations

import functools
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from tendonplan.errors import RobotModelError, UserInputError
from tendonplan.native import captured_stderr
from tendonplan.robot.joints import BallJoint, find_ball_joints
from tendonplan.robot.routing import RobotSpec, Routing, load_routing

if TYPE_CHECKING:
    from tendonplan.robot.statics import TensionSolver

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
STANDARD_GRAVITY = 9.81  # m/s², arm-model.md


@dataclass(frozen=True)
class LimitViolation:
    """One coordinate outside its limits."""

    index: int
    name: str
    value: float
    lower: float
    upper: float

    def __str__(self) -> str:
        return (f"{self.name} = {self.value:.6g} rad is outside "
                f"[{self.lower:.6g}, {self.upper:.6g}] rad")


class KinematicState:
    """Kinematics of one configuration: frame placements and Jacobians, computed once.

    The robot's Pinocchio data is shared by its states; a state whose data another state has
    since overwritten recomputes it before answering, so an old state never reads stale numbers.
    """

    def __init__(self, robot: Robot, q: np.ndarray, jacobians: bool = True) -> None:
        self.robot = robot
        self.q = q
        self.q_urdf = robot.E @ q
        self._has_jacobians = jacobians
        self._compute()
        tip = robot.data.oMf[robot.tip_frame_id]
        self.world_T_tip = robot.mount * tip if robot.mounted else tip.copy()

    def _compute(self) -> None:
        model, data = self.robot.model, self.robot.data
        if self._has_jacobians:
            pin.computeJointJacobians(model, data, self.q_urdf)
        else:
            pin.forwardKinematics(model, data, self.q_urdf)
        pin.updateFramePlacements(model, data)
        self.robot._data_owner = self

    def _data(self) -> pin.Data:
        if self.robot._data_owner is not self:
            self._compute()
        return self.robot.data

    def placement(self, frame_id: int) -> pin.SE3:
        """Placement of a frame in the robot's base frame."""
        return self._data().oMf[frame_id]

    def frame_placements(self) -> pin.StdVec_SE3:
        """Every frame's placement in the base frame (index by frame id)."""
        return self._data().oMf

    def frame_jacobian(self, frame_id: int) -> np.ndarray:
        """6×n Jacobian of a frame origin (linear; angular) in base-aligned axes, q coordinates."""
        if not self._has_jacobians:
            self._has_jacobians = True
            self._compute()
        J = pin.getFrameJacobian(self.robot.model, self._data(), frame_id, LWA)
        return J.reshape(6, -1) @ self.robot.E  # a 1-DoF model's 6×1 arrives as a vector

    @property
    def tip_position(self) -> np.ndarray:
        return self.world_T_tip.translation.copy()

    @property
    def probe_axis(self) -> np.ndarray:
        """Unit vector of the tip frame's +Z in the world (the approach direction)."""
        return self.world_T_tip.rotation[:, 2].copy()

    def tip_jacobian(self) -> np.ndarray:
        """6×n Jacobian of the tip in world-aligned axes (linear rows first)."""
        J = self.frame_jacobian(self.robot.tip_frame_id)
        R = self.robot.mount.rotation
        return np.vstack((R @ J[:3], R @ J[3:]))

    def position_jacobian(self) -> np.ndarray:
        """3×n position Jacobian J(q) of the tip in the world frame."""
        J = self.frame_jacobian(self.robot.tip_frame_id)[:3]
        return self.robot.mount.rotation @ J if self.robot.mounted else J

    def singular_values(self) -> np.ndarray:
        return np.linalg.svd(self.position_jacobian(), compute_uv=False)

    @property
    def sigma_min(self) -> float:
        """Smallest singular value of J (the arm is singular below the preset threshold)."""
        return float(self.singular_values()[-1])

    @property
    def manipulability(self) -> float:
        """Yoshikawa w = sqrt(det(J Jᵀ)) = product of the singular values of J."""
        return float(np.prod(self.singular_values()))


class Robot:
    """A kinematic chain with actuated coordinates, limits, an optional cable routing and a mount."""

    def __init__(
        self,
        model: pin.Model,
        collision_model: pin.GeometryModel,
        visual_model: pin.GeometryModel,
        spec: RobotSpec,
        E: np.ndarray,
        lower: np.ndarray,
        upper: np.ndarray,
        routing: Routing | None = None,
        urdf_path: Path | None = None,
        mount: pin.SE3 | None = None,
    ) -> None:
        self.model = model
        self.data = model.createData()
        self._data_owner: KinematicState | None = None
        self._gravity_data = model.createData()  # kept apart so gravity() never disturbs a state
        self.collision_model = collision_model
        self.visual_model = visual_model
        self.name = spec.name or model.name
        self.coordinate_names = list(spec.coordinates)
        self.E = E
        self.lower = lower
        self.upper = upper
        self.urdf_path = urdf_path
        self.routing = routing
        self.tip_frame = spec.tip_frame
        if not model.existFrame(self.tip_frame):
            raise RobotModelError(f"tip frame {self.tip_frame!r} is not a frame of the URDF")
        self.tip_frame_id = model.getFrameId(self.tip_frame)
        self.elbow_frame = spec.elbow_frame or None
        if self.elbow_frame and not model.existFrame(self.elbow_frame):
            raise RobotModelError(f"elbow frame {self.elbow_frame!r} is not a frame of the URDF")
        self.mount = mount if mount is not None else pin.SE3.Identity()
        self.mounted = not self.mount.isIdentity()
        # Gravity acts along world -Z; the model computes in the base frame.
        self.model.gravity = pin.Motion(
            self.mount.rotation.T @ np.array([0.0, 0.0, -STANDARD_GRAVITY]), np.zeros(3)
        )
        # Optional closed-form IK seeds (target, approach, lower, upper, phis, psis) -> (k, n).
        self.analytic_seeds: Callable[..., np.ndarray] | None = None
        from tendonplan.robot.cables import CableSet

        self.cables = CableSet.from_routing(self, routing) if routing and routing.cables else None
        if self.cables is not None and self.cables.wrap_cable.size:
            # The statics write a ball joint's rows as torques, where a wrap has no fixed arm.
            self.cables.refuse_ball_wraps(self.ball_joints, self.coordinate_names)
        self.tension = routing.tension if routing and routing.cables else None

    # --- construction ----------------------------------------------------------------------

    @classmethod
    def from_urdf(
        cls,
        urdf: str | Path,
        routing: str | Path | Routing | None = None,
        tip_frame: str | None = None,
        package_dirs: list[str] | None = None,
        locked_joints: dict[str, float] | None = None,
        mount: pin.SE3 | None = None,
    ) -> Robot:
        """Load any URDF; `routing` (file or object) adds coordinates, limits and cables.

        Without a routing, the coordinates are the URDF's 1-DoF joints with their URDF limits;
        `locked_joints` fixes joints (e.g. a gripper's fingers) at given values.
        """
        urdf = Path(urdf)
        if not urdf.is_file():
            raise RobotModelError(f"{urdf}: URDF file not found")
        dirs = [str(d) for d in (package_dirs or [urdf.parent])]
        with captured_stderr() as native:
            try:
                models = pin.buildModelsFromUrdf(str(urdf), package_dirs=dirs)
            except (RuntimeError, ValueError) as exc:
                error: Exception | None = exc
            else:
                error = None
        if error is not None:
            raise RobotModelError(f"{urdf}: cannot load URDF: {native.first_error() or error}") from None
        if native.text.strip():  # warnings of a model that loaded: pass them on, as they came
            sys.stderr.write(native.text)
        _check_urdf_limits(models[0], urdf, locked_joints or {})
        if isinstance(routing, str | Path):
            routing = load_routing(routing)
        return cls._assemble(models, routing, tip_frame, locked_joints, mount, urdf)

    @classmethod
    def from_urdf_string(cls, text: str, routing: Routing | None = None,
                         tip_frame: str | None = None, mount: pin.SE3 | None = None) -> Robot:
        """Build from URDF text with primitive collision shapes (no meshes to resolve)."""
        try:
            model = pin.buildModelFromXML(text)
            collision = pin.buildGeomFromUrdfString(model, text, pin.GeometryType.COLLISION)
            visual = pin.buildGeomFromUrdfString(model, text, pin.GeometryType.VISUAL)
        except (RuntimeError, ValueError) as exc:
            raise RobotModelError(f"cannot parse URDF text: {exc}") from None
        return cls._assemble((model, collision, visual), routing, tip_frame, None, mount, None)

    @classmethod
    def _assemble(cls, models, routing, tip_frame, locked_joints, mount, urdf) -> Robot:
        model, collision, visual = models
        source = urdf or Path("<urdf text>")
        if locked_joints:
            model, collision, visual = _lock_joints(model, collision, visual, locked_joints, source)
        spec = _complete_spec(model, routing.robot if routing else RobotSpec(), tip_frame)
        E = _coordinate_map(model, spec, source)
        lower, upper = _limits(model, spec, E)
        return cls(model, collision, visual, spec, E, lower, upper, routing, urdf, mount)

    def with_mount(self, world_T_base: pin.SE3) -> Robot:
        """The same robot with its base placed at `world_T_base` (gravity follows)."""
        spec = RobotSpec(self.name, self.tip_frame, self.elbow_frame or "", self.coordinate_names)
        robot = Robot(pin.Model(self.model), self.collision_model, self.visual_model, spec, self.E,
                      self.lower, self.upper, self.routing, self.urdf_path, world_T_base)
        robot.analytic_seeds = self.analytic_seeds
        return robot

    # --- coordinates -----------------------------------------------------------------------

    @property
    def nq(self) -> int:
        return len(self.coordinate_names)

    def check_q(self, q: np.ndarray | list[float], name: str = "q") -> np.ndarray:
        """q as a float array of the right size with finite entries, else UserInputError."""
        q = np.asarray(q, dtype=float)
        if q.shape != (self.nq,):
            raise UserInputError(f"{name}: expected {self.nq} coordinates "
                                 f"({', '.join(self.coordinate_names)}), got shape {q.shape}")
        bad = np.flatnonzero(~np.isfinite(q))
        if bad.size:
            i = int(bad[0])
            raise UserInputError(f"{name}: {self.coordinate_names[i]} is {q[i]} (must be finite)")
        return q

    def limit_violations(self, q: np.ndarray, tol: float = 1e-12) -> list[LimitViolation]:
        out = []
        for i in np.flatnonzero((q < self.lower - tol) | (q > self.upper + tol)):
            out.append(LimitViolation(int(i), self.coordinate_names[i], float(q[i]),
                                      float(self.lower[i]), float(self.upper[i])))
        return out

    def within_limits(self, q: np.ndarray) -> bool:
        return not self.limit_violations(q)

    def to_urdf(self, q: np.ndarray) -> np.ndarray:
        """URDF joint values q_urdf = E q."""
        return self.E @ q

    def from_urdf_values(self, q_urdf: np.ndarray) -> np.ndarray:
        """Inverse of to_urdf (least squares; exact when E has full column rank)."""
        return np.linalg.lstsq(self.E, q_urdf, rcond=None)[0]

    def random_q(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n configurations drawn uniformly in the coordinate box, shape (n, nq)."""
        return rng.uniform(self.lower, self.upper, size=(n, self.nq))

    # --- kinematics ------------------------------------------------------------------------

    def state(self, q: np.ndarray, jacobians: bool = True) -> KinematicState:
        return KinematicState(self, q, jacobians)

    def frame_id(self, name: str) -> int:
        if not self.model.existFrame(name):
            raise RobotModelError(f"frame {name!r} is not in robot {self.name!r}")
        return self.model.getFrameId(name)

    def tip_pose(self, q: np.ndarray) -> pin.SE3:
        return self.state(q, jacobians=False).world_T_tip

    def tip_position(self, q: np.ndarray) -> np.ndarray:
        return self.tip_pose(q).translation.copy()

    def position_jacobian(self, q: np.ndarray) -> np.ndarray:
        return self.state(q).position_jacobian()

    def sigma_min(self, q: np.ndarray) -> float:
        return self.state(q).sigma_min

    def manipulability(self, q: np.ndarray) -> float:
        return self.state(q).manipulability

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """∇V(q): gradient of the gravity potential in q coordinates (N·m per rad), Eᵀ g_urdf."""
        return self.E.T @ pin.computeGeneralizedGravity(self.model, self._gravity_data, self.E @ q)

    @functools.cached_property
    def ball_joints(self) -> list[BallJoint]:
        """Revolute triples about one centre that statics treats as ball joints (joints.py)."""
        busy = {int(self.model.frames[self.tip_frame_id].parentJoint)}
        if self.cables is not None:
            busy |= {int(j) for j in self.cables.anchor_joint}
        return find_ball_joints(self.model, self.E, busy)

    @functools.cached_property
    def ball_anchor_masks(self) -> list[np.ndarray]:
        """Per ball joint, which cable anchors (A,) it turns."""
        return self.cables.moved_by(self.ball_joints) if self.cables is not None else []

    def subtree_mass_data(self, q: np.ndarray) -> pin.Data:
        """Data with joint placements, subtree masses and centres of mass (joint frames) at q."""
        pin.centerOfMass(self.model, self._gravity_data, self.E @ q, True)
        return self._gravity_data

    @functools.cached_property
    def tension_solver(self) -> TensionSolver:
        """The tension solver for this robot's cable structure and limits (built once)."""
        from tendonplan.robot.statics import TensionSolver

        if self.cables is None or self.tension is None:
            raise RobotModelError(f"robot {self.name!r} has no cables: give it a routing file")
        return TensionSolver(self.cables.structure, self.tension, self.coordinate_names)

    @functools.cached_property
    def reach_m(self) -> float:
        """An upper bound on the distance from the base origin to any point of the arm, any q (m)."""
        from tendonplan.robot.shapes import reach_bound

        return reach_bound(self.model, self.collision_model)

    def total_mass(self) -> float:
        return float(sum(inertia.mass for inertia in self.model.inertias))


# --- helpers for from_urdf ---------------------------------------------------------------------


def _one_dof_joints(model: pin.Model) -> list[int]:
    return [j for j in range(1, model.njoints) if model.joints[j].nq == 1]


def _check_urdf_limits(model: pin.Model, urdf: Path, locked: dict[str, float]) -> None:
    """Refuse a joint whose URDF limits are swapped or leave it no range: Pinocchio keeps them as
    written, and a swapped pair silently turned round would hide a typo in the robot's file."""
    for j in _one_dof_joints(model):
        name, i = model.names[j], model.joints[j].idx_q
        lo, hi = float(model.lowerPositionLimit[i]), float(model.upperPositionLimit[i])
        if lo > hi:
            raise RobotModelError(f"{urdf}: joint {name!r}: <limit> lower={lo:g} > upper={hi:g}; "
                                  "a URDF needs lower < upper")
        if lo == hi and name not in locked:
            raise RobotModelError(f"{urdf}: joint {name!r}: <limit> lower = upper = {lo:g}, so it "
                                  f"cannot move; lock it (--lock {name}={lo:g}) or widen its limits")


def _lock_joints(model, collision, visual, locked: dict[str, float], urdf: Path):
    q_ref = pin.neutral(model)
    ids = []
    for name, value in locked.items():
        if not model.existJointName(name):
            raise RobotModelError(f"{urdf}: locked joint {name!r} is not in the URDF")
        j = model.getJointId(name)
        q_ref[model.joints[j].idx_q] = value
        ids.append(j)
    if len(set(ids)) >= len(_one_dof_joints(model)):
        raise RobotModelError(f"{urdf}: --lock fixes every joint ({', '.join(locked)}); "
                              "at least one must stay free to move")
    models = pin.buildReducedModel(model, [collision, visual], ids, q_ref)
    reduced, (collision, visual) = models
    return reduced, collision, visual


def _complete_spec(model: pin.Model, spec: RobotSpec, tip_frame: str | None) -> RobotSpec:
    """Fill the coordinates (1-DoF URDF joints) and the tip frame (last frame) when not given."""
    names = spec.coordinates or [model.names[j] for j in _one_dof_joints(model)]
    tip = tip_frame or spec.tip_frame or model.frames[model.nframes - 1].name
    return RobotSpec(spec.name or model.name, tip, spec.elbow_frame, list(names),
                     list(spec.lower_rad), list(spec.upper_rad), list(spec.joint_map))


def _coordinate_map(model: pin.Model, spec: RobotSpec, urdf: Path) -> np.ndarray:
    unsupported = [model.names[j] for j in range(1, model.njoints) if model.joints[j].nq != 1]
    if unsupported:
        raise RobotModelError(
            f"{urdf}: joints {unsupported} are not 1-DoF (revolute or prismatic); "
            "tendonplan supports chains of revolute, prismatic and fixed joints"
        )
    col = {name: i for i, name in enumerate(spec.coordinates)}
    E = np.zeros((model.nq, len(spec.coordinates)))
    if not spec.joint_map:
        for name, i in col.items():
            if not model.existJointName(name):
                raise RobotModelError(f"{urdf}: coordinate {name!r} is not a joint of the URDF")
            E[model.joints[model.getJointId(name)].idx_q, i] = 1.0
        return E
    for entry in spec.joint_map:
        if not model.existJointName(entry.joint):
            raise RobotModelError(f"routing joint_map: joint {entry.joint!r} is not in {urdf}")
        row = model.joints[model.getJointId(entry.joint)].idx_q
        for coordinate, factor in entry.coefficients.items():
            if coordinate not in col:
                raise RobotModelError(
                    f"routing joint_map[{entry.joint!r}]: unknown coordinate {coordinate!r}; "
                    f"coordinates are {spec.coordinates}"
                )
            E[row, col[coordinate]] = factor
    unmapped = [model.names[j] for j in _one_dof_joints(model) if not E[model.joints[j].idx_q].any()]
    if unmapped:
        raise RobotModelError(f"routing joint_map leaves URDF joints {unmapped} unmapped")
    if np.linalg.matrix_rank(E) < E.shape[1]:
        raise RobotModelError("routing joint_map: the coordinates are not independent (E rank)")
    return E


def _limits(model: pin.Model, spec: RobotSpec, E: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if spec.lower_rad and spec.upper_rad:
        lower, upper = np.array(spec.lower_rad, float), np.array(spec.upper_rad, float)
    else:
        # Without explicit limits each coordinate must drive exactly one joint (E = selection).
        rows = np.argmax(np.abs(E), axis=0)
        lower = model.lowerPositionLimit[rows] / E[rows, np.arange(E.shape[1])]
        upper = model.upperPositionLimit[rows] / E[rows, np.arange(E.shape[1])]
        lower, upper = np.minimum(lower, upper), np.maximum(lower, upper)
    lower = np.where(np.isfinite(lower), lower, -math.pi)
    upper = np.where(np.isfinite(upper), upper, math.pi)
    if np.any(lower > upper):
        raise RobotModelError(f"limits: lower > upper for {np.flatnonzero(lower > upper).tolist()}")
    return lower, upper
