"""Figures of a timed trajectory: the cable-length profiles, the cable speeds against their limit
and the tensions against their box (PNG, Agg, written atomically)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tendonplan.analysis.plots import new_figure, save_figure
from tendonplan.report.trajectory import Trajectory


def trajectory_figures(traj: Trajectory, limits: dict[str, float], out_dir: Path) -> list[Path]:
    """cable_lengths.png, cable_speeds.png and tensions.png in `out_dir`; none without cables."""
    if traj.n_cables == 0:
        return []
    t = traj.t_s
    names = [f"L{i + 1}" for i in range(traj.n_cables)]
    paths = []
    fig = new_figure(figsize=(10, 5))
    ax = fig.subplots()
    for name, L, Lcmd in zip(names, traj.cable_lengths_m.T, traj.motor_lengths_m.T, strict=True):
        line, = ax.plot(t, L, label=name)
        ax.plot(t, Lcmd, ls=":", color=line.get_color())
    ax.set(xlabel="t (s)", ylabel="length (m)",
           title="cable lengths L (solid) and motor commands L − T/k (dotted)")
    ax.legend(ncol=5, fontsize="small")
    paths.append(save_figure(fig, out_dir / "cable_lengths.png"))
    paths.append(_against_limits(t, traj.cable_speeds_m_s, names, -limits["cable_speed_m_s"],
                                 limits["cable_speed_m_s"], "cable speed dL/dt (m/s)",
                                 out_dir / "cable_speeds.png"))
    paths.append(_against_limits(t, traj.tensions_n, names, limits["tension_min_n"],
                                 limits["tension_max_n"], "tension T (N)", out_dir / "tensions.png"))
    return paths


def _against_limits(t: np.ndarray, values: np.ndarray, names: list[str], low: float, high: float,
                    label: str, path: Path) -> Path:
    fig = new_figure(figsize=(10, 5))
    ax = fig.subplots()
    for name, v in zip(names, values.T, strict=True):
        ax.plot(t, v, label=name)
    for bound in (low, high):
        ax.axhline(bound, color="k", ls="--", lw=1)
    ax.set(xlabel="t (s)", ylabel=label, title=f"{label} against its limits (dashed)")
    ax.legend(ncol=5, fontsize="small")
    return save_figure(fig, path)
