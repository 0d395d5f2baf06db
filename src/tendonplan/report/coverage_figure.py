"""The coverage picture: every jacket unrolled (axial position × angle), each cell coloured by
"covered" or by the reason it is not (PNG, Agg, written atomically)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.colors import ListedColormap
from matplotlib.patches import Patch

from tendonplan.analysis.plots import new_figure, save_figure
from tendonplan.plan.coverage import COVERED, Coverage

COVERED_COLOUR = "#2e7d32"
# Failure colours in a fixed order, so a label keeps its colour from run to run.
PALETTE = ("#d32f2f", "#f57c00", "#fbc02d", "#7b1fa2", "#1976d2", "#5d4037", "#c2185b", "#0097a7",
           "#9e9e9e", "#455a64", "#afb42b", "#e64a19")


def _colours(labels: tuple[str, ...]) -> list[str]:
    out, k = [], 0
    for name in labels:
        if name == COVERED:
            out.append(COVERED_COLOUR)
        else:
            out.append(PALETTE[k % len(PALETTE)])
            k += 1
    return out


def coverage_figure(cov: Coverage, path: Path, title: str = "jacket coverage") -> Path:
    """One strip per cable: s (m) along x, φ (deg, 0 = the cable's side facing -y for a run
    along +x, 90 = underneath) along y; a legend with each label's share of the jacket area."""
    cables = list(cov.cables.values())
    fig = new_figure(figsize=(11, 1.6 + 0.9 * len(cables)))
    axes = np.atleast_1d(fig.subplots(len(cables), 1, sharex=True, squeeze=False)[:, 0])
    cmap = ListedColormap(_colours(cov.labels))
    for ax, c in zip(axes, cables, strict=True):
        g = c.grid
        ax.imshow(c.label.T, origin="lower", aspect="auto", cmap=cmap, vmin=-0.5,
                  vmax=len(cov.labels) - 0.5, interpolation="nearest",
                  extent=(0.0, float(g.s[-1] + g.ds / 2), 0.0, 360.0))
        ax.set_yticks([0, 90, 180, 270, 360])
        ax.set_ylabel(f"{c.grid.cable}\n{100 * c.fraction:.0f}%", rotation=0, ha="right", va="center",
                      fontsize="small")
        ax.tick_params(labelsize="x-small")
    axes[-1].set_xlabel("s along the cable (m); rows: angle around the jacket (deg)")
    area = cov.area_by_label()
    total = sum(area.values())
    handles = [Patch(color=col, label=f"{name}: {100 * area[name] / total:.1f}%")
               for name, col in zip(cov.labels, _colours(cov.labels), strict=True) if area.get(name)]
    fig.legend(handles=handles, loc="outside upper center", ncol=min(3, max(1, len(handles))),
               fontsize="small", frameon=False)
    # Above the first strip, below the legend: a figure title would sit on the outside legend.
    axes[0].set_title(f"{title}: {100 * cov.total:.1f}% of {total:.3g} m²", fontsize="medium")
    return save_figure(fig, path)
