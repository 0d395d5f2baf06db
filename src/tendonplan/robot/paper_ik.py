"""The paper's two-step hierarchical IK in closed form (arm-model.md, "The paper's hierarchical IK").

Seven coordinates, three position constraints, four free quantities: the elbow angle α, the
shoulder roll φ = θr1, the probe roll ψ = θr2 and the swivel γ of the wrist platform centre O2
about the line from the shoulder to the target. Step one places O2 (hence the elbow point C), step
two points the wrist at the target. The probe orientation follows; it is not controlled here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from tendonplan.robot.arm import PaperArmParams

_Z = np.array([0.0, 0.0, 1.0])
_EPS = 1e-12


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def joint_rotation(theta_m: float, theta_r: float, theta_b: float) -> np.ndarray:
    """O_R_o of a 3-DOF cable joint: Rz(θm) Ry(θb) Rz(θr - θm)."""
    return _rz(theta_m) @ _ry(theta_b) @ _rz(theta_r - theta_m)


def tilts_taking(v: np.ndarray, u: np.ndarray) -> list[tuple[float, float]]:
    """All (θm, θb) with Rot(k, θb) v = u, k = (-sin θm, cos θm, 0); |u| = |v| is assumed.

    A tilt about the horizontal axis k keeps the component along k, so k ⟂ d = u - v gives
    θm = atan2(d_y, d_x) (or that plus π); in the frame turned by Rz(-θm) the tilt is Ry(θb).
    """
    d = u - v
    if np.linalg.norm(d) < _EPS:
        return [(0.0, 0.0)]
    if math.hypot(d[0], d[1]) < _EPS:
        return []  # a purely vertical change of a vector cannot come from a horizontal-axis tilt
    out = []
    for theta_m in (math.atan2(d[1], d[0]), math.atan2(d[1], d[0]) + math.pi):
        vp, up = _rz(-theta_m) @ v, _rz(-theta_m) @ u
        # Ry(θ) turns the xz-angle atan2(x, z) by +θ.
        theta_b = _wrap(math.atan2(up[0], up[2]) - math.atan2(vp[0], vp[2]))
        out.append((_wrap(theta_m), theta_b))
    return out


@dataclass(frozen=True)
class PaperIKResult:
    """Solutions of the hierarchical IK within limits, or the reason there are none."""

    solutions: list[np.ndarray] = field(default_factory=list)
    reason: str = ""

    @property
    def reachable(self) -> bool:
        return bool(self.solutions)


def o2_circle(p: PaperArmParams, target: np.ndarray, alpha: float, phi: float
              ) -> tuple[np.ndarray, float, np.ndarray, np.ndarray, np.ndarray] | str:
    """Step 1-2: v, and the circle (radius ρ, centre, e1, e2) on which O2 must lie; or a reason."""
    h, l, k2, lp = p.joint_height_m, p.upper_arm_m, p.intermediate_link_m, p.probe_length_m
    v = np.array([0.0, 0.0, h + l]) + _rz(phi) @ _rx(alpha) @ np.array([0.0, 0.0, k2])
    a, b = float(np.linalg.norm(v)), h + lp  # |O2| = |v|; |tip - O2| = h + l_probe
    dist = float(np.linalg.norm(target))
    if dist < _EPS or dist > a + b or dist < abs(a - b):
        return (f"target at {dist:.4f} m from the shoulder is outside [{abs(a - b):.4f}, {a + b:.4f}] m "
                f"for alpha={alpha:.4f} rad")
    axis = target / dist
    x = (dist**2 + a**2 - b**2) / (2.0 * dist)
    rho = math.sqrt(max(a**2 - x**2, 0.0))
    # γ = 0 points O2 towards the world +Z side of the shoulder-target line (x̂ if that line is vertical).
    ref = _Z if abs(axis @ _Z) < 0.999 else np.array([1.0, 0.0, 0.0])
    e1 = ref - (ref @ axis) * axis
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    return v, rho, x * axis, e1, e2


def hierarchical_ik(
    p: PaperArmParams,
    target: np.ndarray,
    alpha: float,
    phi: float = 0.0,
    psi: float = 0.0,
    gammas: np.ndarray | None = None,
    lower: np.ndarray | None = None,
    upper: np.ndarray | None = None,
) -> PaperIKResult:
    """All q = [θm1, θr1, θb1, α, θm2, θr2, θb2] placing the tip at `target` (base frame, m).

    α (elbow), φ (shoulder roll) and ψ (probe roll) are inputs; γ runs over `gammas` (default 16
    values on the circle). Solutions outside [lower, upper] (default: the paper limits) are dropped.
    """
    target = np.asarray(target, float)
    if lower is None or upper is None:
        lower, upper = p.limits_rad()
    if not lower[3] <= alpha <= upper[3]:
        return PaperIKResult(reason=f"alpha={alpha:.4f} rad is outside [{lower[3]:.4f}, {upper[3]:.4f}]")
    circle = o2_circle(p, target, alpha, phi)
    if isinstance(circle, str):
        return PaperIKResult(reason=circle)
    v, rho, centre, e1, e2 = circle
    if gammas is None:
        gammas = np.linspace(-math.pi, math.pi, 16, endpoint=False)
    solutions, seen_any = [], False
    for gamma in gammas:
        u = centre + rho * (math.cos(gamma) * e1 + math.sin(gamma) * e2)
        for theta_m1, theta_b1 in tilts_taking(v, u):
            world_R_O2 = joint_rotation(theta_m1, phi, theta_b1) @ _rx(alpha)
            tip_in_O2 = world_R_O2.T @ (target - u)  # the tip seen from the wrist fixed platform
            for theta_m2, theta_b2 in _wrist_pointing(tip_in_O2):
                seen_any = True
                q = np.array([theta_m1, phi, theta_b1, alpha, theta_m2, psi, theta_b2])
                if np.all(q >= lower - 1e-12) and np.all(q <= upper + 1e-12):
                    solutions.append(q)
    if solutions:
        return PaperIKResult(solutions)
    reason = "every solution violates the joint limits" if seen_any else "no wrist tilt reaches the target"
    return PaperIKResult(reason=f"{reason} (alpha={alpha:.4f}, phi={phi:.4f} rad)")


def _wrist_pointing(tip: np.ndarray) -> list[tuple[float, float]]:
    """(θm2, θb2) with Rot(k, θb2) (0, 0, |tip|) = tip: the tilt's direction and its size."""
    radial = math.hypot(tip[0], tip[1])
    if radial < _EPS:
        return [(0.0, 0.0)] if tip[2] > 0 else []
    theta_m = math.atan2(tip[1], tip[0])
    theta_b = math.atan2(radial, tip[2])
    return [(theta_m, theta_b), (_wrap(theta_m + math.pi), -theta_b)]


