"""Field checks shared by the config dataclasses; each raises ConfigError naming the field."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from sim.errors import ConfigError


def finite(field: str, value: float) -> float:
    """Require a finite real number."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ConfigError(field, value, "must be a number") from None
    if not math.isfinite(x):
        raise ConfigError(field, value, "must be finite")
    return x


def positive(field: str, value: float) -> float:
    """Require a finite number > 0."""
    x = finite(field, value)
    if x <= 0:
        raise ConfigError(field, value, "must be > 0")
    return x


def non_negative(field: str, value: float) -> float:
    """Require a finite number >= 0."""
    x = finite(field, value)
    if x < 0:
        raise ConfigError(field, value, "must be >= 0")
    return x


def in_range(field: str, value: float, lo: float, hi: float) -> float:
    """Require lo <= value <= hi."""
    x = finite(field, value)
    if not lo <= x <= hi:
        raise ConfigError(field, value, f"must be in [{lo}, {hi}]")
    return x


def positive_int(field: str, value: int) -> int:
    """Require an integer >= 1 (numpy integers included, booleans not: the same rule as non_negative_int)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ConfigError(field, value, "must be an integer >= 1")
    return int(value)


def non_negative_int(field: str, value: int) -> int:
    """Require an integer >= 0 (numpy integers included, booleans not)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ConfigError(field, value, "must be an integer >= 0")
    return int(value)


def ordered_pair(field: str, value: Sequence[float], lo: float = -math.inf, hi: float = math.inf) -> tuple[float, float]:
    """Require a (min, max) pair with lo <= min <= max <= hi."""
    try:
        a, b = (finite(field, v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(field, value, "must be a (min, max) pair") from None
    if not lo <= a <= b <= hi:
        raise ConfigError(field, value, f"must satisfy {lo} <= min <= max <= {hi}")
    return a, b


def one_of(field: str, value: object, choices: Sequence[object]) -> object:
    """Require value to be one of choices."""
    if value not in choices:
        raise ConfigError(field, value, f"must be one of {list(choices)}")
    return value
