"""Run one system in this master and in third-party masters and compare, signal by signal.

The masters: Ecos (ecospy) and libcosim (libcosimpy), each loading the
exported SSP and, separately, with the system built through its own API;
and fmu-manipulation-toolbox's container, one FMI 2.0 FMU holding the whole
system, run by fmpy.  All of them exchange values Jacobi-style after a
consistent initialisation, which is this master's ``jacobi`` algorithm, so
the same numbers are expected (to round-off: Ecos accumulates time in
floating point, libcosim counts integer nanoseconds; the container agrees
bit for bit).  Compared: every recorded output that does not depend directly
on inputs.  Feedthrough outputs are listed but not compared, because each
master reports them at a different point of its exchange (we record the
value applied over the next step; Ecos re-reads it after the new inputs).
"""
from __future__ import annotations

import logging
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np

from .algorithms import feedthrough_inputs
from .errors import InputError
from .extras import MASTERS
from .execution import run
from .scenario import Scenario, configure, movable
from .ssp import PARAMETER_SET, export_ssp, load_ssp



@dataclass
class MasterResult:
    master: str
    wall_time_s: float
    max_abs: dict[str, float] = field(default_factory=dict)
    max_rel: dict[str, float] = field(default_factory=dict)
    passed: bool = False
    error: str = ""


def compared_signals(scenario: Scenario) -> tuple[list[tuple[str, str]], list[tuple[str, str]]]:
    """(compared, not compared): recorded outputs without and with direct feedthrough."""
    compared, skipped = [], []
    for comp, var in scenario.record:
        deps = feedthrough_inputs(scenario.components[comp].archive.model_description)
        if not movable(scenario.components[comp].archive.variables[var]):
            skipped.append((comp, var))  # a String or Binary: the cross-check compares numbers
        elif var in deps and not deps[var]:
            compared.append((comp, var))
        else:
            skipped.append((comp, var))
    return compared, skipped


def _ecospy(scenario: Scenario, package: Path, steps: int, step: float, signals) -> np.ndarray:
    from ecospy import EcosSimulation
    return _ecos_rows(EcosSimulation(ssp_path=str(package), step_size=step), PARAMETER_SET, steps, signals)


def _ecos_rows(sim, parameter_set: str, steps: int, signals) -> np.ndarray:
    """Initialise an Ecos simulation with a parameter set, step it, and read ``signals`` after each step."""
    rows = []
    try:
        sim.init(parameter_set=parameter_set)
        for _ in range(steps):
            sim.step(1)
            rows.append([sim.get_real(f"{c}::{v}") for c, v in signals])
    finally:
        sim.terminate()
        sim.free()
    return np.array(rows)


def _quiet_libcosim() -> None:
    """libcosim logs every FMI call it makes at debug level on the process's stderr: warnings and worse only."""
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    log_output_level(CosimLogLevel.WARNING)


def _libcosimpy(scenario: Scenario, package: Path, steps: int, step: float, signals) -> np.ndarray:
    _quiet_libcosim()
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimObserver import CosimObserver
    nanoseconds = round(step * 1e9)
    if abs(nanoseconds - step * 1e9) > 1e-6:
        raise ValueError(f"libcosim needs a step that is a whole number of nanoseconds, got {step!r} s")
    execution = CosimExecution.from_ssp_file(str(package), step_size=nanoseconds)
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    index, refs = {}, {}
    for comp in {c for c, _ in signals}:
        index[comp] = execution.slave_index_from_instance_name(comp)
        refs[comp] = {(v.name.decode() if isinstance(v.name, bytes) else v.name): v.reference
                      for v in execution.slave_variables(index[comp])}
    rows = []
    for _ in range(steps):
        execution.step(1)
        rows.append([observer.last_real_values(index[c], [refs[c][v]])[0] for c, v in signals])
    return np.array(rows)


def _typed_parameters(scenario: Scenario):
    """(component, variable, FMI type, value reference, value) of every start value of the scenario."""
    for name, component in scenario.components.items():
        for var, value in component.parameters.items():
            v = component.archive.variables[var]
            yield name, var, v.type, v.valueReference, value


