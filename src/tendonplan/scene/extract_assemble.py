"""From fitted cross-sections to `Cable` records: duplicates merged, polylines, sleeves, ids.

Ids follow the built-in scenes: side (L left of the tunnel's +s axis, R right), tier counted
from the floor, and a letter for the position on the tier from the wall (A nearest):
`L2-C`. Tiers are found from the rest heights (centre minus radius) of all cables together,
so a tier that is empty on one side keeps its number there (the built-in rect's spare R2).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy.signal import savgol_filter

from tendonplan.scene.cables import Cable, CableJoint
from tendonplan.scene.extract_frame import TunnelFrame

PHASE_LETTERS = "ABCDEFGHIJKLMNOPQRSTUVWXYZ"
TIER_BIN_M = 0.02  # rest-height histogram bins
TIER_SHARE = 0.05  # of the fullest bin, for a bin to belong to a tier (a drop passes through)
JOIN_GAP_M = 1.5
JOIN_OVERLAP_M = 0.5  # pieces of one cable this far apart along it, end to start, are joined
TRIM_M = 0.3  # of a piece's end or start that joining may drop (see _continuation)
SMOOTH_SECTIONS = 7  # Savitzky-Golay window (quadratic: follows bends without cutting them)
UNSURE_GAP_M = 0.2  # a bridged stretch this long is reported (a bracket hides about 0.1 m)


@dataclass(frozen=True)
class Section:
    """The cross-sections of one found cable, ordered along the tunnel (m)."""

    s_m: np.ndarray  # tunnel arc length
    centre_m: np.ndarray  # (n, 3) scene frame
    radius_m: np.ndarray  # held radius: the jacket's, or a sleeve's inside one
    rms_m: np.ndarray
    arc_deg: np.ndarray
    good: np.ndarray  # judged a cable

    def __len__(self) -> int:
        return len(self.s_m)

    def cut(self, a: int, b: int) -> Section:
        return Section(*(getattr(self, f)[a:b] for f in _FIELDS))


_FIELDS = ("s_m", "centre_m", "radius_m", "rms_m", "arc_deg", "good")


def concat_sections(parts: list[Section]) -> Section:
    """The sections of several pieces of one track as one, in the given order."""
    return Section(*(np.concatenate([getattr(p, f) for p in parts]) for f in _FIELDS))


@dataclass(frozen=True)
class AssembleParams:
    """What assembling needs from ExtractParams (m)."""

    fit_step_m: float
    sleeve_ratio: float
    sleeve_min_length_m: float
    sleeve_max_length_m: float
    simplify_m: float
    edge_m: float


def assemble(pieces: list[Section], frame: TunnelFrame, scan_s: tuple[float, float], p: AssembleParams,
             voltage_kv: float) -> tuple[tuple[Cable, ...], tuple[Section, ...], list[dict[str, Any]]]:
    """Cables, their sections (in the cables' order) and the places the extraction is unsure of."""
    pieces = _join(_merge(_merge(pieces)), p)
    names = _names(pieces, frame)
    order = sorted(range(len(pieces)), key=lambda i: names[i])
    cables, sections, unsure = [], [], []
    for i in order:
        sec, name = pieces[i], names[i]
        line = _centre_line(sec)
        joints = _joints(sec, line, p)
        points = _simplify(line, p.simplify_m)
        cables.append(Cable(name, tuple(tuple(float(v) for v in q) for q in points),
                            round(_jacket(sec, p), 4), voltage_kv, joints))
        sections.append(sec)
        unsure += _unsure(name, sec, line, scan_s, p)
    return tuple(cables), tuple(sections), unsure


def _jacket(sec: Section, p: AssembleParams) -> float:
    r = sec.radius_m
    thin = r < p.sleeve_ratio * np.min(r) * 0.999 + 1e-12
    return float(np.median(r[thin]))


def _overlap(a: Section, b: Section) -> float:
    """Share of b's sections that lie on a (at the same s, the jackets overlap)."""
    lo, hi = max(a.s_m[0], b.s_m[0]), min(a.s_m[-1], b.s_m[-1])
    inside = (b.s_m >= lo) & (b.s_m <= hi)
    if not inside.any():
        return 0.0
    ca = np.column_stack([np.interp(b.s_m[inside], a.s_m, a.centre_m[:, i]) for i in range(3)])
    # two jackets cannot overlap: centres closer than 0.9 of their radii's sum are one cable
    close = np.linalg.norm(ca - b.centre_m[inside], axis=1) <= 0.9 * (
        np.interp(b.s_m[inside], a.s_m, a.radius_m) + b.radius_m[inside])
    return float(close.sum() / len(b))


def _merge(pieces: list[Section]) -> list[Section]:
    """One piece per cable stretch: pieces that lie on one another where they overlap in s are
    one cable seen by two tracks; the one with more good sections keeps the overlap."""
    kept: list[Section] = []
    for sec in sorted(pieces, key=lambda q: -int(q.good.sum())):
        for i, k in enumerate(kept):
            lo, hi = max(k.s_m[0], sec.s_m[0]), min(k.s_m[-1], sec.s_m[-1])
            if hi < lo or _overlap(k, sec) < 0.5 * np.mean((sec.s_m >= lo) & (sec.s_m <= hi)):
                continue
            outside = (sec.s_m < k.s_m[0] - 1e-9) | (sec.s_m > k.s_m[-1] + 1e-9)
            before, after = outside & (sec.s_m < k.s_m[0]), outside & (sec.s_m > k.s_m[-1])
            parts = [sec.cut(*_span(before)), k, sec.cut(*_span(after))]
            kept[i] = concat_sections([q for q in parts if len(q)])
            break
        else:
            kept.append(sec)
    return kept


def _span(mask: np.ndarray) -> tuple[int, int]:
    idx = np.flatnonzero(mask)
    return (int(idx[0]), int(idx[-1]) + 1) if len(idx) else (0, 0)


def _join(pieces: list[Section], p: AssembleParams) -> list[Section]:
    """Pieces that continue one another (end near the next start, same radius) as one cable."""
    pieces = sorted(pieces, key=lambda q: q.s_m[0])
    changed = True
    while changed:
        changed = False
        for i, a in enumerate(pieces):
            for j, b in enumerate(pieces):
                gap = b.s_m[0] - a.s_m[-1]
                if i == j or not -JOIN_OVERLAP_M < gap <= JOIN_GAP_M or b.s_m[-1] <= a.s_m[-1]:
                    continue
                if gap <= 0:  # touching or overlapping a little: b goes on after a's end
                    b = b.cut(int(np.searchsorted(b.s_m, a.s_m[-1] + 1e-6)), len(b))
                    if not len(b):
                        continue
                    gap = b.s_m[0] - a.s_m[-1]
                same_r = abs(np.median(a.radius_m) - np.median(b.radius_m)) <= 0.2 * np.median(a.radius_m)
                cut = _continuation(a, b, p) if same_r else None
                if cut is not None:
                    a, b = a.cut(0, cut[0]), b.cut(cut[1], len(b))
                    pieces[i] = concat_sections([a, _bridge(a, b, p.fit_step_m), b])
                    del pieces[j]
                    changed = True
                    break
            if changed:
                break
    return pieces


def _continuation(a: Section, b: Section, p: AssembleParams) -> tuple[int, int] | None:
    """(sections of a kept, first section of b kept) if b goes on where a's line leads: a's
    end extrapolated over the gap lands near b's start. Up to TRIM_M of a's end and b's start
    may be dropped first, fewest first: at an occlusion (a post beside the jacket) a track's
    last sections can follow the post for a few centimetres across, and their line then
    misses the rest of the cable (a 44 m rect scan had three cables split so)."""
    trims = range(round(TRIM_M / p.fit_step_m) + 1)
    for ta, tb in sorted(itertools.product(trims, trims), key=lambda t: (t[0] + t[1], t)):
        na, nb = len(a) - ta, tb
        if na < 2 or nb >= len(b) - 1:
            continue
        gap = b.s_m[nb] - a.s_m[na - 1]
        if gap <= 0 or gap > JOIN_GAP_M:
            continue
        k = max(0, na - 5)
        step = max(gap, p.fit_step_m)
        ahead = a.centre_m[na - 1] + (a.centre_m[na - 1] - a.centre_m[k]) * step / max(
            a.s_m[na - 1] - a.s_m[k], p.fit_step_m)
        if np.linalg.norm(ahead - b.centre_m[nb]) <= 0.1 + 0.05 * gap:
            return na, nb
    return None


def _bridge(a: Section, b: Section, step: float) -> Section:
    """Sections (not good) on the straight line between the end of a and the start of b."""
    s = np.arange(a.s_m[-1] + step, b.s_m[0] - step / 2, step)
    u = (s - a.s_m[-1]) / (b.s_m[0] - a.s_m[-1])
    c = a.centre_m[-1] + u[:, None] * (b.centre_m[0] - a.centre_m[-1])
    r = np.full(len(s), a.radius_m[-1])
    z = np.zeros(len(s))
    return Section(s, c, r, z, z, np.zeros(len(s), dtype=bool))


def _centre_line(sec: Section) -> np.ndarray:
    """The good centres, bridged linearly over the rest, smoothed by a quadratic Savitzky-Golay
    window (no bias on the bends and drops that a moving average would cut)."""
    idx = np.arange(len(sec))
    g = sec.good
    line = np.column_stack([np.interp(idx, idx[g], sec.centre_m[g, i]) for i in range(3)])
    if len(line) >= SMOOTH_SECTIONS:
        line = savgol_filter(line, SMOOTH_SECTIONS, 2, axis=0, mode="interp")
    return line


def _arc(line: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])


