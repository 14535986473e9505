"""Typed configuration: dataclasses with defaults, loaded from and saved to TOML.

Every component keeps its parameters in a frozen dataclass whose defaults are the one source
of truth. Human-written files (rig and twin configs) are TOML; a file only needs the values it
changes. Unknown keys and wrongly typed values are errors that name the file and the key.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import tomli_w

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration file or mapping is malformed; the message names the source and key."""


def _num(v: float) -> str:
    return str(int(v)) if float(v).is_integer() and abs(v) < 1e15 else f"{v:g}"


@dataclasses.dataclass(frozen=True)
class Range:
    """The documented bounds of a numeric setting: finite numbers in ``[lo, hi]`` (``(lo, …``
    when ``open_lo``, ``…, hi)`` when ``open_hi``). NaN and ±inf are never inside. The command
    line reads its flags' bounds from here (see :func:`field_range`), so a bound is written
    once, beside its default."""

    lo: float
    hi: float
    unit: str = ""
    open_lo: bool = False
    open_hi: bool = False

    def __contains__(self, value: object) -> bool:
        if isinstance(value, bool) or not isinstance(value, int | float):
            return False
        if not math.isfinite(value) or value > self.hi or (self.open_hi and value == self.hi):
            return False
        return value > self.lo if self.open_lo else value >= self.lo

    def __str__(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        lo, hi = "(["[not self.open_lo], ")]"[not self.open_hi]
        return f"{lo}{_num(self.lo)}, {_num(self.hi)}{hi}{unit}"

    def check(self, name: str, value: float) -> None:
        """Raise ValueError naming ``name`` unless ``value`` is a finite number in range."""
        if value not in self:
            raise ValueError(f"{name} must be a finite number in {self}, got {value!r}")


def bounded(
    default: Any, lo: float, hi: float, unit: str = "", open_lo: bool = False, open_hi: bool = False
) -> Any:
    """A dataclass field with a default and a :class:`Range` (checked by :func:`check_ranges`)."""
    r = Range(lo, hi, unit, open_lo, open_hi)
    return dataclasses.field(default=default, metadata={"range": r})


def field_range(cls: type, name: str) -> Range:
    """The :class:`Range` declared on field ``name`` of dataclass ``cls``."""
    for f in dataclasses.fields(cls):
        if f.name == name:
            r = f.metadata.get("range")
            if not isinstance(r, Range):
                raise KeyError(f"{cls.__name__}.{name} declares no range")
            return r
    raise KeyError(f"{cls.__name__} has no field {name!r}")


def check_ranges(obj: Any) -> None:
    """Raise ValueError for the first field of dataclass ``obj`` outside its declared range
    (fields that are None are unset and pass)."""
    for f in dataclasses.fields(obj):
        r = f.metadata.get("range")
        value = getattr(obj, f.name)
        if isinstance(r, Range) and value is not None:
            r.check(f.name, value)


_SCALARS: dict[Any, tuple[Any, str]] = {
    float: ((int, float), "a number"),
    int: (int, "an integer"),
    bool: (bool, "true or false"),
    str: (str, "a string"),
}
"""What a TOML value of each scalar type must be (a bool is no number), and its name."""


def _check_scalar(value: Any, hint: Any, where: str) -> Any:
    if hint not in _SCALARS:
        return value
    allowed, what = _SCALARS[hint]
    if not isinstance(value, allowed) or (isinstance(value, bool) and hint is not bool):
        raise ConfigError(f"{where}: expected {what}, got {value!r}")
    return float(value) if hint is float else value


def _convert(value: Any, hint: Any, where: str, base: Any = None) -> Any:
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a table, got {value!r}")
        return from_dict(hint, value, where, base)
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            args = (args[0],) * len(value)
        elif len(args) != len(value):
            raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(
            _convert(v, a, f"{where}[{i}]")
            for i, (v, a) in enumerate(zip(value, args, strict=True))
        )
    if origin in (types.UnionType, typing.Union):
        if value is None:
            return None
        errors = []
        for a in (a for a in typing.get_args(hint) if a is not type(None)):
            try:
                return _convert(value, a, where)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(errors[0])
    if origin is typing.Literal:
        allowed = typing.get_args(hint)
        if value not in allowed:
            raise ConfigError(f"{where}: expected one of {list(allowed)}, got {value!r}")
        return value
    return _check_scalar(value, hint, where)


def from_dict(
    cls: type[T], data: dict[str, Any], where: str = "config", base: T | None = None
) -> T:
    """Build dataclass ``cls`` from a (possibly partial) mapping.

    Keys that ``data`` leaves out keep their values in ``base`` (default: ``cls()``), and a
    nested table only changes the keys it names, so a file needs only what it changes.
    """
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"{where}: unknown key {unknown[0]!r} (known: {', '.join(sorted(fields))})"
        )
    try:
        start = base if base is not None else cls()
    except TypeError:
        start = None
    kwargs = {
        name: _convert(value, hints[name], f"{where}.{name}", getattr(start, name, None))
        for name, value in data.items()
    }
    try:
        if start is not None:
            return dataclasses.replace(start, **kwargs)  # type: ignore[type-var]
        return cls(**kwargs)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{where}: {e}") from e


def to_dict(obj: Any) -> dict[str, Any]:
    """A dataclass as plain TOML/JSON-compatible data (tuples become lists, None is dropped)."""
    values = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
    return {name: _plain(v) for name, v in values.items() if v is not None}


def _plain(v: Any) -> Any:
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return to_dict(v)
    return [_plain(x) for x in v] if isinstance(v, tuple | list) else v


def read_toml(path: str | Path) -> dict[str, Any]:
    """The tables of a TOML file; :class:`ConfigError` naming the file if it cannot be read."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError as e:
        raise ConfigError(f"{path}: no such file") from e
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML ({e})") from e


def load_toml(cls: type[T], path: str | Path, table: str | None = None) -> T:
    """Load ``cls`` from a TOML file (optionally from one table of it)."""
    path = Path(path)
    data = read_toml(path)
    if table is None:
        return from_dict(cls, data, str(path))
    return from_dict(cls, data.get(table, {}), f"{path}[{table}]")


def json_safe(v: Any) -> Any:
    """``v`` as plain JSON data: dataclasses become objects, paths strings, tuples lists,
    numpy values Python ones, and every NaN or infinite float None (JSON's null),
    recursively: plain JSON has no NaN."""
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: json_safe(getattr(v, f.name)) for f in dataclasses.fields(v)}
    if isinstance(v, dict):
        return {str(k): json_safe(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [json_safe(x) for x in v]
    if isinstance(v, Path):
        return str(v)
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if hasattr(v, "tolist"):  # numpy scalars and arrays
        return json_safe(v.tolist())
    return v


def dumps_toml(obj: Any) -> str:
    return tomli_w.dumps(to_dict(obj))
