"""Sweep files (TOML): which scenario, which variants, what to sample, what to collect.

    [sweep]
    name = "mass-inertia-constant"
    scenario = "../paper-constant.toml"     # relative to this file
    variants = ["smc", "asmc"]              # every case runs each of them (paired comparison)
    method = "lhs"                          # "lhs", "random" or "grid"
    samples = 200                           # not for grids (the product of the axes)
    seed = 2026
    metrics = ["rms_position_error_steady_m", "final_position_error_m"]   # default: all
    converged_metric = "rms_position_error_steady_m"   # a case converges when it is below ...
    converged_below = 0.25                              # ... this value (metric units)
    case_timeout = 600                      # seconds per case (optional)

    [sweep.experiment]                      # optional: start, stop, step, algorithm of every case
    stop = 20.0

    [sweep.timeseries]                      # optional: full time series of some cases
    cases = [0, 1]
    signals = ["plant.x", "plant.y"]        # default: the tracking signals

    [parameters]
    "plant.m" = { uniform = [6.0, 18.0] }
    "plant.I" = { normal = [2.5, 0.5] }
    "controller.seed" = { integers = [0, 1000] }
    "controller.algorithm" = { values = ["smc", "asmc"] }
    "plant.tau_d_omega_l" = { linspace = [0.5, 4.0, 8] }          # grids
    "controller.lambda1" = { values = [0.3, 1.0], also = ["controller.lambda2"] }   # one value, two variables
    start = { ring = [2.0, 7.0], center = [0.7, 0.7], x = "plant.x0", y = "plant.y0", heading = "plant.theta0" }
    "experiment.step" = { values = [0.001, 0.005] }                 # the communication step [s] of each case
"""
from __future__ import annotations

import math

import hashlib
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

from asmc_cosim.fmus.model.metrics import METRIC_DESCRIPTIONS

from ..scenario import Scenario, ScenarioError, check_name, configure, is_finite_number, shown
from ..scenario_files import Locator, load_scenario, read_text
from .sampling import KINDS, METHODS, Dimension, sample_cases

_SWEEP_KEYS = {"name", "description", "scenario", "variants", "method", "samples", "seed", "metrics",
               "converged_metric", "converged_below", "case_timeout", "experiment", "timeseries"}
DEFAULT_CONVERGED_METRIC = "rms_position_error_steady_m"
DEFAULT_CONVERGED_BELOW = 0.25  # m: a quarter of the paper's 1 m reference radius


class SweepError(ScenarioError):
    """A sweep file that cannot run; the message names the item and file:line."""


@dataclass
class Case:
    """One sampled point: its index and the scenario values it sets (plus auxiliary columns)."""
    index: int
    values: dict[str, Any]

    def overrides(self, targets: list[str]) -> dict[tuple[str, str], Any]:
        """The (component, variable) values this case sets (the experiment's settings aside)."""
        return case_settings({t: self.values[t] for t in targets})[0]

    def experiment(self, targets: list[str]) -> dict[str, Any]:
        """The experiment settings this case sets, e.g. ``{"step": 0.005}``."""
        return case_settings({t: self.values[t] for t in targets})[1]


#: The experiment settings a sweep may sample ("experiment.step" = { values = [0.001, 0.005] }): the
#: communication step is the one a run's robustness depends on that is not a start value.
EXPERIMENT_SETTINGS = ("step",)


def case_settings(values: dict[str, Any]) -> tuple[dict[tuple[str, str], Any], dict[str, Any]]:
    """A case's sampled values split into FMU start values {(component, variable): value} and experiment
    settings {setting: value} (targets "experiment.<setting>")."""
    overrides, experiment = {}, {}
    for target, value in values.items():
        head, tail = target.split(".", 1)
        if head == "experiment" and tail in EXPERIMENT_SETTINGS:
            experiment[tail] = value
        else:
            overrides[(head, tail)] = value
    return overrides, experiment


