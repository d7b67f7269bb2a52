"""Scenario files (TOML) -> a validated :class:`Scenario`, checked against the FMUs' modelDescriptions.

Nothing is instantiated here.  Every problem raises :class:`ScenarioError`
naming the item, the component, and the file and line.

Format (see README, "Scenario format")::

    connections = ["plant.x -> controller.x", ...]      # top-level keys come before any table
    record = ["plant.x", "controller.tau_l"]           # optional; default: every output

    [scenario]
    name = "paper-constant"
    description = "..."

    [experiment]
    start = 0.0
    stop = 20.0
    step = 0.001
    algorithm = "gauss-seidel"                         # or "jacobi"

    [components.plant]
    fmu = "RobotPlant"                                 # one of our FMUs, or a path to any .fmu
    [components.plant.parameters]
    m = 12.0

    [variants.smc]
    "controller.algorithm" = "smc"

    [analysis.tracking]                                # optional: robot metrics from recorded signals
    x = "plant.x"                                      # ... y, theta, x_r, y_r, theta_r, tau_l, tau_r
"""
from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Optional

import numpy as np

from fmus.model.closed_loop import step_count

from .fmu import FmuArchive, FmuLoadError, open_fmu

ALGORITHMS = ("gauss-seidel", "jacobi")
_TOP_LEVEL = {"scenario", "experiment", "components", "connections", "record", "variants", "analysis", "inputs"}
_INPUT_CONNECTION = re.compile(r"^\s*(\S+)\s*->\s*([A-Za-z_][\w]*)\.(\S+)\s*$")
_CONNECTION = re.compile(r"^\s*([A-Za-z_][\w]*)\.(\S+)\s*->\s*([A-Za-z_][\w]*)\.(\S+)\s*$")
TRACKING_SIGNALS = ("x", "y", "theta", "x_r", "y_r", "theta_r", "tau_l", "tau_r")


class ScenarioError(ValueError):
    """A scenario that cannot run; the message names the item and where it is."""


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
    start: float
    stop: float
    step: float
    algorithm: str
    steps: int


@dataclass
class InputSignals:
    """Input signals from a CSV file (time first), fed to FMU inputs at every communication point.

    Values between rows are interpolated linearly; before the first row and
    after the last they are held.  ``targets`` lists (column, component, variable).
    """
    name: str
    path: Path
    time: np.ndarray
    columns: dict[str, np.ndarray]
    targets: list[tuple[str, str, str]]
    sha256: str = ""

    def sampled(self, times: np.ndarray) -> np.ndarray:
        """len(times) x len(targets) values, C-contiguous (one row per communication point)."""
        out = np.empty((len(times), len(self.targets)))
        for j, (column, _, _) in enumerate(self.targets):
            out[:, j] = np.interp(times, self.time, self.columns[column])
        return out


@dataclass
class Component:
    name: str
    fmu: str                     # as written in the file
    archive: FmuArchive
    parameters: dict[str, Any] = field(default_factory=dict)


