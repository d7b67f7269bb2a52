"""Declarative variable tables: one :class:`Variable` per FMU variable.

An FMU adapter lists its variables once; the slave base registers them with
pythonfmu (value references follow the table order) and the build step writes
units, ranges and dependencies from the same table into the modelDescription.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable, Optional, Union

from ..model.quantity import Quantity, quantities

Value = Union[float, int, bool, str]

CAUSALITIES = ("parameter", "input", "output")
VARIABILITIES = ("fixed", "tunable", "continuous", "discrete")
TYPES = ("Real", "Integer", "Boolean", "String")


@dataclass(frozen=True)
class Variable:
    """One FMU variable.

    Attributes:
        name: FMI name.
        causality: "parameter", "input" or "output".
        variability: "fixed" or "tunable" (parameters), "continuous" or
            "discrete" (inputs and outputs).
        type: "Real", "Integer", "Boolean" or "String".
        start: start value (parameters and inputs).
        unit: unit name as declared in the modelDescription's UnitDefinitions.
        min, max: declared range; inputs and parameters outside it are refused.
        description: one line for tools and the README.
        feedthrough: outputs only; True when the output depends directly on
            the inputs (recomputed on every getReal after a setReal).
        choices: a String parameter's accepted values (the build lists them in
            the modelDescription, :data:`fmus.build.STRING_CHOICES`).
    """

    name: str
    causality: str
    variability: str
    type: str = "Real"
    start: Optional[Value] = None
    unit: Optional[str] = None
    min: Optional[float] = None
    max: Optional[float] = None
    description: str = ""
    feedthrough: bool = False
    choices: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.causality not in CAUSALITIES:
            raise ValueError(f"variable {self.name!r}: causality {self.causality!r} not in {CAUSALITIES}")
        if self.variability not in VARIABILITIES:
            raise ValueError(f"variable {self.name!r}: variability {self.variability!r} not in {VARIABILITIES}")
        if self.type not in TYPES:
            raise ValueError(f"variable {self.name!r}: type {self.type!r} not in {TYPES}")
        if self.causality != "output" and self.start is None:
            raise ValueError(f"variable {self.name!r}: a {self.causality} needs a start value")
        if self.choices and (self.type != "String" or self.start not in self.choices):
            raise ValueError(f"variable {self.name!r}: choices are for a String whose start is one of them")


def parameter(name: str, start: Value, unit: Optional[str] = None, description: str = "", *,
              min: Optional[float] = None, max: Optional[float] = None, tunable: bool = False,
              choices: tuple[str, ...] = ()) -> Variable:
    """A parameter; its type follows the start value (float, int, bool, str)."""
    return Variable(name, "parameter", "tunable" if tunable else "fixed", _type_of(start), start, unit,
                    min, max, description, choices=tuple(choices))


def declared_parameter(name: str, default: Any, quantity: Quantity) -> Variable:
    """The parameter a model declares (:mod:`fmus.model.quantity`): its unit, description, range, tunability."""
    return parameter(name, int(default) if quantity.integer else default, quantity.unit, quantity.description,
                     min=quantity.min, max=quantity.max, tunable=quantity.tunable, choices=quantity.choices)


def declared_parameters(model_class: type, names: Optional[Iterable[str]] = None) -> tuple[Variable, ...]:
    """One parameter per declared field of ``model_class`` (all, or ``names``), named as the field."""
    table = quantities(model_class)
    return tuple(declared_parameter(name, *table[name]) for name in (table if names is None else names))


def declared_pairs(model_class: type, fmu_names: dict[str, str], sides: tuple[str, str] = ("l", "r"),
                   words: tuple[str, str] = ("left", "right")) -> tuple[Variable, ...]:
    """Two parameters per declared pair field (one per wheel): ``fmu_names[field]`` + "_l" / "_r"."""
    table = quantities(model_class)
    result = []
    for field_name, stem in fmu_names.items():
        default, quantity = table[field_name]
        for i in (0, 1):
            one = Quantity(quantity.unit, f"{quantity.description}, {words[i]}", quantity.min, quantity.max,
                           quantity.tunable, quantity.integer)
            result.append(declared_parameter(f"{stem}_{sides[i]}", default[i], one))
    return tuple(result)


def real_input(name: str, start: float, unit: Optional[str] = None, description: str = "", *,
               min: Optional[float] = None, max: Optional[float] = None) -> Variable:
    """A continuous Real input."""
    return Variable(name, "input", "continuous", "Real", float(start), unit, min, max, description)


def output(name: str, unit: Optional[str] = None, description: str = "", *, feedthrough: bool = False,
           type: str = "Real") -> Variable:
    """An output; ``feedthrough=True`` when it depends directly on the inputs."""
    return Variable(name, "output", "continuous" if type == "Real" else "discrete", type, None, unit,
                    None, None, description, feedthrough)


def _type_of(value: Value) -> str:
    if isinstance(value, bool):
        return "Boolean"
    if isinstance(value, int):
        return "Integer"
    if isinstance(value, float):
        return "Real"
    if isinstance(value, str):
        return "String"
    raise TypeError(f"unsupported start value {value!r}")
