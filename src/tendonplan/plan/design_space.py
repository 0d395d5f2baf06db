"""The design space of the design study: which parameters a sweep may vary, and the designs.

A design is the paper arm's parameters (`PaperArmParams`, robot/arm.py) and the carrier's options
(`CarrierParams`, the preset's [carrier] table) with some of them changed. A sweep names what to
vary with `--vary NAME=SPEC`:

- NAME is a field of the arm's parameter file (`probe_length_m`, `geometry.upper_arm_radius_m`,
  `masses.probe_kg`, ...) or of the carrier's options (`carrier.tilts_deg`, `carrier.mast_max_m`).
- SPEC is `A:B:N` (N evenly spaced values from A to B, both included), or `V1,V2,...`; for a list
  parameter (`carrier.tilts_deg`) the alternatives are separated by `/`, each a comma list:
  `0,90,-90/0,45,-45,90,-90,180`.

The designs are the product of every spec's values. Every value is checked as the parameter files
check it (a negative length, a bend beyond ±120°, a mast range upside down are refused, naming
the --vary and the rule).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import typing
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tendonplan.config import Checked, ParamError, checked, ge, gt, integer, le
from tendonplan.errors import UserInputError
from tendonplan.plan.carrier import CarrierParams
from tendonplan.robot.arm import PaperArmParams

CARRIER = "carrier"
NESTED_ARM = ("geometry", "masses")  # PaperArmParams' sub-tables
MAX_VALUES = 1000  # values of one --vary: more is a typo (a step of 1e-9), not a sweep


@dataclass(frozen=True)
class DesignParams(Checked):
    """The preset's [design] table: how a sweep screens designs and which it confirms.

    map_samples: configurations per capability map of each design (the maps give its bound; the
    stops stage confirms with the same maps). confirm_axial_step_m: see below (plan/design.py,
    "sampled rings"). confirm_best: designs beside the paper arm confirmed
    by the stops stage, the best bounds first. target_coverage: the confirmed coverage a chosen
    design should reach. budget_s: a sweep estimated to take longer is refused before it starts.
    check_samples, check_stops: the chosen design's uncovered reasons checked by the broad search
    (plan/reasons_check.py): viewpoints per category, candidate stops per viewpoint (0: no check).
    """

    map_samples: int = checked(200_000, integer, ge(1000), le(100_000_000))
    # Rings of the confirmation's viewpoints this far apart (0: the viewpoints' own step, the whole
    # jacket): a systematic sample along every cable, so one confirmation costs a fraction of a job.
    confirm_axial_step_m: float = checked(0.0, ge(0.0), le(100.0))
    confirm_best: int = checked(3, integer, ge(0), le(1000))
    target_coverage: float = checked(0.95, gt(0.0), le(1.0))
    budget_s: float = checked(600.0, gt(0.0), le(1e7))
    ablation: bool = True
    check_samples: int = checked(6, integer, ge(0), le(1000))
    check_stops: int = checked(2, integer, ge(1), le(100))


@dataclass(frozen=True)
class Vary:
    """One --vary: the parameter's name and the values the sweep gives it."""

    name: str
    values: tuple[Any, ...]

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "values": [list(v) if isinstance(v, tuple) else v for v in self.values]}


@dataclass(frozen=True)
class Design:
    """The paper arm and carrier with `changes` applied (name -> value, in --vary order)."""

    arm: PaperArmParams
    carrier: CarrierParams
    changes: dict[str, Any] = field(default_factory=dict)

    def label(self) -> str:
        if not self.changes:
            return "paper arm"
        return ", ".join(f"{k} = {_text(v)}" for k, v in self.changes.items())


def _text(value: Any) -> str:
    if isinstance(value, tuple):
        return "(" + ", ".join(f"{v:g}" for v in value) + ")"
    return f"{value:g}" if isinstance(value, float) else str(value)


def _fields(cls: type) -> dict[str, Any]:
    """Field name -> resolved type hint of a dataclass."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def parameter_names() -> list[str]:
    """Every name --vary accepts: the arm's numbers, its sub-tables' numbers, the carrier's."""
    names = [n for n, t in _fields(PaperArmParams).items() if n not in NESTED_ARM and t is float]
    for table in NESTED_ARM:
        sub = _fields(PaperArmParams).get(table)
        names += [f"{table}.{n}" for n in _fields(sub)]
    names += [f"{CARRIER}.{n}" for n in _fields(CarrierParams)]
    return names


def _hint(name: str) -> Any:
    head, _, tail = name.partition(".")
    if head == CARRIER:
        return _fields(CarrierParams).get(tail)
    if head in NESTED_ARM and tail:
        return _fields(_fields(PaperArmParams)[head]).get(tail)
    return None if tail else _fields(PaperArmParams).get(head)