@dataclass
class Sweep:
    name: str
    path: Optional[Path]
    description: str
    scenario: Scenario              # with [sweep.experiment] applied
    variants: list[Optional[str]]   # [None]: the scenario as it is
    method: str
    samples: Optional[int]
    seed: int
    dimensions: list[Dimension]
    metrics: list[str]
    converged_metric: str
    converged_below: float
    case_timeout: Optional[float]
    timeseries_cases: list[int] = field(default_factory=list)
    timeseries_signals: list[str] = field(default_factory=list)
    source: str = ""

    @property
    def targets(self) -> list[str]:
        return [t for d in self.dimensions for t in d.targets]

    @property
    def columns(self) -> list[str]:
        return [c for d in self.dimensions for c in d.columns()]

    def cases(self) -> list[Case]:
        """The sampled cases (computed once per Sweep)."""
        if "_cases" not in self.__dict__:
            self.__dict__["_cases"] = [Case(i, values) for i, values in
                                       enumerate(sample_cases(self.dimensions, self.method, self.samples, self.seed))]
        return self.__dict__["_cases"]

    def fingerprint(self) -> str:
        """Changes whenever anything that shapes the results changes: --resume refuses a different sweep."""
        digest = hashlib.sha256(self.source.encode())
        digest.update(self.scenario.source.encode())
        for name, component in self.scenario.components.items():
            digest.update(f"{name}:{component.archive.sha256}".encode())
        return digest.hexdigest()


#: The TOML type each [sweep] key takes, checked before any is used: a wrong type is exit 2 naming the key,
#: never a traceback.  (name of the type for messages, the test.)
_TEXT = ("a string", lambda v: isinstance(v, str))
_TEXTS = ("a list of strings", lambda v: isinstance(v, list) and all(isinstance(x, str) for x in v))
_TABLE = ("a table", lambda v: isinstance(v, dict))
_KEY_TYPES = {"name": _TEXT, "description": _TEXT, "scenario": _TEXT, "method": _TEXT, "converged_metric": _TEXT,
              "variants": ("a list of variant names", _TEXTS[1]), "metrics": ("a list of metric names", _TEXTS[1]),
              "experiment": _TABLE, "timeseries": _TABLE}
_SERIES_TYPES = {"cases": ("a list of case numbers",
                           lambda v: isinstance(v, list) and all(isinstance(x, int) and not isinstance(x, bool)
                                                                 for x in v)),
                 "signals": _TEXTS}


def _check_types(table: dict, locate: Locator) -> None:
    for key, (name, ok) in _KEY_TYPES.items():
        if key in table and not ok(table[key]):
            raise SweepError(f"{locate.at(key)}: [sweep] {key} must be {name} (got {shown(table[key])})")
    series = table.get("timeseries", {})
    unknown = set(series) - set(_SERIES_TYPES)
    if unknown:
        raise SweepError(f"{locate.at('[sweep.timeseries]')}: unknown key {sorted(unknown)[0]!r} in "
                         f"[sweep.timeseries] (allowed: cases, signals)")
    for key, (name, ok) in _SERIES_TYPES.items():
        if key in series and not ok(series[key]):
            raise SweepError(f"{locate.at(key)}: [sweep.timeseries] {key} must be {name} (got {shown(series[key])})")


def load_sweep(path: Path | str) -> Sweep:
    """Read and validate a sweep file: the scenario, every target and every sampled case."""
    path = Path(path)
    if not path.is_file():
        raise SweepError(f"sweep file not found: {path}")
    try:
        text = read_text(path, "sweep file")
    except ScenarioError as err:
        raise SweepError(str(err)) from None
    return parse_sweep(text, path)