@dataclass
class Scenario:
    name: str
    path: Optional[Path]
    description: str
    experiment: Experiment
    components: dict[str, Component]
    connections: list[Connection]
    record: list[tuple[str, str]]
    variants: dict[str, dict[tuple[str, str], Any]]
    analysis: dict[str, Any]
    source: str = ""
    inputs: list[InputSignals] = field(default_factory=list)

    def with_overrides(self, overrides: dict[tuple[str, str], Any], origin: str = "override") -> "Scenario":
        """A copy with parameter values replaced (validated like the file's own)."""
        components = {name: replace(c, parameters=dict(c.parameters)) for name, c in self.components.items()}
        locate = _Locator(self.source, self.path)
        for (comp, var), value in overrides.items():
            where = f"{origin} {comp}.{var}"
            if comp not in components:
                raise ScenarioError(f"{where}: unknown component {comp!r} (components: {', '.join(components)})")
            _check_start_value(components[comp], var, value, where, locate)
            components[comp].parameters[var] = value
        return replace(self, components=components)

    def with_experiment(self, **changes: Any) -> "Scenario":
        """A copy with experiment settings (start, stop, step, algorithm) changed, validated as in a file."""
        unknown = set(changes) - {"start", "stop", "step", "algorithm"}
        if unknown:
            raise ScenarioError(f"unknown experiment setting {sorted(unknown)[0]!r}")
        exp = self.experiment
        table = {"start": exp.start, "stop": exp.stop, "step": exp.step, "algorithm": exp.algorithm, **changes}
        new = _experiment(table, _Locator(self.source, self.path))
        analysis = self.analysis
        tracking = analysis.get("tracking")
        if tracking and "steady_start" in tracking and not new.start <= tracking["steady_start"] < new.stop:
            # The steady window no longer fits: fall back to the second half of the new horizon.
            analysis = {**analysis, "tracking": {k: v for k, v in tracking.items() if k != "steady_start"}}
        return replace(self, experiment=new, analysis=analysis)

    def with_record(self, record: list[tuple[str, str]]) -> "Scenario":
        """A copy recording only ``record`` (a subset of the recorded signals; fewer reads per step)."""
        unknown = [f"{c}.{v}" for c, v in record if (c, v) not in self.record]
        if unknown:
            raise ScenarioError(f"{self._where()}: {unknown[0]} is not recorded by the scenario")
        return replace(self, record=list(record))

    def variant(self, name: Optional[str]) -> "Scenario":
        """The scenario with a variant's overrides applied (None: the base scenario)."""
        if name is None:
            return self
        if name not in self.variants:
            known = ", ".join(self.variants) or "none"
            raise ScenarioError(f"{self._where()}: unknown variant {name!r} (variants: {known})")
        return self.with_overrides(self.variants[name], origin=f"variant {name!r}:")

    def _where(self) -> str:
        return str(self.path) if self.path else "<scenario>"


class _Locator:
    """Finds the line of an item in the scenario text (tomllib keeps no positions)."""

    def __init__(self, text: str, path: Optional[Path]) -> None:
        self.lines = text.splitlines()
        self.path = path

    def at(self, *needles: str) -> str:
        for needle in needles:
            for number, line in enumerate(self.lines, start=1):
                if needle in line:
                    return f"{self.path or '<scenario>'}:{number}"
        return str(self.path or "<scenario>")


def load_scenario(path: Path | str, fmu_resolver=None) -> Scenario:
    """Read and validate a scenario file (TOML)."""
    path = Path(path)
    if path.suffix.lower() == ".ssp":
        from .ssp import load_ssp
        return load_ssp(path)
    if not path.is_file():
        raise ScenarioError(f"scenario file not found: {path}")
    text = path.read_text()
    return parse_scenario(text, path, fmu_resolver)


def parse_scenario(text: str, path: Optional[Path] = None, fmu_resolver=None) -> Scenario:
    """Validate a scenario given as TOML text; FMU paths are relative to ``path``'s folder."""
    where = str(path or "<scenario>")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"{where}: malformed TOML: {err}") from None
    locate = _Locator(text, path)
    unknown = set(data) - _TOP_LEVEL
    if unknown:
        key = sorted(unknown)[0]
        raise ScenarioError(f"{locate.at(key)}: unknown top-level key {key!r} (allowed: {', '.join(sorted(_TOP_LEVEL))})")
    meta = _table(data, "scenario", where)
    experiment = _experiment(_table(data, "experiment", where, required=True), locate)
    base = path.parent if path else Path.cwd()
    resolver = fmu_resolver or default_fmu_resolver
    components = {}
    for name, table in _table(data, "components", where, required=True).items():
        components[name] = _component(name, table, base, resolver, locate)
    if not components:
        raise ScenarioError(f"{locate.at('[components')}: the scenario has no components")
    connections = _connections(data.get("connections", []), components, locate)
    record = _record(data.get("record"), components, locate)
    variants = {}
    for name, table in _table(data, "variants", where).items():
        if not isinstance(table, dict):
            raise ScenarioError(f"{locate.at(f'[variants.{name}')}: variant {name!r} must be a table of overrides")
        variants[name] = _overrides(_flatten(table), f"variant {name!r}:", locate)
    analysis = _table(data, "analysis", where)
    inputs = _inputs(_table(data, "inputs", where), components, connections, base, locate)
    _check_analysis(analysis, components, record, locate, experiment)
    scenario = Scenario(name=str(meta.get("name", path.stem if path else "scenario")), path=path,
                        description=str(meta.get("description", "")), experiment=experiment,
                        components=components, connections=connections, record=record, variants=variants,
                        analysis=analysis, source=text, inputs=inputs)
    for name in variants:  # every variant must apply cleanly
        scenario.variant(name)
    from .algorithms import exchange_order
    exchange_order(scenario)  # rejects algebraic loops now, before anything is instantiated
    return scenario


