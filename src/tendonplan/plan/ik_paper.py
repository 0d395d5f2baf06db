"""IK seeds for the paper arm from its hierarchical closed form, with the approach direction fixed.

With the probe axis given as d, the wrist moving platform moves along its own normal, so the wrist
fixed platform centre is O2 = p - (h + l_probe) d; |O2| = |v(α)| then fixes α up to sign and the
swivel γ is the angle of O2 on the paper's circle. The shoulder roll φ and probe roll ψ stay free
and are sampled. Every candidate reaches p with the probe along d exactly (before limits).
"""

from __future__ import annotations

import math

import numpy as np

from tendonplan.robot.arm import PaperArmParams
from tendonplan.robot.paper_ik import hierarchical_ik, o2_circle


def paper_seeds(
    params: PaperArmParams,
    target_base: np.ndarray,
    approach_base: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    phis: np.ndarray,
    psis: np.ndarray,
) -> np.ndarray:
    """Closed-form configurations (k, 7) for a tip target and approach in the base frame."""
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