def parse_sweep(text: str, path: Optional[Path] = None) -> Sweep:
    where = str(path or "<sweep>")
    locate = Locator(text, path)
    data, table = _sweep_table(text, locate, where)
    scenario = _base_scenario(table, path, locate)
    variants, method, samples, seed = _sampling(table, scenario, locate)
    if not scenario.analysis.get("tracking"):
        raise SweepError(f"{where}: scenario {scenario.name!r} has no [analysis.tracking]; a sweep needs its metrics")
    metrics, converged_metric, converged_below, timeout = _judging(table, locate)
    dimensions = _dimensions(data.get("parameters"), scenario, method, locate, where)
    series = table.get("timeseries", {})
    ts_cases = series.get("cases", [])
    ts_signals = series.get("signals", [])
    record = {f"{c}.{v}" for c, v in scenario.record}
    for s in ts_signals:
        if s not in record:
            raise SweepError(f"{locate.at(s)}: time series signal {s!r} is not recorded by the scenario")
    name = table.get("name", path.stem if path else "sweep")
    check_name(name, "sweep name", locate.at("name"))  # the default output folder is results/sweeps/<name>
    sweep = Sweep(name=name, path=path,
                  description=str(table.get("description", "")), scenario=scenario,
                  variants=list(variants) or [None], method=method, samples=samples, seed=seed,
                  dimensions=dimensions, metrics=list(metrics), converged_metric=converged_metric,
                  converged_below=converged_below, case_timeout=timeout, timeseries_cases=list(ts_cases),
                  timeseries_signals=list(ts_signals), source=text)
    cases = sweep.cases()
    for i in ts_cases:
        if not isinstance(i, int) or not 0 <= i < len(cases):
            raise SweepError(f"{locate.at('cases')}: time series case {i!r} is not a case index (0..{len(cases) - 1})")
    _check_cases(sweep, cases, locate)
    return sweep


