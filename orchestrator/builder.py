"""Building a :class:`~orchestrator.scenario.Scenario` item by item, each checked against the FMUs.

The front ends (TOML scenario files, SSP packages, the cross-check folders)
call this builder; they only parse their format and say where each item came
from (``where``: "file:line" or a description), which every error names::

    b = ScenarioBuilder("demo")
    b.set_experiment(0.0, 1.0, 1e-3)
    b.add_component("plant", Path("RobotPlant.fmu"))
    b.set_start("plant", "m", 12.0)
    b.connect("plant", "x", "controller", "x")
    scenario = b.build()            # also rejects algebraic loops and bad variants
"""
from __future__ import annotations

import csv
import hashlib
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence

import numpy as np

from .algorithms import exchange_order
from .fmi import KINDS
from .fmi.types import integer_range
from .fmi.model_exchange import IntegratorSettings
from .loops import LoopSettings
from .step_control import StepControlSettings
from .fmu import CO_SIMULATION, INTERFACES, MODEL_EXCHANGE, FmuArchive, FmuLoadError, open_fmu
from .scenario import (NUMERIC_NAMES, NUMERIC_TYPES, TEXT_TYPES, Component, Connection, Event, Experiment,
                       FrozenMap, InputSignals, Scenario, ScenarioError, SignalTarget, check_event_target,
                       check_event_times, check_name, check_recordable, frozen, is_finite_number, is_text, movable,
                       recordable, shown, text_value_problem)


#: The types an input file feeds, for messages.
FED_TYPES = ", ".join([*NUMERIC_TYPES, *TEXT_TYPES[:-1]]) + " or " + TEXT_TYPES[-1]