def default_fmu_resolver(reference: str, base: Path) -> Path:
    """One of this project's FMUs by name (built and cached on first use), else a path."""
    from fmus.build import FMUS, cached_fmu
    if reference in FMUS:
        return cached_fmu(reference)
    if reference.startswith("fmi3:") and reference[5:] in FMUS:  # the FMI 3.0 build of the same FMU
        return cached_fmu(reference[5:], "3.0")
    path = Path(reference)
    return path if path.is_absolute() else base / path


def _table(data: dict, key: str, where: str, required: bool = False) -> dict:
    value = data.get(key)
    if value is None:
        if required:
            raise ScenarioError(f"{where}: missing [{key}] table")
        return {}
    if not isinstance(value, dict):
        raise ScenarioError(f"{where}: {key!r} must be a table")
    return value


def _number(table: dict, key: str, locate: _Locator, section: str) -> float:
    if key not in table:
        raise ScenarioError(f"{locate.at(f'[{section}]')}: [{section}] needs {key!r}")
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ScenarioError(f"{locate.at(key + ' =', key)}: [{section}] {key} must be a finite number, got {value!r}")
    return float(value)


def _experiment(table: dict, locate: _Locator) -> Experiment:
    unknown = set(table) - {"start", "stop", "step", "algorithm"}
    if unknown:
        key = sorted(unknown)[0]
        raise ScenarioError(f"{locate.at(key)}: unknown key {key!r} in [experiment]")
    start = _number(table, "start", locate, "experiment") if "start" in table else 0.0
    stop = _number(table, "stop", locate, "experiment")
    step = _number(table, "step", locate, "experiment")
    algorithm = table.get("algorithm", "gauss-seidel")
    if algorithm not in ALGORITHMS:
        raise ScenarioError(f"{locate.at('algorithm')}: [experiment] algorithm must be one of "
                            f"{', '.join(ALGORITHMS)}, got {algorithm!r}")
    try:
        steps = step_count(start, stop, step)
    except ValueError as err:
        raise ScenarioError(f"{locate.at('step =', 'stop =')}: [experiment] {err}") from None
    return Experiment(start, stop, step, algorithm, steps)


def _component(name: str, table: Any, base: Path, resolver, locate: _Locator) -> Component:
    here = locate.at(f"[components.{name}]", f"components.{name}")
    if not isinstance(table, dict):
        raise ScenarioError(f"{here}: component {name!r} must be a table")
    unknown = set(table) - {"fmu", "parameters"}
    if unknown:
        raise ScenarioError(f"{here}: unknown key {sorted(unknown)[0]!r} in component {name!r} (allowed: fmu, parameters)")
    reference = table.get("fmu")
    if not isinstance(reference, str) or not reference:
        raise ScenarioError(f"{here}: component {name!r} needs fmu = \"<FMU name or path>\"")
    try:
        archive = open_fmu(resolver(reference, base))
    except FmuLoadError as err:
        raise ScenarioError(f"{here}: component {name!r}: {err}") from None
    component = Component(name, reference, archive)
    parameters = table.get("parameters", {})
    if not isinstance(parameters, dict):
        raise ScenarioError(f"{here}: parameters of {name!r} must be a table")
    for var, value in parameters.items():
        _check_start_value(component, var, value, f"component {name!r}: parameter", locate)
        component.parameters[var] = value
    return component


