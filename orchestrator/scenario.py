"""The scenario as a frozen, validated data model: components (FMU archives and start values),
connections, recorded signals, variants, input signals and the experiment.

Nothing here reads a file or instantiates an FMU.  Scenarios are made by
:class:`orchestrator.builder.ScenarioBuilder`, which the front ends (TOML files
in :mod:`orchestrator.scenario_files`, SSP packages in :mod:`orchestrator.ssp`)
call; every check against an FMU's modelDescription is in this module, so a
changed copy (``with_*``, :func:`configure`) is checked exactly like a file.
Every problem raises :class:`ScenarioError` naming the item and where it is.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping, NamedTuple, Optional

import numpy as np

from asmc_cosim.fmus.time_grid import MAX_STEPS, communication_steps, point_at_or_after  # one rule with the direct simulator
from .errors import InputError
from .fmi import KINDS, NUMERIC_KINDS
from .fmi.model_exchange import IntegratorSettings
from .loops import LoopSettings
from .step_control import StepControlSettings
from .fmi.types import integer_range
from .fmu import FmuArchive

ALGORITHMS = ("gauss-seidel", "jacobi")
#: How a Jacobi master feeds an input over a step: "none" holds the value read at t; "linear" feeds the
#: value extrapolated to the middle of the step from the last two values read.
EXTRAPOLATIONS = ("none", "linear")
#: Variable types a master can record or exchange: every number of FMI 2.0 and 3.0 (:mod:`.fmi.types`).
NUMERIC_TYPES = NUMERIC_KINDS
NUMERIC_NAMES = ", ".join(NUMERIC_TYPES[:-1]) + " or " + NUMERIC_TYPES[-1]  # for messages


def value_kind(variable: Any) -> str:
    """The kind each value of ``variable`` is moved as: its type, or an array's element type."""
    return getattr(variable, "element_type", variable.type)


def is_array(variable: Any) -> bool:
    return bool(getattr(variable, "shape", ()))


def movable(variable: Any) -> bool:
    """A number, or an array of numbers whose extents are known: what the master records, connects and
    sets from the step loop."""
    return value_kind(variable) in NUMERIC_TYPES and getattr(variable, "shape", ()) is not None


#: Types recorded as text, in a file of their own (texts.csv): a String as it is, a Binary as hex digits.
TEXT_TYPES = ("String", "Binary")


def is_text(variable: Any) -> bool:
    return variable.type in TEXT_TYPES


_HEX_PAIRS = re.compile(r"(?:[0-9a-fA-F]{2})*")


def text_value_problem(type_name: str, text: str) -> str:
    """Why ``text`` cannot be a value of a String or Binary ("" when it can): an FMI string ends at its first
    NUL, and a Binary value is written as pairs of hex digits, nothing between them."""
    if type_name == "Binary" and not _HEX_PAIRS.fullmatch(text):
        return "written as pairs of hex digits, e.g. \"0a0bff\" (no spaces, no 0x)"
    if type_name == "String" and "\0" in text:
        return "an FMI string cannot hold a NUL character (it would end there)"
    return ""


def value_count(variable: Any) -> int:
    """How many values ``variable`` holds: 1, or an array's number of elements."""
    return math.prod(getattr(variable, "shape", ()) or ())


def element_names(name: str, variable: Any) -> list[str]:
    """The names of ``variable``'s values as results columns: ``name``, or an array's elements in FMI 3.0's
    row-major order, indexed from 1 ("y[1]", "A[1,2]")."""
    shape = getattr(variable, "shape", ())
    if not shape:
        return [name]
    return [f"{name}[{','.join(str(i + 1) for i in index)}]" for index in np.ndindex(*shape)]


class ScenarioError(InputError):
    """A scenario that cannot run; the message names the item and where it is."""




def is_finite_number(value: Any) -> bool:
    """A finite int or float that a double can hold (a TOML integer of 400 digits cannot: False, not
    OverflowError)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def shown(value: Any, limit: int = 40) -> str:
    """``repr(value)`` cut to ``limit`` characters for a message (a 400-digit integer is not read in full)."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit - 3]}... ({len(text)} characters)"


