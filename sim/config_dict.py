"""Frozen config dataclasses to and from plain nested dicts (JSON / TOML), by their type hints.

`config_from_dict(cls, data)` is the inverse of `dataclasses.asdict` for the project's configs:
nested dataclass fields are built from tables, tuple fields from lists (recursively), and every
unknown key is a `ConfigError` that names its dotted path, so `config_from_dict(C, asdict(c)) == c`
also after a JSON round trip.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import TYPE_CHECKING, Any, TypeVar

from sim.errors import ConfigError

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

C = TypeVar("C", bound="DataclassInstance")


def _scalar(tp: Any, value: Any, path: str) -> Any:
    """Check a plain value against its annotation: float takes int or float, int an integer, never a bool."""
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(path, value, "must be a number")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(path, value, "must be an integer")
        return value
    if tp is bool and not isinstance(value, bool):
        raise ConfigError(path, value, "must be true or false")
    if tp is str and not isinstance(value, str):
        raise ConfigError(path, value, "must be a string")
    return value


def _convert(tp: Any, value: Any, path: str) -> Any:
    """`value` as the annotated type `tp` wants it (dataclass from dict, tuple from list), its type and
    shape checked; a mismatch is a ConfigError naming the dotted path."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if not isinstance(value, dict):
            raise ConfigError(path, value, "must be a table of settings")
        return config_from_dict(tp, value, path)
    if origin in (typing.Union, types.UnionType):
        if value is None:
            return None
        non_none = [a for a in typing.get_args(tp) if a is not type(None)]
        return _convert(non_none[0], value, path) if len(non_none) == 1 else value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(path, value, "must be a list")
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{path}[{i}]") for i, v in enumerate(value))
        if args and len(args) != len(value):
            raise ConfigError(path, value, f"must be a list of {len(args)} values, not {len(value)}")
        return tuple(_convert(a, v, f"{path}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    return _scalar(tp, value, path)


def config_from_dict(cls: type[C], data: dict, prefix: str = "") -> C:
    """Build the dataclass `cls` from a nested dict; missing keys take their defaults."""
    if not isinstance(data, dict):
        raise ConfigError(prefix or cls.__name__, data, "must be a table of settings")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    kwargs = {}
    for key, value in data.items():
        path = f"{prefix}.{key}" if prefix else key
        if key not in fields:
            raise ConfigError(path, value, f"unknown setting (known: {sorted(fields)})")
        kwargs[key] = _convert(hints[key], value, path)
    return cls(**kwargs)