def _ecospy_api(scenario: Scenario, package: Path, steps: int, step: float, signals) -> np.ndarray:
    """Ecos with the system built through its API (models, connections, a parameter set), not the SSP."""
    from ecospy import EcosSimulation
    from ecospy.EcosParameterSet import EcosParameterSet
    from ecospy.EcosSimulationStructure import EcosSimulationStructure
    structure = EcosSimulationStructure()
    for name, component in scenario.components.items():
        structure.add_model(name, str(component.archive.path))
    for c in scenario.connections:
        structure.make_real_connection(f"{c.src}::{c.src_var}", f"{c.dst}::{c.dst_var}")
    parameters = EcosParameterSet()
    add = {"Real": parameters.add_real, "Integer": parameters.add_int, "Enumeration": parameters.add_int,
           "Boolean": parameters.add_bool, "String": parameters.add_string}
    for comp, var, kind, _, value in _typed_parameters(scenario):
        add[kind](f"{comp}::{var}", value)
    structure.add_parameter_set("initial", parameters)
    return _ecos_rows(EcosSimulation(step_size=step, structure=structure), "initial", steps, signals)


def _libcosimpy_api(scenario: Scenario, package: Path, steps: int, step: float, signals) -> np.ndarray:
    """libcosim with the system built through its API (local slaves, connections, initial values)."""
    _quiet_libcosim()
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave
    execution = CosimExecution.from_step_size(step_size=round(step * 1e9))
    index = {}
    for name, component in scenario.components.items():
        index[name] = execution.add_local_slave(CosimLocalSlave(fmu_path=str(component.archive.path),
                                                                instance_name=name))
    vr = {name: {v: var.valueReference for v, var in c.archive.variables.items()}
          for name, c in scenario.components.items()}
    for c in scenario.connections:
        execution.connect_real_variables(index[c.src], vr[c.src][c.src_var], index[c.dst], vr[c.dst][c.dst_var])
    initial = {"Real": execution.real_initial_value, "Integer": execution.integer_initial_value,
               "Enumeration": execution.integer_initial_value, "Boolean": execution.boolean_initial_value,
               "String": execution.string_initial_value}
    for comp, var, kind, ref, value in _typed_parameters(scenario):
        initial[kind](index[comp], ref, value)
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    rows = []
    for _ in range(steps):
        execution.step(1)
        rows.append([observer.last_real_values(index[c], [vr[c][v]])[0] for c, v in signals])
    return np.array(rows)


def exposed_name(component: str, variable: str) -> str:
    """The container's output for component.variable (the container itself uses the dotted names)."""
    return f"{component}__{variable}"


def container_fmu(scenario: Scenario, folder: Path, signals) -> Path:
    """The scenario as one FMI 2.0 container FMU (fmu-manipulation-toolbox), exposing ``signals`` as outputs.

    Built from the scenario itself, not the SSP: the toolbox's SSP reader
    ignores parameter bindings, so the start values are given one by one.
    The container's default (parallel) scheduling sets every embedded FMU's
    inputs from the outputs read after the previous step, then steps them all:
    this master's Jacobi algorithm.
    """
    from fmu_manipulation_toolbox.assembly import AssemblyNode
    logging.getLogger("fmu_manipulation_toolbox").setLevel(logging.ERROR)  # one line per unexposed output
    folder.mkdir(parents=True, exist_ok=True)
    node = AssemblyNode("container.fmu", step_size=scenario.experiment.step, auto_link=False, auto_input=False,
                        auto_output=False)
    file_of = {}
    for name, component in scenario.components.items():
        file_of[name] = f"{name}.fmu"
        shutil.copy2(component.archive.path, folder / file_of[name])
        node.add_fmu(file_of[name])
        for var, value in component.parameters.items():
            text = ("true" if value else "false") if isinstance(value, bool) else str(value)
            node.add_start_value(file_of[name], var, text)
    for c in scenario.connections:
        node.add_link(file_of[c.src], c.src_var, file_of[c.dst], c.dst_var)
    for comp, var in signals:
        node.add_output(file_of[comp], var, exposed_name(comp, var))
    node.make_fmu(folder)
    return folder / "container.fmu"


def _fmucontainer(scenario: Scenario, package: Path, steps: int, step: float, signals) -> np.ndarray:
    from fmpy import simulate_fmu
    exp = scenario.experiment
    container = container_fmu(scenario, package.parent / "container", signals)
    result = simulate_fmu(str(container), start_time=exp.start, stop_time=exp.stop, step_size=step,
                          output_interval=step, output=[exposed_name(c, v) for c, v in signals], fmi_type="CoSimulation")
    return np.column_stack([result[exposed_name(c, v)] for c, v in signals])[1:steps + 1]


