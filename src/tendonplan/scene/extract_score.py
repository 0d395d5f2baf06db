"""How well found cables match true ones: the figures the extraction's tests and benchmark report.

Both centre lines are sampled every 1 cm. A true sample is found when some found centre line
passes within `match_m`; a found sample is false when no true centre line does. Each found cable
is compared with the true cable its samples lie nearest to (by median distance): the centre-line
error over its matched samples, and the radius error.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from tendonplan.scene.cables import Cable, segment_distance

MATCH_M = 0.03  # a found centre line within this of a true one is on it


def dense(xyz: np.ndarray, step_m: float = 0.01) -> np.ndarray:
    """Points every ≤ step_m along a polyline, its vertices included."""
    parts = [a + np.linspace(0, 1, max(1, math.ceil(np.linalg.norm(b - a) / step_m)), endpoint=False)[:, None]
             * (b - a) for a, b in itertools.pairwise(xyz)]
    return np.vstack([*parts, xyz[-1:]])


def polyline_distance(points: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """Distance of each point to the polyline xyz (m)."""
    return np.min([segment_distance(points, a, b) for a, b in itertools.pairwise(xyz)], axis=0)


def compare_cables(found: Sequence[Cable], truth: Sequence[Cable],
                   match_m: float = MATCH_M) -> dict[str, Any]:
    """found_share and false_share of centre-line length, centre_rms_m, radius_err_max_m, and the
    counts: found, true, same_id (found cables named as the true one they lie on), joints found
    and true."""
    true_pts = [dense(c.xyz) for c in truth]
    hit = sum(int((np.min([polyline_distance(t, f.xyz) for f in found], axis=0) <= match_m).sum())
              for t in true_pts)
    errors, radius_err, off, total, same_id = [], [], 0, 0, 0
    for f in found:
        pts = dense(f.xyz)
        d = np.array([polyline_distance(pts, t.xyz) for t in truth])
        k = int(np.argmin(np.median(d, axis=1)))
        off += int((d.min(axis=0) > match_m).sum())
        total += len(pts)
        errors.append(d[k][d[k] <= match_m])
        radius_err.append(abs(f.radius_m - truth[k].radius_m))
        same_id += f.id == truth[k].id
    e = np.concatenate(errors)
    return {"found_share": hit / sum(len(t) for t in true_pts), "false_share": off / max(total, 1),
            "centre_rms_m": float(np.sqrt(np.mean(e**2))), "radius_err_max_m": max(radius_err),
            "found": len(found), "true": len(truth), "same_id": same_id,
            "joints_found": sum(len(c.joint) for c in found), "joints_true": sum(len(c.joint) for c in truth)}