class ScenarioBuilder:
    """Collects components, connections, start values, records, variants and inputs; :meth:`build` freezes them."""

    def __init__(self, name: str, path: Optional[Path] = None, description: str = "", source: str = "") -> None:
        self.name, self.path, self.description, self.source = name, path, description, source
        self.where = str(path or "<scenario>")
        self.experiment_where = self.where  # where the experiment was set (step control's refusals name it)
        self.experiment: Optional[Experiment] = None
        self.components: dict[str, Component] = {}
        self.connections: list[Connection] = []
        self.record_list: Optional[list[tuple[str, str]]] = None
        self.variants: dict[str, dict[tuple[str, str], Any]] = {}
        self.variant_where: dict[str, str] = {}
        self.start_where: dict[tuple[str, str], str] = {}  # where each start value was set, for messages
        self.inputs: list[InputSignals] = []
        self.analysis: dict[str, Any] = {}
        self.events: list[Event] = []
        self._fed: dict[tuple[str, str], str] = {}

    def set_experiment(self, start: float, stop: float, step: float, algorithm: str = "gauss-seidel",
                       where: Optional[str] = None, extrapolation: str = "none",
                       output_interval: Optional[float] = None, loop: Optional[LoopSettings] = None,
                       step_control: Optional[StepControlSettings] = None) -> None:
        """``loop``: how algebraic loops are solved (:class:`~.loops.LoopSettings`; None: a loop is refused);
        ``step_control``: a variable step (:class:`~.step_control.StepControlSettings`; ``step`` the first)."""
        self.experiment = Experiment.make(start, stop, step, algorithm, where or self.where, extrapolation,
                                          output_interval, loop, step_control)
        self.experiment_where = where or self.where

    def add_component(self, name: str, fmu: Path | FmuArchive, reference: Optional[str] = None,
                      where: Optional[str] = None, interface: str = CO_SIMULATION,
                      integrator: Optional[IntegratorSettings] = None) -> None:
        """Add the FMU at ``fmu`` (or an archive already opened) as ``name`` (``reference``: the FMU as the
        user wrote it).  ``interface``: "co-simulation" (default), or "model-exchange", where the master
        integrates the FMU as ``integrator`` says (default: cvode, :class:`~.fmi.model_exchange.IntegratorSettings`)."""
        here = where or self.where
        check_name(name, "component name", here, dots=False)  # "component.variable" must split at its dot
        if name in self.components:
            raise ScenarioError(f"{here}: component {name!r} is defined twice")
        if interface not in INTERFACES:
            raise ScenarioError(f"{here}: component {name!r}: interface {interface!r} is not one of "
                                f"{', '.join(INTERFACES)}")
        if integrator is not None and interface != MODEL_EXCHANGE:
            raise ScenarioError(f"{here}: component {name!r}: a solver is for a Model Exchange FMU (interface = "
                                f"\"model-exchange\"); a co-simulation FMU integrates itself")
        if interface == MODEL_EXCHANGE:
            integrator = integrator or IntegratorSettings()
            problem = integrator.problem()
            if problem:
                raise ScenarioError(f"{here}: component {name!r}: {problem}")
        try:
            archive = fmu if isinstance(fmu, FmuArchive) else open_fmu(fmu, interface)
        except FmuLoadError as err:
            raise ScenarioError(f"{here}: component {name!r}: {err}") from None
        if archive.interface != interface:
            raise ScenarioError(f"{here}: component {name!r}: the archive was opened for {archive.interface}, "
                                f"not {interface}")
        self.components[name] = Component(name, reference or str(archive.path), archive, integrator=integrator)

    def set_start(self, component: str, var: str, value: Any, where: Optional[str] = None,
                  what: Optional[str] = None) -> None:
        here = where or self.where
        self.start_where[(component, var)] = f"{here}: start value of {component}.{var}"
        self.components[self._component(component, here)] = self.components[component].with_start(
            var, value, here, what or f"component {component!r}: parameter")

    def connect(self, src: str, src_var: str, dst: str, dst_var: str, where: Optional[str] = None,
                label: Optional[str] = None) -> None:
        """Connect output ``src.src_var`` to input ``dst.dst_var``: same type, compatible units, one feed per input."""
        here = where or self.where
        connection = Connection(src, src_var, dst, dst_var)
        label = label or str(connection)
        self.reference(src, src_var, here, f"connection {label!r}: source")
        self.reference(dst, dst_var, here, f"connection {label!r}: target")
        out = self.components[src].archive.variables[src_var]
        inp = self.components[dst].archive.variables[dst_var]
        if out.causality != "output":
            raise ScenarioError(f"{here}: connection {connection}: the source {src}.{src_var} is a {out.causality}, "
                                "not an output")
        if inp.causality != "input":
            raise ScenarioError(f"{here}: connection {connection}: the target {dst}.{dst_var} is a {inp.causality}, "
                                "not an input")
        if out.type != inp.type:
            raise ScenarioError(f"{here}: connection {connection}: type mismatch, {src}.{src_var} is {out.type} and "
                                f"{dst}.{dst_var} is {inp.type}")
        if not movable(out) and not is_text(out):
            raise ScenarioError(f"{here}: connection {connection}: {out.type} connections are not supported "
                                f"({NUMERIC_NAMES} are, arrays of them, String and Binary)")
        if getattr(out, "shape", ()) != getattr(inp, "shape", ()):
            raise ScenarioError(f"{here}: connection {connection}: shape mismatch, {src}.{src_var} is "
                                f"{_shape_text(out)} and {dst}.{dst_var} is {_shape_text(inp)}")
        if out.unit and inp.unit and out.unit != inp.unit:
            raise ScenarioError(f"{here}: connection {connection}: unit mismatch, {src}.{src_var} is in {out.unit!r} "
                                f"and {dst}.{dst_var} in {inp.unit!r}")
        self._feed(dst, dst_var, str(connection), f"by {connection}", here)
        self.connections.append(connection)

    def record(self, component: str, var: str, where: Optional[str] = None) -> None:
        """Record ``component.var`` (numbers only); without any call, :meth:`build` records every numeric output."""
        here = where or self.where
        self.reference(component, var, here, "recorded variable")
        check_recordable(self.components[component].archive.variables[var], f"{component}.{var}", here)
        self.record_list = self.record_list or []
        if (component, var) in self.record_list:
            raise ScenarioError(f"{here}: {component}.{var} is recorded twice")
        self.record_list.append((component, var))

    def add_variant(self, name: str, overrides: Mapping[tuple[str, str], Any], where: Optional[str] = None) -> None:
        """A named set of start values; checked when :meth:`build` applies it."""
        check_name(name, "variant name", where or self.where)  # compare writes it as a folder name
        self.variants[name] = dict(overrides)
        self.variant_where[name] = where or self.where

    def add_input_signals(self, name: str, path: Path, pairs: Optional[Sequence[tuple[str, str, str, str]]] = None,
                          where: Optional[str] = None) -> None:
        """Feed columns of a CSV file (see :func:`read_signals`) to inputs: numbers (:data:`NUMERIC_NAMES`),
        String (a cell as it is) and Binary (hex digits).

        ``pairs``: (column, component, variable, where) for each fed input;
        None feeds every column to the input of that name of the one component
        that has it (or to the input a "component.variable" column names).
        A continuous Real input is interpolated, any other is held (:class:`InputSignals`).
        """
        here = where or self.where
        time_, columns = self.read(path, here)
        if pairs is None:
            pairs = [(column, *self.input_owner(column, here), here) for column in columns]
        targets = []
        numbers: dict[str, list] = {}
        for column, comp, var, item in pairs:
            if column not in columns:
                raise ScenarioError(f"{item}: {path.name} has no column {column!r} (columns: {', '.join(columns)})")
            self.reference(comp, var, item, f"input signal {column!r}")
            v = self.components[comp].archive.variables[var]
            if v.causality != "input" or (v.type not in NUMERIC_TYPES and not is_text(v)):
                raise ScenarioError(f"{item}: input signal {column!r} -> {comp}.{var}: the target must be "
                                    f"an input of type {FED_TYPES} (it is a {v.type} {v.causality})")
            what = f"{item}: input signal {column!r} of {path.name}"
            if is_text(v):
                _check_text_values(v, time_, columns[column], what)
            else:
                if column not in numbers:
                    numbers[column] = _numbers(time_, columns[column], what)
                _check_signal_values(v, time_, numbers[column], what)
            self._feed(comp, var, f"column {column!r} of {path.name}", f"by column {column!r} of {path.name}", item)
            continuous = v.type in ("Real", "Float32") and v.variability != "discrete"
            targets.append(SignalTarget(column, comp, var, v.type, not continuous))
        mixed = sorted(set(numbers) & {t.column for t in targets if t.type in TEXT_TYPES})
        if mixed:
            raise ScenarioError(f"{here}: column {mixed[0]!r} of {path.name} feeds a String or Binary input and a "
                                "number input: one column, one meaning")
        # each column as its first target's type holds it (a column feeding inputs of two types: as floats)
        kinds = {t.column: t.type for t in targets}
        arrays = {c: np.array(values, dtype=object) if kinds[c] in TEXT_TYPES else
                  signal_column(kinds[c] if all(t.type == kinds[c] for t in targets if t.column == c) else "Real",
                                numbers[c]) for c, values in columns.items() if c in kinds}
        self.inputs.append(InputSignals(name, path, time_, FrozenMap(arrays), tuple(targets),
                                        hashlib.sha256(path.read_bytes()).hexdigest()))

    @staticmethod
    def read(path: Path, where: str) -> tuple[np.ndarray, dict[str, list]]:
        """The time column and the other columns of an input-signal file; errors name the file."""
        if not path.is_file():
            raise ScenarioError(f"{where}: input file not found: {path}")
        try:
            return read_signals(path)
        except ValueError as err:
            raise ScenarioError(f"{where}: input file {path}: {err}") from None

    def input_owner(self, column: str, where: str) -> tuple[str, str]:
        """The (component, input) a column feeds without an explicit target: "comp.var", else the one input of that name."""
        if "." in column and column.split(".", 1)[0] in self.components:
            comp, var = column.split(".", 1)
            return comp, var
        owners = [name for name, c in self.components.items()
                  if column in c.archive.variables and c.archive.variables[column].causality == "input"]
        if len(owners) != 1:
            raise ScenarioError(f"{where}: column {column!r} matches an input of {len(owners)} components; "
                                "say where it goes with connect = [\"column -> component.input\"]")
        return owners[0], column

    def add_event(self, time: float, values: Mapping[str, Any], where: Optional[str] = None) -> None:
        """At ``time`` [s], set ``values`` {"component.variable": value}: tunable parameters or inputs no
        connection or input file feeds (checked by :meth:`build`, when every feed is known)."""
        here = where or self.where
        if not is_finite_number(time):
            raise ScenarioError(f"{here}: event time must be a finite number [s], got {shown(time)}")
        if not isinstance(values, Mapping) or not values:
            raise ScenarioError(f"{here}: an event needs set = {{ \"component.variable\" = value, ... }}, got "
                                f"{shown(values)}")
        pairs = {}
        for text, value in values.items():
            if not isinstance(text, str) or text.count(".") < 1:
                raise ScenarioError(f"{here}: event variable {text!r} must be \"component.variable\"")
            component, var = text.split(".", 1)
            self.reference(component, var, here, "event variable")
            check_event_target(self.components[component], var, value, here)
            pairs[(component, var)] = value
        self.events.append(Event(float(time), FrozenMap(pairs), here))

    def set_analysis(self, analysis: Mapping[str, Any]) -> None:
        """Tables the master carries without reading them (e.g. the robot's [analysis.tracking])."""
        self.analysis = dict(analysis)

    def build(self) -> Scenario:
        """The frozen scenario; every variant must apply, and an algebraic loop is refused now unless the
        experiment has a loop solver."""
        if self.experiment is None:
            raise ScenarioError(f"{self.where}: missing [experiment] table")
        if not self.components:
            raise ScenarioError(f"{self.where}: the scenario has no components")
        record = self.record_list
        if record is None:
            record = [(name, v.name) for name, c in self.components.items() for v in c.archive.variables.values()
                      if v.causality == "output" and recordable(v)]
        scenario = Scenario(name=self.name, path=self.path, description=self.description, experiment=self.experiment,
                            components=FrozenMap(self.components), connections=tuple(self.connections),
                            record=tuple(record), variants=frozen(self.variants), analysis=frozen(self.analysis),
                            source=self.source, inputs=tuple(self.inputs),
                            events=tuple(sorted(self.events, key=lambda e: e.time)))
        check_event_times(scenario.events, scenario.experiment)
        for event in scenario.events:  # an input a feed sets at every point would take the event's value for none
            for component, var in event.values:
                feed = scenario.fed_by(component, var)
                if feed is not None:
                    raise ScenarioError(f"{event.where}: event variable {component}.{var} is an input fed by {feed}, "
                                        "which sets it at every communication point: the event's value would last "
                                        "no step (set it at its source instead)")
        for name, component in self.components.items():  # the file's own start values of fed inputs
            for var in component.parameters:
                scenario.check_settable(name, var, self.start_where.get((name, var), self.where))
        for name in self.variants:
            try:
                scenario.with_variant(name)
            except ScenarioError as err:
                raise ScenarioError(f"{self.variant_where[name]}: {err}") from None
        exchange_order(scenario)
        scenario.check_step_control(self.experiment_where)
        return scenario

    def reference(self, component: str, var: str, where: str, what: str) -> None:
        """Check that ``component.var`` exists; errors say ``what`` it was meant to be."""
        text = f"{component}.{var}"
        if component not in self.components:
            raise ScenarioError(f"{where}: {what} {text!r}: unknown component {component!r} "
                                f"(components: {', '.join(self.components)})")
        if var not in self.components[component].archive.variables:
            raise ScenarioError(f"{where}: {what} {text!r}: {component!r} "
                                f"({self.components[component].archive.path.name}) has no variable {var!r}")

    def _component(self, name: str, where: str) -> str:
        if name not in self.components:
            raise ScenarioError(f"{where}: unknown component {name!r} (components: {', '.join(self.components)})")
        return name

    def _feed(self, comp: str, var: str, feeder: str, by: str, where: str) -> None:
        if (comp, var) in self._fed:
            raise ScenarioError(f"{where}: input {comp}.{var} is fed twice: by {self._fed[(comp, var)]} and {by}")
        self._fed[(comp, var)] = feeder


