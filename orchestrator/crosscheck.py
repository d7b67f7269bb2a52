"""Run one system in this master and in third-party masters (through the exported SSP) and compare.

Both third-party masters here exchange values Jacobi-style after a
consistent initialisation, which is this master's ``jacobi`` algorithm, so
the same numbers are expected (to round-off: Ecos accumulates time in
floating point, libcosim counts integer nanoseconds).  Compared: every
recorded output that does not depend directly on inputs.  Feedthrough
outputs are listed but not compared, because each master reports them at a
different point of its exchange (we record the value applied over the next
step; Ecos re-reads it after the new inputs).
"""
from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np

from .algorithms import feedthrough_inputs
from .execution import run
from .scenario import Scenario
from .ssp import PARAMETER_SET, export_ssp, load_ssp

MASTERS = ("ecospy", "libcosimpy")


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
        if var in deps and not deps[var]:
            compared.append((comp, var))
        else:
            skipped.append((comp, var))
    return compared, skipped


def _ecospy(package: Path, steps: int, step: float, signals) -> np.ndarray:
    from ecospy import EcosSimulation
    sim = EcosSimulation(ssp_path=str(package), step_size=step)
    rows = []
    try:
        sim.init(parameter_set=PARAMETER_SET)
        for _ in range(steps):
            sim.step(1)
            rows.append([sim.get_real(f"{c}::{v}") for c, v in signals])
    finally:
        sim.terminate()
        sim.free()
    return np.array(rows)


def _libcosimpy(package: Path, steps: int, step: float, signals) -> np.ndarray:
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


RUNNERS: dict[str, Callable] = {"ecospy": _ecospy, "libcosimpy": _libcosimpy}


def crosscheck(scenario: Scenario, variant: Optional[str] = None, masters: Sequence[str] = MASTERS,
               tolerance: float = 1e-9) -> tuple[list[MasterResult], list[str], list[str]]:
    """Run ``scenario`` here (Jacobi) and in each master; return per-master differences and the signal lists."""
    sc = scenario.variant(variant).with_experiment(algorithm="jacobi")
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
                raise ValueError(f"unknown master {master!r}; known: {', '.join(RUNNERS)}")
            start = time.perf_counter()
            result = MasterResult(master, 0.0)
            try:
                theirs = RUNNERS[master](package, exp.steps, exp.step, compared)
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
