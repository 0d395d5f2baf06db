"""Coverage of cable jackets by viewpoint footprints, on an unrolled grid of each jacket.

Each jacket is unrolled into cells in (s, φ): s the arc length along the centre line, φ the
angle about it in the sector convention of plan/targets.py (φ = 0 along side = t × z, turning
right-handed about t). Cell (i, j) spans s ∈ [i Δs, (i+1) Δs), φ ∈ [j Δφ, (j+1) Δφ), with
Δs = L / ceil(L / axial_m) (so the rows end exactly at the cable's ends) and Δφ = angle_deg.
Its area is that of the jacket surface itself (not the standoff surface): r(s_i) Δφ Δs, r the
jacket radius at the row's centre (a joint sleeve's where one is). On a bend this leaves out
the factor 1 - κ r cos(φ - φ_bend) of a torus, which averages to 1 around the ring, so ring
areas, and totals, are exact (Pappus): a cable's cells sum to ∫ 2π r(s) ds.

A footprint is a geodesic disc on the jacket: cell (i, j) lies in the footprint of radius ρ
about the centre (s_c, φ_c) when its centre has sqrt((s_i - s_c)² + (r_i wrap(φ_j - φ_c))²) <= ρ,
wrap(·) into [-π, π) and r_i the cell's own jacket radius (exact on a cylinder for ρ < π r,
where the disc does not reach round to itself). Counting whole cells by their centres, the
covered area A of a union of discs is bracketed by the same count with the discs shrunk and
grown by half the cell diagonal D: A(ρ - D/2) <= A_true(ρ) <= A(ρ + D/2).

A cell is covered when it lies in the footprint of a reached viewpoint, centred where its actual
probe axis meets the jacket (`footprint_centre`). Every other cell gets a label saying why: the
reason of the nearest viewpoint whose nominal footprint holds it (the caller's reason for an
unreached one, NOT_REACHED without one, TILTED for a reached one whose tilted axis moved its
footprint off the cell), or OUTSIDE when no viewpoint's nominal footprint holds it: the sampling
itself leaves it out.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from tendonplan.config import LENGTH, Checked, checked, gt, le
from tendonplan.errors import UserInputError
from tendonplan.plan.targets import Footprint, Viewpoint, jacket_radii
from tendonplan.scene.cables import Cable

COVERED = "covered"
OUTSIDE = "outside every viewpoint's footprint"
TILTED = "footprint moved off by the probe tilt"
NOT_REACHED = "not reached"
BASE_LABELS = (COVERED, OUTSIDE, TILTED, NOT_REACHED)
_COUNT_TOL = 1e-9
# Distance entries (viewpoints × window cells) computed at once: bounds the memory of a pass.
_CHUNK_ENTRIES = 1 << 21


def _whole_turn(angle_deg: float, _obj: object) -> str | None:
    turns = 360.0 / angle_deg
    return None if abs(turns - round(turns)) < 1e-9 * turns else "must divide 360 into whole cells"


@dataclass(frozen=True)
class GridParams(Checked):
    """Resolution of the unrolled jacket grid: axial cell length (m) and angular cell size (deg).

    The default sampling (targets.ViewpointParams) leaves lens-shaped gaps up to 11.8 mm long
    midway between rings on a 0.06 m jacket; 5 mm × 2.5° cells count them to within 0.5 points
    of coverage there, where 1 cm × 5° cells miss 1.6 points.
    """

    axial_m: float = checked(0.005, *LENGTH)
    angle_deg: float = checked(2.5, gt(0.0), le(360.0), _whole_turn)


@dataclass(frozen=True)
class JacketGrid:
    """One cable's unrolled jacket (module docstring): cell centres, row radii, cell sizes."""

    cable: str
    s: np.ndarray  # (n_s,) m, row centres
    phi: np.ndarray  # (n_phi,) rad, column centres
    radius: np.ndarray  # (n_s,) m, jacket radius of each row
    ds: float
    dphi: float

    @property
    def shape(self) -> tuple[int, int]:
        return len(self.s), len(self.phi)

    @property
    def area(self) -> np.ndarray:
        """(n_s, n_phi) cell areas r_i Δφ Δs on the jacket surface (m²)."""
        return np.repeat((self.radius * self.dphi * self.ds)[:, None], len(self.phi), axis=1)

    @property
    def diagonal(self) -> float:
        """The largest cell diagonal sqrt(Δs² + (r_max Δφ)²) (m), the grid's resolution."""
        return math.hypot(self.ds, float(self.radius.max()) * self.dphi)