RUNNERS: dict[str, Callable] = {"ecospy": _ecospy, "libcosimpy": _libcosimpy, "ecospy-api": _ecospy_api,
                                "libcosimpy-api": _libcosimpy_api, "fmucontainer": _fmucontainer}


def crosscheck(scenario: Scenario, variant: Optional[str] = None, masters: Sequence[str] = MASTERS,
               tolerance: float = 1e-9, progress: Optional[Callable[[str], None]] = None,
               ) -> tuple[list[MasterResult], list[str], list[str]]:
    """Run ``scenario`` here (Jacobi) and in each master; return per-master differences and the signal lists.
    ``progress`` is called with each master's name as it starts."""
    sc = configure(scenario, variant, algorithm="jacobi")
    if sc.events:
        raise InputError(f"{sc.events[0].where}: crosscheck gives the other masters the system as SSP 1.0, which "
                         "holds start values only: a scenario with [[events]] cannot be cross-checked")
    if sc.experiment.loop is not None or sc.experiment.step_control is not None:
        raise InputError(f"{sc.path or sc.name}: the other masters run a fixed step without loop iteration: a "
                         "scenario with [experiment] loop_solver or step_control cannot be cross-checked")
    integrated = [name for name, comp in sc.components.items() if comp.archive.model_exchange]
    if integrated:
        raise InputError(f"{sc.path or sc.name}: component {integrated[0]!r} is a Model Exchange FMU, which the "
                         "other masters (Ecos, libcosim) do not run: only co-simulation FMUs can be cross-checked")
    compared, skipped = compared_signals(sc)
    exp = sc.experiment
    with tempfile.TemporaryDirectory(prefix="asmc_crosscheck_") as tmp:
        package = export_ssp(sc, Path(tmp) / "system.ssp")
        start = time.perf_counter()
        ours = run(load_ssp(package, cache=Path(tmp) / "cache"))
        results = [MasterResult("asmc-cosim (jacobi)", time.perf_counter() - start, passed=True)]
        reference = np.column_stack([ours[f"{c}.{v}"][1:] for c, v in compared])
        for master in masters:
            if master not in RUNNERS:
                raise InputError(f"unknown master {master!r}; known: {', '.join(RUNNERS)}")
            if progress is not None:
                progress(master)
            start = time.perf_counter()
            result = MasterResult(master, 0.0)
            try:
                theirs = RUNNERS[master](sc, package, exp.steps, exp.step, compared)
            except Exception as err:  # a master that fails is a failed check, reported with its reason
                result.error = f"{type(err).__name__}: {err}"
                results.append(result)
                continue
            result.wall_time_s = time.perf_counter() - start
            for i, (c, v) in enumerate(compared):
                diff = np.abs(theirs[:, i] - reference[:, i])
                scale = np.maximum(np.abs(reference[:, i]), 1.0)
                result.max_abs[f"{c}.{v}"] = float(diff.max())
                result.max_rel[f"{c}.{v}"] = float((diff / scale).max())
            result.passed = all(d <= tolerance for d in result.max_rel.values())
            results.append(result)
    return results, [f"{c}.{v}" for c, v in compared], [f"{c}.{v}" for c, v in skipped]


def report(results: list[MasterResult], compared: list[str], skipped: list[str], tolerance: float) -> str:
    lines = []
    for r in results[1:]:
        lines.append(f"{r.master}: {'PASS' if r.passed else 'FAIL'} (tolerance {tolerance:g}, relative to max(|x|, 1))"
                     + (f" wall time {r.wall_time_s:.2f} s" if not r.error else f": {r.error}"))
        if r.error:
            continue
        lines.append(f"  {'signal':<26} {'max abs diff':>14} {'max rel diff':>14}")
        for name in compared:
            lines.append(f"  {name:<26} {r.max_abs[name]:>14.3e} {r.max_rel[name]:>14.3e}")
    lines.append(f"asmc-cosim (jacobi): wall time {results[0].wall_time_s:.2f} s")
    if skipped:
        lines.append("not compared (direct feedthrough, reported differently by each master): " + ", ".join(skipped))
    return "\n".join(lines)
