"""Argument guards shared by the model classes.

Every guard raises ``ValueError`` whose message names the parameter, so that a
bad value in a scenario file or an FMU parameter is reported where it came from.
"""
from __future__ import annotations

import math
from typing import Iterable


def _number(name: str, value, what: str = "a number") -> float:
    """``value`` as float (NaN and inf included); ValueError naming the parameter if it is none."""
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"parameter {name!r} must be {what}, got {value!r}") from None


def finite(name: str, value: float) -> float:
    """Return ``value`` as float; raise ValueError if it is not a finite number."""
    number = _number(name, value)
    if not math.isfinite(number):
        raise ValueError(f"parameter {name!r} must be finite, got {value!r}")
    return number


def positive(name: str, value: float) -> float:
    """Finite and strictly positive."""
    number = finite(name, value)
    if number <= 0.0:
        raise ValueError(f"parameter {name!r} must be > 0, got {value!r}")
    return number


def nonnegative(name: str, value: float) -> float:
    """Finite and >= 0."""
    number = finite(name, value)
    if number < 0.0:
        raise ValueError(f"parameter {name!r} must be >= 0, got {value!r}")
    return number


def positive_or_inf(name: str, value: float) -> float:
    """Strictly positive; +inf allowed (used for 'no limit')."""
    number = _number(name, value)
    if math.isnan(number) or number <= 0.0:
        raise ValueError(f"parameter {name!r} must be > 0 (inf for no limit), got {value!r}")
    return number


def positive_int(name: str, value: int) -> int:
    """An integer >= 1 (floats with an integral value are accepted)."""
    number = _number(name, value, "an integer")
    if not math.isfinite(number) or number != int(number) or number < 1:
        raise ValueError(f"parameter {name!r} must be an integer >= 1, got {value!r}")
    return int(number)


def pair(name: str, values: Iterable[float], check=finite) -> tuple[float, float]:
    """A pair of numbers (left, right) or (channel 1, channel 2), each checked."""
    items = tuple(values)
    if len(items) != 2:
        raise ValueError(f"parameter {name!r} must have 2 entries, got {len(items)}")
    return (check(f"{name}[0]", items[0]), check(f"{name}[1]", items[1]))


def choice(name: str, value: str, allowed: Iterable[str]) -> str:
    """One of a fixed set of strings."""
    allowed = tuple(allowed)
    if value not in allowed:
        raise ValueError(f"parameter {name!r} must be one of {', '.join(allowed)}; got {value!r}")
    return value
