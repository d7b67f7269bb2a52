"""Parameters declared once: unit, description, range and tunability on the model's dataclass fields.

The model checks its parameters from these declarations (:func:`check_declared`),
and the FMU adapters generate their variable tables from the same declarations
(:func:`fmus.fmi.variables.declared_parameters`), so that the range an FMU
declares is exactly the range its model accepts.  FMI ranges are closed, so
"> 0" is declared as ``min = GREATER_THAN_ZERO``, the smallest positive double:
for a double x, ``x >= GREATER_THAN_ZERO`` holds exactly when ``x > 0``.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Optional

from . import _checks

#: The smallest positive double (4.9e-324): ``x >= GREATER_THAN_ZERO`` is ``x > 0`` for every double x.
GREATER_THAN_ZERO = math.ulp(0.0)


@dataclass(frozen=True)
class Quantity:
    """What a parameter means: unit (as in the FMUs' UnitDefinitions; None: none or mixed), one-line
    description, closed range [min, max] (None: unbounded), tunable (may change between steps),
    integer (an Integer parameter), choices (a String parameter: the values it accepts, which the
    modelDescription lists for masters)."""

    unit: Optional[str]
    description: str
    min: Optional[float] = None
    max: Optional[float] = None
    tunable: bool = False
    integer: bool = False
    choices: tuple[str, ...] = ()


def declare(default: Any, unit: Optional[str], description: str, *, min: Optional[float] = None,
            max: Optional[float] = None, tunable: bool = False, integer: bool = False,
            choices: tuple[str, ...] = ()) -> Any:
    """A dataclass field with its :class:`Quantity` (``min=GREATER_THAN_ZERO`` for "> 0")."""
    return dataclasses.field(default=default, metadata={"quantity": Quantity(unit, description, min, max,
                                                                              tunable, integer, tuple(choices))})


def quantities(cls: type) -> dict[str, tuple[Any, Quantity]]:
    """(default, quantity) of every declared field of a dataclass, in field order."""
    return {f.name: (f.default, f.metadata["quantity"]) for f in dataclasses.fields(cls) if "quantity" in f.metadata}


def check_value(name: str, value: Any, quantity: Quantity) -> float:
    """``value`` as a float within the declared range; ValueError naming the parameter otherwise."""
    if quantity.min == GREATER_THAN_ZERO:
        number = _checks.positive(name, value)
    elif quantity.min == 0.0:
        number = _checks.nonnegative(name, value)
    else:
        number = _checks.finite(name, value)
        if quantity.min is not None and number < quantity.min:
            raise ValueError(f"parameter {name!r} must be >= {quantity.min!r}, got {value!r}")
    if quantity.max is not None and number > quantity.max:
        raise ValueError(f"parameter {name!r} must be <= {quantity.max!r}, got {value!r}")
    return number


def check_declared(instance: Any) -> None:
    """Check (and store as float) every declared Real field of a frozen dataclass instance; a pair
    field (one value per wheel or channel) is checked entry by entry."""
    for name, (default, quantity) in quantities(type(instance)).items():
        if quantity.integer or isinstance(default, (bool, str)):
            continue  # Integer, Boolean and String parameters have their own checks
        value = getattr(instance, name)
        if isinstance(value, (tuple, list)):
            checked = _checks.pair(name, value, lambda n, v: check_value(n, v, quantity))
        else:
            checked = check_value(name, value, quantity)
        object.__setattr__(instance, name, checked)
