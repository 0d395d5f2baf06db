"""A timed trajectory as the controller takes it: a CSV of samples and a JSON of metadata beside it.

The CSV has one row per sample (the control rate) and exactly these columns, in SI units:

    t                     s
    q1..qn                rad (or m, a prismatic coordinate): the robot's coordinates
    dq1..dqn              rad/s
    L1..Lm                m, the geometric cable lengths L(q)
    dL1..dLm              m/s, L̇ = J_L(q) q̇
    T1..Tm                N, the tensions that hold the arm (the max-margin distribution)
    Lcmd1..Lcmdm          m, the motor command L − T/k (the cable stretched by its tension)

The JSON (same stem, `.json`) records what made it: the robot (paper-arm parameters or URDF,
routing, tip frame, locked joints), the scene and carrier pose, the preset's tables, the limits
used, the coordinate and cable names, and the versions of tendonplan and its dependencies.
`read_trajectory` reads both back; a row count, a column set or a number that does not parse is
refused with the file, the line and the column named.
"""

from __future__ import annotations

import csv
import importlib.metadata
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tendonplan.config import atomic_path, write_text_atomic
from tendonplan.errors import UserInputError

FORMAT = "tendonplan-trajectory/1"
VERSIONED = ("tendonplan", "numpy", "pin", "coal", "casadi", "ompl", "toppra")


class TrajectoryFileError(UserInputError):
    """A trajectory file that cannot be read as one: the message names the file, line, column."""


@dataclass
class Trajectory:
    """Samples of a timed motion (arrays (N, ·), SI units as in the module docstring)."""

    t_s: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    cable_lengths_m: np.ndarray
    cable_speeds_m_s: np.ndarray
    tensions_n: np.ndarray
    motor_lengths_m: np.ndarray
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def n_coordinates(self) -> int:
        return self.q.shape[1]

    @property
    def n_cables(self) -> int:
        return self.cable_lengths_m.shape[1]

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])

    def columns(self) -> list[str]:
        return trajectory_columns(self.n_coordinates, self.n_cables)

    def table(self) -> np.ndarray:
        """The CSV's numbers, (N, columns)."""
        return np.column_stack([self.t_s, self.q, self.dq, self.cable_lengths_m,
                                self.cable_speeds_m_s, self.tensions_n, self.motor_lengths_m])


def trajectory_columns(n: int, m: int) -> list[str]:
    """The CSV header for n coordinates and m cables."""
    def group(prefix: str, k: int) -> list[str]:
        return [f"{prefix}{i}" for i in range(1, k + 1)]

    return ["t", *group("q", n), *group("dq", n), *group("L", m), *group("dL", m), *group("T", m),
            *group("Lcmd", m)]


def versions() -> dict[str, str]:
    """The installed versions of tendonplan and the libraries that shape a trajectory."""
    out = {}
    for name in VERSIONED:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def write_trajectory(traj: Trajectory, csv_path: str | Path) -> tuple[Path, Path]:
    """Write the CSV (full float precision, so a round trip is exact) and its JSON beside it."""
    csv_path = Path(csv_path)
    with atomic_path(csv_path) as tmp, tmp.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh)
        writer.writerow(traj.columns())
        for row in traj.table():
            writer.writerow([repr(float(v)) for v in row])
    meta = {"format": FORMAT, "csv": csv_path.name, "samples": len(traj.t_s),
            "coordinates": traj.n_coordinates, "cables": traj.n_cables,
            "duration_s": traj.duration_s, "versions": versions(), **traj.metadata}
    json_path = write_text_atomic(csv_path.with_suffix(".json"), json.dumps(meta, indent=2) + "\n")
    return csv_path, json_path


def read_trajectory(csv_path: str | Path) -> Trajectory:
    """A trajectory from its CSV and, when it lies beside it, its JSON metadata."""
    csv_path = Path(csv_path)
    try:
        text = csv_path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise TrajectoryFileError(f"{csv_path}: file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise TrajectoryFileError(f"{csv_path}: cannot read as UTF-8 text ({exc})") from None
    rows = list(csv.reader(text.splitlines()))
    if not rows:
        raise TrajectoryFileError(f"{csv_path}: empty; a trajectory CSV starts with its header")
    header = [h.strip() for h in rows[0]]
    n, m = _counts(csv_path, header)
    data = _numbers(csv_path, rows[1:], len(header))
    if len(data) < 2:
        raise TrajectoryFileError(f"{csv_path}: {len(data)} sample(s); a trajectory needs at least 2")
    t = data[:, 0]
    if not np.all(np.diff(t) > 0):
        k = int(np.argmax(~(np.diff(t) > 0))) + 3  # file line of the first non-increasing time
        raise TrajectoryFileError(f"{csv_path}: line {k}: t must increase, got {t[k - 2]!r}")
    cut = np.cumsum([1, n, n, m, m, m])
    _, q, dq, L, dL, T, Lcmd = np.split(data, cut, axis=1)
    return Trajectory(t, q, dq, L, dL, T, Lcmd, _metadata(csv_path))


def _counts(path: Path, header: list[str]) -> tuple[int, int]:
    """n and m from a header that must be exactly trajectory_columns(n, m)."""
    n = sum(1 for h in header if h.startswith("q") and h[1:].isdigit())
    m = sum(1 for h in header if h.startswith("L") and h[1:].isdigit())
    expected = trajectory_columns(n, m)
    if header != expected:
        missing = [c for c in expected if c not in header]
        extra = [c for c in header if c not in expected]
        detail = (f"missing {', '.join(missing[:5])}" if missing else
                  f"unexpected {', '.join(extra[:5])}" if extra else "columns out of order")
        raise TrajectoryFileError(f"{path}: line 1: not a trajectory header ({detail}); expected "
                                  f"t, q1..q{n}, dq1..dq{n}, L1..L{m}, dL1..dL{m}, T1..T{m}, "
                                  f"Lcmd1..Lcmd{m}")
    if n == 0:
        raise TrajectoryFileError(f"{path}: line 1: no coordinate columns q1..qn")
    return n, m


def _numbers(path: Path, rows: list[list[str]], width: int) -> np.ndarray:
    out = np.empty((len(rows), width))
    for i, row in enumerate(rows):
        if len(row) != width:
            raise TrajectoryFileError(f"{path}: line {i + 2}: {len(row)} cells, the header has {width}")
        for j, cell in enumerate(row):
            try:
                out[i, j] = float(cell)
            except ValueError:
                raise TrajectoryFileError(f"{path}: line {i + 2}, column {j + 1}: {cell!r} is not a "
                                          "number") from None
            if not math.isfinite(out[i, j]):
                raise TrajectoryFileError(f"{path}: line {i + 2}, column {j + 1}: {cell!r} is not finite")
    return out


def _metadata(csv_path: Path) -> dict[str, Any]:
    path = csv_path.with_suffix(".json")
    if not path.is_file():
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise TrajectoryFileError(f"{path}: not readable JSON ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise TrajectoryFileError(f"{path}: not a tendonplan trajectory's metadata (format {FORMAT})")
    return {k: v for k, v in data.items()
            if k not in ("format", "csv", "samples", "coordinates", "cables", "duration_s")}
