"""The jacket-area cover of the stop selection: the selection grid, and the exact cover of the stops.

`CoverGrid` holds every jacket's selection grid (plan/coverage.py) as one array of cells: each
viewpoint's nominal footprint cells, its weight w_v (the area of its footprint shared out among the
footprints that overlap it), and which viewpoints a cover still needs. The greedy of
plan/stops.py (`StopSelector`) covers those cells one stop at a time; `prune_stops` then drops the
chosen stops whose covered cells the others cover too, by an exact cover ILP (HiGHS via
scipy.optimize.milp) when there are few enough, else one by one.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np

from tendonplan.plan.coverage import GridParams, JacketGrid, footprint_cells, footprint_centre, jacket_grid
from tendonplan.plan.targets import Viewpoint
from tendonplan.scene.cables import Cable

if TYPE_CHECKING:
    from tendonplan.plan.stops import StopSelector


class CoverGrid:
    """Every jacket's selection grid as one array of cells: areas, and each viewpoint's cells."""

    def __init__(self, cables: Sequence[Cable], viewpoints: Sequence[Viewpoint], grid: GridParams) -> None:
        self.grids: dict[str, JacketGrid] = {c.id: jacket_grid(c, grid) for c in cables}
        self.offset: dict[str, int] = {}
        total = 0
        for cid, g in self.grids.items():
            self.offset[cid] = total
            total += g.s.size * g.phi.size
        self.area = np.concatenate([g.area.ravel() for g in self.grids.values()])
        self.nominal = self._nominal_cells(viewpoints)
        hits = np.bincount(np.concatenate(self.nominal), minlength=total) if self.nominal else np.zeros(0)
        share = np.divide(self.area, hits, out=np.zeros_like(self.area), where=hits > 0)
        self.weight = np.array([share[c].sum() for c in self.nominal])
        sizes = [len(c) for c in self.nominal]
        self._flat_nominal = np.concatenate(self.nominal) if self.nominal else np.zeros(0, dtype=int)
        self._nominal_owner = np.repeat(np.arange(len(sizes)), sizes)

    def needed(self, covered: np.ndarray) -> np.ndarray:
        """(V,) whether each viewpoint's nominal footprint has a cell `covered` lacks."""
        open_cells = np.bincount(self._nominal_owner, weights=~covered[self._flat_nominal],
                                 minlength=len(self.nominal))
        return open_cells > 0

    def _nominal_cells(self, viewpoints: Sequence[Viewpoint]) -> list[np.ndarray]:
        """Each viewpoint's nominal footprint cells, one batched query per cable."""
        out: list[np.ndarray] = [np.zeros(0, dtype=int)] * len(viewpoints)
        by_cable: dict[str, list[int]] = {}
        for i, vp in enumerate(viewpoints):
            by_cable.setdefault(vp.cable, []).append(i)
        for cid, idx in by_cable.items():
            feet = [self.vps_foot(viewpoints[i]) for i in idx]
            s, phi, r = (np.array([f[j] for f in feet]) for j in range(3))
            flat, _, k = footprint_cells(self.grids[cid], s, phi, r)
            order = np.argsort(k, kind="stable")
            bounds = np.searchsorted(k[order], np.arange(1, len(idx)))
            parts = np.split(flat[order] + self.offset[cid], bounds)
            for i, cells in zip(idx, parts, strict=True):
                out[i] = cells
        return out

    @staticmethod
    def vps_foot(vp: Viewpoint) -> tuple[float, float, float]:
        assert vp.footprint is not None
        return vp.footprint.s_m, vp.footprint.phi_rad, vp.footprint.radius_m

    def cells(self, vp: Viewpoint, probe_axis: np.ndarray | None) -> np.ndarray:
        """Global indices of the cells inside the footprint (following the probe axis if given)."""
        g = self.grids[vp.cable]
        s, phi = footprint_centre(vp, probe_axis)
        assert vp.footprint is not None
        flat, _, _ = footprint_cells(g, np.array([s]), np.array([phi]), np.array([vp.footprint.radius_m]))
        return flat + self.offset[vp.cable]


def prune_stops(chosen: list[tuple[int, float, list[int]]], sel: StopSelector,
                ilp_max_stops: int) -> list[int]:
    """The chosen stops that an exact cover still needs: a stop whose covered cells the others
    cover is dropped (an ILP when few enough, else greedily from the smallest gain)."""
    stops = [c for c, _, _ in chosen]
    cover_sets = {c: np.unique(np.concatenate([sel.actual_cells(c, v) for v in
                                               (v for v, r in sel.confirmed[c].items() if r.solved)]))
                  for c in stops}
    need = np.flatnonzero(sel.covered)
    if len(stops) <= ilp_max_stops and len(stops) > 1:
        keep = _exact_cover(stops, cover_sets, need, sel.covered.size)
        if keep is not None:
            return keep
    kept = list(stops)
    for c, _, _ in sorted(chosen, key=lambda t: t[1]):
        others = [cover_sets[o] for o in kept if o != c]
        if not others:
            break
        have = np.zeros(sel.covered.size, dtype=bool)
        have[np.concatenate(others)] = True
        if have[need].all():
            kept.remove(c)
    return kept


def _exact_cover(stops: list[int], cover_sets: Mapping[int, np.ndarray], need: np.ndarray,
                 n_cells: int) -> list[int] | None:
    """Fewest stops covering every needed cell: min Σx s.t. A x ≥ 1, x binary (HiGHS)."""
    from scipy.optimize import Bounds, LinearConstraint, milp

    member = np.zeros((n_cells, len(stops)), dtype=bool)[need] if n_cells * len(stops) < 5e8 else None
    if member is None:
        return None
    index = {cell: i for i, cell in enumerate(need)}
    for j, c in enumerate(stops):
        rows = [index[x] for x in cover_sets[c] if x in index]
        member[rows, j] = True
    rows = np.unique(member, axis=0)  # cells with the same covering stops are one row
    res = milp(np.ones(len(stops)), constraints=LinearConstraint(rows.astype(float), lb=1.0),
               integrality=np.ones(len(stops)), bounds=Bounds(0, 1))
    if res.status != 0 or res.x is None:
        return None
    return [c for c, x in zip(stops, res.x, strict=True) if x > 0.5]