MAX_NAME_LENGTH = 100  # characters of a component, variant or sweep name (it becomes a file or folder name)


def check_name(name: Any, what: str, where: str, dots: bool = True) -> None:
    """A name from a user's file that becomes part of a file or folder name (a variant's folder under
    --out, a sweep's default folder, a temporary folder, a column "component.variable"): refused, never
    mapped, unless it is one plain path component: no separator, not "." or "..", no control character,
    at most :data:`MAX_NAME_LENGTH` characters (and no "." at all where ``dots`` is False)."""
    text = name if isinstance(name, str) else ""
    bad = (not text.strip() or text in (".", "..") or any(c in text for c in "/\\") or len(text) > MAX_NAME_LENGTH
           or any(ord(c) < 32 or ord(c) == 127 for c in text) or (not dots and "." in text))
    if bad:
        rule = "no '/', '\\' or control characters, not '.' or '..', " + ("no '.', " if not dots else "") + \
               f"at most {MAX_NAME_LENGTH} characters"
        shown = repr(name) if len(repr(name)) <= 60 else repr(name)[:57] + "..."
        raise ScenarioError(f"{where}: {what} {shown} cannot be used as a file or folder name ({rule})")


class FrozenMap(dict):
    """A read-only dict (picklable for Dask workers, unlike ``types.MappingProxyType``)."""

    def _refuse(self, *args: Any, **kwargs: Any) -> None:
        raise TypeError("a scenario is immutable: use its with_* methods or orchestrator.scenario.configure")

    __setitem__ = __delitem__ = clear = pop = popitem = setdefault = update = __ior__ = _refuse

    def __reduce__(self):
        return (FrozenMap, (dict(self),))


def frozen(value: Any) -> Any:
    """``value`` with every dict made a :class:`FrozenMap` and every list a tuple (recursively)."""
    if isinstance(value, dict):
        return FrozenMap({k: frozen(v) for k, v in value.items()})
    if isinstance(value, (list, tuple)):
        return tuple(frozen(v) for v in value)
    return value


@dataclass(frozen=True)
class Connection:
    src: str
    src_var: str
    dst: str
    dst_var: str

    def __str__(self) -> str:
        return f"{self.src}.{self.src_var} -> {self.dst}.{self.dst_var}"


@dataclass(frozen=True)
class Experiment:
    """Start and stop time [s], communication step [s], master algorithm and the number of steps;
    ``output_interval`` [s]: the results hold every ``output_every``-th communication point (and the last),
    None: every one."""

    start: float
    stop: float
    step: float
    algorithm: str
    steps: int
    extrapolation: str = "none"  # see EXTRAPOLATIONS
    output_interval: Optional[float] = None
    output_every: int = 1
    loop: Optional[LoopSettings] = None  # how algebraic loops are solved (None: refused)
    step_control: Optional[StepControlSettings] = None  # a variable step (None: the fixed step)

    @classmethod
    def make(cls, start: float, stop: float, step: float, algorithm: str = "gauss-seidel",
             where: str = "<scenario>", extrapolation: str = "none",
             output_interval: Optional[float] = None, loop: Optional[LoopSettings] = None,
             step_control: Optional[StepControlSettings] = None) -> "Experiment":
        if step_control is not None:
            problem = step_control.problem(step) if is_finite_number(step) else None
            if problem:
                raise ScenarioError(f"{where}: [experiment] {problem}")
            if output_interval is not None or extrapolation != "none":
                raise ScenarioError(f"{where}: [experiment] step_control takes the points its steps reach: "
                                    f"{'output_interval' if output_interval is not None else 'extrapolation'} "
                                    "needs the fixed step")
        if loop is not None:
            problem = loop.problem()
            if problem:
                raise ScenarioError(f"{where}: [experiment] {problem}")
            if algorithm != "gauss-seidel":
                raise ScenarioError(f"{where}: [experiment] loop_solver = {loop.method!r} needs algorithm = "
                                    "\"gauss-seidel\" (a loop is solved in the dependency order of the exchange)")
        if algorithm not in ALGORITHMS:
            raise ScenarioError(f"{where}: [experiment] algorithm must be one of {', '.join(ALGORITHMS)}, "
                                f"got {shown(algorithm)}")
        if extrapolation not in EXTRAPOLATIONS:
            raise ScenarioError(f"{where}: [experiment] extrapolation must be one of {', '.join(EXTRAPOLATIONS)}, "
                                f"got {shown(extrapolation)}")
        if extrapolation != "none" and algorithm != "jacobi":
            raise ScenarioError(f"{where}: [experiment] extrapolation = {extrapolation!r} needs algorithm = "
                                "\"jacobi\" (Gauss-Seidel feeds each input the value of this very point)")
        try:
            steps = communication_steps(start, stop, step, whole=step_control is None)
        except ValueError as err:
            raise ScenarioError(f"{where}: [experiment] {err}") from None
        every = 1 if output_interval is None else output_every(output_interval, float(step), where)
        return cls(float(start), float(stop), float(step), algorithm, steps, extrapolation,
                   None if output_interval is None else float(output_interval), every, loop, step_control)