def _check_start_value(component: Component, var: str, value: Any, what: str, locate: _Locator) -> None:
    variables = component.archive.variables
    here = locate.at(f"{component.name}.{var}", f"{var} =")
    if var not in variables:
        raise ScenarioError(f"{here}: {what} {var!r}: {component.name!r} ({component.archive.path.name}) has no "
                            f"variable of that name")
    v = variables[var]
    if v.causality not in ("parameter", "input") or v.variability == "constant":
        raise ScenarioError(f"{here}: {what} {var!r} of {component.name!r} has causality {v.causality!r} and "
                            f"variability {v.variability!r}: only parameters and inputs take start values")
    ok = {"Real": lambda x: isinstance(x, (int, float)) and not isinstance(x, bool),
          "Integer": lambda x: isinstance(x, int) and not isinstance(x, bool),
          "Enumeration": lambda x: isinstance(x, int) and not isinstance(x, bool),
          "Boolean": lambda x: isinstance(x, bool), "String": lambda x: isinstance(x, str)}[v.type]
    if not ok(value):
        raise ScenarioError(f"{here}: {what} {var!r} of {component.name!r} is {v.type}; got {value!r}")
    if v.type == "Real" and not math.isfinite(value):
        raise ScenarioError(f"{here}: {what} {var!r} of {component.name!r} must be finite, got {value!r}")
    if v.type in ("Real", "Integer"):
        low, high = _bound(v.min), _bound(v.max)
        if (low is not None and value < low) or (high is not None and value > high):
            span = f"[{'-inf' if low is None else f'{low:g}'}, {'inf' if high is None else f'{high:g}'}]"
            raise ScenarioError(f"{here}: {what} {var!r} of {component.name!r} = {value!r} is outside its declared "
                                f"range {span}")


def _bound(text: Any) -> Optional[float]:
    try:
        return None if text in (None, "") else float(text)
    except (TypeError, ValueError):
        return None


def _parse_reference(text: Any, components: dict, locate: _Locator, what: str) -> tuple[str, str]:
    if not isinstance(text, str) or "." not in text:
        raise ScenarioError(f"{locate.at(str(text))}: {what} {text!r} must be \"component.variable\"")
    comp, var = text.split(".", 1)
    if comp not in components:
        raise ScenarioError(f"{locate.at(text)}: {what} {text!r}: unknown component {comp!r} "
                            f"(components: {', '.join(components)})")
    if var not in components[comp].archive.variables:
        raise ScenarioError(f"{locate.at(text)}: {what} {text!r}: {comp!r} ({components[comp].archive.path.name}) "
                            f"has no variable {var!r}")
    return comp, var


def _connections(items: Any, components: dict, locate: _Locator) -> list[Connection]:
    if not isinstance(items, list):
        raise ScenarioError(f"{locate.at('connections')}: connections must be a list of \"a.x -> b.y\" strings")
    result, fed_by = [], {}
    for item in items:
        match = _CONNECTION.match(item) if isinstance(item, str) else None
        if not match:
            raise ScenarioError(f"{locate.at(str(item))}: connection {item!r} must read \"component.output -> "
                                "component.input\"")
        src, src_var = _parse_reference(f"{match[1]}.{match[2]}", components, locate, f"connection {item!r}: source")
        dst, dst_var = _parse_reference(f"{match[3]}.{match[4]}", components, locate, f"connection {item!r}: target")
        connection = Connection(src, src_var, dst, dst_var)
        here = locate.at(item)
        out = components[src].archive.variables[src_var]
        inp = components[dst].archive.variables[dst_var]
        if out.causality != "output":
            raise ScenarioError(f"{here}: connection {connection}: the source {src}.{src_var} is a {out.causality}, "
                                "not an output")
        if inp.causality != "input":
            raise ScenarioError(f"{here}: connection {connection}: the target {dst}.{dst_var} is a {inp.causality}, "
                                "not an input")
        if out.type != inp.type:
            raise ScenarioError(f"{here}: connection {connection}: type mismatch, {src}.{src_var} is {out.type} and "
                                f"{dst}.{dst_var} is {inp.type}")
        if out.type == "String":
            raise ScenarioError(f"{here}: connection {connection}: String connections are not supported")
        if out.unit and inp.unit and out.unit != inp.unit:
            raise ScenarioError(f"{here}: connection {connection}: unit mismatch, {src}.{src_var} is in {out.unit!r} "
                                f"and {dst}.{dst_var} in {inp.unit!r}")
        key = (dst, dst_var)
        if key in fed_by:
            raise ScenarioError(f"{here}: input {dst}.{dst_var} is fed twice: by {fed_by[key]} and by {connection}")
        fed_by[key] = connection
        result.append(connection)
    return result


