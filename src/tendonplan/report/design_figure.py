"""The design study's Pareto plot: coverage against the arm's mass and against its peak tension.

Every design's bound (hollow) and, where the stops stage confirmed it, its confirmed coverage
(filled); the paper arm and the chosen design are marked; the non-dominated confirmed designs
(more coverage for no more mass) are joined by a line.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from tendonplan.analysis.plots import new_figure, save_figure


def pareto_front(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the points no other point beats: higher coverage (y) at no more cost (x)."""
    order = sorted(range(len(points)), key=lambda i: (points[i][0], -points[i][1]))
    front, best = [], -1.0
    for i in order:
        if points[i][1] > best:
            front.append(i)
            best = points[i][1]
    return front


def design_figure(data: dict[str, Any], path: Path) -> Path:
    """Write the Pareto plot of design.json's `data` to `path` (PNG)."""
    rows = data["designs"]
    paper, chosen = data["paper_arm"], data["chosen"]
    fig = new_figure(figsize=(11, 4.5))
    left, right = fig.subplots(1, 2)
    left.scatter([r["mass_kg"] for r in rows], [100 * r["bound"] for r in rows], facecolors="none",
                 edgecolors="#1976d2", label="bound (capability maps)")
    confirmed = [r for r in rows if r["confirmed"] is not None]
    cost = [(r["mass_kg"], 100 * r["confirmed"]) for r in confirmed]
    left.scatter(*zip(*cost, strict=True), color="#2e7d32", label="confirmed (stops stage)") if cost else None
    front = [cost[i] for i in pareto_front(cost)]
    if len(front) > 1:
        left.plot(*zip(*front, strict=True), color="#2e7d32", lw=1)
    left.scatter([paper["mass_kg"]], [100 * paper["confirmed"]], marker="*", s=160, color="#d32f2f",
                 label="paper arm (confirmed)", zorder=3)
    if chosen is not None:
        c = rows[chosen]
        left.scatter([c["mass_kg"]], [100 * c["confirmed"]], marker="D", s=70, facecolors="none",
                     edgecolors="black", label="chosen", zorder=3)
    left.axhline(100 * data["target_coverage"], color="#9e9e9e", ls="--", lw=1, label="target")
    left.set(xlabel="arm mass (kg)", ylabel="jacket coverage (%)", ylim=(0, 100))
    left.legend(fontsize=8, loc="lower right")
    tensions = [(r["peak_tension_n"], 100 * r["confirmed"]) for r in [paper, *confirmed]
                if r["peak_tension_n"] is not None]
    if tensions:
        right.scatter(*zip(*tensions, strict=True), color="#2e7d32")
    right.axhline(100 * data["target_coverage"], color="#9e9e9e", ls="--", lw=1)
    right.set(xlabel="peak cable tension over the reached viewpoints (N)",
              ylabel="confirmed coverage (%)", ylim=(0, 100))
    fig.suptitle(f"design study: {len(rows)} designs, {len(confirmed)} confirmed by the stops stage")
    return save_figure(fig, path)