def output_every(interval: Any, step: float, where: str) -> int:
    """How many communication steps an output interval [s] spans: a whole multiple of the step (to 1e-9 of
    it), so that every recorded row is a communication point."""
    if not is_finite_number(interval) or interval <= 0:
        raise ScenarioError(f"{where}: [experiment] output_interval must be a number > 0, got {shown(interval)}")
    ratio = interval / step
    if not math.isfinite(ratio) or ratio > MAX_STEPS:
        raise ScenarioError(f"{where}: [experiment] output_interval = {interval!r} s holds {ratio:.3g} steps of "
                            f"{step!r} s; at most 2**53 can be counted")
    every = round(ratio)
    if every < 1 or abs(ratio - every) > 1e-9 * max(ratio, 1.0):
        raise ScenarioError(f"{where}: [experiment] output_interval = {interval!r} s is not a whole multiple of the "
                            f"step {step!r} s (it is {ratio:.6g} steps): each recorded row is a communication point")
    return every


#: Relative tolerance of "a row at this communication time" (fmpy's, math.isclose's default): a CSV time
#: written as 0.3 takes effect at the communication point 3 * 0.1 = 0.30000000000000004.
ROW_TIME_TOLERANCE = 1e-9


def held(times: np.ndarray, row_times: np.ndarray, values: np.ndarray) -> np.ndarray:
    """The value of the last row at or before each time (within ROW_TIME_TOLERANCE); the first row's
    value before it: a discrete signal held piecewise constant."""
    rows = np.searchsorted(row_times, times + ROW_TIME_TOLERANCE * np.abs(times), side="right") - 1
    return values[np.maximum(rows, 0)]


class SignalTarget(NamedTuple):
    """One input an input-signal column feeds; ``held``: piecewise constant, else interpolated."""

    column: str
    component: str
    variable: str
    type: str
    held: bool


@dataclass(frozen=True, eq=False)
class InputSignals:
    """Input signals from a CSV file (time first), fed to FMU inputs at every communication point.

    A continuous Real or Float32 input is interpolated linearly between rows; a discrete one (variability
    "discrete") and every integer, Boolean and Enumeration input is held piecewise constant, from the
    row at or before the communication time, as fmpy feeds them.  Before the first row and after
    the last the values are held.  ``targets`` lists the inputs fed (:class:`SignalTarget`).
    """
    name: str
    path: Path
    time: np.ndarray
    columns: Mapping[str, np.ndarray]
    targets: tuple[SignalTarget, ...]
    sha256: str = ""

    def sampled(self, times: np.ndarray, kind: str) -> tuple[list[int], np.ndarray]:
        """(indices of the targets of FMI type ``kind``, len(times) x that many values, C-contiguous)."""
        chosen = [j for j, target in enumerate(self.targets) if target.type == kind]
        integer = KINDS[kind].integer or kind == "Boolean"  # held, exact (a UInt64 above 2**53 too)
        text = KINDS[kind].dtype is None  # String, Binary: held, as text
        out = np.empty((len(times), len(chosen)), dtype=object if text else KINDS[kind].dtype if integer
                       else np.float64)
        for i, j in enumerate(chosen):
            target = self.targets[j]
            column = self.columns[target.column]
            out[:, i] = held(times, self.time, column) if target.held else np.interp(times, self.time, column)
        return chosen, out