def _inputs(table: dict, components: dict, connections: list[Connection], base: Path,
            locate: _Locator) -> list[InputSignals]:
    """[inputs.NAME] tables: file = "signals.csv" and connect = ["column -> component.input", ...].

    Without ``connect`` every column feeds the input of that name of the one
    component that has it (or the input named by a "component.variable" column).
    """
    import hashlib
    fed = {(c.dst, c.dst_var): str(c) for c in connections}
    result = []
    for name, spec in table.items():
        here = locate.at(f"[inputs.{name}]")
        if not isinstance(spec, dict) or "file" not in spec:
            raise ScenarioError(f"{here}: [inputs.{name}] needs file = \"signals.csv\"")
        unknown = set(spec) - {"file", "connect"}
        if unknown:
            raise ScenarioError(f"{here}: unknown key {sorted(unknown)[0]!r} in [inputs.{name}] (allowed: file, connect)")
        path = Path(spec["file"])
        path = path if path.is_absolute() else base / path
        if not path.is_file():
            raise ScenarioError(f"{locate.at(str(spec['file']))}: input file not found: {path}")
        try:
            time_, columns = _read_signals(path)
        except ValueError as err:
            raise ScenarioError(f"{locate.at(str(spec['file']))}: input file {path}: {err}") from None
        if "connect" in spec:
            pairs = []
            for item in spec["connect"]:
                match = _INPUT_CONNECTION.match(item) if isinstance(item, str) else None
                if not match:
                    raise ScenarioError(f"{locate.at(str(item))}: {item!r} must read \"column -> component.input\"")
                if match[1] not in columns:
                    raise ScenarioError(f"{locate.at(item)}: {path.name} has no column {match[1]!r} "
                                        f"(columns: {', '.join(columns)})")
                pairs.append((match[1], f"{match[2]}.{match[3]}", item))
        else:
            pairs = [(column, _default_target(column, components, locate, here), column) for column in columns]
        targets = []
        for column, target, item in pairs:
            comp, var = _parse_reference(target, components, locate, f"input signal {column!r}")
            v = components[comp].archive.variables[var]
            if v.causality != "input" or v.type != "Real":
                raise ScenarioError(f"{locate.at(item)}: input signal {column!r} -> {comp}.{var}: the target must be "
                                    f"a Real input (it is a {v.type} {v.causality})")
            if (comp, var) in fed:
                raise ScenarioError(f"{locate.at(item)}: input {comp}.{var} is fed twice: by {fed[(comp, var)]} and "
                                    f"by column {column!r} of {path.name}")
            fed[(comp, var)] = f"column {column!r} of {path.name}"
            targets.append((column, comp, var))
        result.append(InputSignals(name, path, time_, columns, targets, hashlib.sha256(path.read_bytes()).hexdigest()))
    return result


def _default_target(column: str, components: dict, locate: _Locator, here: str) -> str:
    if "." in column and column.split(".", 1)[0] in components:
        return column
    owners = [name for name, c in components.items()
              if column in c.archive.variables and c.archive.variables[column].causality == "input"]
    if len(owners) != 1:
        raise ScenarioError(f"{here}: column {column!r} matches an input of {len(owners)} components; "
                            "say where it goes with connect = [\"column -> component.input\"]")
    return f"{owners[0]}.{column}"


