"""Following the found pieces of cable past their ends, a cross-section at a time.

Slab detection loses a cable where it drops steeply or bends (its cut across the tunnel is an
ellipse, not a circle); a fit across the cable's own axis does not. `_grow` steps each open end
of a piece along its own tangent with the cross-section fits of `extract_section.py`, until the
fits fail for `max_gap_m`, the scan ends, or the end reaches another piece (`extract_assemble`
merges them).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from tendonplan.scene.extract_assemble import Section, concat_sections
from tendonplan.scene.extract_section import _fit_and_judge, _gather, _Near, _plane_basis

if TYPE_CHECKING:
    from tendonplan.scene.extract import ExtractParams, _SortedScan


@dataclass
class _End:
    """An open end of a piece, followed step by step along its own tangent."""

    piece: int
    sign: int  # +1 grows past the last section, -1 before the first
    centre: np.ndarray
    tangent: np.ndarray  # unit, pointing the way it grows
    radius: float
    misses: int = 0
    found: list[tuple[float, np.ndarray, float, float]] = field(default_factory=list)
    done: bool = False


def _grow(pieces: list[Section], scan: _SortedScan, p: ExtractParams) -> list[Section]:
    """Follow each piece past its ends, a cross-section at a time across its own tangent, until
    the fits fail for `max_gap_m` or the scan ends. Slab detection loses a cable where it
    drops steeply or bends (its cut is an ellipse, not a circle); a fit across the cable's own
    axis does not."""
    ends = []
    for i, sec in enumerate(pieces):
        jacket = float(np.median(sec.radius_m))
        for sign in (1, -1):
            tail = _end_sections(sec, sign)
            if len(tail) < 2:
                continue
            direction = _line_direction(sec.centre_m[tail])
            if direction is None:
                continue
            ends.append(_End(i, sign, sec.centre_m[tail[-1]], direction, jacket))
    near = _Near(scan.xyz, scan.s, scan.l, scan.origin)
    max_misses = max(1, round(p.max_gap_m / p.fit_step_m))
    lo_s, hi_s = scan.s[0], scan.s[-1]
    for _ in range(MAX_GROW_STEPS):
        live = [e for e in ends if not e.done]
        if not live:
            break
        centre = np.array([e.centre + e.tangent * p.fit_step_m for e in live])
        tangent = np.array([e.tangent for e in live])
        radius = np.array([e.radius for e in live])
        s, _ = scan.frame.to_tunnel(centre[:, :2])
        gathered = _gather(near, s, centre, tangent, radius, scan.frame, p)
        e1, e2 = _plane_basis(tangent)
        axis = scan.frame.to_scene(s, np.zeros(len(s)), np.full(len(s), scan.frame.mid_z)) - centre
        toward = np.column_stack([(axis * e1).sum(axis=1), (axis * e2).sum(axis=1)])
        judged = _fit_and_judge(gathered, radius, toward, p, radius)
        fitted = centre + judged.centre_q[:, :1] * e1 + judged.centre_q[:, 1:] * e2
        for k, e in enumerate(live):
            if judged.good[k]:
                step = fitted[k] - e.centre
                if np.linalg.norm(step) > 1e-9:
                    e.tangent = _unit(0.6 * e.tangent + 0.4 * step / np.linalg.norm(step))
                e.centre, e.misses = fitted[k], 0
                e.found.append((float(s[k]), fitted[k], float(judged.rms[k]), float(judged.arc_deg[k])))
            else:
                e.centre, e.misses = centre[k], e.misses + 1  # coast across an occlusion
            if (e.misses > max_misses or not lo_s + p.fit_step_m < s[k] < hi_s - p.fit_step_m
                    or _on_other(pieces, e.piece, float(s[k]), e.centre)):
                e.done = True
    return [_extended(sec, [e for e in ends if e.piece == i]) for i, sec in enumerate(pieces)]


MAX_GROW_STEPS = 200  # 10 m at the default step: drops and bends are far shorter
# The stretch of good sections at a piece's end whose line sets the way it grows. The last 4
# sections' end points (0.15 m) let two sections shifted by an occluder turn it by 10-20°; on
# the 10 m rect scan at 10 mm noise the longer line took the false length from 0.48 % to
# 0.34 % and the right ids from 13 to 14 of 15. (The 44 m scan's split cables were mended by
# the trim in joining, extract_assemble._continuation: this alone left them split.)
END_BASELINE_M = 0.5


def _end_sections(sec: Section, sign: int) -> np.ndarray:
    """The good sections within END_BASELINE_M of a piece's end (at least 4 if it has them),
    in the order it grows (the end last)."""
    g = np.flatnonzero(sec.good)
    if not len(g):
        return g
    end_s = sec.s_m[g[-1]] if sign > 0 else sec.s_m[g[0]]
    near = g[np.abs(sec.s_m[g] - end_s) <= END_BASELINE_M]
    if len(near) < 4:
        near = g[-4:] if sign > 0 else g[:4]
    return near if sign > 0 else near[::-1]


def _line_direction(points: np.ndarray) -> np.ndarray | None:
    """The unit direction of the least-squares line through points (k, 3), from the first to
    the last; None if they do not span one."""
    centred = points - points.mean(axis=0)
    _, sv, vt = np.linalg.svd(centred, full_matrices=False)
    if sv[0] < 1e-9:
        return None
    d = vt[0]
    return d if d @ (points[-1] - points[0]) >= 0 else -d


def _on_other(pieces: list[Section], own: int, s: float, centre: np.ndarray) -> bool:
    """Whether a growing end has reached another piece (they are one cable: merged later)."""
    for i, q in enumerate(pieces):
        if i == own or not q.s_m[0] <= s <= q.s_m[-1]:
            continue
        c = np.array([np.interp(s, q.s_m, q.centre_m[:, k]) for k in range(3)])
        if np.linalg.norm(c - centre) < np.median(q.radius_m):
            return True
    return False


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _extended(sec: Section, ends: list[_End]) -> Section:
    """The piece with the sections its ends found (in order along s), duplicates of its own s dropped."""
    parts = [sec]
    for e in ends:
        if not e.found:
            continue
        s = np.array([f[0] for f in e.found])
        keep = (s > sec.s_m[-1] + 1e-6) if e.sign > 0 else (s < sec.s_m[0] - 1e-6)
        if not keep.any():
            continue
        rows = [f for f, k in zip(e.found, keep, strict=True) if k]
        add = Section(np.array([f[0] for f in rows]), np.array([f[1] for f in rows]),
                      np.full(len(rows), float(np.median(sec.radius_m))),
                      np.array([f[2] for f in rows]), np.array([f[3] for f in rows]),
                      np.ones(len(rows), dtype=bool))
        parts.append(add)
    out = concat_sections(parts)
    order = np.argsort(out.s_m, kind="stable")
    return out.cut(0, len(out)) if (order == np.arange(len(out))).all() else Section(
        *(getattr(out, f)[order] for f in ("s_m", "centre_m", "radius_m", "rms_m", "arc_deg", "good")))