@dataclass(frozen=True, eq=False)
class Component:
    """An FMU in the scenario: its name, the FMU as written (name or path), the archive (opened for the
    interface the master runs), the start values and, for a Model Exchange FMU, how the master integrates it."""

    name: str
    fmu: str
    archive: FmuArchive
    parameters: Mapping[str, Any] = field(default_factory=FrozenMap)
    integrator: Optional[IntegratorSettings] = None  # a Model Exchange FMU's (None: co-simulation)

    def with_start(self, var: str, value: Any, where: str, what: str = "parameter") -> "Component":
        """A copy with the start value of ``var`` set, checked against the modelDescription."""
        check_start_value(self, var, value, where, what)
        return replace(self, parameters=FrozenMap({**self.parameters, var: value}))


def check_start_value(component: Component, var: str, value: Any, where: str, what: str) -> None:
    """Only parameters and inputs take start values, of their declared type, finite, within min and max; an
    array's value is a list of its elements (nested by dimension or flat, row-major), each checked so."""
    variables = component.archive.variables
    if var not in variables:
        raise ScenarioError(f"{where}: {what} {var!r}: {component.name!r} ({component.archive.path.name}) has no "
                            f"variable of that name")
    v = variables[var]
    if v.causality == "structuralParameter":  # an array's extent: the master keeps the FMU's
        raise ScenarioError(f"{where}: {what} {var!r} of {component.name!r} is a structural parameter (the extent "
                            "of arrays); this master keeps its start value")
    if v.causality not in ("parameter", "input") or v.variability == "constant":
        raise ScenarioError(f"{where}: {what} {var!r} of {component.name!r} has causality {v.causality!r} and "
                            f"variability {v.variability!r}: only parameters and inputs take start values")
    if not is_array(v):
        _check_scalar_start(component, var, v, v.type, value, where, what)
        return
    if not movable(v):
        raise ScenarioError(f"{where}: {what} {var!r} of {component.name!r} is a {v.type} of extents this master "
                            "cannot read or cannot set")
    elements = flat_elements(value)
    count = value_count(v)
    if elements is None or len(elements) != count:
        raise ScenarioError(f"{where}: {what} {var!r} of {component.name!r} is a {v.type} of shape "
                            f"{'x'.join(map(str, v.shape))}: give a list of its {count} values (row-major); got "
                            f"{shown(value)}")
    for name, element in zip(element_names(var, v), elements):
        _check_scalar_start(component, name, v, v.element_type, element, where, what)


def flat_elements(value: Any) -> Optional[list]:
    """A list (nested lists read row-major) as its flat list of elements; None when ``value`` is no list."""
    if not isinstance(value, (list, tuple)):
        return None
    out: list = []
    for item in value:
        out.extend(flat_elements(item) if isinstance(item, (list, tuple)) else [item])
    return out