def parse_vary(text: str) -> Vary:
    """`NAME=SPEC` (module docstring) -> Vary; unknown names and unreadable specs are refused."""
    name, sep, spec = text.partition("=")
    name, spec = name.strip(), spec.strip()
    if not sep or not name or not spec:
        raise UserInputError(f"--vary {text!r}: expected NAME=SPEC, e.g. probe_length_m=0.05:0.25:5")
    hint = _hint(name)
    if hint is None or name not in parameter_names():
        raise UserInputError(f"--vary {name}: unknown parameter; known: {', '.join(parameter_names())}")
    where = f"--vary {name}={spec}"
    if typing.get_origin(hint) is tuple:
        values: list[Any] = [tuple(_numbers(part, where)) for part in spec.split("/")]
    elif ":" in spec:
        values = _range(spec, where)
    else:
        values = _numbers(spec, where)
    if hint is int:
        values = [_integer(v, where) for v in values]
    if len(values) > MAX_VALUES:
        raise UserInputError(f"{where}: {len(values)} values; at most {MAX_VALUES} per parameter")
    if len(set(values)) != len(values):
        raise UserInputError(f"{where}: a value is given twice")
    vary = Vary(name, tuple(values))
    for value in vary.values:  # every value as the parameter files would check it
        apply_changes(PaperArmParams(), CarrierParams(), {name: value}, where)
    return vary


def _numbers(text: str, where: str) -> list[float]:
    out = []
    for part in text.split(","):
        try:
            value = float(part)
        except ValueError:
            raise UserInputError(f"{where}: {part.strip()!r} is not a number") from None
        if not math.isfinite(value):
            raise UserInputError(f"{where}: {part.strip()!r} is not finite")
        out.append(value)
    return out


def _range(spec: str, where: str) -> list[float]:
    parts = spec.split(":")
    if len(parts) != 3:
        raise UserInputError(f"{where}: a range is A:B:N (N values from A to B)")
    a, b = _numbers(parts[0], where)[0], _numbers(parts[1], where)[0]
    n = _integer(_numbers(parts[2], where)[0], where)
    if n < 1 or (n == 1 and a != b):
        raise UserInputError(f"{where}: N must be >= 2 for a range from {a:g} to {b:g}")
    return [float(v) for v in np.linspace(a, b, n)] if n > 1 else [a]


def _integer(value: float, where: str) -> int:
    if value != int(value):
        raise UserInputError(f"{where}: {value:g} is not a whole number")
    return int(value)


def apply_changes(arm: PaperArmParams, carrier: CarrierParams, changes: dict[str, Any],
                  where: str = "design") -> tuple[PaperArmParams, CarrierParams]:
    """The arm and carrier with `changes` applied; a value the parameter files refuse is refused."""
    arm_top: dict[str, Any] = {}
    nested: dict[str, dict[str, Any]] = {t: {} for t in NESTED_ARM}
    carrier_changes: dict[str, Any] = {}
    for name, value in changes.items():
        head, _, tail = name.partition(".")
        if head == CARRIER:
            carrier_changes[tail] = value
        elif head in NESTED_ARM:
            nested[head][tail] = value
        else:
            arm_top[name] = value
    try:
        for table, values in nested.items():
            if values:
                arm_top[table] = dataclasses.replace(getattr(arm, table), **values)
        return dataclasses.replace(arm, **arm_top), dataclasses.replace(carrier, **carrier_changes)
    except ParamError as exc:
        raise UserInputError(f"{where}: {exc}") from None


def design_grid(arm: PaperArmParams, carrier: CarrierParams, varies: list[Vary]) -> list[Design]:
    """Every combination of the varies' values, as designs (the product, in --vary order)."""
    names = [v.name for v in varies]
    if len(set(names)) != len(names):
        raise UserInputError(f"--vary: {sorted(n for n in names if names.count(n) > 1)[0]} is varied twice")
    designs = []
    for combo in itertools.product(*(v.values for v in varies)):
        changes = {n: v for n, v in zip(names, combo, strict=True) if v != _current(arm, carrier, n)}
        a, c = apply_changes(arm, carrier, dict(zip(names, combo, strict=True)))
        designs.append(Design(a, c, changes))
    return designs


def _current(arm: PaperArmParams, carrier: CarrierParams, name: str) -> Any:
    head, _, tail = name.partition(".")
    if head == CARRIER:
        return getattr(carrier, tail)
    return getattr(getattr(arm, head), tail) if tail else getattr(arm, head)


def change_size(design: Design, varies: list[Vary], arm: PaperArmParams, carrier: CarrierParams) -> float:
    """How far a design is from the paper arm: each changed parameter's distance as a share of its
    sweep's span (values and the paper's value); a list parameter counts 1 when changed."""
    span = {v.name: v for v in varies}
    size = 0.0
    for name, value in design.changes.items():
        base = _current(arm, carrier, name)
        if isinstance(value, tuple) or name not in span:
            size += 1.0
            continue
        values = [*span[name].values, base]
        width = max(values) - min(values)
        size += abs(value - base) / width if width > 0 else 0.0
    return size
