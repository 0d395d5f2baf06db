"""The cross-sections of the cable extraction: the scan points near each track, gathered in
planes across the track's line, fitted by robust circles and judged; and the lines they make.

A cross-section is fitted in 3-D, across the cable's own tangent (its points projected on the
plane normal to it), not across the tunnel, so drops and bends stay circles. `_fit_and_judge`
fits and judges many at once (steps 4 and 5 of `extract.py`); `_runs` keeps the stretches of a
track whose sections are cable. The passes that drive them over every track, in batches and on
threads, are in `extract.py`; the end-following that reuses them, in `extract_grow.py`.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from tendonplan.scene.extract_assemble import Section
from tendonplan.scene.extract_fit import fit_circles
from tendonplan.scene.extract_frame import TunnelFrame

if TYPE_CHECKING:
    from tendonplan.scene.extract import ExtractParams, _SortedScan, _Track

MAX_SECTION_POINTS = 250  # per cross-section fit; a denser scan is thinned evenly
ARC_BINS = 36  # 10° sectors counted for the arc a cross-section's inliers cover


def _plane_basis(tangent: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors e1 (across, horizontal) and e2 (up-ish) of the planes normal to tangents (k, 3)."""
    up = np.array([0.0, 0.0, 1.0])
    e2 = up - tangent * (tangent @ up)[:, None]
    flat = np.linalg.norm(e2, axis=1) < 1e-6  # a vertical cable: any horizontal pair will do
    e2[flat] = [1.0, 0.0, 0.0]
    e2 /= np.linalg.norm(e2, axis=1, keepdims=True)
    return np.cross(e2, tangent), e2


@dataclass(frozen=True)
class _Near:
    """The scan points near one track (those its cross-sections may use), sorted along s."""

    xyz: np.ndarray  # (n, 3)
    s: np.ndarray
    l: np.ndarray  # across the tunnel: a cheap first cut around a cross-section
    origin: np.ndarray | None = None  # (n, 3), or None when the scan records none