def _read_signals(path: Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """A CSV with a header row (optionally quoted names), "time" first and strictly increasing."""
    import csv
    with open(path, newline="") as f:
        reader = csv.reader(f)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise ValueError("empty file") from None
        rows = [line for line in reader if line]
    if not header or header[0] != "time":
        raise ValueError(f"the first column must be 'time' (got {header[0] if header else 'nothing'!r})")
    try:
        data = np.array([[float(x) for x in line] for line in rows], dtype=float).reshape(len(rows), -1)
    except ValueError as err:
        raise ValueError(f"not a table of numbers: {err}") from None
    if data.shape[0] < 1 or data.shape[1] != len(header):
        raise ValueError(f"expected {len(header)} values per row")
    if not np.all(np.isfinite(data)):
        row = int(np.flatnonzero(~np.all(np.isfinite(data), axis=1))[0])
        raise ValueError(f"row {row + 2} holds a value that is not finite")
    if np.any(np.diff(data[:, 0]) <= 0):
        row = int(np.flatnonzero(np.diff(data[:, 0]) <= 0)[0])
        raise ValueError(f"time must increase strictly (row {row + 3})")
    return data[:, 0].copy(), {h: data[:, i].copy() for i, h in enumerate(header) if i > 0}


def _record(items: Any, components: dict, locate: _Locator) -> list[tuple[str, str]]:
    if items is None:
        return [(name, v.name) for name, c in components.items() for v in c.archive.variables.values()
                if v.causality == "output" and v.type in ("Real", "Integer", "Boolean")]
    if not isinstance(items, list):
        raise ScenarioError(f"{locate.at('record')}: record must be a list of \"component.variable\" strings")
    result = []
    for item in items:
        comp, var = _parse_reference(item, components, locate, "recorded variable")
        if components[comp].archive.variables[var].type not in ("Real", "Integer", "Boolean"):
            raise ScenarioError(f"{locate.at(item)}: recorded variable {item!r} is a String; record numbers only")
        result.append((comp, var))
    if len(set(result)) != len(result):
        raise ScenarioError(f"{locate.at('record')}: a variable is recorded twice")
    return result


def _flatten(table: dict, prefix: str = "") -> dict[str, Any]:
    flat = {}
    for key, value in table.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(_flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


def _overrides(flat: dict[str, Any], origin: str, locate: _Locator) -> dict[tuple[str, str], Any]:
    result = {}
    for key, value in flat.items():
        if "." not in key:
            raise ScenarioError(f"{locate.at(key)}: {origin} override {key!r} must be \"component.variable\"")
        comp, var = key.split(".", 1)
        result[(comp, var)] = value
    return result


def _check_analysis(analysis: dict, components: dict, record: list, locate: _Locator, experiment: Experiment) -> None:
    tracking = analysis.get("tracking")
    unknown = set(analysis) - {"tracking"}
    if unknown:
        raise ScenarioError(f"{locate.at('[analysis')}: unknown analysis {sorted(unknown)[0]!r} (known: tracking)")
    if tracking is None:
        return
    missing = [s for s in TRACKING_SIGNALS if s not in tracking]
    if missing:
        raise ScenarioError(f"{locate.at('[analysis.tracking]')}: [analysis.tracking] needs {', '.join(missing)}")
    for signal in TRACKING_SIGNALS:
        ref = _parse_reference(tracking[signal], components, locate, f"[analysis.tracking] {signal}")
        if ref not in record:
            raise ScenarioError(f"{locate.at(tracking[signal])}: [analysis.tracking] {signal} = {tracking[signal]!r} "
                                "is not recorded; add it to record")
    if "steady_start" in tracking:
        value = _number(tracking, "steady_start", locate, "analysis.tracking")
        if not experiment.start <= value < experiment.stop:
            raise ScenarioError(f"{locate.at('steady_start')}: [analysis.tracking] steady_start = {value!r} must lie "
                                f"in [start, stop) = [{experiment.start!r}, {experiment.stop!r})")


def parse_override(text: str) -> tuple[tuple[str, str], Any]:
    """``comp.var=value`` from the command line; the value is read as TOML, else taken as a string."""
    if "=" not in text:
        raise ScenarioError(f"--set {text!r}: expected component.variable=value")
    key, raw = text.split("=", 1)
    key = key.strip()
    if "." not in key:
        raise ScenarioError(f"--set {text!r}: expected component.variable=value")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    comp, var = key.split(".", 1)
    return (comp, var), value