def _check_signal_values(variable, row_times: np.ndarray, values: np.ndarray, where: str) -> None:
    """An integer or Enumeration column holds whole numbers of its type's range (an Enumeration one of its
    items), a Boolean column 0 or 1, a Float32 one numbers a float can hold; the first bad row is named (row 2
    is the first after the header).  ``values``: floats, or Python ints where the file wrote whole numbers."""
    kind = variable.type
    numbers = np.array([float(x) for x in values])
    low, high = _declared_bound(variable.min), _declared_bound(variable.max)
    outside = ((numbers < low) if low is not None else np.zeros(len(numbers), bool)) | \
        ((numbers > high) if high is not None else np.zeros(len(numbers), bool))
    if outside.any():  # found now, not as a refused set after the FMUs started
        row = int(np.flatnonzero(outside)[0])
        span = f"[{'-inf' if low is None else f'{low:g}'}, {'inf' if high is None else f'{high:g}'}]"
        raise ScenarioError(f"{where}: row {row + 2} (t = {row_times[row]:g}) holds {values[row]!r}, outside the "
                            f"input {variable.name!r}'s declared range {span}")
    if kind == "Real":
        return
    if kind == "Boolean":
        bad, wanted = ~np.isin(numbers, (0.0, 1.0)), "0 or 1 (a Boolean)"
    elif kind == "Float32":
        bad, wanted = np.abs(numbers) > float(np.finfo(np.float32).max), "a number a Float32 can hold"
    else:
        low, high = integer_range(kind)
        bad = np.array([not (isinstance(x, int) or float(x).is_integer()) or not low <= int(x) <= high
                        for x in values], dtype=bool)
        wanted = f"a whole number in [{low}, {high}] (an {kind})"
        items = getattr(getattr(variable, "declaredType", None), "items", None)
        if kind.startswith("Enumeration") and items and not bad.any():
            allowed = sorted(int(item.value) for item in items)
            bad, wanted = ~np.isin(numbers, allowed), f"one of the items {allowed} of {variable.declaredType.name}"
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise ScenarioError(f"{where}: row {row + 2} (t = {row_times[row]:g}) holds {values[row]!r}; the input "
                            f"{variable.name!r} takes {wanted}")