def _assign(scan: _SortedScan, tracks: list[_Track], p: ExtractParams) -> list[_Near]:
    """Per track, the points of each slab it spans within its circle's reach there (its centre
    and radius interpolated over slabs where it was not seen, so occluded stretches get points)."""
    step = p.slab_step_m
    edges = np.arange(scan.s[0], scan.s[-1] + step, step)
    bounds = np.searchsorted(scan.s, edges)
    per: list[list[np.ndarray]] = [[] for _ in tracks]
    spans = []
    for t in tracks:
        ts, lzr = np.asarray(t.s), np.asarray(t.lzr)
        k = np.arange(int((ts[0] - scan.s[0]) // step), int((ts[-1] - scan.s[0]) // step) + 1)
        mid = edges[k] + step / 2
        circle = np.column_stack([np.interp(mid, ts, lzr[:, i]) for i in range(3)])
        slope = np.hypot(*np.gradient(circle[:, :2], step, axis=0).T) if len(k) > 1 else np.zeros(1)
        spans.append((k, circle, slope))
    by_slab: dict[int, list[tuple[int, np.ndarray, float]]] = {}
    for ti, (k, circle, slope) in enumerate(spans):
        for kk, c, sl in zip(k, circle, slope, strict=True):
            by_slab.setdefault(int(kk), []).append((ti, c, float(sl)))
    for kk, items in sorted(by_slab.items()):
        if kk + 1 >= len(bounds) or bounds[kk + 1] <= bounds[kk]:
            continue
        part = slice(bounds[kk], bounds[kk + 1])
        # one k-d tree per slab, asked about every track there at once (a distance test per
        # track and slab cost 17 s for the thousand candidate tracks of a low threshold)
        tree = cKDTree(np.column_stack([scan.l[part], scan.xyz[part, 2]]).astype(float))
        centres = np.array([c[:2] for _, c, _ in items], dtype=float)
        reach = np.array([c[2] + 2 * p.gather_m + sl * step / 2 + p.fit_half_length_m
                          for _, c, sl in items])
        for (ti, _, _), near in zip(items, tree.query_ball_point(centres, reach), strict=True):
            per[ti].append(np.sort(np.asarray(near, dtype=np.intp)) + part.start)
    out = []
    for idx in per:
        i = np.concatenate(idx) if idx else np.empty(0, dtype=np.intp)
        out.append(_Near(scan.xyz[i].astype(float), scan.s[i], scan.l[i],
                         None if scan.origin is None else scan.origin[i].astype(float)))
    return out


@dataclass(frozen=True)
class _Gathered:
    """Cross-section points in their planes, about the guessed centres (m)."""

    q: np.ndarray  # (n, 2)
    group: np.ndarray  # (n,) the cross-section of each
    origin: np.ndarray | None  # (n, 2): the scanner origins, projected the same way

    @staticmethod
    def joined(parts: list[_Gathered], offsets: np.ndarray) -> _Gathered:
        """The parts as one, part i's cross-sections numbered on from offsets[i]."""
        origins = [g.origin for g in parts]
        return _Gathered(np.concatenate([g.q for g in parts]),
                         np.concatenate([g.group + o for g, o in zip(parts, offsets, strict=True)]),
                         None if any(o is None for o in origins) else np.concatenate(origins))


def _gather(near: _Near, s: np.ndarray, centre: np.ndarray, tangent: np.ndarray,
            radius: np.ndarray, frame: TunnelFrame, p: ExtractParams) -> _Gathered:
    """Points of each cross-section, in its plane (q about the guessed centre), and the
    cross-section each belongs to; out to twice `gather_m` past the guessed jacket. A ray
    from an origin projects on the plane as the line from the origin's projection, and the
    range noise along it with it."""
    e1, e2 = _plane_basis(tangent)
    # A sloping cable's cross-section spans more of the tunnel axis than a level one's.
    axis = np.column_stack([-frame.left(s)[:, 1], frame.left(s)[:, 0], np.zeros(len(s))])
    tilt = np.sqrt(np.clip(1 - (tangent * axis).sum(axis=1) ** 2, 0.0, 1.0))
    reach = p.fit_half_length_m + (radius + 2 * p.gather_m) * tilt + 0.01
    lo = np.searchsorted(near.s, s - reach)
    hi = np.searchsorted(near.s, s + reach)
    _, l_c = frame.to_tunnel(centre[:, :2])
    box = radius + 2 * p.gather_m + p.fit_half_length_m
    qs, groups, origins = [], [], []
    for k in range(len(s)):
        part = slice(lo[k], hi[k])
        z = near.xyz[part, 2]
        cut = np.flatnonzero((np.abs(near.l[part] - l_c[k]) <= box[k]) & (np.abs(z - centre[k, 2]) <= box[k]))
        d = near.xyz[part][cut].astype(float) - centre[k]
        along = d @ tangent[k]
        q = np.column_stack([d @ e1[k], d @ e2[k]])
        keep = np.flatnonzero((np.abs(along) <= p.fit_half_length_m)
                              & (np.hypot(*q.T) <= radius[k] + 2 * p.gather_m))
        if len(keep) > MAX_SECTION_POINTS:  # more points fit no better, only slower: every n-th
            keep = keep[np.linspace(0, len(keep) - 1, MAX_SECTION_POINTS).astype(int)]
        qs.append(q[keep])
        groups.append(np.full(len(keep), k))
        if near.origin is not None:
            o = near.origin[lo[k] + cut[keep]] - centre[k]
            origins.append(np.column_stack([o @ e1[k], o @ e2[k]]))
    return _Gathered(np.concatenate(qs), np.concatenate(groups),
                     np.concatenate(origins) if near.origin is not None else None)


@dataclass(frozen=True)
class _Judged:
    centre_q: np.ndarray  # (k, 2) in each plane
    radius: np.ndarray
    rms: np.ndarray
    arc_deg: np.ndarray
    good: np.ndarray


def _fit_and_judge(pts: _Gathered, radius0: np.ndarray, toward: np.ndarray,
                   p: ExtractParams, fixed: np.ndarray | None = None) -> _Judged:
    """Robust circle fits of every cross-section, and whether each looks like a jacket.

    `toward` (k, 2) points from each guessed centre to the tunnel's axis, in its plane: the
    scanner stood in the tunnel, so a jacket shows the side that faces the axis, while a
    corner of the lining or of a rack, which a circle can also touch, shows the side away.
    """
    k = len(radius0)
    q, group = pts.q, pts.group
    # Only points near the first guess take part in the fit; the wider band is for judging.
    near = np.abs(np.hypot(*q.T) - radius0[group]) <= p.gather_m
    origin = None if pts.origin is None else pts.origin[near]
    fits = fit_circles(q[near], group[near], np.zeros((k, 2)), radius0, p.noise_scale_m, fixed,
                       origin=origin)
    res = np.hypot(*(q - fits.centre[group]).T) - fits.radius[group]
    band = 2.5 * p.noise_scale_m
    inlier = np.abs(res) <= band
    n_in = np.bincount(group[inlier], minlength=k)
    inside = np.bincount(group[res < -band - p.noise_scale_m], minlength=k)
    shell = np.bincount(group[(res > band + p.noise_scale_m) & (res <= band + 2 * p.gather_m)], minlength=k)
    d = q[inlier] - fits.centre[group[inlier]]
    sector = ((np.arctan2(d[:, 1], d[:, 0]) + math.pi) / (2 * math.pi) * ARC_BINS).astype(int) % ARC_BINS
    seen = np.zeros((k, ARC_BINS), dtype=bool)
    seen[group[inlier], sector] = True
    arc = seen.sum(axis=1) * (360.0 / ARC_BINS)
    unit = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    mean_dir = np.column_stack([np.bincount(group[inlier], unit[:, i], k) for i in range(2)]).astype(float)
    mean_dir /= np.maximum(n_in, 1)[:, None]
    to_axis = toward - fits.centre
    facing = (mean_dir * to_axis).sum(axis=1) / np.maximum(np.linalg.norm(to_axis, axis=1), 1e-12)
    good = ((n_in >= p.min_points) & (arc >= p.min_arc_deg) & (fits.rms_m <= p.max_rms_m)
            & (inside <= p.max_interior * n_in) & (shell <= p.max_shell * n_in)
            & (fits.radius >= p.radius_min_m) & (fits.radius <= p.radius_max_m)
            & (np.hypot(*fits.centre.T) <= p.gather_m + 0.5 * radius0) & (facing >= p.min_facing))
    return _Judged(fits.centre, fits.radius, fits.rms_m, arc, good)


# --- lines of sections -----------------------------------------------------------------------


def _tangents(centre: np.ndarray) -> np.ndarray:
    """Unit tangents (k, 3) of a line of points, by central differences over two steps."""
    k = len(centre)
    a = centre[np.clip(np.arange(k) - 2, 0, k - 1)]
    b = centre[np.clip(np.arange(k) + 2, 0, k - 1)]
    t = b - a
    return t / np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)


def _smooth_line(centre: np.ndarray, good: np.ndarray, half: int = 2) -> np.ndarray:
    """The good centres, bridged linearly over the others and averaged over 2·half + 1 sections."""
    idx = np.arange(len(centre))
    filled = np.column_stack([np.interp(idx, idx[good], centre[good, i]) for i in range(3)])
    kernel = np.ones(2 * half + 1) / (2 * half + 1)
    padded = np.pad(filled, ((half, half), (0, 0)), mode="edge")
    return np.column_stack([np.convolve(padded[:, i], kernel, mode="valid") for i in range(3)])


def _held_radius(radius: np.ndarray, good: np.ndarray, p: ExtractParams) -> np.ndarray:
    """Per section the radius to hold: the cable's median, or a sleeve's median over its run."""
    jacket = float(np.median(radius[good]))
    thick = good & (radius >= p.sleeve_ratio * jacket)
    held = np.full(len(radius), jacket)
    for a, b in _true_runs(thick, bridge=1):
        held[a:b] = float(np.median(radius[a:b][good[a:b]]))
    # a short lone thick stretch is noise, not a sleeve: the jacket's radius holds there too
    for a, b in _true_runs(thick, bridge=1):
        if (b - a) * p.fit_step_m < p.sleeve_min_length_m / 2:
            held[a:b] = jacket
    return held


def _true_runs(mask: np.ndarray, bridge: int = 0) -> list[tuple[int, int]]:
    """[a, b) index runs where mask holds, gaps of at most `bridge` false entries closed."""
    m = mask.copy()
    if bridge:
        idx = np.flatnonzero(mask)
        for i, j in itertools.pairwise(idx):
            if 1 < j - i <= bridge + 1:
                m[i:j] = True
    edges = np.diff(np.concatenate([[0], m.astype(int), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


def _runs(sec: Section, p: ExtractParams) -> list[Section]:
    """The stretches of a track that are cable: good sections, gaps up to max_gap_m bridged,
    at least min_length_m long, and seen: good over min_length_m, or over half the stretch.
    (Two short good bits bridged into 0.75 m of a post and its bracket, 6 good sections of 15,
    made a false cable in a 44 m rect scan; a real cable's stretches are 85-100 % good.)"""
    bridge = round(p.max_gap_m / p.fit_step_m)
    out = []
    for a, b in _true_runs(sec.good, bridge):
        good = int(sec.good[a:b].sum())
        if good < 3 or sec.s_m[b - 1] - sec.s_m[a] < p.min_length_m:
            continue
        if good * p.fit_step_m < p.min_length_m and good < 0.5 * (b - a):
            continue
        out.append(sec.cut(a, b))
    return out
