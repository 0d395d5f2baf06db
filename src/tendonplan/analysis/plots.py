"""Figures of the analyses (matplotlib Figure objects, Agg rendering, no pyplot), written atomically.

Workspace figures follow the paper's Figure 11: (b) the tip cloud, (c) manipulability heat map,
(d) singular region, (e) the yoz projection with its ellipse and the tunnel section; plus the
tension-feasible workspace the paper does not have. Figure 8 is the cable-length sweep. Large clouds
are drawn from a fixed random subset (`max_points`) so that a figure costs the same at any size.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from tendonplan.analysis.singularity import NOT_SINGULAR, SINGULAR_CLASSES
from tendonplan.config import write_bytes_atomic

if TYPE_CHECKING:
    from tendonplan.analysis.statics_sweep import StaticsSweep
    from tendonplan.analysis.workspace import WorkspaceResult

MAX_POINTS = 60_000
DPI = 120


def new_figure(layout: str | None = "constrained", **kwargs: object) -> Figure:
    """A Figure on an Agg canvas (no pyplot state: safe in any process or thread); `layout`
    None for a figure that sets its own margins (constrained layout measures every text)."""
    fig = Figure(layout=layout, **kwargs)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, path: Path) -> Path:
    return write_bytes_atomic(path, png_bytes(fig))


def png_bytes(fig: Figure) -> bytes:
    """The figure as PNG, what `save_figure` writes."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=DPI)
    return buffer.getvalue()


def _subset(n: int, max_points: int) -> np.ndarray:
    if n <= max_points:
        return np.arange(n)
    return np.sort(np.random.default_rng(0).choice(n, max_points, replace=False))


def _views(title: str) -> tuple[Figure, np.ndarray]:
    fig = new_figure(figsize=(12, 5))
    axes = fig.subplots(1, 2)
    fig.suptitle(title)
    for ax, (u, v) in zip(axes, (("y", "z"), ("x", "z")), strict=True):
        ax.set_xlabel(f"{u} (m, base frame)")
        ax.set_ylabel(f"{v} (m)")
        ax.set_aspect("equal")
    return fig, axes


def workspace_figures(result: WorkspaceResult, out_dir: Path, max_points: int = MAX_POINTS) -> list[Path]:
    """Write Figure 11 (b-e) style PNGs and the tension-feasibility map; returns the paths."""
    s = result.samples
    acc = np.flatnonzero(s.accepted)
    idx = acc[_subset(len(acc), max_points)]
    tip = s.tip_base[idx]
    paths = []

    fig = new_figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    ax.scatter(tip[:, 0], tip[:, 1], tip[:, 2], s=0.3, c=tip[:, 2], cmap="viridis")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(f"Workspace point cloud ({len(acc)} accepted of {len(s.q)} samples)")
    paths.append(save_figure(fig, out_dir / "fig11b_workspace_cloud.png"))

    fig, axes = _views("Manipulability w = sqrt(det J Jᵀ) (Figure 11c)")
    order = np.argsort(s.manipulability[idx])  # draw high w last so it is visible
    for ax, (i, j) in zip(axes, ((1, 2), (0, 2)), strict=True):
        sc = ax.scatter(tip[order, i], tip[order, j], s=0.5, c=s.manipulability[idx][order], cmap="jet")
    fig.colorbar(sc, ax=axes, label="w (m³/rad³)")
    paths.append(save_figure(fig, out_dir / "fig11c_manipulability.png"))

    fig, axes = _views(f"Singular region σmin < {result.params.singularity.sigma_min_threshold:g} "
                       "(Figure 11d)")
    cls = s.singular_class[idx]
    colours = {"stretched": "red", "shoulder_axes_aligned": "darkorange",
               "wrist_axes_aligned": "magenta", "other": "black"}
    for ax, (i, j) in zip(axes, ((1, 2), (0, 2)), strict=True):
        regular = cls == NOT_SINGULAR
        ax.scatter(tip[regular, i], tip[regular, j], s=0.3, c="lightsteelblue", label="regular")
        for k, label in enumerate(SINGULAR_CLASSES):
            hit = cls == k
            if hit.any():
                ax.scatter(tip[hit, i], tip[hit, j], s=0.8, c=colours[label], label=label)
    axes[0].legend(loc="lower left", markerscale=8, fontsize=8)
    paths.append(save_figure(fig, out_dir / "fig11d_singular.png"))

    fig = new_figure(figsize=(8, 6.5))
    ax = fig.subplots()
    sec = result.params.section
    # World y, z from the base origin: the view along the tunnel, where the section is.
    rel = s.tip_world[idx] - result.mount_pose[:3, 3]
    ax.scatter(rel[:, 1], rel[:, 2], s=0.3, c="tab:blue", alpha=0.4, label="tip projection")
    if result.base_aligned and result.ellipse is not None:  # fitted in the base yoz plane
        e = result.ellipse.boundary()
        ax.plot(e[:, 0], e[:, 1], "r-", label=f"min-area ellipse {result.ellipse.minor_axis:.2f} m x "
                f"{result.ellipse.major_axis:.2f} m")
    y0, z0 = -sec.base_lateral_m - 0.5 * sec.width_m, -sec.base_height_m
    ax.add_patch(Rectangle((y0, z0), sec.width_m, sec.height_m, fill=False, ec="k", lw=1.5,
                               label=f"tunnel section {sec.width_m} m x {sec.height_m} m "
                                     f"(covered {100 * result.coverage.fraction:.1f}%)"))
    ax.set_aspect("equal")
    ax.set_xlabel("world y from the base (m)")
    ax.set_ylabel("world z from the base (m)")
    ax.set_title(f"yoz projection of the workspace (Figure 11e), mount {result.mount}")
    ax.legend(loc="lower left", fontsize=8, markerscale=8)
    paths.append(save_figure(fig, out_dir / "fig11e_yoz_projection.png"))

    if not result.has_cables:
        return paths
    fig, axes = _views("Tension-feasible workspace under gravity: fraction of samples per cell")
    # Binned fraction, not overplotted points: red over green would hide where both occur.
    every = s.tip_base[acc]
    ok = s.tension_feasible[acc].astype(float)
    for ax, (i, j) in zip(axes, ((1, 2), (0, 2)), strict=True):
        hb = ax.hexbin(every[:, i], every[:, j], C=ok, reduce_C_function=np.mean, gridsize=45,
                       cmap="RdYlGn", vmin=0.0, vmax=1.0, mincnt=3)
    fig.colorbar(hb, ax=axes, label="tension-feasible fraction")
    paths.append(save_figure(fig, out_dir / "tension_feasible.png"))
    return paths


def cable_stretch_figure(sweep: StaticsSweep, out_dir: Path) -> Path:
    """Figure 8: change of each cable's length (mm) against the end load (kg)."""
    fig = new_figure(figsize=(8, 5))
    ax = fig.subplots()
    for i, name in enumerate(sweep.cable_names):
        ax.plot(sweep.loads_kg, 1000.0 * sweep.delta_length_m[:, i], marker="o", ms=3, label=name)
    ax.set_xlabel("end load m (kg)")
    ax.set_ylabel("ΔL = ΔT / k (mm)")
    ax.set_title(f"Cable length change against end load (Figure 8), k = {sweep.stiffness_n_per_m:g} N/m, "
                 f"q = {np.round(np.degrees(sweep.q), 1).tolist()} deg", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(ncol=5, fontsize=8)
    return save_figure(fig, out_dir / "fig8_cable_stretch.png")