def approach_seeds(
    params: PaperArmParams,
    target_base: np.ndarray,
    approach_base: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    phis: np.ndarray,
    psis: np.ndarray,
) -> np.ndarray:
    """Closed-form configurations (k, 7) for a tip target and approach in the base frame.

    With the probe axis given as d, the wrist moving platform moves along its own normal, so the wrist
    fixed platform centre is O2 = p - (h + l_probe) d; |O2| = |v(α)| then fixes α up to sign and the
    swivel γ is the angle of O2 on the paper's circle. The shoulder roll φ and probe roll ψ stay free
    and are sampled. Every candidate reaches p with the probe along d exactly (before limits).
    """
    h, l, k2 = params.joint_height_m, params.upper_arm_m, params.intermediate_link_m
    o2 = target_base - (h + params.probe_length_m) * approach_base
    cos_alpha = (o2 @ o2 - (h + l) ** 2 - k2**2) / (2.0 * (h + l) * k2)
    if abs(cos_alpha) > 1.0:
        return np.zeros((0, 7))
    base_alpha = math.acos(cos_alpha)
    out = []
    for alpha in (base_alpha, -base_alpha):
        for phi in phis:
            circle = o2_circle(params, target_base, alpha, float(phi))
            if isinstance(circle, str):
                continue
            _, rho, centre, e1, e2 = circle
            r = o2 - centre
            gamma = math.atan2(r @ e2, r @ e1) if rho > 0.0 else 0.0
            res = hierarchical_ik(
                params, target_base, alpha, float(phi), 0.0, np.array([gamma]), lower, upper
            )
            for q in res.solutions:
                for psi in psis:
                    if lower[5] <= psi <= upper[5]:
                        out.append(np.r_[q[:5], psi, q[6]])
    return np.array(out).reshape(-1, 7)


@dataclass(frozen=True)
class PaperSeeds:
    """The paper arm's closed-form IK seeds for a tip target with a fixed approach (Robot hook)."""

    params: PaperArmParams

    def __call__(self, target_base: np.ndarray, approach_base: np.ndarray, lower: np.ndarray,
                 upper: np.ndarray, phis: np.ndarray, psis: np.ndarray) -> np.ndarray:
        return approach_seeds(self.params, target_base, approach_base, lower, upper, phis, psis)