def jacket_grid(cable: Cable, grid: GridParams | None = None) -> JacketGrid:
    """The unrolled grid of `cable`'s jacket at resolution `grid` (module docstring)."""
    g = grid or GridParams()
    length = cable.length_m
    n_s = max(1, math.ceil(length / g.axial_m - _COUNT_TOL))
    n_phi = round(360.0 / g.angle_deg)
    ds, dphi = length / n_s, 2.0 * math.pi / n_phi
    s = (np.arange(n_s) + 0.5) * ds
    return JacketGrid(cable.id, s, (np.arange(n_phi) + 0.5) * dphi, jacket_radii(cable, s), ds, dphi)


def _wrap(angle: np.ndarray) -> np.ndarray:
    """Angles into [-π, π)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def _footprint(viewpoint: Viewpoint) -> Footprint:
    if viewpoint.footprint is None:
        raise UserInputError(f"viewpoint {viewpoint.id!r} has no footprint (make it with targets.ring)")
    return viewpoint.footprint


def footprint_centre(viewpoint: Viewpoint, probe_axis: np.ndarray | None = None) -> tuple[float, float]:
    """(s, φ) where the probe axis from the viewpoint's tip meets the jacket's local cylinder.

    With tip p, unit axis a, and the cylinder c + λ t of radius r at the viewpoint's ring, the
    components across t, w = (p - c)⊥ and a⊥, give |w + λ a⊥|² = r², i.e. A λ² + B λ + C = 0 with
    A = a⊥·a⊥, B = 2 w·a⊥, C = w·w - r². The first crossing λ = (-B - sqrt(B² - 4AC)) / 2A, when
    real and >= 0, is the foot h = p + λ a: s = s_ring + (h - c)·t, φ = atan2((h - c)·(t × side),
    (h - c)·side). A probe tilted by θ from the normal along the cable moves the foot by exactly
    standoff · tan θ; tilted around it, by r Δφ = standoff · tan θ to first order. An axis that
    misses the cylinder (or none) gives the nominal foot.
    """
    if probe_axis is None:
        foot = _footprint(viewpoint)
        return foot.s_m, foot.phi_rad
    s, phi = footprint_centres(viewpoint, np.asarray(probe_axis, dtype=float)[None])
    return float(s[0]), float(phi[0])


def footprint_centres(viewpoint: Viewpoint, probe_axes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`footprint_centre` for many probe axes (K, 3) of one viewpoint at once: (s (K,), φ (K,))."""
    foot = _footprint(viewpoint)
    a = probe_axes / np.linalg.norm(probe_axes, axis=1, keepdims=True)
    t = foot.tangent
    w = viewpoint.position - foot.axis_point
    w_perp, a_perp = w - (w @ t) * t, a - (a @ t)[:, None] * t
    qa, qb = np.sum(a_perp * a_perp, axis=1), 2.0 * (a_perp @ w_perp)
    qc = w_perp @ w_perp - foot.jacket_radius_m**2
    disc = qb * qb - 4.0 * qa * qc
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = (-qb - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * qa)
    meets = (qa >= 1e-12) & (disc >= 0.0) & (lam >= -1e-12)
    v = viewpoint.position + np.where(meets, lam, 0.0)[:, None] * a - foot.axis_point
    phi = np.arctan2(v @ foot.turned, v @ foot.side) % (2.0 * math.pi)
    return (np.where(meets, foot.s_m + v @ t, foot.s_m), np.where(meets, phi, foot.phi_rad))


def _window(grid: JacketGrid, radius: float) -> tuple[np.ndarray, np.ndarray | None]:
    """Row and column offsets around a centre's cell that hold every cell within `radius`
    (columns None: all of them, when the window would go round the whole ring)."""
    w_s = math.ceil(radius / grid.ds) + 1
    w_phi = math.ceil(radius / (float(grid.radius.min()) * grid.dphi)) + 1
    cols = None if 2 * w_phi + 1 >= len(grid.phi) else np.arange(-w_phi, w_phi + 1)
    return np.arange(-w_s, w_s + 1), cols


