"""Dataclass parameters from and to TOML, with unknown keys rejected, and atomic file output.

Every params dataclass declares what physics allows next to each default
(`upper_arm_m: float = checked(0.65, gt(0.0), le(MAX_LENGTH_M))`) and inherits `Checked`, so the
rules run whenever one is made (from a file, by `dataclasses.replace`, or in code). A broken rule
raises `ParamError` naming the field and the value; `from_mapping` puts the file and table in
front, so a bad file gives one line: `arm.toml [paper_arm]: probe_length_m must be > 0, got -0.5`.
"""

from __future__ import annotations

import dataclasses
import math
import os
import reprlib
import tempfile
import tomllib
import types
import typing
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeVar

import tomli_w

from tendonplan.errors import ConfigError

T = TypeVar("T")


def read_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file; errors name the file and the line."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except UnicodeDecodeError as exc:  # TOML is UTF-8 by definition; say where it is not
        line = exc.object[: exc.start].count(b"\n") + 1
        raise ConfigError(f"{path}: not UTF-8 text (byte 0x{exc.object[exc.start]:02x} on line "
                          f"{line}); save the file as UTF-8") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: malformed TOML: {exc}") from None


def from_mapping(cls: type[T], data: Mapping[str, Any], where: str) -> T:
    """Build dataclass `cls` from `data`; unknown keys and wrong types raise ConfigError naming `where`."""
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"{where}: unknown key(s) {', '.join(map(repr, unknown))}; "
            f"known keys are {', '.join(sorted(fields))}"
        )
    hints = typing.get_type_hints(cls)
    values = {name: _coerce(hints[name], value, f"{where}.{name}") for name, value in data.items()}
    try:
        return cls(**values)
    except (TypeError, ValueError, ParamError) as exc:  # ParamError: a field's rule, by name
        raise ConfigError(f"{where}: {exc}") from None


def load_dataclass(cls: type[T], path: str | Path, table: str | None = None) -> T:
    """Read `cls` from the TOML file `path` (optionally from one table of it)."""
    data = read_toml(path)
    where = str(path)
    if table is not None:
        if table not in data or not isinstance(data[table], dict):
            raise ConfigError(f"{path}: missing table [{table}]")
        unknown = sorted(set(data) - {table})
        if unknown:
            raise ConfigError(f"{path}: unknown top-level key(s) {', '.join(map(repr, unknown))}")
        data, where = data[table], f"{path} [{table}]"
    return from_mapping(cls, data, where)


def to_toml(obj: Any, table: str | None = None) -> str:
    """Serialise a dataclass (optionally under one table) to TOML text."""
    data = dataclasses.asdict(obj)
    return tomli_w.dumps({table: data} if table else data)


def _coerce(hint: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected a table, got {value!r}")
        return from_mapping(hint, value, where)
    if origin in (types.UnionType, typing.Union):
        return _coerce_union(typing.get_args(hint), value, where)
    if origin is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected a table, got {value!r}")
        item = typing.get_args(hint)[1]
        return {str(k): _coerce(item, v, f"{where}.{k}") for k, v in value.items()}
    if origin in (tuple, list):
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}: expected an array, got {value!r}")
        args = typing.get_args(hint)
        item = args[0] if args else Any
        return origin(_coerce(item, v, f"{where}[{i}]") for i, v in enumerate(value))
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        try:
            number = float(value)
        except OverflowError:  # a TOML integer beyond the float range (1e400 written out)
            number = math.inf
        if not math.isfinite(number):
            raise ConfigError(f"{where}: must be finite, got {reprlib.repr(value)}")
        return number
    if hint is int and (isinstance(value, bool) or not isinstance(value, int)):
        raise ConfigError(f"{where}: expected an integer, got {value!r}")
    if hint is str and not isinstance(value, str):
        raise ConfigError(f"{where}: expected a string, got {value!r}")
    if hint is bool and not isinstance(value, bool):
        raise ConfigError(f"{where}: expected true or false, got {value!r}")
    return value


_KIND_NAMES = {int: "an integer", float: "a number", str: "a string", bool: "true or false"}


def _coerce_union(args: tuple[Any, ...], value: Any, where: str) -> Any:
    """The first member of a union the value fits, in the order written (`int | float | str`)."""
    if value is None and type(None) in args:
        return None
    errors = []
    for hint in (a for a in args if a is not type(None)):
        try:
            return _coerce(hint, value, where)
        except ConfigError as exc:
            errors.append(exc)
    if len(errors) == 1:
        raise errors[0]
    names = " or ".join(_KIND_NAMES.get(a, str(a)) for a in args if a is not type(None))
    raise ConfigError(f"{where}: expected {names}, got {value!r}")


# --- parameter rules -----------------------------------------------------------------------

# A rule looks at one field's value (and, for relations between fields, the whole object) and
# returns what is wrong with it ("must be > 0") or None.
Rule = Callable[[Any, Any], str | None]
_RULES = "rules"  # the dataclass field metadata key that holds a field's rules

# Sane bounds of the physical world tendonplan plans in: an arm in a tunnel (m), a tunnel (m).
MAX_LENGTH_M = 100.0
MAX_TUNNEL_M = 10_000.0


class ParamError(ConfigError):
    """A parameter breaks a rule: the key (field, `.sub` or `[i]` inside it), the rule, the value."""

    def __init__(self, key: str, text: str, value: Any) -> None:
        super().__init__(f"{key} {text}, got {reprlib.repr(value)}")  # a huge value shortened
        self.key, self.text, self.value = key, text, value

    def under(self, prefix: str) -> ParamError:
        """The same error one level up: `extra.tol` inside `extra`, `xyz[2]` inside `xyz`, and
        the field itself for the empty key."""
        sep = "" if not self.key or self.key.startswith("[") else "."
        return ParamError(f"{prefix}{sep}{self.key}", self.text, self.value)


