"""Circle finding and fitting in cross-sections of a cable scan: the geometry under `extract.py`.

Three tools, each for one job:

- `CircleVote`: where the circles are in one slab of the tunnel (2-D points across it). Each
  occupied pixel votes along its normal for the centres of circles of every radius tried; a
  jacket gives a peak even when only half of it is seen, and walls, racks and floors, being
  straight, spread their votes thin.
- `kasa_fit`: the algebraic circle fit (a linear least-squares problem), a start for the next.
- `fit_circles`: many geometric circle fits at once, min Σ ρ((|q - c| - R)² / f²) with the Cauchy
  loss ρ(z) = ln(1 + z), by iteratively reweighted Gauss-Newton (the weight of a residual e is
  ρ'(e²/f²) = 1/(1 + e²/f²)). The loss descends again for large residuals, so a post or a bracket
  a few centimetres off the jacket stops pulling (soft-L1 still pulls it 7 mm wide). Its fixed
  point is the minimum scipy.optimize.least_squares finds with loss="cauchy", f_scale=f (the
  tests hold them equal); batched in numpy because a
  scan has tens of thousands of cross-sections and one least_squares call each costs a
  millisecond of overhead. A fixed radius turns it into a centre-only fit, which a half-seen
  jacket determines far better than centre and radius together. Where the scan records where
  the scanner stood for each point, the residual is taken along the point's ray instead (the
  range residual, `_model`): range noise along the rays biases the distance fit of a one-sided
  arc small.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage


@dataclass(frozen=True)
class CircleFits:
    """Per group: centre (K, 2), radius (K,), robust-fit RMS of the inlier residuals (K,) (m)."""

    centre: np.ndarray
    radius: np.ndarray
    rms_m: np.ndarray
    converged: np.ndarray


def kasa_fit(q: np.ndarray) -> tuple[np.ndarray, float]:
    """Algebraic (Kåsa) circle through 2-D points q (n, 2): x² + y² + D x + E y + F = 0."""
    a = np.column_stack([q, np.ones(len(q))])
    b = -(q * q).sum(axis=1)
    (d, e, f), *_ = np.linalg.lstsq(a, b, rcond=None)
    centre = np.array([-d / 2, -e / 2])
    return centre, float(math.sqrt(max(centre @ centre - f, 0.0)))


def fit_circles(q: np.ndarray, group: np.ndarray, centre0: np.ndarray, radius0: np.ndarray,
                loss_scale_m: float, fixed_radius: np.ndarray | None = None,
                iterations: int = 15, origin: np.ndarray | None = None) -> CircleFits:
    """Robust circle fits of K groups at once.

    Args:
        q: (n, 2) points (m), each in the plane of its group.
        group: (n,) group index 0..K-1 of each point.
        centre0, radius0: (K, 2), (K,) starting circles.
        loss_scale_m: Cauchy scale f: residuals well under it count as squares, far above it
            hardly at all, so stray points from brackets and posts pull little.
        fixed_radius: (K,) radii to hold, or None to fit them.
        origin: (n, 2) where the scanner stood for each point, in the same plane (NaN rows:
            not known), or None. A point with an origin is fitted by its range residual, along
            its ray (see `_model`); the others by their distance to the circle.
    """
    k = len(centre0)
    centre = np.array(centre0, dtype=float)
    radius = np.array(radius0 if fixed_radius is None else fixed_radius, dtype=float)
    n_par = 2 if fixed_radius is not None else 3
    lam = np.full(k, 1e-3)
    converged = np.zeros(k, dtype=bool)
    pts = _FitPoints.of(q, group, origin)
    cost = _cost(pts, centre, radius, loss_scale_m, k)
    for _ in range(iterations):
        # Only the groups still moving take part: most converge in a few steps, and their
        # points cost as much as the others' (the fits of a 20 M-point scan took 42 s).
        moving = ~converged[pts.group]
        if not moving.all():
            pts = pts.subset(moving)
        step = _gauss_newton_step(pts, centre, radius, loss_scale_m, k, n_par, lam)
        trial_c = centre + step[:, :2]
        trial_r = radius + step[:, 2] if n_par == 3 else radius
        trial = _cost(pts, trial_c, trial_r, loss_scale_m, k)
        better = (trial <= cost) & ~converged
        # Levenberg-Marquardt damping per group: a step that raises the cost is refused
        centre[better], radius[better] = trial_c[better], trial_r[better]
        small = np.abs(step).max(axis=1) < 1e-6
        converged |= better & small
        cost = np.where(better, trial, cost)
        lam = np.where(better, np.maximum(lam / 3, 1e-9), lam * 4)
        if converged.all():
            break
    res = np.linalg.norm(q - centre[group], axis=1) - radius[group]
    inlier = np.abs(res) <= 3 * loss_scale_m
    count = np.bincount(group[inlier], minlength=k)
    rms = np.sqrt(np.bincount(group[inlier], res[inlier] ** 2, k) / np.maximum(count, 1))
    return CircleFits(centre, np.abs(radius), rms, converged)


# The least cosine of incidence a range residual is scaled by: at grazing incidence a ray's
# range says little about where the jacket is, and past it the ray misses the circle.
MIN_INCIDENCE_COS = 0.3


@dataclass(frozen=True)
class _FitPoints:
    """The points of a batch of fits as contiguous columns, with what their rays give: the
    unit direction u from the origin o, the range measured L, and the factor a geometric
    residual is scaled by (1 / MIN_INCIDENCE_COS where the origin is known, else 1)."""

    x: np.ndarray
    y: np.ndarray
    group: np.ndarray
    ray: tuple[np.ndarray, ...] | None = None  # ox, oy, ux, uy, L, geometric scale

    @staticmethod
    def of(q: np.ndarray, group: np.ndarray, origin: np.ndarray | None) -> _FitPoints:
        x, y = (np.ascontiguousarray(q[:, i], dtype=float) for i in range(2))
        if origin is None or not np.isfinite(origin).any():
            return _FitPoints(x, y, np.asarray(group))
        ox, oy = (np.ascontiguousarray(origin[:, i], dtype=float) for i in range(2))
        ux, uy = x - ox, y - oy
        rng = np.maximum(np.hypot(ux, uy), 1e-12)
        geo_scale = np.where(np.isfinite(rng), 1.0 / MIN_INCIDENCE_COS, 1.0)
        return _FitPoints(x, y, np.asarray(group), (ox, oy, ux / rng, uy / rng, rng, geo_scale))

    def subset(self, keep: np.ndarray) -> _FitPoints:
        ray = None if self.ray is None else tuple(a[keep] for a in self.ray)
        return _FitPoints(self.x[keep], self.y[keep], self.group[keep], ray)


Jacobian = tuple[np.ndarray, np.ndarray, np.ndarray]


def _model(pts: _FitPoints, centre: np.ndarray, radius: np.ndarray, jacobian: bool = True
           ) -> tuple[np.ndarray, Jacobian | None]:
    """Each point's residual and (if asked) its derivatives by the circle's cx, cy and R.

    Without an origin the residual is the distance to the circle, rho - R. With one it is the
    range residual t - L: L = |q - o| is the range measured, t the range at which the ray from
    o through q enters the circle.

    A LiDAR's noise lies along its rays, so a jacket seen from one side has points smeared
    along the view direction. Their distances to the true circle are then skewed (a point at
    the limb moves along the surface), and the geometric fit of a short arc follows the skew
    with a smaller circle moved towards the scanner: on the shield scan at 1 cm range noise,
    the wall-side phases (seen over about 100°) came out 4-5 mm small. The range residual is
    the maximum-likelihood one for that noise.

    t = -b - sqrt(disc), disc = b² - |o - c|² + R², b = u·(o - c). With h the entry point and
    cos i = sqrt(disc) / R its cosine of incidence, dt/dc = -(h - c) / sqrt(disc) and
    dt/dR = -R / sqrt(disc): the geometric derivatives at h, over cos i. Below MIN_INCIDENCE_COS
    (grazing, or a ray that misses the circle) the point keeps its geometric residual over
    MIN_INCIDENCE_COS, where the two meet to first order.
    """
    g = pts.group
    cx, cy, r = centre[g, 0], centre[g, 1], radius[g]
    dx, dy = pts.x - cx, pts.y - cy
    rho = np.maximum(np.sqrt(dx * dx + dy * dy), 1e-12)
    res = rho - r
    if pts.ray is None:
        return res, ((-dx / rho, -dy / rho, -np.ones_like(rho)) if jacobian else None)
    ox, oy, ux, uy, rng, geo_scale = pts.ray
    ex, ey = ox - cx, oy - cy
    b = ux * ex + uy * ey
    with np.errstate(invalid="ignore"):  # NaN where the ray misses or the origin is unknown
        root = np.sqrt(b * b + r * r - ex * ex - ey * ey)
        on_ray = root >= MIN_INCIDENCE_COS * np.abs(r)
    t = -b - root
    res = np.where(on_ray, t - rng, res * geo_scale)
    if not jacobian:
        return res, None
    with np.errstate(invalid="ignore", divide="ignore"):
        inv_root = 1.0 / root
    geo = geo_scale / rho
    jac = (np.where(on_ray, -(ex + t * ux) * inv_root, -dx * geo),
           np.where(on_ray, -(ey + t * uy) * inv_root, -dy * geo),
           np.where(on_ray, -r * inv_root, -geo_scale))
    return res, jac


def _cost(pts: _FitPoints, centre: np.ndarray, radius: np.ndarray, f: float, k: int) -> np.ndarray:
    res = _model(pts, centre, radius, jacobian=False)[0]
    return np.bincount(pts.group, np.log1p((res / f) ** 2), k)


def _gauss_newton_step(pts: _FitPoints, centre: np.ndarray, radius: np.ndarray, f: float, k: int,
                       n_par: int, lam: np.ndarray) -> np.ndarray:
    """One damped reweighted Gauss-Newton step (K, 3) for every group (zeros for fixed radii,
    and for groups with no points here)."""
    res, jac = _model(pts, centre, radius)
    assert jac is not None
    w = 1.0 / (1 + (res / f) ** 2)
    group = pts.group
    jtj = np.empty((k, n_par, n_par))
    jtr = np.empty((k, n_par))
    for i in range(n_par):
        wj = w * jac[i]
        jtr[:, i] = np.bincount(group, wj * res, k)
        for j in range(i, n_par):
            jtj[:, i, j] = jtj[:, j, i] = np.bincount(group, wj * jac[j], k)
    diag = np.einsum("kii->ki", jtj)
    # groups with too few points for a circle (or none) must still solve: a floor on the diagonal
    jtj[:, range(n_par), range(n_par)] += lam[:, None] * diag + 1e-9
    step = np.zeros((k, 3))
    step[:, :n_par] = -np.linalg.solve(jtj, jtr[..., None])[..., 0]
    return step


# --- the Hough vote ---------------------------------------------------------------------------


@dataclass(frozen=True)
class HoughParams:
    """The circle vote in one slab (m): pixel size, the radii tried, the least score kept."""

    pixel_m: float
    radius_min_m: float
    radius_max_m: float
    min_ring_share: float
    weak_ring_share: float | None = None  # kept below min_ring_share if not the smallest radius


class CircleVote:
    """The Hough vote on a fixed (l, z) pixel grid covering the whole scan.

    Each occupied pixel votes along its normal (the structure tensor's, sign unknown, so both
    ways) for the centre of a circle of each radius tried. A jacket's outline sends its votes
    to one pixel, its centre; a wall, floor or bracket face sends them along a line, thinly.
    The score is the share of a ring's pixels that voted for its centre, less the share of its
    inside that is occupied (a solid jacket hides its inside; structure through the circle
    fills it).
    """

    def __init__(self, lo: np.ndarray, hi: np.ndarray, p: HoughParams) -> None:
        self.p = p
        margin = p.radius_max_m + 2 * p.pixel_m
        self.lo = lo - margin
        self.shape = tuple(int(v) for v in np.ceil((hi - self.lo + margin) / p.pixel_m))
        self.radii = np.arange(p.radius_min_m, p.radius_max_m + 1e-9, p.pixel_m)
        self.ring_px = 2 * math.pi * self.radii / p.pixel_m  # a full outline's votes per radius

    def _normals(self, image: np.ndarray) -> np.ndarray:
        """Unit normal (H, W, 2) of the occupied outline at each pixel (structure tensor)."""
        smooth = ndimage.gaussian_filter(image, 1.0)
        gi, gj = ndimage.sobel(smooth, 0), ndimage.sobel(smooth, 1)
        jii, jij, jjj = (ndimage.gaussian_filter(v, 1.5) for v in (gi * gi, gi * gj, gj * gj))
        theta = 0.5 * np.arctan2(2 * jij, jii - jjj)  # the dominant gradient direction
        return np.stack([np.cos(theta), np.sin(theta)], axis=-1)

    def find(self, lz: np.ndarray) -> np.ndarray:
        """Circles (m, 4): l, z, radius, score, strongest first; a circle centred inside a
        stronger one's jacket is dropped (its inner echo)."""
        p = self.p
        if len(lz) < 8:
            return np.empty((0, 4))
        pix = np.floor((lz - self.lo) / p.pixel_m).astype(np.int64)
        ok = (pix >= 0).all(axis=1) & (pix[:, 0] < self.shape[0]) & (pix[:, 1] < self.shape[1])
        image = np.zeros(self.shape)
        image[pix[ok, 0], pix[ok, 1]] = 1.0
        oi, oj = np.nonzero(image)
        normal = self._normals(image)[oi, oj]
        n_r, (h, w) = len(self.radii), self.shape
        votes = np.zeros((n_r, h * w))
        for k, r in enumerate(self.radii / p.pixel_m):
            for sign in (1.0, -1.0):
                ci = np.rint(oi + sign * r * normal[:, 0]).astype(np.int64)
                cj = np.rint(oj + sign * r * normal[:, 1]).astype(np.int64)
                inside = (ci >= 0) & (ci < h) & (cj >= 0) & (cj < w)
                votes[k] += np.bincount(ci[inside] * w + cj[inside], minlength=h * w)
        score = ndimage.gaussian_filter(votes.reshape(n_r, h, w), (0.0, 0.8, 0.8)) * (2 * math.pi * 0.8**2)
        score /= self.ring_px[:, None, None]
        # a centre's best radius; peaks in the plane only (the fit settles the radius)
        best = score.argmax(axis=0)
        top = np.take_along_axis(score, best[None], axis=0)[0]
        least = p.min_ring_share if p.weak_ring_share is None else min(p.weak_ring_share, p.min_ring_share)
        peak = (top == ndimage.maximum_filter(top, size=5)) & (top >= least)
        i, j = np.nonzero(peak)
        n = best[i, j]
        found = np.column_stack([self.lo[0] + (i + 0.5) * p.pixel_m, self.lo[1] + (j + 0.5) * p.pixel_m,
                                 self.radii[n], top[i, j] - self._inside_share(image, i, j, n)])
        # A weak candidate (a jacket seen over a short thin arc: its outline's pixels are few)
        # counts unless it has the smallest radius tried, where the corners and edges of racks
        # put most of their votes.
        weak = (found[:, 3] >= least) & (found[:, 2] > self.radii[0] + 1e-9)
        found = found[(found[:, 3] >= p.min_ring_share) | weak]
        found = found[np.argsort(-found[:, 3])]
        keep: list[int] = []
        for a in range(len(found)):
            d = np.hypot(*(found[keep, :2] - found[a, :2]).T) if keep else np.empty(0)
            if not (d < 0.7 * np.maximum(found[keep, 2], found[a, 2])).any():
                keep.append(a)
        return found[keep]

    def _inside_share(self, image: np.ndarray, i: np.ndarray, j: np.ndarray, n: np.ndarray) -> np.ndarray:
        """Occupied share of the disc inside each candidate's ring, 1.75 px in from it."""
        out = np.zeros(len(i))
        for k in np.unique(n):
            r_in = max(self.radii[k] / self.p.pixel_m - 1.75, 0.75)
            g = np.arange(-math.floor(r_in), math.floor(r_in) + 1)
            di, dj = (v.ravel() for v in np.meshgrid(g, g, indexing="ij"))
            disc = np.hypot(di, dj) <= r_in
            di, dj = di[disc], dj[disc]
            sel = np.flatnonzero(n == k)
            ii = np.clip(i[sel, None] + di, 0, image.shape[0] - 1)
            jj = np.clip(j[sel, None] + dj, 0, image.shape[1] - 1)
            out[sel] = image[ii, jj].mean(axis=1)
        return out