def _shape_text(variable) -> str:
    shape = getattr(variable, "shape", ())
    return "x".join(map(str, shape)) if shape else "a scalar"


def _declared_bound(text) -> Optional[float]:
    try:
        return None if text in (None, "") else float(text)
    except (TypeError, ValueError):
        return None


def signal_column(kind: str, values: list) -> np.ndarray:
    """A checked column (:func:`_check_signal_values`) as the array the inputs are fed from: the kind's own
    integer type for integers (a 64-bit value above 2**53 stays exact), floats otherwise."""
    k = KINDS[kind]
    if k.integer or kind == "Boolean":
        return np.array([int(x) for x in values], dtype=k.dtype)
    return np.array([float(x) for x in values], dtype=np.float64)


def read_signals(path: Path) -> tuple[np.ndarray, dict[str, list[str]]]:
    """A CSV with a header row (optionally quoted names), "time" first, a number in every row, strictly
    increasing.  Each other column is a list of its cells as written (a String keeps its spaces; a number is
    read without them): the input it feeds says how to read them (:func:`_numbers`, or a String's or
    Binary's text).  A quote that does not close, or text after a closing quote, is refused with its line."""
    with open(path, newline="", encoding="utf-8-sig") as f:  # a spreadsheet's byte-order mark is no column name
        reader = csv.reader(f, strict=True)
        try:
            header = [h.strip() for h in next(reader)]
            rows, line_numbers = [], []
            for line in reader:
                if line:
                    rows.append(line)
                    line_numbers.append(reader.line_num)
        except StopIteration:
            raise ValueError("empty file") from None
        except csv.Error as err:  # e.g. "unexpected end of data": a quote opened and never closed
            raise ValueError(f"line {reader.line_num}: {err} (a quoted cell must end with a quote)") from None
    if not header or header[0] != "time":
        raise ValueError(f"the first column must be 'time' (got {header[0] if header else 'nothing'!r})")
    repeated = sorted({h for h in header if header.count(h) > 1})
    if repeated:  # which one would feed the input? refused rather than guessed
        raise ValueError(f"column {', '.join(map(repr, repeated))} appears more than once in the header")
    if not rows:
        raise ValueError("no rows of values under the header")
    short = next((k for k, line in enumerate(rows) if len(line) != len(header)), None)
    if short is not None:
        raise ValueError(f"line {line_numbers[short]} holds {len(rows[short])} values; the header names "
                         f"{len(header)} columns")
    try:
        time_ = np.array([float(line[0].strip()) for line in rows])
    except ValueError as err:
        raise ValueError(f"not a table of numbers: {err}") from None
    if not np.all(np.isfinite(time_)):
        row = int(np.flatnonzero(~np.isfinite(time_))[0])
        raise ValueError(f"row {row + 2} holds a value that is not finite")
    if np.any(np.diff(time_) <= 0):
        row = int(np.flatnonzero(np.diff(time_) <= 0)[0])
        raise ValueError(f"time must increase strictly (row {row + 3})")
    return time_, {h: [line[i] for line in rows] for i, h in enumerate(header) if i > 0}