def _joints(sec: Section, line: np.ndarray, p: AssembleParams) -> tuple[CableJoint, ...]:
    """Sleeves: stretches whose held radius is the sleeve's, of a sleeve's length."""
    jacket = _jacket(sec, p)
    arc = _arc(line)
    thick = sec.radius_m >= p.sleeve_ratio * jacket
    edges = np.diff(np.concatenate([[0], thick.astype(int), [0]]))
    out = []
    for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True):
        # each section stands for one step of cable: half a step either side of its centre
        lo, hi = arc[a] - p.fit_step_m / 2, arc[b - 1] + p.fit_step_m / 2
        lo, hi = max(lo, 1e-3), min(hi, arc[-1] - 1e-3)  # within the cable after rounding
        length = hi - lo
        if p.sleeve_min_length_m <= length <= p.sleeve_max_length_m:
            out.append(CableJoint(round((lo + hi) / 2, 4), round(length - 2e-4, 4),
                                  round(float(np.median(sec.radius_m[a:b])), 4)))
    return tuple(out)


def _simplify(line: np.ndarray, tol: float) -> np.ndarray:
    """Douglas-Peucker: the fewest vertices within `tol` of the line (ends kept)."""
    keep = np.zeros(len(line), dtype=bool)
    keep[[0, -1]] = True
    stack = [(0, len(line) - 1)]
    while stack:
        a, b = stack.pop()
        if b - a < 2:
            continue
        ab = line[b] - line[a]
        n = np.linalg.norm(ab)
        rel = line[a + 1:b] - line[a]
        if n < 1e-12:
            dist = np.linalg.norm(rel, axis=1)
        else:
            dist = np.linalg.norm(rel - np.outer(rel @ ab / n**2, ab), axis=1)
        k = int(np.argmax(dist))
        if dist[k] > tol:
            keep[a + 1 + k] = True
            stack += [(a, a + 1 + k), (a + 1 + k, b)]
    return line[keep]


