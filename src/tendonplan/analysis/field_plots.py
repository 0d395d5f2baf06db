"""Figures of the insulation check: a section of the potential through the arm, and the profile
of φ and |E| along it from the probe to the base with the five planes (and the paper's values)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from tendonplan.analysis.plots import new_figure, save_figure

if TYPE_CHECKING:
    from tendonplan.analysis.field import FieldResult

SECTION_PIXELS = 160  # per side of the section grid: 25 600 point locations, about a second


def section_axes(chain_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centre and two in-plane unit axes of the plane that holds the arm's chain best (its two
    principal directions; a straight chain gets its line and the horizontal across it)."""
    centre = chain_m.mean(axis=0)
    _, s, vt = np.linalg.svd(chain_m - centre)
    u = vt[0]
    v = vt[1] if len(s) > 1 and s[1] > 1e-6 * max(s[0], 1e-12) else np.cross(u, [0.0, 0.0, 1.0])
    if np.linalg.norm(v) < 1e-9:  # a vertical straight chain: the world x-z plane
        v = np.array([1.0, 0.0, 0.0])
    v = v - (v @ u) * u
    return centre, u, v / np.linalg.norm(v)


def potential_section(result: FieldResult, directory: Path) -> Path:
    """field_section.png: φ (kV) on the plane through the arm, electrodes blank."""
    chain = result.model.arm.chain_m
    centre, u, v = section_axes(chain)
    half = 0.6 * max(np.ptp(chain @ u), np.ptp(chain @ v), 0.3) + 0.15
    a = np.linspace(-half, half, SECTION_PIXELS)
    A, B = np.meshgrid(a, a)
    pts = centre + A.reshape(-1, 1) * u + B.reshape(-1, 1) * v
    phi, _, tet = result.potential.at(pts)
    phi = np.where(tet >= 0, phi / 1e3, np.nan).reshape(A.shape)
    fig = new_figure(figsize=(6.4, 5.6))
    ax = fig.add_subplot()
    levels = np.linspace(np.nanmin(phi), np.nanmax(phi), 23)
    cs = ax.contourf(A, B, phi, levels=levels, cmap="viridis")
    ax.contour(A, B, phi, levels=levels[::2], colors="k", linewidths=0.3)
    rel = chain - centre
    ax.plot(rel @ u, rel @ v, "w.-", lw=1, label="arm chain (tip → base)")
    ax.set_aspect("equal")
    ax.set_xlabel("along the arm (m)")
    ax.set_ylabel("across (m)")
    ax.set_title(f"potential at {result.voltage_kv:g} kV (section through the arm)")
    ax.legend(loc="lower right", fontsize=7)
    fig.colorbar(cs, ax=ax, label="φ (kV)")
    return save_figure(fig, directory / "field_section.png")


def profile_figure(result: FieldResult, directory: Path) -> Path:
    """field_profile.png: φ (kV) and |E| (kV/m) against the distance from the probe."""
    from tendonplan.analysis.field import PAPER_PLANES_KV, PAPER_VOLTAGE_KV

    prof, planes = result.profile(), result.planes()
    fig = new_figure(figsize=(7.0, 5.6))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    ax1.plot(prof["distance_m"], prof["potential_kv"], "C0-", label="ours, on the chain")
    scale = result.voltage_kv / PAPER_VOLTAGE_KV
    for i, pl in enumerate(planes):
        s = pl["distance_from_probe_m"]
        ax1.vlines(s, pl["potential_kv_min"], pl["potential_kv_max"], colors="C1", lw=4,
                   label="ours, across the planes" if i == 0 else None)
        ax1.annotate(str(i + 1), (s, pl["potential_kv_max"]), textcoords="offset points",
                     xytext=(3, 3), fontsize=8)
        ref = PAPER_PLANES_KV.get(pl["name"])
        if ref is not None:
            ax1.vlines(s, scale * ref[0], scale * ref[1], colors="C3", lw=4,
                       label="paper, planes 1-3" if i == 0 else None)
    ax1.set_ylabel("φ (kV)")
    ax1.legend(fontsize=8)
    ax1.grid(alpha=0.3)
    ax2.semilogy(prof["distance_m"], np.maximum(prof["field_kv_per_m"], 1e-3), "C0-")
    ax2.axhline(result.model.params.air_breakdown_kv_per_m, color="C3", ls="--",
                label="air breakdown")
    ax2.set_xlabel("distance from the probe tip along the arm (m)")
    ax2.set_ylabel("|E| (kV/m)")
    ax2.legend(fontsize=8)
    ax2.grid(alpha=0.3, which="both")
    return save_figure(fig, directory / "field_profile.png")
