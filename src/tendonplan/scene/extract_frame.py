"""The tunnel's own frame, estimated from a scan: s along its centre line, l across (left +), z up.

Cables run roughly along the tunnel, so slices across its axis cut them in near-circles; the
frame is what the slices are cut in. It needs only to be roughly right: every fit that measures
a cable is made in 3-D, across the cable's own axis (`extract_section.py`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

BIN_M = 0.5  # centre-line vertex spacing: the walls' mid-line, bin by bin along the tunnel
SAMPLE_POINTS = 300_000  # enough to place the walls of each bin
ELONGATED = 1.5  # variance ratio of a scan clearly longer than it is wide


@dataclass(frozen=True)
class TunnelFrame:
    """A plan centre line (K, 2) through the middle of the walls, vertices in order along `axis`."""

    xy: np.ndarray
    axis: np.ndarray
    mid_z: float = 0.0  # half way up the scan: the height of the tunnel's axis

    @property
    def s_vertices(self) -> np.ndarray:
        return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.xy, axis=0), axis=1))])

    def _segments(self) -> tuple[np.ndarray, np.ndarray]:
        d = np.diff(self.xy, axis=0)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return d, np.column_stack([-d[:, 1], d[:, 0]])

    def to_tunnel(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """s, l of plan points (n, 2): on the segment their projection on `axis` falls in."""
        along = self.xy @ self.axis
        k = np.clip(np.searchsorted(along, xy @ self.axis) - 1, 0, len(self.xy) - 2)
        d, n = self._segments()
        rel = xy - self.xy[k]
        s = self.s_vertices[k] + (rel * d[k]).sum(axis=1)
        return s, (rel * n[k]).sum(axis=1)

    def to_scene(self, s: np.ndarray, l: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Scene points (n, 3) of tunnel coordinates (the inverse of `to_tunnel` within a segment)."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        k = np.clip(np.searchsorted(self.s_vertices, s) - 1, 0, len(self.xy) - 2)
        d, n = self._segments()
        xy = self.xy[k] + (s - self.s_vertices[k])[:, None] * d[k] + np.asarray(l)[..., None] * n[k]
        return np.column_stack([xy, np.broadcast_to(z, s.shape)])

    def left(self, s: np.ndarray) -> np.ndarray:
        """Unit left normals (n, 2) at arc lengths s."""
        k = np.clip(np.searchsorted(self.s_vertices, s) - 1, 0, len(self.xy) - 2)
        return self._segments()[1][k]


def estimate_frame(points: np.ndarray, rng: np.random.Generator) -> TunnelFrame:
    """The frame of a scan (n, 3) in the scene frame (x along the tunnel): the walls' mid-line per bin."""
    sub = points[rng.choice(len(points), min(len(points), SAMPLE_POINTS), replace=False), :2]
    sub = sub.astype(float)
    centre = sub.mean(axis=0)
    # The main plan direction of the points follows a bent tunnel best; but a crop shorter than
    # the tunnel is wide has it across (its brackets would then pass for cables in slabs cut
    # along it): then the scene frame's x, which runs along the tunnel (scene.py), is used.
    vals, vecs = np.linalg.eigh(np.cov((sub - centre).T))
    axis = vecs[:, -1]
    if vals[-1] < ELONGATED * max(vals[0], 1e-12) or abs(axis[0]) < math.cos(math.radians(45.0)):
        axis = np.array([1.0, 0.0])
    if axis[0] < 0 or (abs(axis[0]) < 1e-9 and axis[1] < 0):  # s grows with x, as the scene frame
        axis = -axis
    left = np.array([-axis[1], axis[0]])
    a, b = (sub - centre) @ axis, (sub - centre) @ left
    n_bins = max(1, math.ceil((a.max() - a.min()) / BIN_M))
    edges = np.linspace(a.min(), a.max(), n_bins + 1)
    which = np.clip(np.searchsorted(edges, a) - 1, 0, n_bins - 1)
    mids = np.full(n_bins, np.nan)
    for i in range(n_bins):
        bb = b[which == i]
        if len(bb) >= 20:
            lo, hi = np.quantile(bb, [0.02, 0.98])
            mids[i] = (lo + hi) / 2
    ok = np.isfinite(mids)
    centres_a = (edges[:-1] + edges[1:]) / 2
    if not ok.any():
        mids[:] = 0.0
    else:
        mids = np.interp(centres_a, centres_a[ok], mids[ok])
    mids = ndimage.median_filter(mids, size=min(5, n_bins), mode="nearest")
    # the ends of the line reach the ends of the scan, so every point has a segment
    along = np.concatenate([[a.min() - 1.0], centres_a, [a.max() + 1.0]])
    lat = np.concatenate([[mids[0]], mids, [mids[-1]]])
    xy = centre + along[:, None] * axis + lat[:, None] * left
    z = points[:, 2]
    return TunnelFrame(xy, axis, float((np.quantile(z, 0.01) + np.quantile(z, 0.99)) / 2))