def _check_scalar_start(component: Component, var: str, v: Any, type_name: str, value: Any, where: str,
                        what: str) -> None:
    kind = KINDS.get(type_name)
    if kind is None:
        raise ScenarioError(f"{where}: {what} {var!r} of {component.name!r} is of type {type_name}, which this "
                            f"master cannot set (it sets {', '.join(KINDS)})")
    whole = lambda x: isinstance(x, int) and not isinstance(x, bool)  # noqa: E731
    ok = (isinstance(value, bool) if type_name == "Boolean" else isinstance(value, str) if kind.dtype is None
          else whole(value) if kind.integer else isinstance(value, (int, float)) and not isinstance(value, bool))
    if not ok:
        text_like = kind.dtype is None and isinstance(value, (int, float)) and not isinstance(value, bool)
        raise ScenarioError(f"{where}: {what} {var!r} of {component.name!r} is {type_name}; got {shown(value)}"
                            + ("; a Binary value is written as hex digits, e.g. \"666f6f\"" if type_name == "Binary"
                               else "")
                            + (f"; a value that reads as a number needs quotes to be text: \"{value}\" (with --set, "
                               f"'\"{value}\"')" if text_like else ""))
    choices = component.archive.string_choices.get(var) if type_name == "String" else None
    if choices and value not in choices:  # the FMU would refuse it only once instantiated
        raise ScenarioError(f"{where}: {what} {var!r} of {component.name!r} must be one of "
                            f"{', '.join(map(repr, choices))} (its modelDescription says); got {shown(value)}")
    items = getattr(getattr(v, "declaredType", None), "items", None)
    if type_name.startswith("Enumeration") and items and value not in [int(item.value) for item in items]:
        listed = ", ".join(f"{item.value} ({item.name})" for item in items)
        raise ScenarioError(f"{where}: {what} {var!r} of {component.name!r} is an Enumeration of "
                            f"{v.declaredType.name}: one of {listed}; got {shown(value)}")
    problem = text_value_problem(type_name, value) if type_name in TEXT_TYPES else ""
    if problem:
        raise ScenarioError(f"{where}: {what} {var!r} of {component.name!r} is {type_name}, {problem}; got "
                            f"{shown(value)}")
    if kind.dtype is not None and not kind.integer and type_name != "Boolean":
        limit = float(np.finfo(kind.dtype).max)
        if not is_finite_number(value) or abs(value) > limit:
            raise ScenarioError(f"{where}: {what} {var!r} of {component.name!r} must be a finite number a "
                                f"{'double' if type_name == 'Real' else type_name} can hold, got {shown(value)}")
    if kind.integer:
        low, high = integer_range(type_name)
        if not low <= value <= high:
            # the FMI setter takes a fixed-width integer: a larger value would arrive wrapped, silently
            size = "32-bit Integer" if kind.fmi2 is not None else type_name
            raise ScenarioError(f"{where}: {what} {var!r} of {component.name!r} = {shown(value)} does not fit FMI's "
                                f"{size} [{low}, {high}]")
    if kind.dtype is not None and type_name != "Boolean":
        low, high = _bound(v.min), _bound(v.max)
        if (low is not None and value < low) or (high is not None and value > high):
            opening = "(-inf" if low is None else "(0" if low == math.ulp(0.0) else f"[{low:g}"  # min 5e-324: > 0
            span = f"{opening}, {'inf)' if high is None else f'{high:g}]'}"
            raise ScenarioError(f"{where}: {what} {var!r} of {component.name!r} = {value!r} is outside its declared "
                                f"range {span}")


@dataclass(frozen=True)
class Event:
    """A timed event: ``values`` {(component, variable): value} set at the first communication point at or
    after ``time`` [s] (:meth:`step`), before that point's exchange, so that the step from it sees them.
    ``where`` names the event in messages (file and line)."""

    time: float
    values: Mapping[tuple[str, str], Any]
    where: str = "<scenario>"

    def step(self, experiment: Experiment) -> Optional[int]:
        """The index k of the communication point the event is applied at; None past the stop (a run asked to
        stop earlier than its scenario: the event is not reached)."""
        k = point_at_or_after(experiment.start, experiment.step, experiment.steps, self.time)
        return k if k <= experiment.steps else None

    def described(self, experiment: Experiment) -> dict[str, Any]:
        """The event as the run's metadata gives it (``applied`` turns true when it is)."""
        k = self.step(experiment)
        at = (None if k is None else experiment.stop if k == experiment.steps else
              experiment.start + k * experiment.step)
        return {"time": self.time, "applied_at": at, "step": k, "applied": False,
                "set": {f"{c}.{v}": value for (c, v), value in self.values.items()}}


