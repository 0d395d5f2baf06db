"""The independent checker's vocabulary (plan/check.py): its terms, its own grid and tolerances,
the limits a trajectory must keep, its report, and the violations merged per run."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

from tendonplan.errors import ConfigError, UserInputError


class Term(StrEnum):
    LIMITS = "limits"
    JOINT_SPEED = "joint_speed"
    JOINT_ACCEL = "joint_accel"
    MOTION = "motion"
    CLEARANCE = "clearance"
    SIGMA = "sigma"
    TENSION = "tension"
    EQUILIBRIUM = "equilibrium"
    TENSION_INFEASIBLE = "tension_infeasible"
    CABLE_LENGTH = "cable_length"
    CABLE_SPEED = "cable_speed"
    CABLE_SPEED_RECORD = "cable_speed_record"
    CABLE_ACCEL = "cable_accel"
    MOTOR_COMMAND = "motor_command"


@dataclass(frozen=True)
class CheckParams:
    """The checker's own grid and tolerances (they are rounding allowances, not safety margins)."""

    step_m: float = 0.005  # workspace travel of any link point between two checked states
    equilibrium_tol_nm: float = 1e-3  # residual of the torque balance, N·m (N for a prismatic joint)
    length_tol_m: float = 1e-6  # exported L against L(q)
    speed_tol_m_s: float = 1e-6  # exported dL against L̇
    command_tol_m: float = 1e-9  # exported Lcmd against L − T/k
    fd_step_s: float = 1e-6  # L̇ = (L(q + ε q̇) − L(q − ε q̇)) / 2ε
    limit_tol: float = 1e-9  # slack on every limit, in its own unit: float rounding only

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"CheckParams.{name} must be a finite number > 0, got {value!r}")


LIMIT_KEYS = ("joint_speed_rad_s", "joint_accel_rad_s2", "cable_speed_m_s", "cable_accel_m_s2",
              "tension_min_n", "tension_max_n", "sigma_min", "tension_margin_n")


@dataclass(frozen=True)
class TrajectoryLimits:
    """The limits a trajectory must keep, as its metadata records them (SI units)."""

    joint_speed_rad_s: float
    joint_accel_rad_s2: float
    cable_speed_m_s: float
    cable_accel_m_s2: float
    tension_min_n: float
    tension_max_n: float
    sigma_min: float  # the singular threshold plus its margin
    tension_margin_n: float = 0.0  # the timing stage's margin; the checker holds the hard box
    tip_force_n: tuple[float, float, float] | None = None  # world frame, on the tip
    cable_stiffness_n_per_m: float | None = None

    def __post_init__(self) -> None:
        for name in LIMIT_KEYS:
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0.0:
                raise ConfigError(f"limits.{name} must be a finite number >= 0, got {value!r}")
        for name in ("joint_speed_rad_s", "joint_accel_rad_s2", "cable_speed_m_s", "cable_accel_m_s2"):
            if getattr(self, name) <= 0.0:
                raise ConfigError(f"limits.{name} must be > 0, got {getattr(self, name)!r}")
        if not self.tension_max_n > self.tension_min_n:
            raise ConfigError(f"limits: tension_max_n {self.tension_max_n!r} must be > tension_min_n "
                              f"{self.tension_min_n!r}")
        if self.tip_force_n is not None and (len(self.tip_force_n) != 3
                                             or not all(map(math.isfinite, self.tip_force_n))):
            raise ConfigError(f"tip_force_n must be 3 finite numbers (N) or null, got {self.tip_force_n!r}")
        k = self.cable_stiffness_n_per_m
        if k is not None and not (math.isfinite(k) and k > 0.0):
            raise ConfigError(f"cable_stiffness_n_per_m must be a finite number > 0, got {k!r}")

    @classmethod
    def from_metadata(cls, meta: dict[str, Any], where: str) -> TrajectoryLimits:
        """The limits of a trajectory's JSON: its "limits" table, "tip_force_n" and the stiffness."""
        table = meta.get("limits")
        if not isinstance(table, dict):
            raise UserInputError(f"{where}: no 'limits' table; the checker needs {', '.join(LIMIT_KEYS)}")
        missing = [k for k in LIMIT_KEYS if k not in table]
        if missing:
            raise UserInputError(f"{where}: limits: missing {', '.join(missing)}")
        force = meta.get("tip_force_n")
        try:
            values = {k: recorded_number(table[k], f"limits.{k}") for k in LIMIT_KEYS}
            tip = None if force is None else tuple(recorded_number(v, "tip_force_n") for v in force)
            k = meta.get("cable_stiffness_n_per_m")
            stiffness = None if k is None else recorded_number(k, "cable_stiffness_n_per_m")
            return cls(**values, tip_force_n=tip, cable_stiffness_n_per_m=stiffness)  # type: ignore[arg-type]
        except (ConfigError, TypeError) as exc:
            raise UserInputError(f"{where}: {exc}") from None


