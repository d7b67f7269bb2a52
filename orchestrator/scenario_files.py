"""Scenario files: TOML (parsed here) and SSP packages (:mod:`orchestrator.ssp`) -> a validated
:class:`~orchestrator.scenario.Scenario`, through :class:`~orchestrator.builder.ScenarioBuilder`.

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
    extrapolation = "none"                             # Jacobi only: or "linear" (inputs extrapolated)

    [components.plant]
    fmu = "RobotPlant"                                 # one of our FMUs, or a path to any .fmu
    [components.plant.parameters]
    m = 12.0

    [variants.smc]
    "controller.algorithm" = "smc"

    [[events]]                                         # optional, repeatable: a change at a time
    time = 10.0                                        # [s]: at the first communication point at or after it
    set = { "plant.m" = 18.0, "plant.I" = 3.0 }        # tunable parameters, or inputs nothing feeds

    [analysis.tracking]                                # optional: robot metrics from recorded signals
    x = "plant.x"                                      # ... y, theta, x_r, y_r, theta_r, tau_l, tau_r
"""
from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any, Callable, Mapping, Optional, Sequence

from asmc_cosim.fmus.build import FMUS, cached_fmu

from .analysis.tracking import check_analysis
from .fmi.model_exchange import IntegratorSettings
from .loops import LoopSettings
from .step_control import StepControlSettings
from .builder import ScenarioBuilder
from .scenario import ALGORITHMS, EXTRAPOLATIONS, Scenario, ScenarioError, is_finite_number, shown

_TOP_LEVEL = {"scenario", "experiment", "components", "connections", "record", "variants", "analysis", "inputs",
              "events"}
_INPUT_CONNECTION = re.compile(r"^\s*(\S+)\s*->\s*([A-Za-z_][\w]*)\.(\S+)\s*$")
_CONNECTION = re.compile(r"^\s*([A-Za-z_][\w]*)\.(\S+)\s*->\s*([A-Za-z_][\w]*)\.(\S+)\s*$")
FmuResolver = Callable[[str, Path], Path]


class Locator:
    """Finds the line of an item in a TOML text (tomllib keeps no positions)."""

    def __init__(self, text: str, path: Optional[Path]) -> None:
        self.lines = text.splitlines()
        self.path = path

    def nth(self, needle: str, index: int) -> str:
        """The line of the ``index``-th (from 0) line holding ``needle``; the file alone if there are fewer."""
        numbers = [number for number, line in enumerate(self.lines, start=1) if needle in line]
        return f"{self.path or '<scenario>'}:{numbers[index]}" if index < len(numbers) else str(self.path or "<scenario>")

    def at(self, *needles: str) -> str:
        for needle in needles:
            for number, line in enumerate(self.lines, start=1):
                if needle in line:
                    return f"{self.path or '<scenario>'}:{number}"
        return str(self.path or "<scenario>")


def load_scenario(path: Path | str, fmu_resolver: Optional[FmuResolver] = None,
                  step: Optional[float] = None) -> Scenario:
    """Read and validate a scenario file: TOML, or an SSP package (``.ssp``).

    ``step`` [s] is the communication step for an SSP package that defines none
    (SSP 1.0 has no such field); a TOML file always has its own.
    """
    path = Path(path)
    if path.suffix.lower() == ".ssp":
        from .ssp import load_ssp  # only for packages: it costs a TOML run's start-up
        return load_ssp(path, step=step)
    if not path.is_file():
        raise ScenarioError(f"scenario file not found: {path}")
    return parse_scenario(read_text(path, "scenario file"), path, fmu_resolver)


def read_text(path: Path, what: str) -> str:
    """A UTF-8 text file; ScenarioError naming the file otherwise (TOML is UTF-8 by definition)."""
    try:
        return path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as err:
        raise ScenarioError(f"{path}: the {what} is not UTF-8 text (byte {err.start}: {err.reason})") from None
    except OSError as err:
        raise ScenarioError(f"{path}: cannot read the {what} ({err.strerror})") from None


def default_fmu_resolver(reference: str, base: Path) -> Path:
    """One of this project's FMUs by name (built and cached on first use), else a path relative to ``base``."""
    if reference in FMUS:
        return cached_fmu(reference)
    if reference.startswith("fmi3:") and reference[5:] in FMUS:  # the FMI 3.0 build of the same FMU
        return cached_fmu(reference[5:], "3.0")
    path = Path(reference)
    return path if path.is_absolute() else base / path


