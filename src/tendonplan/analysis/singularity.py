"""Singular configurations: σmin below the threshold, and which kind of singularity each one is.

The paper names two kinds (section 4): "the elbow joint straight" and "the shoulder joints and
wrist joints aligned, that is, when the axis coincides". In this model they read as:

* `stretched` — the direction the tip cannot move in (the left singular vector of σmin) is radial
  from the base origin: the arm is at the outer boundary of its reach, elbow and wrist straight in
  line with the shoulder (the stretched rest pose is the extreme case, σmin = 0);
* `shoulder_axes_aligned` / `wrist_axes_aligned` — a 3-DOF joint at zero bend: its bending
  direction θm and roll θr turn about the same axis (θm's Jacobian column vanishes) and one
  direction of tip motion is weak;
* `other` — none of these.

Classes are exclusive, tested in that order (for the plots); the summary also counts the
non-exclusive flags (|α| small, |θb1| small, |θb2| small), since near the reach boundary several
hold at once (the stretched rest pose has all three). The rules read coordinates by name (the paper
arm's); for a robot without those names they are skipped and only `stretched`/`other` remain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SINGULAR_CLASSES = ("stretched", "shoulder_axes_aligned", "wrist_axes_aligned", "other")
NOT_SINGULAR = -1


@dataclass(frozen=True)
class SingularityRules:
    """Threshold and classification rules for singular samples (paper-arm coordinate names)."""

    sigma_min_threshold: float = 0.06  # m/rad, the paper's singular region σmin < 0.06
    radial_cos: float = 0.9  # |lost direction · radial unit| at or above this: stretched (~26°)
    aligned_deg: float = 5.0  # |θb| below this: the joint's θm and θr axes (nearly) coincide
    elbow_straight_deg: float = 10.0  # |α| below this counts as "elbow straight" (reported only)
    shoulder_bend: str = "theta_b1"
    wrist_bend: str = "theta_b2"
    elbow: str = "alpha"


def lost_directions(J: np.ndarray) -> np.ndarray:
    """Unit left singular vectors (N, 3) of σmin of position Jacobians J (N, 3, n)."""
    _, vecs = np.linalg.eigh(J @ np.swapaxes(J, 1, 2))
    return vecs[:, :, 0]


def classify_singular(q: np.ndarray, tip_base: np.ndarray, lost: np.ndarray, names: list[str],
                      rules: SingularityRules) -> np.ndarray:
    """Class index into SINGULAR_CLASSES (N,) for singular samples (q, tip in the base frame)."""
    radial = tip_base / np.maximum(np.linalg.norm(tip_base, axis=1), 1e-12)[:, None]
    cls = np.full(len(q), SINGULAR_CLASSES.index("other"), np.int8)
    undecided = np.abs(np.einsum("ni,ni->n", lost, radial)) < rules.radial_cos
    cls[~undecided] = SINGULAR_CLASSES.index("stretched")
    for label, name in (("shoulder_axes_aligned", rules.shoulder_bend),
                        ("wrist_axes_aligned", rules.wrist_bend)):
        if name in names:
            hit = undecided & (np.abs(q[:, names.index(name)]) < math.radians(rules.aligned_deg))
            cls[hit] = SINGULAR_CLASSES.index(label)
            undecided &= ~hit
    return cls


def singular_summary(classes: np.ndarray, q: np.ndarray, names: list[str],
                     rules: SingularityRules) -> dict[str, object]:
    """Counts over samples (classes == NOT_SINGULAR for regular ones): exclusive classes, and
    non-exclusive flags of the singular samples (elbow straight, each joint's axes aligned)."""
    singular = classes != NOT_SINGULAR
    counts = {label: int((classes == k).sum()) for k, label in enumerate(SINGULAR_CLASSES)}
    flags: dict[str, int] = {}
    for label, name, limit_deg in (("elbow_straight", rules.elbow, rules.elbow_straight_deg),
                                   ("shoulder_axes_aligned", rules.shoulder_bend, rules.aligned_deg),
                                   ("wrist_axes_aligned", rules.wrist_bend, rules.aligned_deg)):
        if name in names:
            flags[label] = int((np.abs(q[singular, names.index(name)]) < math.radians(limit_deg)).sum())
    out: dict[str, object] = {"singular": int(singular.sum()), "classes": counts, "flags": flags}
    if rules.elbow in names and singular.any():
        elbow = np.abs(q[singular, names.index(rules.elbow)])
        out["elbow_abs_median_deg"] = float(np.degrees(np.median(elbow)))
    return out