def check_event_target(component: Component, var: str, value: Any, where: str) -> None:
    """What an event may set: a tunable parameter, or an input (not one a feed sets: :meth:`Scenario.fed_by`),
    with a value checked as a start value is."""
    check_start_value(component, var, value, where, "event variable")
    v = component.archive.variables[var]
    if v.causality == "parameter" and v.variability != "tunable":
        raise ScenarioError(f"{where}: event variable {var!r} of {component.name!r} is a {v.variability} parameter: "
                            "FMI lets a master change only tunable parameters (and inputs) once the simulation "
                            "runs; set it as a start value instead")


def check_event_times(events: tuple[Event, ...], experiment: Experiment) -> None:
    """Every event's time within the scenario's own [start, stop]: one outside would never be applied (a
    shorter run asked for later, ``--stop``, may leave events out: :meth:`Scenario.with_experiment`)."""
    for event in events:
        if not experiment.start <= event.time <= experiment.stop:
            raise ScenarioError(f"{event.where}: event time {event.time!r} s is outside the experiment "
                                f"[{experiment.start!r}, {experiment.stop!r}] s: it would never be applied")


def _bound(text: Any) -> Optional[float]:
    try:
        return None if text in (None, "") else float(text)
    except (TypeError, ValueError):
        return None


def unrecordable_outputs(scenario: "Scenario") -> list[str]:
    """"component.variable (Type)" of every output whose type cannot be recorded (arrays of String or Binary,
    arrays of unknown extents, Clocks): left out of every results file, so the user is told."""
    return [f"{name}.{v.name} ({v.type})" for name, c in scenario.components.items()
            for v in c.archive.variables.values() if v.causality == "output" and not movable(v) and not is_text(v)]


def recordable(variable: Any) -> bool:
    """Whether a run records ``variable`` when the scenario names no ``record`` list (every output that
    :func:`check_recordable` accepts)."""
    return movable(variable) or is_text(variable)


def text_connections(scenario: "Scenario") -> list:
    """The connections of String and Binary variables (the step loop moves numbers; these are passed one
    value at a time, execution.TextConnections)."""
    return [c for c in scenario.connections if is_text(scenario.components[c.src].archive.variables[c.src_var])]


def text_columns(scenario: "Scenario") -> list[tuple[str, str, str]]:
    """(component, variable, type) of each recorded String or Binary: the columns of texts.csv."""
    return [(comp, var, v.type) for comp, var in scenario.record
            for v in [scenario.components[comp].archive.variables[var]] if is_text(v)]


def check_recordable(variable: Any, name: str, where: str) -> None:
    """Refuse to record a variable the master cannot read: neither a number or an array of numbers
    (:func:`movable`) nor a String or Binary (:func:`is_text`)."""
    if not movable(variable) and not is_text(variable):
        raise ScenarioError(f"{where}: recorded variable {name!r} is of type {variable.type}, which cannot be "
                            f"recorded (record {NUMERIC_NAMES} variables or arrays of them, String or Binary)")


def result_columns(scenario: "Scenario") -> list[tuple[str, str]]:
    """(column name, kind) of each results column after time: a recorded scalar is one column, an array one
    per element ("plant.y[2]")."""
    columns = []
    for comp, var in scenario.record:
        v = scenario.components[comp].archive.variables[var]
        if is_text(v):
            continue  # in texts.csv (text_columns)
        columns.extend((f"{comp}.{name}", value_kind(v)) for name in element_names(var, v))
    return columns


def enumeration_items(scenario: "Scenario") -> dict[str, dict[str, str]]:
    """For each recorded Enumeration: its items, value (as text, a JSON key) to name."""
    out = {}
    for comp, var in scenario.record:
        v = scenario.components[comp].archive.variables[var]
        declared = getattr(v, "declaredType", None)
        if v.type.startswith("Enumeration") and declared is not None:
            out[f"{comp}.{var}"] = {str(item.value): item.name for item in getattr(declared, "items", [])}
    return out


