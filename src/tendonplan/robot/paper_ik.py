"""The paper's two-step hierarchical IK in closed form (arm-model.md, "The paper's hierarchical IK").

Seven coordinates, three position constraints, four free quantities: the elbow angle α, the
shoulder roll φ = θr1, the probe roll ψ = θr2 and the swivel γ of the wrist platform centre O2
about the line from the shoulder to the target. Step one places O2 (hence the elbow point C), step
two points the wrist at the target. The probe orientation follows; it is not controlled here.

It holds for the two design parameters beyond the paper (robot/arm.py) as well: an elbow offset e
only adds Rz(φ)(0, e, 0) to the shoulder's vector v, and a probe bent by β about o2's X only turns
the wrist's vector from (0, 0, h + l_probe) into w(ψ) = (0, 0, h) + Rz(ψ) Rx(β) (0, 0, l_probe)
(Rz(θm) Ry(θb) Rz(ψ - θm) = Rot(k, θb) Rz(ψ), so the wrist tilt takes w(ψ) to the tip exactly as the
shoulder tilt takes v to O2). |w| does not depend on ψ. With the probe axis given as well
(`approach_seeds`), a bent probe fixes ψ instead, and the free quantity is the tip's roll χ about
its own axis, which sets where on the cone about the axis the wrist's normal lies.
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


def shoulder_vector(p: PaperArmParams, alpha: float, phi: float) -> np.ndarray:
    """v: O2 seen from O1 before the shoulder tilts, (0, 0, h + l) + Rz(φ) ((0, e, 0) + Rx(α) (0, 0, k2))."""
    h, l, k2 = p.joint_height_m, p.upper_arm_m, p.intermediate_link_m
    v = np.array([0.0, 0.0, h + l]) + _rz(phi) @ _rx(alpha) @ np.array([0.0, 0.0, k2])
    return v + _rz(phi) @ np.array([0.0, p.elbow_offset_m, 0.0])  # + 0 exactly without offset


def wrist_vector(p: PaperArmParams, psi: float) -> np.ndarray:
    """w: the tip seen from O2 before the wrist tilts, (0, 0, h) + Rz(ψ) Rx(β) (0, 0, l_probe)."""
    probe = _rx(math.radians(p.probe_bend_deg)) @ np.array([0.0, 0.0, p.probe_length_m])
    return np.array([0.0, 0.0, p.joint_height_m]) + _rz(psi) @ probe


def o2_circle(p: PaperArmParams, target: np.ndarray, alpha: float, phi: float
              ) -> tuple[np.ndarray, float, np.ndarray, np.ndarray, np.ndarray] | str:
    """Step 1-2: v, and the circle (radius ρ, centre, e1, e2) on which O2 must lie; or a reason."""
    v = shoulder_vector(p, alpha, phi)
    # |O2| = |v|; |tip - O2| = |w| (h + l_probe for a straight probe), whatever ψ.
    a, b = float(np.linalg.norm(v)), float(np.linalg.norm(wrist_vector(p, 0.0)))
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
    w = wrist_vector(p, psi)
    if gammas is None:
        gammas = np.linspace(-math.pi, math.pi, 16, endpoint=False)
    solutions, seen_any = [], False
    for gamma in gammas:
        u = centre + rho * (math.cos(gamma) * e1 + math.sin(gamma) * e2)
        for theta_m1, theta_b1 in tilts_taking(v, u):
            world_R_O2 = joint_rotation(theta_m1, phi, theta_b1) @ _rx(alpha)
            tip_in_O2 = world_R_O2.T @ (target - u)  # the tip seen from the wrist fixed platform
            for theta_m2, theta_b2 in _wrist_tilts(w, tip_in_O2):
                seen_any = True
                q = np.array([theta_m1, phi, theta_b1, alpha, theta_m2, psi, theta_b2])
                if np.all(q >= lower - 1e-12) and np.all(q <= upper + 1e-12):
                    solutions.append(q)
    if solutions:
        return PaperIKResult(solutions)
    reason = "every solution violates the joint limits" if seen_any else "no wrist tilt reaches the target"
    return PaperIKResult(reason=f"{reason} (alpha={alpha:.4f}, phi={phi:.4f} rad)")


def _wrist_tilts(w: np.ndarray, tip: np.ndarray) -> list[tuple[float, float]]:
    """(θm2, θb2) with Rot(k, θb2) w = tip. A straight probe's w lies on the axis, where the
    direct form below is the same tilt without the general one's angle differences."""
    if w[0] == 0.0 and w[1] == 0.0:
        return _wrist_pointing(tip)
    return tilts_taking(w, tip)


def _wrist_pointing(tip: np.ndarray) -> list[tuple[float, float]]:
    """(θm2, θb2) with Rot(k, θb2) (0, 0, |tip|) = tip: the tilt's direction and its size."""
    radial = math.hypot(tip[0], tip[1])
    if radial < _EPS:
        return [(0.0, 0.0)] if tip[2] > 0 else []
    theta_m = math.atan2(tip[1], tip[0])
    theta_b = math.atan2(radial, tip[2])
    return [(theta_m, theta_b), (_wrap(theta_m + math.pi), -theta_b)]


def elbow_angles(p: PaperArmParams, o2: np.ndarray) -> list[float]:
    """The elbow angles α (two, or none) with |v(α, φ)| = |O2|, for every φ.

    |v|² = (h + l)² + k2² + e² + 2 k2 ((h + l) cos α - e sin α), and the bracket is
    √((h + l)² + e²) cos(α + δ) with δ = atan2(e, h + l) (δ = 0 without an elbow offset).
    """
    h, l, k2, e = p.joint_height_m, p.upper_arm_m, p.intermediate_link_m, p.elbow_offset_m
    cos_alpha = (o2 @ o2 - (h + l) ** 2 - k2**2 - e**2) / (2.0 * math.hypot(h + l, e) * k2)
    if abs(cos_alpha) > 1.0:
        return []
    base, delta = math.acos(cos_alpha), math.atan2(e, h + l)
    return [a if abs(a) <= math.pi else _wrap(a) for a in (base - delta, -base - delta)]


