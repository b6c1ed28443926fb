"""Declarative field checks: a config field or a command-line flag states its type, range and shape once.

A frozen config dataclass declares each field with `spec(default, Number(lo=0, unit="m/s"), "what it is")`
and derives from `Checked`, whose `__post_init__` runs every declared check (a `ConfigError` that names
the dotted field) and then the class's own cross-field `check()`. The CLI builds its flags from the same
declarations with `flag(Config, "field")`: type, metavar (the unit), range in the help, and a value check
that names the flag. One integer rule (`Number(integer=True)`: an int, numpy ints included, never a bool).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any, ClassVar

import numpy as np

from perception.errors import ConfigError


class Check:
    """The contract: `check(name, value)` returns the value or raises ConfigError naming `name`."""

    def check(self, name: str, value: Any) -> Any:
        raise NotImplementedError

    def describe(self) -> str:
        """The rule in words, for error messages and --help."""
        raise NotImplementedError

    def parse(self, text: str) -> Any:
        """A flag's string as the value this check wants (before the check)."""
        return text

    metavar: str | None = None


def _fmt(x: float) -> str:
    return f"{int(x):,}" if float(x).is_integer() and abs(x) >= 1e4 else f"{x:g}"


@dataclasses.dataclass(frozen=True)
class Number(Check):
    """A finite real (or, with integer=True, an integer) in an optional [lo, hi]; open ends with lo_open/hi_open."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    integer: bool = False
    unit: str = ""
    multiple: int = 0  # an integer rule: the value must be a multiple of this (0: any)

    def describe(self) -> str:
        kind = "an integer" if self.integer else "a finite number"
        if self.multiple:
            kind = f"a multiple of {self.multiple}"
        if self.lo is not None and self.hi is not None:
            rng = f" in {'(' if self.lo_open else '['}{_fmt(self.lo)}, {_fmt(self.hi)}{')' if self.hi_open else ']'}"
        elif self.lo is not None:
            rng = f" {'>' if self.lo_open else '>='} {_fmt(self.lo)}"
        elif self.hi is not None:
            rng = f" {'<' if self.hi_open else '<='} {_fmt(self.hi)}"
        else:
            rng = ""
        unit = (f" {self.unit}" if rng else f" ({self.unit})") if self.unit else ""
        return f"{kind}{rng}{unit}"

    @property
    def metavar(self) -> str | None:  # type: ignore[override]
        return self.unit.upper().replace("/", "_PER_") if self.unit else ("N" if self.integer else None)

    def parse(self, text: str) -> Any:
        try:
            return int(text) if self.integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: must be {self.describe()}") from None

    def check(self, name: str, value: Any) -> Any:
        if self.integer:
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise ConfigError(name, value, f"must be {self.describe()}")
        else:
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
                raise ConfigError(name, value, f"must be {self.describe()}")
            if not math.isfinite(float(value)):
                raise ConfigError(name, value, f"must be {self.describe()}")
        x = float(value)
        low_bad = self.lo is not None and (x <= self.lo if self.lo_open else x < self.lo)
        high_bad = self.hi is not None and (x >= self.hi if self.hi_open else x > self.hi)
        if low_bad or high_bad or (self.multiple and int(value) % self.multiple):
            raise ConfigError(name, value, f"must be {self.describe()}")
        return value


@dataclasses.dataclass(frozen=True)
class OneOf(Check):
    """One of a fixed set of values."""

    choices: tuple[Any, ...]

    def describe(self) -> str:
        return "one of " + ", ".join(map(str, self.choices))

    def check(self, name: str, value: Any) -> Any:
        if value not in self.choices:
            raise ConfigError(name, value, f"must be {self.describe()}")
        return value


@dataclasses.dataclass(frozen=True)
class Flag(Check):
    """true or false."""

    def describe(self) -> str:
        return "true or false"

    def check(self, name: str, value: Any) -> Any:
        if not isinstance(value, (bool, np.bool_)):
            raise ConfigError(name, value, "must be true or false")
        return value


@dataclasses.dataclass(frozen=True)
class Text(Check):
    """A non-empty string (or any string with allow_empty)."""

    allow_empty: bool = False

    def describe(self) -> str:
        return "a string" if self.allow_empty else "a non-empty string"

    def check(self, name: str, value: Any) -> Any:
        if not isinstance(value, str) or (not value and not self.allow_empty):
            raise ConfigError(name, value, f"must be {self.describe()}")
        return value


@dataclasses.dataclass(frozen=True)
class Seq(Check):
    """A list/tuple of `length` values (any length when None), each passing `item`."""

    item: Check
    length: int | None = None
    min_length: int = 0

    def describe(self) -> str:
        n = f"{self.length} values" if self.length is not None else "values"
        return f"a list of {n}, each {self.item.describe()}"

    def check(self, name: str, value: Any) -> Any:
        if isinstance(value, (str, bytes)) or not isinstance(value, (Sequence, np.ndarray)):
            raise ConfigError(name, value, f"must be {self.describe()}")
        if (self.length is not None and len(value) != self.length) or len(value) < self.min_length:
            raise ConfigError(name, value, f"must be {self.describe()}, not {len(value)}")
        for i, v in enumerate(value):
            self.item.check(f"{name}[{i}]", v)
        return value


@dataclasses.dataclass(frozen=True)
class Range(Check):
    """A (min, max) pair of numbers with min <= max, both passing `item`."""

    item: Number = Number()

    def describe(self) -> str:
        return f"a (min, max) pair with min <= max, each {self.item.describe()}"

    def check(self, name: str, value: Any) -> Any:
        try:
            Seq(self.item, 2).check(name, value)
        except ConfigError:  # a pair is one setting: the error names it whole
            raise ConfigError(name, value, f"must be {self.describe()}") from None
        if float(value[0]) > float(value[1]):
            raise ConfigError(name, value, f"must be {self.describe()}")
        return value


@dataclasses.dataclass(frozen=True)
class Maybe(Check):
    """None, or a value passing `inner`."""

    inner: Check

    def describe(self) -> str:
        return f"none or {self.inner.describe()}"

    @property
    def metavar(self) -> str | None:  # type: ignore[override]
        return self.inner.metavar

    def parse(self, text: str) -> Any:
        return self.inner.parse(text)

    def check(self, name: str, value: Any) -> Any:
        return None if value is None else self.inner.check(name, value)


def spec(default: Any = dataclasses.MISSING, check: Check | None = None, help: str = "", *,
         default_factory: Callable[[], Any] | Any = dataclasses.MISSING) -> Any:
    """A dataclass field that carries its check and its help text (the one declaration of the field)."""
    meta = {"check": check, "help": help}
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def check_fields(obj: Any, prefix: str = "") -> None:
    """Run every declared check of the dataclass instance `obj` (ConfigError naming `prefix.field`)."""
    for f in dataclasses.fields(obj):
        c = f.metadata.get("check")
        if c is not None:
            c.check(f"{prefix}.{f.name}" if prefix else f.name, getattr(obj, f.name))


class Checked:
    """Base of the frozen configs with declared fields: checks run on construction, then `check()`."""

    PREFIX: ClassVar[str] = ""  # the dotted name errors use ('wind' -> 'wind.mean_speed_mps')
    ERROR: ClassVar[type[ConfigError]] = ConfigError  # a module's own ConfigError subclass, if it has one

    def __post_init__(self) -> None:
        try:
            check_fields(self, self.PREFIX)
        except ConfigError as exc:
            if type(exc) is self.ERROR:
                raise
            raise self.ERROR(exc.field, exc.value, exc.reason) from None
        self.check()

    def check(self) -> None:
        """Cross-field rules (override); single-field rules belong in the declarations."""


def declared(cls: type, name: str) -> tuple[Check, str, Any]:
    """(check, help, default) of the declared field `name` of the dataclass `cls`."""
    for f in dataclasses.fields(cls):
        if f.name == name:
            c = f.metadata.get("check")
            if c is None:
                raise KeyError(f"{cls.__name__}.{name} declares no check")
            default = f.default if f.default is not dataclasses.MISSING else None
            return c, f.metadata.get("help", ""), default
    raise KeyError(f"{cls.__name__} has no field {name!r}")


def flag_type(check: Check) -> Callable[[str], Any]:
    """An argparse `type=` that parses and checks a flag's value (argparse names the flag in its error)."""

    def convert(text: str) -> Any:
        value = check.parse(text)
        try:
            return check.check("value", value)
        except ConfigError as exc:
            raise argparse.ArgumentTypeError(f"{text!r}: {str(exc).split(': ', 1)[1]}") from None

    convert.__name__ = type(check).__name__.lower()  # argparse shows it for unparsable values
    return convert