def recorded_number(value: Any, name: str) -> float:
    """A number read from a trajectory's metadata (a bool is not one), else a ConfigError naming it."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{name} must be a number, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class Violation:
    """One run of states failing a term: its worst state's time and value, the limit it broke."""

    t_s: float
    term: str
    value: float
    limit: float
    unit: str
    detail: str = ""

    def to_json(self) -> dict[str, Any]:
        return {"t_s": self.t_s, "term": self.term, "value": _finite(self.value),
                "limit": _finite(self.limit), "unit": self.unit, "detail": self.detail}


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


@dataclass(frozen=True)
class CheckReport:
    """Every violation (empty when safe), how many samples and how many states were checked."""

    violations: list[Violation]
    samples: int
    states_checked: int
    critical_states: int = 0  # states between samples where a minor of the balance vanishes

    @property
    def ok(self) -> bool:
        return not self.violations

    def terms(self) -> set[str]:
        return {v.term for v in self.violations}

    def to_json(self) -> dict[str, Any]:
        return {"ok": self.ok, "violations": [v.to_json() for v in self.violations],
                "samples": self.samples, "states_checked": self.states_checked,
                "critical_states": self.critical_states}


# --- collecting violations ---------------------------------------------------------------------


@dataclass
class _Run:
    last: int
    t_first: float
    t_last: float
    count: int
    excess: float
    worst: Violation


@dataclass
class Collector:
    """Failures state by state, merged into runs per (term, subject)."""

    _open: dict[tuple[str, str], _Run] = field(default_factory=dict)
    _done: list[tuple[_Run, str]] = field(default_factory=list)

    def add(self, index: int, t: float, term: Term, subject: str, value: float, limit: float,
            unit: str, excess: float, note: str = "") -> None:
        """A failing state; `index` orders the states of one term's grid, `excess` ranks them,
        `note` describes this state (kept if it is the run's worst)."""
        key = (str(term), subject)
        worst = Violation(float(t), str(term), float(value), float(limit), unit, note)
        run = self._open.get(key)
        if run is not None and index == run.last + 1:
            run.last, run.t_last, run.count = index, float(t), run.count + 1
            if excess > run.excess:
                run.excess, run.worst = excess, worst
            return
        if run is not None:
            self._done.append((run, subject))
        self._open[key] = _Run(index, float(t), float(t), 1, excess, worst)

    def violations(self) -> list[Violation]:
        out = []
        for run, subject in [*self._done, *((r, k[1]) for k, r in self._open.items())]:
            span = "" if run.count == 1 else (f"; {run.count} states from t = {run.t_first:.6g} "
                                              f"to {run.t_last:.6g} s")
            w = run.worst
            note = f" ({w.detail})" if w.detail else ""
            out.append(Violation(w.t_s, w.term, w.value, w.limit, w.unit, subject + note + span))
        return sorted(out, key=lambda v: (v.t_s, v.term, v.detail))

    def above(self, index: int, t: float, term: Term, subject: str, value: float, limit: float,
              unit: str, tol: float) -> None:
        """Record `value` if it exceeds `limit` by more than `tol`."""
        if value > limit + tol:
            self.add(index, t, term, subject, value, limit, unit, value - limit)

    def below(self, index: int, t: float, term: Term, subject: str, value: float, limit: float,
              unit: str, tol: float) -> None:
        """Record `value` if it falls short of `limit` by more than `tol`."""
        if value < limit - tol:
            self.add(index, t, term, subject, value, limit, unit, limit - value)

    def above_each(self, t: np.ndarray, term: Term, subject: str, values: np.ndarray,
                   limit: float | np.ndarray, unit: str, tol: float) -> None:
        """`above` at every state k (index k, time t[k]) of a whole grid at once; `limit` one
        value or one per state. Only the failing states cost Python."""
        self.within_each(t, term, subject, values, -math.inf, limit, unit, tol)

    def below_each(self, t: np.ndarray, term: Term, subject: str, values: np.ndarray,
                   limit: float | np.ndarray, unit: str, tol: float) -> None:
        """`below` at every state k of a whole grid at once (as `above_each`)."""
        self.within_each(t, term, subject, values, limit, math.inf, unit, tol)

    def within_each(self, t: np.ndarray, term: Term, subject: str, values: np.ndarray,
                    lo: float | np.ndarray, hi: float | np.ndarray, unit: str, tol: float) -> None:
        """`below` lo and `above` hi at every state k, in the order of k: a run may hold
        states past either bound, as when they are recorded state by state."""
        values = np.asarray(values, float)
        lo, hi = np.broadcast_to(lo, values.shape), np.broadcast_to(hi, values.shape)
        for k in np.flatnonzero((values < lo - tol) | (values > hi + tol)).tolist():
            self.below(k, t[k], term, subject, values[k], lo[k], unit, tol)
            self.above(k, t[k], term, subject, values[k], hi[k], unit, tol)