def approach_seeds(
    params: PaperArmParams,
    target_base: np.ndarray,
    approach_base: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    phis: np.ndarray,
    psis: np.ndarray,
) -> np.ndarray:
    """Closed-form configurations (k, 7) for a tip target and a unit approach in the base frame.

    With the probe axis given as d, the wrist fixed platform centre O2 is p - l_probe d - h n, n the
    wrist moving platform's normal; |O2| = |v(α)| then fixes α up to two values. The shoulder roll φ
    is free and sampled (`phis`). A straight probe has n = d and a free probe roll ψ, sampled
    (`psis`); a bent one has n on the cone at β about d, placed by the tip's roll χ, and ψ follows
    (module docstring): 4·len(psis) rolls χ are sampled over the full turn in place of the ψ, as
    most of them give a ψ outside the roll limits. Every candidate reaches p with the probe along d
    exactly (before limits); only those within [lower, upper] are returned.
    """
    if params.probe_bend_deg == 0.0:
        return _straight_probe_seeds(params, target_base, approach_base, lower, upper, phis, psis)
    rolls = np.linspace(-math.pi, math.pi, _ROLLS_PER_PSI * len(psis), endpoint=False)
    return _bent_probe_seeds(params, target_base, approach_base, lower, upper, phis, rolls)


_ROLLS_PER_PSI = 4  # tip rolls χ per requested probe roll ψ for a bent probe (approach_seeds)


def _straight_probe_seeds(params: PaperArmParams, target_base: np.ndarray, approach_base: np.ndarray,
                          lower: np.ndarray, upper: np.ndarray, phis: np.ndarray, psis: np.ndarray
                          ) -> np.ndarray:
    """approach_seeds for n = d: O2 on the probe axis, γ its angle on the paper's circle."""
    o2 = target_base - (params.joint_height_m + params.probe_length_m) * approach_base
    out = []
    for alpha in elbow_angles(params, o2):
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


def _bent_probe_seeds(params: PaperArmParams, target_base: np.ndarray, approach_base: np.ndarray,
                      lower: np.ndarray, upper: np.ndarray, phis: np.ndarray, rolls: np.ndarray
                      ) -> np.ndarray:
    """approach_seeds for a probe bent by β: per tip roll χ, O2 = p - l_probe d - h n(χ)."""
    beta, h, lp = math.radians(params.probe_bend_deg), params.joint_height_m, params.probe_length_m
    d = approach_base
    a, b = _perpendiculars(d)
    out = []
    for chi in rolls:
        # n = R_tip Rx(-β) e_z = cos β d + sin β (the tip's Y axis, at angle χ about d).
        n = math.cos(beta) * d + math.sin(beta) * (math.cos(chi) * a + math.sin(chi) * b)
        o2 = target_base - lp * d - h * n
        for alpha in elbow_angles(params, o2):
            for phi in map(float, phis):
                for theta_m1, theta_b1 in tilts_taking(shoulder_vector(params, alpha, phi), o2):
                    O2_R_base = (joint_rotation(theta_m1, phi, theta_b1) @ _rx(alpha)).T
                    for theta_m2, theta_b2, psi in _bent_wrist(O2_R_base @ n, O2_R_base @ d, beta):
                        out.append([theta_m1, phi, theta_b1, alpha, theta_m2, psi, theta_b2])
    Q = np.array(out).reshape(-1, 7)
    return Q[np.all((Q >= lower - 1e-12) & (Q <= upper + 1e-12), axis=1)]


def _bent_wrist(n: np.ndarray, d: np.ndarray, beta: float) -> list[tuple[float, float, float]]:
    """(θm2, θb2, ψ) in O2's frame: the tilt taking +Z to the normal n, then the roll ψ that turns
    the bent probe Rx(β) e_z onto d seen before the tilt (o2's rotation is Rot(k, θb2) Rz(ψ))."""
    out = []
    for theta_m, theta_b in _wrist_pointing(n):
        f = (_rz(theta_m) @ _ry(theta_b) @ _rz(-theta_m)).T @ d  # Rot(k, θb)ᵀ d = Rz(ψ) Rx(β) e_z
        # Rx(β) e_z = (0, -sin β, cos β) sits at the angle atan2(-sin β, 0) of the xy plane.
        psi = _wrap(math.atan2(f[1], f[0]) - math.atan2(-math.sin(beta), 0.0))
        out.append((theta_m, theta_b, psi))
    return out


def _perpendiculars(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit a, b with (a, b, d) a right-handed orthonormal frame, d a unit vector."""
    helper = np.eye(3)[int(np.argmin(np.abs(d)))]  # the axis least along d: a well-posed cross
    a = np.cross(d, helper)
    a /= np.linalg.norm(a)
    return a, np.cross(d, a)


@dataclass(frozen=True)
class PaperSeeds:
    """The paper arm's closed-form IK seeds for a tip target with a fixed approach (Robot hook)."""

    params: PaperArmParams

    def __call__(self, target_base: np.ndarray, approach_base: np.ndarray, lower: np.ndarray,
                 upper: np.ndarray, phis: np.ndarray, psis: np.ndarray) -> np.ndarray:
        return approach_seeds(self.params, target_base, approach_base, lower, upper, phis, psis)
