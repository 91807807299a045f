"""Generic, validating construction of frozen dataclasses from TOML tables: every key
checked against the dataclass it becomes (unknown, missing, wrong type, out of range →
:class:`~uavform.errors.ConfigError` naming the dotted path).  Used by
:mod:`uavform.app.config` for every table of a scenario."""

from __future__ import annotations

import dataclasses
import enum
import functools
import math
import types
import typing
from collections.abc import Iterable, Mapping
from typing import Any

from uavform.errors import ConfigError, InvalidValueError


def _type_name(tp: Any) -> str:
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is str:
        return "a string"
    if tp is bool:
        return "true or false"
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return "one of " + ", ".join(repr(m.value) for m in tp)
    if dataclasses.is_dataclass(tp):
        return "a table"
    return str(tp)


def _convert(tp: Any, value: Any, path: str) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None and len(args) < len(typing.get_args(tp)):
            return None
        errors = []
        for a in args:
            try:
                return _convert(a, value, path)
            except ConfigError as e:
                errors.append(e)
        raise errors[0]
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list):
            raise ConfigError(path, value, "an array")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{path}.{i}") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(path, value, f"an array of {len(args)} values")
        return tuple(
            _convert(a, v, f"{path}.{i}") for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(path, value, "a number")
        if not math.isfinite(value):
            raise ConfigError(path, value, "a finite number")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(path, value, "an integer")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(path, value, "a string")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(path, value, "true or false")
        return value
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        try:
            return tp(value)
        except ValueError:
            raise ConfigError(path, value, _type_name(tp)) from None
    if dataclasses.is_dataclass(tp):
        return build(tp, value, path)
    raise ConfigError(path, value, f"a value of type {tp}")


@functools.cache
def _type_hints(cls: type) -> dict[str, Any]:
    """``typing.get_type_hints`` once per class (it compiles every string annotation: two
    thirds of a config load, which a campaign does once per run)."""
    return typing.get_type_hints(cls)


def build(cls: type, data: Any, path: str, exclude: Iterable[str] = ()) -> Any:
    """Construct dataclass ``cls`` from a TOML table, validating every key."""
    if not isinstance(data, Mapping):
        raise ConfigError(path or "(top level)", data, "a table")
    hints = _type_hints(cls)
    fields = [f for f in dataclasses.fields(cls) if f.init and f.name not in exclude]
    allowed = {f.name for f in fields}
    for key in data:
        if key not in allowed:
            raise ConfigError(
                _join(path, key), "(unknown key)", "one of " + ", ".join(sorted(allowed))
            )
    kwargs = {}
    for f in fields:
        fpath = _join(path, f.name)
        if f.name in data:
            kwargs[f.name] = _convert(hints[f.name], data[f.name], fpath)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(fpath, "(missing)", f"a required key: {_type_name(hints[f.name])}")
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except InvalidValueError as e:
        raise ConfigError(_join(path, e.field), e.value, e.allowed) from None


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key