def flag(cls: type, name: str, help: str | None = None, default: Any = dataclasses.MISSING,
         show_default: bool = True) -> dict[str, Any]:
    """add_argument keywords for the declared field `cls.name`: type with the check, metavar, default, help with
    the range and default. `default` overrides the field's default (e.g. None for 'take it from the config')."""
    check, text, field_default = declared(cls, name)
    value = field_default if default is dataclasses.MISSING else default
    shown = field_default if value is None else value  # None: 'take the config's', whose default is shown
    shown = " ".join(map(str, shown)) if isinstance(shown, tuple) else shown
    kwargs: dict[str, Any] = {"type": flag_type(check), "default": value,
                              "help": f"{help or text} ({check.describe()}"
                                      + (f"; default {shown})" if show_default else ")")}
    if isinstance(check, (Range, Seq)):  # several values: each checked by argparse, the whole by the config
        item = check.item
        kwargs["nargs"] = 2 if isinstance(check, Range) else (check.length or "+")
        kwargs["type"] = flag_type(item)
        if isinstance(check, Range):
            kwargs["metavar"] = ("MIN", "MAX")
        elif item.metavar:
            kwargs["metavar"] = item.metavar
        return kwargs
    if isinstance(check, OneOf):
        kwargs["choices"] = check.choices
        kwargs.pop("type")
    elif check.metavar:
        kwargs["metavar"] = check.metavar
    return kwargs


def positive(unit: str = "", hi: float | None = None) -> Number:
    """A finite number > 0 (and <= hi)."""
    return Number(0.0, hi, lo_open=True, unit=unit)


def non_negative(unit: str = "", hi: float | None = None) -> Number:
    """A finite number >= 0 (and <= hi)."""
    return Number(0.0, hi, unit=unit)


def integer(lo: int | None = None, hi: int | None = None, unit: str = "") -> Number:
    """An integer in [lo, hi] (numpy integers included, booleans not)."""
    return Number(lo, hi, integer=True, unit=unit)


def fraction() -> Number:
    """A number in [0, 1] (a probability or a share)."""
    return Number(0.0, 1.0)


def pair(lo: float | None = None, hi: float | None = None, unit: str = "", integer: bool = False) -> Range:
    """A (min, max) pair with lo <= min <= max <= hi."""
    return Range(Number(lo, hi, integer=integer, unit=unit))
