"""Typed conversion between nested dataclasses and TOML tables.

Loading checks every key against the dataclass it lands in and every value against the
field's type, and reports the first problem as a ConfigError naming the dotted key, e.g.
`pms.p_th1_w: expected a number, got 'high'`. Supported field types: bool, int, float, str,
`X | None`, tuples (fixed or variable length) of those, nested dataclasses and
`dict[str, Dataclass]`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import tomllib
import types
import typing
from enum import StrEnum
from pathlib import Path
from typing import Any, TypeVar

from idhil.bridges.errors import UserError

T = TypeVar("T")


class ConfigError(UserError, ValueError):
    """A configuration value that cannot be used; the message starts with the dotted key."""


def read_toml(path: str | Path, what: str = "config file") -> dict[str, Any]:
    """The table of a TOML file; ConfigError naming it (`what` and its path) if it is
    missing, unreadable or not TOML."""
    p = Path(path)
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{what} {p} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{what} {p} cannot be read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{what} {p} is not valid TOML: {exc}") from None


def from_table(cls: type[T], table: dict[str, Any], base: T | None = None, path: str = "") -> T:
    """Build `cls` from a TOML table; keys absent from the table keep `base`'s values (or
    the dataclass defaults)."""
    if not isinstance(table, dict):
        raise ConfigError(f"{path or 'config'}: expected a table, got {_show(table)}")
    hints = _type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for key in table:
        if key not in fields:
            known = ", ".join(sorted(fields))
            raise ConfigError(f"{_join(path, key)}: unknown key (known here: {known})")
    values: dict[str, Any] = {}
    for name in fields:
        current = getattr(base, name) if base is not None else _default(cls, fields[name])
        if name in table:
            values[name] = _convert(hints[name], table[name], current, _join(path, name))
        elif current is not dataclasses.MISSING:
            values[name] = current
        else:
            raise ConfigError(f"{_join(path, name)}: missing")
    try:
        return cls(**values)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{path or 'config'}: {exc}") from None


@functools.cache
def _type_hints(cls: type) -> dict[str, Any]:
    """A dataclass's resolved field types (resolving them is most of what loading costs: a
    sweep loads one config per case)."""
    return typing.get_type_hints(cls)


def to_table(obj: Any) -> dict[str, Any]:
    """The inverse of from_table, ready for tomli_w (None values are left out)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        if not f.init:
            continue
        v = _plain(getattr(obj, f.name))
        if v is not None:
            out[f.name] = v
    return out


def _plain(v: Any) -> Any:
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return to_table(v)
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    if isinstance(v, StrEnum):
        return v.value
    return v


def _default(cls: type, f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def _convert(hint: Any, value: Any, current: Any, path: str) -> Any:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (types.UnionType, typing.Union):
        options = [a for a in args if a is not type(None)]
        return _convert(options[0], value, current, path)
    if dataclasses.is_dataclass(hint):
        base = current if dataclasses.is_dataclass(current) else None
        return from_table(hint, value, base, path)
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{path}: expected a table, got {_show(value)}")
        item = args[1]
        old = current if isinstance(current, dict) else {}
        merged = dict(old)
        for k, v in value.items():
            merged[k] = _convert(item, v, old.get(k), _join(path, k))
        return merged
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{path}: expected a list, got {_show(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, None, f"{path}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{path}: expected {len(args)} values, got {len(value)}")
        return tuple(
            _convert(a, v, None, f"{path}[{i}]") for i, (a, v) in enumerate(zip(args, value))
        )
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: expected true or false, got {_show(value)}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}: expected an integer, got {_show(value)}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{path}: expected a number, got {_show(value)}")
        if not math.isfinite(value):
            raise ConfigError(f"{path}: expected a finite number, got {value}")
        return float(value)
    if isinstance(hint, type) and issubclass(hint, StrEnum):
        if not isinstance(value, str):
            raise ConfigError(f"{path}: expected a string, got {_show(value)}")
        if value not in hint._value2member_map_:
            what = path.rsplit(".", 1)[-1].replace("_", " ")
            raise ConfigError(f"{path}: unknown {what} '{value}' (expected one of "
                              f"{', '.join(m.value for m in hint)})")
        return hint(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: expected a string, got {_show(value)}")
        return value
    raise ConfigError(f"{path}: unsupported type {hint}")


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _show(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."