def parse_scenario(text: str, path: Optional[Path] = None, fmu_resolver: Optional[FmuResolver] = None) -> Scenario:
    """Validate a scenario given as TOML text; FMU paths are relative to ``path``'s folder."""
    where = str(path or "<scenario>")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"{where}: malformed TOML: {err}") from None
    locate = Locator(text, path)
    unknown = set(data) - _TOP_LEVEL
    if unknown:
        key = sorted(unknown)[0]
        raise ScenarioError(f"{locate.at(key)}: unknown top-level key {key!r} (allowed: {', '.join(sorted(_TOP_LEVEL))})")
    meta = _table(data, "scenario", where)
    builder = ScenarioBuilder(str(meta.get("name", path.stem if path else "scenario")), path,
                              str(meta.get("description", "")), source=text)
    _experiment(builder, _table(data, "experiment", where, required=True), locate)
    base = path.parent if path else Path.cwd()
    resolver = fmu_resolver or default_fmu_resolver
    for name, table in _table(data, "components", where, required=True).items():
        _component(builder, name, table, base, resolver, locate)
    _connections(builder, data.get("connections", []), locate)
    _record(builder, data.get("record"), locate)
    for name, table in _table(data, "variants", where).items():
        if not isinstance(table, dict):
            raise ScenarioError(f"{locate.at(f'[variants.{name}')}: variant {name!r} must be a table of overrides")
        builder.add_variant(name, _overrides(_flatten(table), f"variant {name!r}:", locate),
                            locate.at(f"[variants.{name}]", f"[variants.{name}"))
    _inputs(builder, _table(data, "inputs", where), base, locate)
    _events(builder, data.get("events", []), locate)
    analysis = _table(data, "analysis", where)
    builder.set_analysis(analysis)
    scenario = builder.build()
    check_analysis(analysis, scenario, locate.at)
    return scenario


def _table(data: dict, key: str, where: str, required: bool = False) -> dict:
    value = data.get(key)
    if value is None:
        if required:
            raise ScenarioError(f"{where}: missing [{key}] table")
        return {}
    if not isinstance(value, dict):
        raise ScenarioError(f"{where}: {key!r} must be a table")
    return value


def _number(table: dict, key: str, locate: Locator, section: str) -> float:
    if key not in table:
        raise ScenarioError(f"{locate.at(f'[{section}]')}: [{section}] needs {key!r}")
    value = table[key]
    if not is_finite_number(value):
        raise ScenarioError(f"{locate.at(key + ' =', key)}: [{section}] {key} must be a finite number a double "
                            f"can hold, got {shown(value)}")
    return float(value)


def _experiment(builder: ScenarioBuilder, table: dict, locate: Locator) -> None:
    unknown = set(table) - {"start", "stop", "step", "algorithm", "extrapolation", "output_interval", "step_control",
                            *_LOOP_KEYS}
    if unknown:
        key = sorted(unknown)[0]
        raise ScenarioError(f"{locate.at(key)}: unknown key {key!r} in [experiment]")
    start = _number(table, "start", locate, "experiment") if "start" in table else 0.0
    stop = _number(table, "stop", locate, "experiment")
    step = _number(table, "step", locate, "experiment")
    algorithm = table.get("algorithm", "gauss-seidel")
    extrapolation = table.get("extrapolation", "none")
    where = (locate.at("algorithm") if algorithm not in ALGORITHMS else
             locate.at("extrapolation") if extrapolation not in EXTRAPOLATIONS or
             (extrapolation != "none" and algorithm != "jacobi") else locate.at("step =", "stop ="))
    interval = table.get("output_interval")
    if interval is not None:
        where = locate.at("output_interval")
    loop = None
    if "loop_solver" in table:
        loop = LoopSettings(table["loop_solver"], **{name: table[key] for key, name in _LOOP_KEYS.items()
                                                     if key in table and key != "loop_solver"})
        problem = loop.problem() or ""
        # the line of the key a problem names, else loop_solver's
        where = locate.at(next((key for key in _LOOP_KEYS if key in table and problem.startswith(key)), "loop_solver"))
    elif set(table) & set(_LOOP_KEYS):
        key = sorted(set(table) & set(_LOOP_KEYS))[0]
        raise ScenarioError(f"{locate.at(key)}: [experiment] {key} needs loop_solver = \"fixed-point\" or \"newton\"")
    control = None
    if "step_control" in table:
        where = locate.at("step_control")
        control = _step_control(table["step_control"], where)
    builder.set_experiment(start, stop, step, algorithm, where, extrapolation, interval, loop, control)


def _step_control(value: Any, where: str) -> StepControlSettings:
    """``step_control = { tolerance = 1e-4, min = 1e-5, max = 0.1 }``."""
    keys = {"tolerance", "min", "max"}
    if isinstance(value, dict) and set(value) - keys - {"outputs"}:
        raise ScenarioError(f"{where}: [experiment] step_control: unknown key "
                            f"{sorted(set(value) - keys - {'outputs'})[0]!r} (allowed: tolerance, min, max, outputs)")
    if not isinstance(value, dict) or not keys <= set(value) <= keys | {"outputs"}:
        raise ScenarioError(f"{where}: [experiment] step_control must be a table {{ tolerance = ..., min = ..., "
                            f"max = ... }} (all three; outputs = [\"component.variable\", ...] optional), got "
                            f"{shown(value)}")
    outputs = value.get("outputs", [])
    if not isinstance(outputs, list) or not all(isinstance(o, str) for o in outputs):
        raise ScenarioError(f"{where}: [experiment] step_control outputs must be a list of \"component.variable\" "
                            f"strings, got {shown(outputs)}")
    return StepControlSettings(value["tolerance"], value["min"], value["max"], tuple(outputs))