def _numbers(row_times: np.ndarray, cells: list[str], where: str) -> list:
    """A column's cells as numbers: a whole number written without a point or exponent as a Python int
    (exact at any size: a UInt64 above 2**53 too), any other as a float; finite."""
    values = []
    for row, text in enumerate(cells):
        try:
            value = _number(text)
        except ValueError:
            raise ScenarioError(f"{where}: row {row + 2} (t = {row_times[row]:g}) holds {text!r}, not a number") \
                from None
        if isinstance(value, float) and not np.isfinite(value):  # a whole number is finite
            raise ScenarioError(f"{where}: row {row + 2} holds a value that is not finite")
        values.append(value)
    return values


def _check_text_values(variable, row_times: np.ndarray, cells: list[str], where: str) -> None:
    """A Binary column holds pairs of hex digits in every row; a String column any text an FMI string can
    hold (no NUL)."""
    for row, text in enumerate(cells):
        problem = text_value_problem(variable.type, text)
        if problem:
            raise ScenarioError(f"{where}: row {row + 2} (t = {row_times[row]:g}) holds {shown(text)}; the input "
                                f"{variable.name!r} is {variable.type}: {problem}")


def _number(text: str) -> "int | float":
    text = text.strip()
    try:
        return int(text)
    except ValueError:
        return float(text)