def _sweep_table(text: str, locate: Locator, where: str) -> tuple[dict, dict]:
    """The file's TOML and its [sweep] table, every key known and of its type."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise SweepError(f"{where}: malformed TOML: {err}") from None
    unknown = set(data) - {"sweep", "parameters"}
    if unknown:
        key = sorted(unknown)[0]
        raise SweepError(f"{locate.at(key)}: unknown top-level key {key!r} (allowed: sweep, parameters)")
    table = data.get("sweep")
    if not isinstance(table, dict):
        raise SweepError(f"{where}: missing [sweep] table")
    bad = set(table) - _SWEEP_KEYS
    if bad:
        key = sorted(bad)[0]
        raise SweepError(f"{locate.at(key)}: unknown key {key!r} in [sweep] (allowed: {', '.join(sorted(_SWEEP_KEYS))})")
    if "scenario" not in table:
        raise SweepError(f"{locate.at('[sweep]')}: [sweep] needs scenario = \"path/to/scenario.toml\"")
    _check_types(table, locate)
    return data, table


def _base_scenario(table: dict, path: Optional[Path], locate: Locator) -> Scenario:
    """The scenario the cases vary (relative to the sweep file), with [sweep.experiment] applied."""
    base = path.parent if path else Path.cwd()
    scenario_path = Path(table["scenario"])
    scenario = load_scenario(scenario_path if scenario_path.is_absolute() else base / scenario_path)
    if "experiment" in table:
        try:
            scenario = scenario.with_experiment(**table["experiment"])
        except ScenarioError as err:
            raise SweepError(f"{locate.at('[sweep.experiment]')}: {err}") from None
    return scenario


def _sampling(table: dict, scenario: Scenario, locate: Locator) -> tuple[list, str, Optional[int], int]:
    """The variants each case runs, the sampling method, the sample count and the seed, checked."""
    variants = table.get("variants", [])
    if not isinstance(variants, list) or not all(isinstance(v, str) for v in variants):
        raise SweepError(f"{locate.at('variants')}: variants must be a list of variant names")
    for v in variants:
        if v not in scenario.variants:
            raise SweepError(f"{locate.at('variants')}: unknown variant {v!r} of scenario {scenario.name!r} "
                             f"(variants: {', '.join(scenario.variants) or 'none'})")
    method = table.get("method", "lhs")
    if method not in METHODS:
        raise SweepError(f"{locate.at('method')}: unknown method {method!r} (use {', '.join(METHODS)})")
    samples = table.get("samples")
    if method == "grid":
        if samples is not None:
            raise SweepError(f"{locate.at('samples')}: a grid has as many cases as its axes give; remove samples")
    elif not isinstance(samples, int) or isinstance(samples, bool) or samples < 1:
        raise SweepError(f"{locate.at('samples')}: samples must be a positive integer (got {samples!r})")
    seed = table.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise SweepError(f"{locate.at('seed')}: seed must be a non-negative integer (got {seed!r})")
    return variants, method, samples, seed


def _judging(table: dict, locate: Locator) -> tuple[list, str, float, Optional[float]]:
    """The metrics kept, the metric and threshold a converged run is judged by, and the case timeout."""
    metrics = table.get("metrics", list(METRIC_DESCRIPTIONS))
    for m in metrics:
        if m not in METRIC_DESCRIPTIONS:
            raise SweepError(f"{locate.at(m)}: unknown metric {m!r} (metrics: {', '.join(METRIC_DESCRIPTIONS)})")
    converged_metric = table.get("converged_metric", DEFAULT_CONVERGED_METRIC)
    if converged_metric not in METRIC_DESCRIPTIONS:
        raise SweepError(f"{locate.at('converged_metric')}: unknown metric {converged_metric!r}")
    if converged_metric not in metrics:
        metrics = [*metrics, converged_metric]
    converged_below = _positive(table.get("converged_below", DEFAULT_CONVERGED_BELOW), "converged_below", locate)
    timeout = table.get("case_timeout")
    if timeout is not None:
        timeout = _positive(timeout, "case_timeout", locate)
    return metrics, converged_metric, converged_below, timeout


def _positive(value: Any, key: str, locate: Locator) -> float:
    if not is_finite_number(value) or not value > 0:
        raise SweepError(f"{locate.at(key)}: {key} must be a positive finite number (got {shown(value)})")
    return float(value)


def _dimensions(table: Any, scenario: Scenario, method: str, locate: Locator, where: str) -> list[Dimension]:
    if not isinstance(table, dict) or not table:
        raise SweepError(f"{where}: a sweep needs a [parameters] table with at least one entry")
    dims, seen = [], set()
    for name, spec in table.items():
        # the entry's own line ("name" = ...) before any mention of it (an earlier entry's also list)
        at = locate.at(f'"{name}" =', f'"{name}"=', f"{name} =", f'"{name}"', name)
        if not isinstance(spec, dict):
            raise SweepError(f"{at}: parameter {name!r} must be a table such as {{ uniform = [low, high] }}")
        kinds = [k for k in spec if k in KINDS]
        if len(kinds) != 1:
            raise SweepError(f"{at}: parameter {name!r} needs exactly one of {', '.join(KINDS)} (got "
                             f"{', '.join(spec) or 'nothing'})")
        kind = kinds[0]
        args = spec[kind]
        if kind == "ring":
            extra = set(spec) - {"ring", "center", "x", "y", "heading", "heading_range"}
            if extra or "x" not in spec or "y" not in spec or "center" not in spec:
                raise SweepError(f"{at}: a ring needs ring = [radius low, radius high], center = [x, y], "
                                 f"x = \"comp.var\", y = \"comp.var\" and optionally heading = \"comp.var\" "
                                 "(with heading_range = [low, high] in rad; default [-pi, pi))")
            numbers = _numbers(args, 2, name, kind, at) + _numbers(spec["center"], 2, name, "center", at)
            r_low, r_high, cx, cy = numbers
            if not 0 <= r_low <= r_high:
                raise SweepError(f"{at}: ring radii must satisfy 0 <= low <= high (got {args})")
            heading = (-math.pi, math.pi)
            if "heading_range" in spec:
                if "heading" not in spec:
                    raise SweepError(f"{at}: heading_range needs heading = \"comp.var\" (the variable it sets)")
                heading = tuple(float(h) for h in _numbers(spec["heading_range"], 2, name, "heading_range", at))
                if not heading[0] <= heading[1]:
                    raise SweepError(f"{at}: heading_range of {name!r} needs low <= high (got {spec['heading_range']})")
            targets = (spec["x"], spec["y"]) + ((spec["heading"],) if "heading" in spec else ())
            dim = Dimension(name, kind, (cx, cy, r_low, r_high), tuple(targets), heading=heading)
        else:
            extra = set(spec) - {kind, "also"}
            if extra:
                raise SweepError(f"{at}: unexpected key {sorted(extra)[0]!r} in parameter {name!r}")
            also = spec.get("also", [])
            factors: tuple = ()
            if isinstance(also, dict):  # { "comp.var" = factor }: each takes the value times its factor
                if not all(is_finite_number(f) for f in also.values()):
                    raise SweepError(f"{at}: an also table maps \"component.variable\" to a finite number, the "
                                     f"factor it takes {name!r}'s value times (got {shown(also)})")
                if kind not in ("uniform", "loguniform", "normal", "linspace"):
                    raise SweepError(f"{at}: an also table (factors) needs a real-valued kind, not {kind}")
                factors = (1.0, *(float(f) for f in also.values()))
                also = list(also)
            elif not isinstance(also, list) or not all(isinstance(t, str) for t in also):
                raise SweepError(f"{at}: also must be a list of \"component.variable\" names that take the "
                                 f"value of {name!r}, or a table of them with factors (got {shown(also)})")
            dim = Dimension(name, kind, _arguments(kind, args, name, at), (name, *also), factors)
        if method == "grid" and kind not in ("values", "linspace", "integers"):
            raise SweepError(f"{at}: a grid needs values, linspace or integers for {name!r}, not {kind}")
        for target in dim.targets:
            if not isinstance(target, str) or "." not in target:
                raise SweepError(f"{at}: {target!r} is not a component.variable name")
            if target in seen:
                raise SweepError(f"{at}: {target!r} is sampled twice")
            seen.add(target)
            comp, var = target.split(".", 1)
            if comp == "experiment":  # in a sweep file "experiment." names the experiment (case_settings)
                if comp in scenario.components:
                    raise SweepError(f"{at}: {target!r}: in a sweep file \"experiment.\" names the experiment's "
                                     "settings, so the scenario's component 'experiment' cannot be sampled; rename it")
                if var not in EXPERIMENT_SETTINGS:
                    raise SweepError(f"{at}: a sweep may sample the experiment's {', '.join(EXPERIMENT_SETTINGS)} "
                                     f"only, not {var!r}")
                continue
            if comp not in scenario.components:
                raise SweepError(f"{at}: unknown component {comp!r} in {target!r} "
                                 f"(components: {', '.join(scenario.components)})")
            if var not in scenario.components[comp].archive.variables:
                raise SweepError(f"{at}: component {comp!r} has no variable {var!r}")
        dims.append(dim)
    return dims


def _numbers(args: Any, count: int, name: str, kind: str, at: str) -> tuple:
    if not isinstance(args, list) or len(args) != count or not all(is_finite_number(a) for a in args):
        raise SweepError(f"{at}: {kind} of {name!r} must be a list of {count} finite numbers a double can hold "
                         f"(got {shown(args, 80)})")
    return tuple(args)


def _arguments(kind: str, args: Any, name: str, at: str) -> tuple:
    if kind == "values":
        if not isinstance(args, list) or not args:
            raise SweepError(f"{at}: values of {name!r} must be a non-empty list")
        return tuple(args)
    if kind == "linspace":
        low, high, count = _numbers(args, 3, name, kind, at)
        if not (isinstance(count, int) and count >= 1):
            raise SweepError(f"{at}: linspace of {name!r} needs [low, high, count] with an integer count >= 1")
        return (float(low), float(high), count)
    low, high = _numbers(args, 2, name, kind, at)
    if kind == "normal":
        if not high > 0:
            raise SweepError(f"{at}: normal of {name!r} needs [mean, std] with std > 0")
    elif not low <= high:
        raise SweepError(f"{at}: {kind} of {name!r} needs low <= high (got {args!r})")
    if kind == "loguniform" and not low > 0:
        raise SweepError(f"{at}: loguniform of {name!r} needs low > 0")
    if kind == "integers" and not (float(low).is_integer() and float(high).is_integer()):
        raise SweepError(f"{at}: integers of {name!r} needs integer bounds")
    return (low, high)


def _check_cases(sweep: Sweep, cases: list[Case], locate: Locator) -> None:
    """Every case must be a valid scenario (types, ranges) before anything is instantiated."""
    targets = sweep.targets
    for case in cases:
        for variant in sweep.variants:
            try:
                configure(sweep.scenario, variant, case.overrides(targets), origin=f"case {case.index}",
                          experiment_origin=f"case {case.index} experiment", **case.experiment(targets))
            except ScenarioError as err:
                target = next((t for t in targets if f" {t} " in str(err)), "")
                quoted = f'"{target}"'
                raise SweepError(f"{locate.at(quoted, '[parameters')}: {err}") from None