def _tiers(pieces: list[Section]) -> np.ndarray:
    """Rest heights of the tiers (m), lowest first: dense bins of all cables' rest heights."""
    rest = np.concatenate([q.centre_m[q.good, 2] - q.radius_m[q.good] for q in pieces])
    lo = rest.min() - TIER_BIN_M
    counts = np.bincount(((rest - lo) // TIER_BIN_M).astype(int))
    dense = counts >= TIER_SHARE * counts.max()
    edges = np.diff(np.concatenate([[0], dense.astype(int), [0]]))
    tiers = []
    for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True):
        centres = lo + (np.arange(a, b) + 0.5) * TIER_BIN_M
        tiers.append(float(np.average(centres, weights=counts[a:b])))
    return np.asarray(tiers)


def _names(pieces: list[Section], frame: TunnelFrame) -> list[str]:
    """Side, tier and position ids, `L2-C`, from where each cable starts (its lowest-s end)."""
    tiers = _tiers(pieces)
    keys = []
    for q in pieces:
        head = np.flatnonzero(q.good)[:5]
        c = q.centre_m[head].mean(axis=0)
        _, l = frame.to_tunnel(c[None, :2])
        rest = c[2] - float(np.median(q.radius_m[head]))
        tier = int(np.argmin(np.abs(tiers - rest))) + 1
        keys.append(("L" if l[0] > 0 else "R", tier, abs(float(l[0]))))
    names = [""] * len(pieces)
    groups: dict[tuple[str, int], list[int]] = {}
    for i, (side, tier, _) in enumerate(keys):
        groups.setdefault((side, tier), []).append(i)
    for (side, tier), members in groups.items():
        for rank, i in enumerate(sorted(members, key=lambda m: -keys[m][2])):
            letter = PHASE_LETTERS[rank] if rank < len(PHASE_LETTERS) else f"Z{rank}"
            names[i] = f"{side}{tier}-{letter}"
    return names


def _unsure(name: str, sec: Section, line: np.ndarray, scan_s: tuple[float, float],
            p: AssembleParams) -> list[dict[str, Any]]:
    """Stretches bridged without a fit, and ends inside the scan (a cable leaving it or hidden)."""
    out = []
    bad = ~sec.good
    edges = np.diff(np.concatenate([[0], bad.astype(int), [0]]))
    for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True):
        if (b - a) * p.fit_step_m >= UNSURE_GAP_M:
            mid = line[(a + b - 1) // 2]
            out.append(_place(name, mid, f"no reliable circle fit over {(b - a) * p.fit_step_m:.2f} m "
                                         "(hidden or cluttered); the centre line is bridged there"))
    for end, at in (("start", 0), ("end", -1)):
        s = sec.s_m[at]
        if min(s - scan_s[0], scan_s[1] - s) > p.edge_m:
            out.append(_place(name, line[at], f"its {end} lies inside the scan: the cable leaves the "
                                              "scanned space here, or the rest of it is hidden"))
    arc = np.median(sec.arc_deg[sec.good]) if sec.good.any() else 0.0
    if arc < 120.0:
        out.append(_place(name, line[len(line) // 2],
                          f"seen over only {arc:.0f}° of its jacket: centre and radius rest on a short arc"))
    return out


def _place(name: str, xyz: np.ndarray, reason: str) -> dict[str, Any]:
    return {"cable": name, "xyz_m": [round(float(v), 3) for v in xyz], "reason": reason}


def renamed(cable: Cable, name: str) -> Cable:
    return replace(cable, id=name)