#: [experiment] keys of the loop solver, and the LoopSettings field each sets.
_LOOP_KEYS = {"loop_solver": "method", "loop_tolerance": "tolerance", "loop_max_iterations": "max_iterations",
              "loop_relaxation": "relaxation"}


def _component(builder: ScenarioBuilder, name: str, table: Any, base: Path, resolver: FmuResolver,
               locate: Locator) -> None:
    here = locate.at(f"[components.{name}]", f"components.{name}")
    if not isinstance(table, dict):
        raise ScenarioError(f"{here}: component {name!r} must be a table")
    unknown = set(table) - {"fmu", "parameters", "interface", "solver"}
    if unknown:
        raise ScenarioError(f"{here}: unknown key {sorted(unknown)[0]!r} in component {name!r} (allowed: fmu, "
                            "parameters, interface, solver)")
    reference = table.get("fmu")
    if not isinstance(reference, str) or not reference:
        raise ScenarioError(f"{here}: component {name!r} needs fmu = \"<FMU name or path>\"")
    interface = table.get("interface", "co-simulation")
    if not isinstance(interface, str):
        raise ScenarioError(f"{locate.at('interface')}: component {name!r}: interface must be \"co-simulation\" or "
                            f"\"model-exchange\", got {shown(interface)}")
    solver = _solver(table["solver"], name, locate) if "solver" in table else None
    builder.add_component(name, resolver(reference, base), reference,
                          locate.at("solver") if solver is not None and "interface" not in table else here,
                          interface, solver)
    parameters = table.get("parameters", {})
    if not isinstance(parameters, dict):
        raise ScenarioError(f"{here}: parameters of {name!r} must be a table")
    for var, value in parameters.items():
        builder.set_start(name, var, value, locate.at(f"{name}.{var}", f"{var} ="))


_SOLVER_KEYS = ("method", "relative_tolerance", "max_step", "step")


def _solver(value: Any, component: str, locate: Locator) -> IntegratorSettings:
    """``solver = "cvode"`` or ``solver = { method = "euler", step = 1e-3 }`` (:class:`IntegratorSettings`)."""
    here = locate.at("solver")
    if isinstance(value, str):
        value = {"method": value}
    if not isinstance(value, dict):
        raise ScenarioError(f"{here}: component {component!r}: solver must be \"cvode\", \"euler\" or a table "
                            f"{{ method = ..., {', '.join(_SOLVER_KEYS[1:])} }}, got {shown(value)}")
    unknown = set(value) - set(_SOLVER_KEYS)
    if unknown:
        raise ScenarioError(f"{here}: component {component!r}: unknown solver key {sorted(unknown)[0]!r} "
                            f"(allowed: {', '.join(_SOLVER_KEYS)})")
    settings = IntegratorSettings(**value)
    problem = settings.problem()
    if problem:
        raise ScenarioError(f"{here}: component {component!r}: {problem}")
    return settings


def _split_reference(text: Any, builder: ScenarioBuilder, locate: Locator, what: str) -> tuple[str, str]:
    if not isinstance(text, str) or "." not in text:
        raise ScenarioError(f"{locate.at(str(text))}: {what} {text!r} must be \"component.variable\"")
    comp, var = text.split(".", 1)
    builder.reference(comp, var, locate.at(text), what)
    return comp, var


def _connections(builder: ScenarioBuilder, items: Any, locate: Locator) -> None:
    if not isinstance(items, list):
        raise ScenarioError(f"{locate.at('connections')}: connections must be a list of \"a.x -> b.y\" strings")
    for item in items:
        match = _CONNECTION.match(item) if isinstance(item, str) else None
        if not match:
            raise ScenarioError(f"{locate.at(str(item))}: connection {item!r} must read \"component.output -> "
                                "component.input\"")
        builder.connect(match[1], match[2], match[3], match[4], locate.at(item), label=item)