def footprint_cells(grid: JacketGrid, s_c: np.ndarray, phi_c: np.ndarray,
                    radius: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cells within geodesic distance radius[k] of centre (s_c[k], phi_c[k]), for all k at once.

    Returns (flat cell index, distance, k) for every (cell, centre) pair inside; only a window
    of cells about each centre's own cell is measured (`_window`).
    """
    n_s, n_phi = grid.shape
    rows_off, cols_off = _window(grid, float(radius.max()))
    rows = np.floor(s_c / grid.ds).astype(int)[:, None] + rows_off  # (m, R)
    valid = (rows >= 0) & (rows < n_s)
    rows = np.clip(rows, 0, n_s - 1)
    if cols_off is None:
        cols = np.broadcast_to(np.arange(n_phi), (len(s_c), n_phi))
    else:
        cols = (np.floor(phi_c / grid.dphi).astype(int)[:, None] + cols_off) % n_phi  # (m, C)
    d_s = grid.s[rows] - s_c[:, None]
    arc = grid.radius[rows][:, :, None] * _wrap(grid.phi[cols] - phi_c[:, None])[:, None, :]
    dist = np.sqrt(d_s[:, :, None] ** 2 + arc**2)  # (m, R, C)
    k, i, j = np.nonzero((dist <= radius[:, None, None]) & valid[:, :, None])
    return rows[k, i] * n_phi + cols[k, j], dist[k, i, j], k


def nearest_footprint(grid: JacketGrid, s_c: np.ndarray, phi_c: np.ndarray,
                      radius: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per cell, the distance to the nearest centre whose disc holds it and that centre's index
    ((n_s, n_phi) arrays; inf and -1 where no disc does). Ties go to the lower index."""
    none = len(s_c)
    best = np.full(grid.s.size * grid.phi.size, np.inf)
    who = np.full(best.size, none)
    for lo in range(0, none, chunk := _chunk(grid, radius)):
        part = slice(lo, lo + chunk)
        cells, dist, k = footprint_cells(grid, s_c[part], phi_c[part], radius[part])
        who[cells[dist < best[cells]]] = none  # a nearer centre: forget the earlier one
        np.minimum.at(best, cells, dist)
        nearest = dist == best[cells]
        np.minimum.at(who, cells[nearest], k[nearest] + lo)
    who[who == none] = -1
    return best.reshape(grid.shape), who.reshape(grid.shape)


def _chunk(grid: JacketGrid, radius: np.ndarray) -> int:
    """Centres per footprint_cells call, so that its (centres, rows, columns) arrays stay small."""
    rows_off, cols_off = _window(grid, float(radius.max()) if radius.size else 0.0)
    return max(1, _CHUNK_ENTRIES // (rows_off.size * (grid.phi.size if cols_off is None else cols_off.size)))


@dataclass(frozen=True)
class CoveredCells:
    """One jacket's grid and the cells inside some reached viewpoint's nominal footprint: what
    `coverage` calls covered, without the reasons, for callers that need only the share."""

    grid: JacketGrid
    covered: np.ndarray  # (n_s, n_phi) bool


def covered_cells(cables: Iterable[Cable], viewpoints: Sequence[Viewpoint],
                  reached: Iterable[str], *, grid: GridParams | None = None) -> dict[str, CoveredCells]:
    """Per cable, the cells `coverage(cables, viewpoints, reached, grid=grid)` labels covered
    (nominal axes): one pass over the reached footprints, where `coverage` also finds every
    cell's nearest footprint, reached or not, for its reason."""
    hit = set(reached)
    if unknown := sorted(hit - {vp.id for vp in viewpoints}):
        raise UserInputError(f"reached: no viewpoint {unknown[0]!r} ({len(unknown)} unknown ids)")
    by_cable: dict[str, list[Viewpoint]] = {}
    for vp in viewpoints:
        if vp.id in hit:
            by_cable.setdefault(vp.cable, []).append(vp)
    out = {}
    for cable in cables:
        g = jacket_grid(cable, grid)
        mask = np.zeros(g.s.size * g.phi.size, dtype=bool)
        s, phi, radius = _centres(by_cable.get(cable.id, []), None)
        for lo in range(0, len(s), chunk := _chunk(g, radius)):
            part = slice(lo, lo + chunk)
            mask[footprint_cells(g, s[part], phi[part], radius[part])[0]] = True
        out[cable.id] = CoveredCells(g, mask.reshape(g.shape))
    return out


@dataclass(frozen=True)
class CableCoverage:
    """One jacket's grid and each cell's label: an index into `labels` (0 = COVERED)."""

    grid: JacketGrid
    label: np.ndarray  # (n_s, n_phi) int
    labels: tuple[str, ...]

    @property
    def covered(self) -> np.ndarray:
        return self.label == 0

    @property
    def area_m2(self) -> float:
        return float(self.grid.area.sum())

    @property
    def covered_area_m2(self) -> float:
        return float(self.grid.area[self.covered].sum())

    @property
    def fraction(self) -> float:
        """Covered jacket area over jacket area."""
        return self.covered_area_m2 / self.area_m2

    def area_by_label(self) -> dict[str, float]:
        """Jacket area (m²) under each label that occurs."""
        sums = np.bincount(self.label.ravel(), self.grid.area.ravel(), len(self.labels))
        return {name: float(a) for name, a in zip(self.labels, sums, strict=True) if a > 0.0}


@dataclass(frozen=True)
class Coverage:
    """Coverage of every jacket: per cable, and area-weighted over all of them."""

    cables: dict[str, CableCoverage]
    labels: tuple[str, ...]

    @property
    def per_cable(self) -> dict[str, float]:
        return {cid: c.fraction for cid, c in self.cables.items()}

    @property
    def total(self) -> float:
        """Σ covered area / Σ jacket area over all cables."""
        area = sum(c.area_m2 for c in self.cables.values())
        return sum(c.covered_area_m2 for c in self.cables.values()) / area

    def area_by_label(self) -> dict[str, float]:
        """Jacket area (m²) under each label, summed over the cables."""
        out: dict[str, float] = {}
        for c in self.cables.values():
            for name, a in c.area_by_label().items():
                out[name] = out.get(name, 0.0) + a
        return out


def _check_ids(known: Mapping[str, Viewpoint], reached: set[str], reasons: Mapping[str, str],
               probe_axes: Mapping[str, np.ndarray]) -> None:
    """Every id names a viewpoint; reasons go with unreached ones only, actual axes with reached."""
    for what, ids in (("reached", reached), ("reasons", reasons), ("probe_axes", probe_axes)):
        if unknown := sorted(set(ids) - known.keys()):
            raise UserInputError(f"{what}: no viewpoint {unknown[0]!r} ({len(unknown)} unknown ids)")
    if both := sorted(reached & reasons.keys()):
        raise UserInputError(f"viewpoint {both[0]!r} is reached and has a reason for not being")
    if stray := sorted(probe_axes.keys() - reached):
        raise UserInputError(f"probe_axes: viewpoint {stray[0]!r} is not reached")


def _centres(vps: Sequence[Viewpoint], axes: Mapping[str, np.ndarray] | None) -> tuple[np.ndarray, ...]:
    """(s, φ, radius) arrays of the footprints: at the actual axes' feet, or nominal (axes None)."""
    feet = [footprint_centre(vp, None if axes is None else axes.get(vp.id)) for vp in vps]
    radius = [vp.footprint.radius_m for vp in vps if vp.footprint is not None]
    s, phi = (np.array([f[i] for f in feet], dtype=float) for i in (0, 1))
    return s, phi, np.array(radius, dtype=float)


def _cable_coverage(grid: JacketGrid, vps: Sequence[Viewpoint], reached: set[str],
                    probe_axes: Mapping[str, np.ndarray], codes: np.ndarray,
                    labels: tuple[str, ...]) -> CableCoverage:
    """Cover the cells of the reached viewpoints' actual footprints; label the rest by the reason
    (`codes[k]` of viewpoint k) of the nearest nominal footprint that holds them, else OUTSIDE."""
    hit = [vp for vp in vps if vp.id in reached]
    dist, _ = nearest_footprint(grid, *_centres(hit, probe_axes))
    _, who = nearest_footprint(grid, *_centres(vps, None))
    label = np.append(codes, labels.index(OUTSIDE))[who]  # who = -1: no footprint holds the cell
    label[np.isfinite(dist)] = 0
    return CableCoverage(grid, label, labels)


def coverage(cables: Iterable[Cable], viewpoints: Sequence[Viewpoint], reached: Iterable[str], *,
             probe_axes: Mapping[str, np.ndarray] | None = None, reasons: Mapping[str, str] | None = None,
             grid: GridParams | None = None) -> Coverage:
    """Coverage of `cables` by the reached viewpoints (ids) among `viewpoints` (module docstring).

    probe_axes: the actual probe axis of a reached viewpoint where it is not the nominal approach
    (its footprint follows the axis); reasons: why an unreached viewpoint is not reached.
    """
    axes, why, hit = dict(probe_axes or {}), dict(reasons or {}), set(reached)
    known = {vp.id: vp for vp in viewpoints}
    if len(known) != len(viewpoints):
        raise UserInputError("viewpoint ids must be unique")
    _check_ids(known, hit, why, axes)
    labels = BASE_LABELS + tuple(sorted(set(why.values()) - set(BASE_LABELS)))
    by_cable: dict[str, list[Viewpoint]] = {}
    for vp in viewpoints:
        by_cable.setdefault(vp.cable, []).append(vp)
    cables = list(cables)
    if stray := sorted(by_cable.keys() - {c.id for c in cables}):
        raise UserInputError(f"viewpoints on cable {stray[0]!r}, which is not among the cables")
    out = {}
    for cable in cables:
        vps = by_cable.get(cable.id, [])
        codes = np.array([labels.index(TILTED if vp.id in hit else why.get(vp.id, NOT_REACHED))
                          for vp in vps], dtype=int)
        out[cable.id] = _cable_coverage(jacket_grid(cable, grid), vps, hit, axes, codes, labels)
    return Coverage(out, labels)
