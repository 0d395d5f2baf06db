"""Figures of a timed trajectory: the cable-length profiles, the cable speeds against their limit
and the tensions against their box (PNG, Agg, written atomically or returned as bytes, which is
how a Dask worker that planned the route sends them back).

Every stop of a job draws all three, so they are drawn cheaply: fixed margins instead of the
constrained layout, and the legend beside the axes, where it hides no curve, instead of
matplotlib's "best" place, which tests every vertex of every curve."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from tendonplan.analysis.plots import new_figure, png_bytes
from tendonplan.config import write_bytes_atomic
from tendonplan.report.trajectory import Trajectory

TRAJECTORY_FIGURES = ("cable_lengths.png", "cable_speeds.png", "tensions.png")


def trajectory_figures(traj: Trajectory, limits: dict[str, float], out_dir: Path) -> list[Path]:
    """cable_lengths.png, cable_speeds.png and tensions.png in `out_dir`; none without cables."""
    return [write_bytes_atomic(out_dir / name, data)
            for name, data in trajectory_figure_bytes(traj, limits).items()]


def trajectory_figure_bytes(traj: Trajectory, limits: dict[str, float]) -> dict[str, bytes]:
    """The figures of `trajectory_figures` as PNG bytes by file name; none without cables."""
    if traj.n_cables == 0:
        return {}
    t = traj.t_s
    names = [f"L{i + 1}" for i in range(traj.n_cables)]
    fig, ax = _axes()
    for name, L, Lcmd in zip(names, traj.cable_lengths_m.T, traj.motor_lengths_m.T, strict=True):
        line, = ax.plot(t, L, label=name)
        ax.plot(t, Lcmd, ls=":", color=line.get_color())
    ax.set(xlabel="t (s)", ylabel="length (m)",
           title="cable lengths L (solid) and motor commands L − T/k (dotted)")
    _legend(ax)
    lengths, speeds, tensions = TRAJECTORY_FIGURES
    return {lengths: png_bytes(fig),
            speeds: _against_limits(t, traj.cable_speeds_m_s, names, -limits["cable_speed_m_s"],
                                    limits["cable_speed_m_s"], "cable speed dL/dt (m/s)"),
            tensions: _against_limits(t, traj.tensions_n, names, limits["tension_min_n"],
                                      limits["tension_max_n"], "tension T (N)")}


def _against_limits(t: np.ndarray, values: np.ndarray, names: list[str], low: float, high: float,
                    label: str) -> bytes:
    fig, ax = _axes()
    for name, v in zip(names, values.T, strict=True):
        ax.plot(t, v, label=name)
    for bound in (low, high):
        ax.axhline(bound, color="k", ls="--", lw=1)
    ax.set(xlabel="t (s)", ylabel=label, title=f"{label} against its limits (dashed)")
    _legend(ax)
    return png_bytes(fig)


def _axes() -> tuple[Figure, Axes]:
    """One axes of a 10 × 5 in figure with room on the right for the legend (module docstring)."""
    fig = new_figure(layout=None, figsize=(10, 5))
    fig.subplots_adjust(left=0.08, right=0.9, bottom=0.1, top=0.93)
    return fig, fig.subplots()


def _legend(ax: Axes) -> None:
    ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize="small", frameon=False)