def _inputs(builder: ScenarioBuilder, table: dict, base: Path, locate: Locator) -> None:
    """[inputs.NAME] tables: file = "signals.csv" and, optionally, connect = ["column -> component.input", ...]."""
    for name, spec in table.items():
        here = locate.at(f"[inputs.{name}]")
        if not isinstance(spec, dict) or "file" not in spec:
            raise ScenarioError(f"{here}: [inputs.{name}] needs file = \"signals.csv\"")
        unknown = set(spec) - {"file", "connect"}
        if unknown:
            raise ScenarioError(f"{here}: unknown key {sorted(unknown)[0]!r} in [inputs.{name}] (allowed: file, connect)")
        if not isinstance(spec["file"], str) or not spec["file"]:
            raise ScenarioError(f"{here}: [inputs.{name}] file must be the name of a CSV file, got "
                                f"{shown(spec['file'])}")
        if "connect" in spec and not isinstance(spec["connect"], list):
            raise ScenarioError(f"{here}: [inputs.{name}] connect must be a list of \"column -> component.input\" "
                                f"strings, got {shown(spec['connect'])}")
        path = Path(spec["file"])
        path = path if path.is_absolute() else base / path
        pairs = None
        if "connect" in spec:
            pairs = []
            for item in spec["connect"]:
                match = _INPUT_CONNECTION.match(item) if isinstance(item, str) else None
                if not match:
                    raise ScenarioError(f"{locate.at(str(item))}: {item!r} must read \"column -> component.input\"")
                pairs.append((match[1], match[2], match[3], locate.at(item)))
        file_where = locate.at(str(spec["file"])) if pairs is not None else here
        builder.add_input_signals(name, path, pairs, file_where)


def _record(builder: ScenarioBuilder, items: Any, locate: Locator) -> None:
    if items is None:
        return
    if not isinstance(items, list):
        raise ScenarioError(f"{locate.at('record')}: record must be a list of \"component.variable\" strings")
    for item in items:
        comp, var = _split_reference(item, builder, locate, "recorded variable")
        where = locate.at(item) if (comp, var) not in (builder.record_list or []) else locate.at("record")
        builder.record(comp, var, where)
    if not items:
        builder.record_list = []


def _events(builder: ScenarioBuilder, events: Any, locate: Locator) -> None:
    """``[[events]]`` tables: ``time = 10.0`` and ``set = { "plant.m" = 18.0 }``."""
    if not isinstance(events, list) or not all(isinstance(e, dict) for e in events):
        raise ScenarioError(f"{locate.at('events')}: events must be [[events]] tables (time = ..., set = {{ ... }})")
    for index, table in enumerate(events):
        here = locate.nth("[[events]]", index)
        unknown = set(table) - {"time", "set"}
        if unknown:
            raise ScenarioError(f"{here}: unknown key {sorted(unknown)[0]!r} in [[events]] (allowed: time, set)")
        if "time" not in table or "set" not in table:
            raise ScenarioError(f"{here}: [[events]] needs time = <s> and set = {{ \"component.variable\" = value }}")
        values = table["set"]
        builder.add_event(table["time"], _flatten(values) if isinstance(values, dict) else values, here)


def _flatten(table: dict, prefix: str = "") -> dict[str, Any]:
    flat = {}
    for key, value in table.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(_flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


def _overrides(flat: dict[str, Any], origin: str, locate: Locator) -> dict[tuple[str, str], Any]:
    result = {}
    for key, value in flat.items():
        if "." not in key:
            raise ScenarioError(f"{locate.at(key)}: {origin} override {key!r} must be \"component.variable\"")
        comp, var = key.split(".", 1)
        result[(comp, var)] = value
    return result


def parse_override(text: str) -> tuple[tuple[str, str], Any]:
    """``comp.var=value`` from the command line; the value is read as TOML, else taken as a string (but a
    value that starts as TOML does, with a quote or a bracket, must be valid TOML)."""
    if "=" not in text:
        raise ScenarioError(f"--set {text!r}: expected component.variable=value")
    key, raw = text.split("=", 1)
    key = key.strip()
    if "." not in key:
        raise ScenarioError(f"--set {text!r}: expected component.variable=value")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError as err:
        if raw.strip()[:1] in ("\"", "'", "[", "{"):  # meant as TOML (a quoted string, an array): not plain text
            raise ScenarioError(f"--set {text!r}: the value {raw.strip()!r} is not valid TOML ({err}); a string "
                                "needs its closing quote, an array its closing bracket") from None
        value = raw.strip()
    comp, var = key.split(".", 1)
    return (comp, var), value


def override_pairs(overrides: Mapping[str, Any] | Sequence[str] | None) -> dict[tuple[str, str], Any]:
    """{"comp.var": value} or ["comp.var=value", ...] (the CLI's --set) as {(comp, var): value}."""
    if not overrides:
        return {}
    if isinstance(overrides, Mapping):
        items = {}
        for key, value in overrides.items():
            if "." not in key:
                raise ScenarioError(f"override {key!r}: expected component.variable")
            comp, var = key.split(".", 1)
            items[(comp, var)] = value
        return items
    return dict(parse_override(text) for text in overrides)