@dataclass(frozen=True, eq=False)
class Scenario:
    """A validated co-simulation set-up.  Immutable: every change makes a checked copy.

    ``variant`` names the variant applied by :func:`configure` (None: the base
    scenario) and ``overrides`` the start values set on top of it (the CLI's
    ``--set``); both go into the run's metadata.  ``analysis`` is opaque to the
    master (the robot's ``[analysis.tracking]`` table, for example).
    """
    name: str
    path: Optional[Path]
    description: str
    experiment: Experiment
    components: Mapping[str, Component]
    connections: tuple[Connection, ...]
    record: tuple[tuple[str, str], ...]
    variants: Mapping[str, Mapping[tuple[str, str], Any]]
    analysis: Mapping[str, Any]
    source: str = ""
    inputs: tuple[InputSignals, ...] = ()
    events: tuple[Event, ...] = ()  # in time order
    variant: Optional[str] = None
    overrides: Mapping[tuple[str, str], Any] = field(default_factory=FrozenMap)

    def with_overrides(self, overrides: Mapping[tuple[str, str], Any], origin: str = "override") -> "Scenario":
        """A copy with start values replaced, each checked as in a file; ``origin`` says where they came from."""
        components = dict(self.components)
        for (comp, var), value in overrides.items():
            where = f"{origin} {comp}.{var}"
            if comp not in components:
                raise ScenarioError(f"{where}: unknown component {comp!r} (components: {', '.join(components)})")
            components[comp] = components[comp].with_start(var, value, where, what="parameter")
            self.check_settable(comp, var, where)
        return replace(self, components=FrozenMap(components))

    def fed_by(self, component: str, variable: str) -> Optional[str]:
        """What sets input ``component.variable`` at every communication point (a connection, a column of an
        input file), or None."""
        for c in self.connections:
            if c.dst == component and c.dst_var == variable:
                return f"connection {str(c)!r}"
        for signals in self.inputs:
            for target in signals.targets:
                if target.component == component and target.variable == variable:
                    return f"column {target.column!r} of {signals.path.name}"
        return None

    def check_settable(self, component: str, variable: str, where: str) -> None:
        """A start value of an input that a connection or an input file feeds cannot take effect (the feed
        sets it before the first step and at every point after): refused, naming the feed."""
        feed = self.fed_by(component, variable)
        if feed is not None:
            raise ScenarioError(f"{where}: {component}.{variable} is an input fed by {feed}, which sets it at "
                                "every communication point: a start value cannot take effect (set the value at "
                                "its source instead)")

    def with_experiment(self, origin: str = "experiment setting", **changes: Any) -> "Scenario":
        """A copy with experiment settings (start, stop, step, algorithm, output_interval) changed, checked as
        in a file."""
        unknown = set(changes) - {"start", "stop", "step", "algorithm", "output_interval"}
        if unknown:
            raise ScenarioError(f"{origin}: unknown experiment setting {sorted(unknown)[0]!r}")
        exp = self.experiment
        table = {"start": exp.start, "stop": exp.stop, "step": exp.step, "algorithm": exp.algorithm, **changes}
        for key in ("start", "stop", "step"):
            value = table[key]
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ScenarioError(f"{origin}: {key} must be a number, got {value!r}")
        where = (", ".join(f"--{k.replace('_', '-')} {shown(v)}" for k, v in changes.items()) if origin == OPTIONS else
                 f"{origin} " + ", ".join(f"{k}={shown(v)}" for k, v in changes.items()))
        extrapolation = exp.extrapolation if table["algorithm"] == "jacobi" else "none"
        interval = changes.get("output_interval", exp.output_interval)
        # an event past a shorter stop is not an error here (the file's own times were checked): it is not
        # reached, and the metadata says so
        return replace(self, experiment=Experiment.make(table["start"], table["stop"], table["step"],
                                                        table["algorithm"], where, extrapolation, interval,
                                                        exp.loop, exp.step_control))

    def with_record(self, record: list[tuple[str, str]]) -> "Scenario":
        """A copy recording ``record`` instead: (component, variable) pairs of numeric variables, each once."""
        for comp, var in record:
            component = self.components.get(comp)
            if component is None or var not in component.archive.variables:
                raise ScenarioError(f"{self.where()}: recorded variable {f'{comp}.{var}'!r}: no such component "
                                    "variable")
            check_recordable(component.archive.variables[var], f"{comp}.{var}", self.where())
        twice = next((r for k, r in enumerate(map(tuple, record)) if r in set(map(tuple, record[:k]))), None)
        if twice is not None:
            raise ScenarioError(f"{self.where()}: {twice[0]}.{twice[1]} is recorded twice")
        return replace(self, record=tuple(tuple(r) for r in record))

    def with_archives(self, archives: Mapping[str, FmuArchive]) -> "Scenario":
        """A copy whose components use other copies of the same FMU files (same SHA-256), e.g. on a worker."""
        components = dict(self.components)
        for name, archive in archives.items():
            if archive.sha256 != components[name].archive.sha256:
                raise ScenarioError(f"{self.where()}: component {name!r}: {archive.path} is another FMU")
            components[name] = replace(components[name], archive=archive)
        return replace(self, components=FrozenMap(components))

    def check_step_control(self, where: str) -> None:
        """With ``step_control``: every FMU a co-simulation one that can save and restore its state, and no
        input file or timed event (both are given on the fixed grid)."""
        if self.experiment.step_control is None:
            return
        for name, component in self.components.items():
            if component.archive.model_exchange:
                raise ScenarioError(f"{where}: step_control rolls steps back with the FMUs' saved states; "
                                    f"component {name!r} is a Model Exchange FMU, whose solver's history the "
                                    "master does not roll back")
            if not component.archive.model_description.coSimulation.canGetAndSetFMUstate:
                raise ScenarioError(f"{where}: step_control rolls steps back with the FMUs' saved states, and "
                                    f"component {name!r} ({component.archive.path.name}) cannot save its state "
                                    "(canGetAndSetFMUstate is not true)")
        if self.inputs or self.events:
            raise ScenarioError(f"{where}: step_control takes steps of its own size; "
                                f"{'[inputs] signal files' if self.inputs else '[[events]]'} need the fixed step")
        sources = {f"{c.src}.{c.src_var}": c for c in self.connections}
        for name in self.experiment.step_control.outputs:
            connection = sources.get(name)
            if connection is None or self.components[connection.src].archive.variables[connection.src_var].type \
                    not in ("Real", "Float64"):
                raise ScenarioError(f"{where}: step_control output {name!r} is not a Real output that feeds a "
                                    "connection (the outputs compared are those the exchange reads)")

    def with_variant(self, name: Optional[str]) -> "Scenario":
        """The scenario with a variant's overrides applied (None: the base scenario)."""
        if name is None:
            return self
        if name not in self.variants:
            known = ", ".join(self.variants) or "none"
            raise ScenarioError(f"{self.where()}: unknown variant {name!r} (variants: {known})")
        if self.variant is not None and self.variant != name:
            raise ScenarioError(f"{self.where()}: variant {name!r} asked of a scenario already set to variant "
                                f"{self.variant!r}")
        applied = self.with_overrides(self.variants[name], origin=f"variant {name!r}:")
        return replace(applied, variant=name)

    def where(self) -> str:
        return str(self.path) if self.path else "<scenario>"


#: The origin of experiment settings given to :func:`configure`: messages name them as the CLI's options.
OPTIONS = "options"


def configure(scenario: Scenario, variant: Optional[str] = None,
              overrides: Optional[Mapping[tuple[str, str], Any]] = None, origin: str = "--set",
              experiment_origin: str = OPTIONS, **experiment: Any) -> Scenario:
    """The scenario as one run uses it: the variant, then ``overrides``, then the experiment settings.

    This is the one place where a variant, the CLI's ``--set``, ``--stop`` and
    ``--step`` (and the same arguments of the Python API) are applied; a
    setting given as None is left as it is (0 is a value, checked like any other).  ``origin`` and
    ``experiment_origin`` are what an error names as the source of the overrides and of the settings.
    """
    configured = scenario.with_variant(variant)
    if overrides:
        configured = configured.with_overrides(overrides, origin=origin)
        configured = replace(configured, overrides=FrozenMap({**configured.overrides, **overrides}))
    changes = {key: value for key, value in experiment.items() if value is not None}
    if changes:
        configured = configured.with_experiment(origin=experiment_origin, **changes)
    return configured