def rules(*checks: Rule) -> dict[str, tuple[Rule, ...]]:
    """Field metadata holding `checks`, for fields with a default_factory."""
    return {_RULES: checks}


def checked(default: Any, *checks: Rule) -> Any:
    """A dataclass field with `default` whose value must pass every one of `checks`, in order."""
    return dataclasses.field(default=default, metadata=rules(*checks))


def validate(obj: Any) -> None:
    """Run every field's rules on dataclass `obj`; the first broken one raises ParamError."""
    for f in dataclasses.fields(obj):
        try:
            _apply(f.metadata.get(_RULES, ()), getattr(obj, f.name), obj, "")
        except ParamError as exc:  # keyed within the field ("" for the value itself)
            raise exc.under(f.name) from None


def _apply(checks: Sequence[Rule], value: Any, obj: Any, key: str) -> None:
    """Run `checks` on one value in order; the first complaint raises ParamError for `key`."""
    for check in checks:
        complaint = check(value, obj)
        if complaint is not None:
            raise ParamError(key, complaint, value)


class Checked:
    """Base of params dataclasses: their field rules run when one is made."""

    def __post_init__(self) -> None:
        validate(self)


def _rule(ok: Callable[[Any], bool], text: str) -> Rule:
    def rule(value: Any, _obj: Any) -> str | None:
        return None if ok(value) else text

    return rule


def _bound(x: float) -> str:
    return str(x) if isinstance(x, int) else f"{x:g}"  # an integer bound exactly (2147483647)


def gt(bound: float) -> Rule:
    return _rule(lambda v: v > bound, f"must be > {_bound(bound)}")


def ge(bound: float) -> Rule:
    return _rule(lambda v: v >= bound, f"must be >= {_bound(bound)}")


def lt(bound: float) -> Rule:
    return _rule(lambda v: v < bound, f"must be < {_bound(bound)}")


def le(bound: float) -> Rule:
    return _rule(lambda v: v <= bound, f"must be <= {_bound(bound)}")


def one_of(*choices: str) -> Rule:
    return _rule(lambda v: v in choices, f"must be one of {', '.join(map(repr, choices))}")


def min_items(n: int) -> Rule:
    return _rule(lambda v: len(v) >= n, f"must have at least {n} item{'s' if n > 1 else ''}")


def n_items(n: int) -> Rule:
    return _rule(lambda v: len(v) == n, f"must have {n} items")


LENGTH: tuple[Rule, ...] = (gt(0.0), le(MAX_LENGTH_M))  # a length or radius of arm or tunnel (m)


# Type rules, for values whose type the dataclass cannot pin down (options tables).
integer = _rule(lambda v: isinstance(v, int) and not isinstance(v, bool), "must be an integer")
number = _rule(lambda v: isinstance(v, int | float) and not isinstance(v, bool), "must be a number")
string = _rule(lambda v: isinstance(v, str), "must be a string")


def above(other: str) -> Rule:
    """The value must exceed the field `other` of the same object (a lower/upper pair)."""

    def rule(value: Any, obj: Any) -> str | None:
        low = getattr(obj, other)
        return None if value > low else f"must be > {other} = {low!r}"

    return rule


def each(*checks: Rule) -> Rule:
    """Every item of an array must pass `checks`; the error names the item (`[2]`)."""

    def rule(values: Sequence[Any], obj: Any) -> None:
        for i, item in enumerate(values):
            _apply(checks, item, obj, f"[{i}]")

    return rule


def options(known: Mapping[str, Sequence[Rule]], what: str) -> Rule:
    """A table of named options (`what`: "IPOPT option"), each with its rules; an unknown name
    is refused with the known ones listed."""

    def rule(table: Mapping[str, Any], obj: Any) -> None:
        for name, value in table.items():
            if name not in known:
                raise ParamError(name, f"is not an {what} tendonplan knows (known: "
                                       f"{', '.join(sorted(known))})", value)
            _apply(known[name], value, obj, name)

    return rule


# --- memory -----------------------------------------------------------------------------------


def available_memory_bytes() -> int:
    """MemAvailable from /proc/meminfo (Linux), else the physical memory."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def memory_complaint(need_bytes: float, what: str) -> str | None:
    """Why `what` cannot be made if it needs more than the available memory, else None."""
    have = available_memory_bytes()
    if need_bytes <= have:
        return None
    return f"would need about {_size(need_bytes)} of memory for {what}; {_size(have)} is available"


def fits_memory(estimate: Callable[[Any], tuple[float, str]], *others: str) -> Rule:
    """The object's estimated peak memory (bytes, and what is counted) must fit in memory now.

    The size comes from this field and the fields `others` (named with their values in the
    error); put the rule on the last of them, so the others have passed their own rules."""

    def rule(_value: Any, obj: Any) -> str | None:
        complaint = memory_complaint(*estimate(obj))
        if complaint is None or not others:
            return complaint
        with_ = ", ".join(f"{k} = {reprlib.repr(getattr(obj, k))}" for k in others)
        return f"(with {with_}) {complaint}"

    return rule


def _size(n_bytes: float) -> str:
    units = ("B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB")
    k = min(int(math.log(max(n_bytes, 1.0), 1024)), len(units) - 1)
    return f"{n_bytes / 1024**k:.1f} {units[k]}"


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success it is renamed onto `path`, else removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    os.chmod(tmp_path, 0o666 & ~_umask())  # mkstemp makes 0600; outputs get the usual mode
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    finally:
        tmp_path.unlink(missing_ok=True)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write `text` to `path` atomically (temp file, then rename)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    """Write `data` to `path` atomically (temp file, then rename)."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)
