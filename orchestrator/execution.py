"""One co-simulation run: instantiate, initialise, step loop, teardown.

The loop keeps to preallocated ctypes buffers and raw FMI functions: per
communication point it makes one getReal and one setReal per (source,
target) pair of components, one getReal per recorded component and one
doStep per FMU, with no per-step allocation of Python containers.  Time is
an integer step counter: t_k = t0 + k h exactly.
"""
from __future__ import annotations

import ctypes
import math
import platform
import signal
import threading
import time as wallclock
from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence

import numpy as np

from . import fmu as fmu_layer
from .algorithms import batches, exchange_order
from .fmu import FmuError, Slave
from .observers import CsvObserver, MemoryObserver, Observer
from .supervisor import DO_STEP, GET, SET, TERMINATE, activity, heartbeat
from .scenario import Scenario

_CTYPE = {"Real": ctypes.c_double, "Integer": ctypes.c_int, "Boolean": ctypes.c_int, "Enumeration": ctypes.c_int}
MAX_WARNINGS_KEPT = 1000  # warnings listed in the metadata (all are counted in warning_count)
BLOCK_ROWS = 256  # rows handed to the observers at a time (and on failure, the partial block)


class SimulationFailed(RuntimeError):
    """The run stopped early; ``result`` holds every completed step and the metadata."""

    def __init__(self, message: str, result: "RunResult") -> None:
        super().__init__(message)
        self.result = result


@dataclass
class RunResult:
    scenario: Scenario
    variant: Optional[str]
    status: str                      # "completed" or "failed"
    message: str
    time: np.ndarray
    signals: dict[str, np.ndarray]
    metadata: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    metrics: Optional[dict] = None   # tracking metrics, when the scenario maps them

    def __getitem__(self, name: str) -> np.ndarray:
        if name == "time":
            return self.time
        try:
            return self.signals[name]
        except KeyError:
            raise KeyError(f"{name!r} was not recorded; recorded: {', '.join(self.signals)}") from None


def _type_of(slave: Slave, var: str) -> str:
    return slave.variables[var].type


def _setter(slave: Slave, var: str) -> str:
    """The FMI 2.0 name of the set call for a variable (Slave.call maps it for FMI 3.0)."""
    return {"Real": "setReal", "Integer": "setInteger", "Enumeration": "setInteger", "Boolean": "setBoolean",
            "String": "setString"}[_type_of(slave, var)]


def run(scenario: Scenario, variant: Optional[str] = None, observers: Sequence[Observer] = (),
        strict: bool = False, progress: Optional[Callable[[int, int], None]] = None,
        metadata: Optional[dict] = None, keep_in_memory: bool = True) -> RunResult:
    """Co-simulate ``scenario`` (with ``variant`` applied); return the recorded results.

    ``keep_in_memory=False`` streams to the observers only (long runs): the
    result then has empty time series.

    Raises :class:`SimulationFailed` (with the partial result) when an FMU
    returns Discard, Error or Fatal, logs an Error-status message, produces a
    non-finite value, or (``strict``) returns Warning.  Every instance is
    freed and every extraction folder removed on every path.
    """
    with CoSimulation(scenario) as simulation:
        return simulation.run(scenario, variant, observers, strict, progress, metadata, keep_in_memory)


def component_key(scenario: Scenario) -> tuple:
    """What a :class:`CoSimulation` can be reused for: the component names and the FMU files (by hash)."""
    return tuple((name, c.archive.sha256) for name, c in scenario.components.items())


class CoSimulation:
    """The FMU instances of one scenario, reusable for many runs (fmi2Reset between runs).

    Instantiating a pythonfmu FMU again in a process leaks ``sys.path``
    entries and costs milliseconds; a sweep worker therefore keeps one
    ``CoSimulation`` and runs every case through it.  Any scenario with the
    same components and FMU files (parameters, experiment, record and
    connections may differ) can be run.  After a failed run the instances
    are freed and the object refuses further runs (``usable`` is False).
    """

    def __init__(self, scenario: Scenario, folder_root: Optional[str] = None) -> None:
        self.folder_root = folder_root  # where the FMUs are extracted (default: the system temp folder)
        self.key = component_key(scenario)
        self.names = list(scenario.components)
        self.archives = {name: c.archive for name, c in scenario.components.items()}
        self.slaves: dict[str, Slave] = {}
        self.runs = 0
        self.usable = True

    def __enter__(self) -> "CoSimulation":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Terminate (where allowed) and free every instance; remove the extraction folders.  Never raises."""
        for slave in self.slaves.values():
            slave.free(terminate=True)
        self.slaves.clear()
        self.usable = False

    def _prepare(self, exp) -> None:
        """Fresh instances on the first run, fmi2Reset on later ones; then the experiment setup."""
        if not self.slaves:
            for name in self.names:
                self.slaves[name] = Slave(self.archives[name], name, self.folder_root)
            for name in self.names:
                self.slaves[name].instantiate()
        else:
            for name in self.names:
                self.slaves[name].call("reset")
        for name in self.names:
            self.slaves[name].call("setupExperiment", startTime=exp.start, stopTime=exp.stop)

    def run(self, scenario: Scenario, variant: Optional[str] = None, observers: Sequence[Observer] = (),
            strict: bool = False, progress: Optional[Callable[[int, int], None]] = None,
            metadata: Optional[dict] = None, keep_in_memory: bool = True) -> RunResult:
        """One run of ``scenario`` on these instances; arguments and failures as :func:`run`."""
        if not self.usable:
            raise RuntimeError("this CoSimulation was closed or failed; create a new one")
        if component_key(scenario) != self.key:
            raise ValueError("the scenario's components or FMU files differ from this CoSimulation's")
        scenario = scenario.variant(variant)
        exp = scenario.experiment
        memory = MemoryObserver()
        sinks = [memory, *observers] if keep_in_memory else list(observers)
        columns = [f"{c}.{v}" for c, v in scenario.record]
        meta = {**(metadata or {}), "scenario": scenario.name, "scenario_file": str(scenario.path or ""),
                "variant": variant, "algorithm": exp.algorithm, "start": exp.start, "stop": exp.stop,
                "step": exp.step, "steps": exp.steps,
                "parameters": {n: dict(c.parameters) for n, c in scenario.components.items()},
                "fmus": {n: {"path": str(c.archive.path), "sha256": c.archive.sha256,
                             "model_identifier": c.archive.model_identifier,
                             "guid": c.archive.model_description.guid}
                         for n, c in scenario.components.items()},
                "inputs": [{"file": str(i.path), "sha256": i.sha256,
                            "connect": [f"{col} -> {c}.{v}" for col, c, v in i.targets]} for i in scenario.inputs],
                "versions": _versions()}
        slaves = self.slaves
        status, message, warnings, warning_count = "failed", "", [], 0
        rows_recorded, last_time = 0, None
        started = wallclock.perf_counter()
        block = np.empty((BLOCK_ROWS, 1 + len(columns)))
        rows_in_block = 0
        stop_requested = _StopOnSigint()
        beat = heartbeat()  # where the run is, for a supervising parent (supervisor.py)
        beat.begin(self.names, meta, next((str(s.path) for s in sinks if isinstance(s, CsvObserver)), None))
        beat_steps, beat_time = beat.ints[0:1], beat.last_time
        for sink in sinks:
            sink.start(columns, meta)
        try:
            self._prepare(exp)
            for name in self.names:
                slaves[name].call("enterInitializationMode")
                for var, value in scenario.components[name].parameters.items():
                    slaves[name].call(_setter(slaves[name], var), [slaves[name].vr[var]], [value])
            t0, h, n = exp.start, exp.step, exp.steps
            feeds = _InputFeeds(scenario, slaves, t0, h, n, exp.stop)
            feeds.apply(0)  # the inputs' values at t0, before the initial unknowns are computed
            for name in self.names:
                slaves[name].call("exitInitializationMode")

            loop = _make_loop(scenario, slaves, self.names, block, beat.where)
            report_every = max(1, n // 200)
            stop = exp.stop
            for k in range(n + 1):
                t = t0 + k * h if k < n else stop  # integer step counter; the last time is the stop time exactly
                if feeds:
                    feeds.apply(k)
                loop.exchange(t)
                loop.record(t, rows_in_block)
                rows_in_block += 1
                rows_recorded = k + 1
                beat_steps[0] = rows_recorded
                beat_time[0] = t
                if rows_in_block == BLOCK_ROWS:
                    for sink in sinks:
                        sink.rows(block)
                    rows_in_block = 0
                if stop_requested.flag:
                    raise KeyboardInterrupt  # at a step boundary: every sink holds whole steps
                last_time = t
                if k < n:
                    loop.step(t, h)
                if fmu_layer._PENDING_WARNINGS:
                    for name, logged in fmu_layer._PENDING_WARNINGS:
                        loop.warnings.append((name, f"FMU {name!r} logged a Warning at t = {t:.9g} s: {logged.text}"))
                    fmu_layer._PENDING_WARNINGS.clear()
                if loop.warnings:
                    for name, text in loop.warnings:
                        warning_count += 1
                        if len(warnings) < MAX_WARNINGS_KEPT:
                            warnings.append(text)
                        if strict:
                            raise FmuError(name, "a call (Warning is a failure under --strict)", fmu_layer.WARNING,
                                           t, text)
                    loop.warnings.clear()
                if progress is not None and (k % report_every == 0 or k == n):
                    progress(k, n)
            beat.where[0] = activity(-1, TERMINATE)
            for name in self.names:
                slaves[name].call("terminate")
            status, message = "completed", f"completed {n} steps"
        except FmuError as err:
            message = str(err)
            failed = slaves.get(err.component)
            if failed is not None and err.status >= fmu_layer.FATAL:
                failed.mark_dead()
            if failed is not None and err.status >= fmu_layer.ERROR:
                failed.terminate_allowed = False
        except _NonFinite as err:
            message = str(err)
        except KeyboardInterrupt:
            status, message = "interrupted", f"interrupted (Ctrl-C) at t = {last_time} s"
        finally:
            stop_requested.restore()
            self.runs += 1
            if rows_in_block:
                for sink in sinks:
                    sink.rows(block[:rows_in_block])
            if status != "completed":
                self.close()
            meta.update(status=status, message=message or "failed", completed=status == "completed",
                        warnings=warnings, warning_count=warning_count, rows_recorded=rows_recorded, last_time=last_time,
                        wall_time_s=wallclock.perf_counter() - started)
            for sink in sinks:
                sink.finish(meta)
        time_, signals = memory.arrays()
        result = RunResult(scenario, variant, status, message, time_, signals, meta, warnings)
        if status != "completed":
            raise SimulationFailed(message, result)
        return result


class _InputFeeds:
    """The scenario's CSV input signals, sampled once at every communication point and set by raw setReal."""

    def __init__(self, scenario: Scenario, slaves: dict[str, Slave], t0: float, h: float, n: int,
                 stop: float) -> None:
        self.feeds = []
        if not scenario.inputs:
            return
        times = t0 + h * np.arange(n + 1)
        times[-1] = stop
        for signals in scenario.inputs:
            values = signals.sampled(times)
            for comp in dict.fromkeys(c for _, c, _ in signals.targets):
                cols = [j for j, (_, c, _) in enumerate(signals.targets) if c == comp]
                matrix = np.ascontiguousarray(values[:, cols])
                raw = slaves[comp].raw
                vrs = (ctypes.c_uint * len(cols))(*[slaves[comp].vr[signals.targets[j][2]] for j in cols])
                self.feeds.append((raw.set_real, ctypes.c_void_p(raw.component), vrs, len(cols), matrix,
                                   matrix.ctypes.data, matrix.strides[0], comp, times))

    def __bool__(self) -> bool:
        return bool(self.feeds)

    def apply(self, k: int) -> None:
        for set_, comp, vrs, n, matrix, base, stride, name, times in self.feeds:
            status = set_(comp, vrs, n, ctypes.c_void_p(base + k * stride))
            if status:
                raise FmuError(name, "fmi2SetReal (input signals)", status, float(times[k]), "")


class _NonFinite(RuntimeError):
    pass


class _StopOnSigint:
    """During a run, the first Ctrl-C asks the loop to stop at the next step boundary; a second one interrupts."""

    def __init__(self) -> None:
        self.flag = False
        self._previous = None
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handler)

    def _handler(self, signum, frame) -> None:
        if self.flag:
            raise KeyboardInterrupt
        self.flag = True

    def restore(self) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None


def _component_order(scenario: Scenario) -> Optional[list[str]]:
    """Components ordered so that each feedthrough component is read after all that feed it; None on a cycle."""
    from .algorithms import feedthrough_inputs
    feeders = {name: set() for name in scenario.components}
    for c in scenario.connections:
        feeders[c.dst].add(c.src)
    needs = {}
    for name, comp in scenario.components.items():
        deps = feedthrough_inputs(comp.archive.model_description)
        has_feedthrough = any(deps.values())
        needs[name] = feeders[name] if has_feedthrough else set()
    order, done = [], set()
    while len(order) < len(needs):
        ready = [n for n in scenario.components if n not in done and needs[n] <= done]
        if not ready:
            return None
        order.extend(ready)
        done.update(ready)
    return order


def _make_loop(scenario: Scenario, slaves: dict[str, Slave], names: list[str], block: np.ndarray,
               where: Optional[np.ndarray] = None):
    """The fast loop when the graph allows it, else the batch loop; ``where`` gets the activity codes."""
    where = where if where is not None else np.zeros(1, dtype=np.int64)
    order = _component_order(scenario)
    if order is not None:
        try:
            return _Loop(scenario, slaves, order, block, where, names)
        except ValueError:
            pass  # Integer or Boolean connections
    return _BatchLoop(scenario, slaves, names, block, where)


class _LoopBase:
    """What both step loops share: status handling, logged-error checks, stepping every FMU."""

    slaves: dict
    warnings: list
    steppers: list

    def _status(self, status: int, name: str, call: str, t: float) -> None:
        slave = self.slaves[name]
        if status == fmu_layer.WARNING:
            text = slave.messages[-1].text if slave.messages else ""
            self.warnings.append((name, f"FMU {name!r}: {call} returned Warning at t = {t:.9g} s: {text}"))
            return
        logged = slave.take_logged_error() or (slave.messages[-1] if slave.messages else None)
        raise FmuError(name, call, status, t, logged.text if logged else "")

    def _check_logged_errors(self, t: float) -> None:
        for name, slave in self.slaves.items():
            if slave.error_logged is not None:
                raise FmuError(name, "an FMI call", fmu_layer.ERROR, t,
                               "the FMU logged an error: " + slave.take_logged_error().text)

    def step(self, t: float, h: float) -> None:
        where = self.where
        for do_step, comp, name, code in self.steppers:
            where[0] = code
            st = do_step(comp, t, h, 1)
            if st:
                self._status(st, name, "fmi2DoStep", t)


class _Loop(_LoopBase):
    """The fast step loop: one getReal per component per step into one shared buffer.

    The exchanged and recorded Real outputs of each component are read by one
    getReal into a contiguous segment of ``buffer``; every setReal reads its
    slice of that buffer (no copy), the recorded row is one ``np.take`` from
    it, and one sum checks every value read for finiteness.
    """

    def __init__(self, scenario: Scenario, slaves: dict[str, Slave], order: list[str], block: np.ndarray,
                 where: np.ndarray, names: list[str]) -> None:
        self.slaves = slaves
        self.where = where
        index = {n: i for i, n in enumerate(names)}
        self.warnings: list[tuple[str, str]] = []
        self._block = block
        self.jacobi = scenario.experiment.algorithm == "jacobi"
        self._columns = [f"{c}.{v}" for c, v in scenario.record]
        outputs = {name: {v.name for v in c.archive.variables.values() if v.causality == "output"}
                   for name, c in scenario.components.items()}
        # Layout of the shared buffer: per component, one segment per target, then the recorded-only outputs.
        layout: list[tuple[str, str]] = []        # (component, variable) per buffer slot
        segments = {}                             # component -> (start, stop)
        sets = {}                                 # component -> [(target, slot start, n, dst vrs)]
        int_reads = {}                            # component -> [(var, column)] for Integer/Boolean records
        late = {}                                 # component -> [(var, column)] recorded non-outputs
        for name in order:
            start = len(layout)
            sets[name] = []
            targets: dict[str, list] = {}
            for c in scenario.connections:
                if c.src == name:
                    targets.setdefault(c.dst, []).append(c)
            for dst, conns in targets.items():
                reals = [c for c in conns if _type_of(slaves[name], c.src_var) == "Real"]
                others = [c for c in conns if _type_of(slaves[name], c.src_var) != "Real"]
                if others:
                    raise ValueError("Integer and Boolean connections need the batch loop")  # caught below
                if reals:
                    sets[name].append((dst, len(layout), len(reals),
                                       (ctypes.c_uint * len(reals))(*[slaves[dst].vr[c.dst_var] for c in reals]),
                                       [str(c) for c in reals]))
                    layout.extend((name, c.src_var) for c in reals)
            for comp, var in scenario.record:
                if comp != name:
                    continue
                kind = _type_of(slaves[name], var)
                if var not in outputs[name]:
                    late.setdefault(name, []).append(var)
                elif kind != "Real":
                    int_reads.setdefault(name, []).append(var)
                elif (name, var) not in layout[start:]:
                    layout.append((name, var))
            segments[name] = (start, len(layout))
        self.buffer = np.zeros(max(1, len(layout)))
        base = self.buffer.ctypes.data
        self._layout = layout
        self.reads = []
        for name in order:
            start, stop = segments[name]
            raw = slaves[name].raw
            vrs = (ctypes.c_uint * (stop - start))(*[slaves[name].vr[v] for _, v in layout[start:stop]])
            # Arguments prebuilt as ctypes objects: no conversion per call.
            self.reads.append((raw.get_real, ctypes.c_void_p(raw.component), vrs, ctypes.c_size_t(stop - start),
                               ctypes.c_void_p(base + 8 * start), name,
                               [(slaves[dst].raw.set_real, ctypes.c_void_p(slaves[dst].raw.component), dvrs,
                                 ctypes.c_size_t(n), ctypes.c_void_p(base + 8 * slot), dst,
                                 activity(index[dst], SET))
                                for dst, slot, n, dvrs, _ in sets[name]], activity(index[name], GET)))
        # Recorded Real outputs: positions in the buffer; the rest from small extra reads.
        slot_of = {}
        for i, key in enumerate(layout):
            slot_of.setdefault(key, i)
        self.extra = []  # (get, component, vrs, values(np), n, columns, name)
        for name, variables in list(int_reads.items()) + list(late.items()):
            kinds = {_type_of(slaves[name], v) for v in variables}
            for kind in kinds:
                vs = [v for v in variables if _type_of(slaves[name], v) == kind]
                raw = slaves[name].raw
                values = np.zeros(len(vs)) if kind == "Real" else np.zeros(len(vs), dtype=np.int32)
                get = raw.get_real if kind == "Real" else raw.get_boolean if kind == "Boolean" else raw.get_integer
                cols = np.array([1 + scenario.record.index((name, v)) for v in vs])
                self.extra.append((get, raw.component, (ctypes.c_uint * len(vs))(*[slaves[name].vr[v] for v in vs]),
                                   values, len(vs), cols, name))
        record_slots, record_cols = [], []
        for i, key in enumerate(scenario.record):
            if key in slot_of:
                record_slots.append(slot_of[key])
                record_cols.append(i + 1)
        self._record_slots = np.array(record_slots, dtype=np.intp)
        self._record_cols = np.array(record_cols, dtype=np.intp)
        self._contiguous = record_cols == list(range(1, 1 + len(record_cols)))
        self.steppers = [(slaves[n].raw.do_step, ctypes.c_void_p(slaves[n].raw.component), n,
                          activity(index[n], DO_STEP)) for n in order]
        self._initialised = False  # the first exchange (t0) is always in dependency order: consistent start
        self._check_extra = any(values.dtype.kind == "f" for _, _, _, values, _, _, _ in self.extra)
        self._pending_errors = fmu_layer._PENDING_ERRORS

    def exchange(self, t: float) -> None:
        where = self.where
        if self.jacobi and self._initialised:
            for get, comp, vrs, n, address, name, targets, code in self.reads:
                where[0] = code
                st = get(comp, vrs, n, address)
                if st:
                    self._status(st, name, "fmi2GetReal", t)
            for get, comp, vrs, n, address, name, targets, code in self.reads:
                for set_, dcomp, dvrs, dn, daddress, dst, dcode in targets:
                    where[0] = dcode
                    st = set_(dcomp, dvrs, dn, daddress)
                    if st:
                        self._status(st, dst, "fmi2SetReal", t)
        else:
            for get, comp, vrs, n, address, name, targets, code in self.reads:
                where[0] = code
                st = get(comp, vrs, n, address)
                if st:
                    self._status(st, name, "fmi2GetReal", t)
                for set_, dcomp, dvrs, dn, daddress, dst, dcode in targets:
                    where[0] = dcode
                    st = set_(dcomp, dvrs, dn, daddress)
                    if st:
                        self._status(st, dst, "fmi2SetReal", t)
        self._initialised = True
        if not math.isfinite(self.buffer.sum()):
            bad = int(np.flatnonzero(~np.isfinite(self.buffer))[0])
            comp, var = self._layout[bad]
            raise _NonFinite(f"FMU {comp!r} output {var!r} is not finite ({float(self.buffer[bad])!r}) at t = {t:.9g} s; "
                             "the run stops at this step")

    def record(self, t: float, row: int) -> None:
        line = self._block[row]
        line[0] = t
        if self._contiguous:
            np.take(self.buffer, self._record_slots, out=line[1:1 + len(self._record_slots)])
        else:
            line[self._record_cols] = self.buffer[self._record_slots]
        for get, comp, vrs, values, n, cols, name in self.extra:
            st = get(comp, vrs, n, values.ctypes.data)
            if st:
                self._status(st, name, "fmi2GetInteger", t)
            line[cols] = values
        if self._check_extra and not math.isfinite(line.sum()):
            bad = int(np.flatnonzero(~np.isfinite(line))[0])
            raise _NonFinite(f"recorded value {self._columns[bad - 1]} is not finite ({float(line[bad])!r}) at "
                             f"t = {t:.9g} s; the run stops at this step")
        if self._pending_errors:
            self._check_logged_errors(t)


class _BatchLoop(_LoopBase):
    """Preallocated buffers and raw calls, one get and set per (source, target) batch (any connection graph)."""

    def __init__(self, scenario: Scenario, slaves: dict[str, Slave], names: list[str], block: np.ndarray,
                 where: np.ndarray) -> None:
        self.slaves = slaves
        self.where = where
        index = {n: i for i, n in enumerate(names)}
        self.warnings: list[str] = []
        self.jacobi = scenario.experiment.algorithm == "jacobi"
        self._block = block
        self._row_bytes = block.shape[1] * 8
        # Exchange batches: one shared value buffer per (source, target) pair: get writes, set reads.
        self.batches = []
        for src, dst, group in batches(exchange_order(scenario)):
            kind = _type_of(slaves[src], group[0].src_var)
            by_kind: dict[str, list] = {}
            for c in group:
                by_kind.setdefault(_type_of(slaves[src], c.src_var), []).append(c)
            for kind, conns in by_kind.items():
                n = len(conns)
                src_vrs = (ctypes.c_uint * n)(*[slaves[src].vr[c.src_var] for c in conns])
                dst_vrs = (ctypes.c_uint * n)(*[slaves[dst].vr[c.dst_var] for c in conns])
                values = (_CTYPE[kind] * n)()
                raw_s, raw_d = slaves[src].raw, slaves[dst].raw
                get = raw_s.get_real if kind == "Real" else raw_s.get_boolean if kind == "Boolean" else raw_s.get_integer
                set_ = raw_d.set_real if kind == "Real" else raw_d.set_boolean if kind == "Boolean" else raw_d.set_integer
                self.batches.append((get, raw_s.component, src_vrs, set_, raw_d.component, dst_vrs, values, n, src, dst,
                                     kind, [str(c) for c in conns], activity(index[src], GET),
                                     activity(index[dst], SET)))
        # Recording: one getReal per component straight into the row; other types via a small buffer.
        self.records = []
        self._column_of = {}
        columns = [f"{c}.{v}" for c, v in scenario.record]
        for i, (comp, var) in enumerate(scenario.record):
            self._column_of[(comp, var)] = i + 1
        per_comp: dict[tuple[str, str], list[tuple[str, int]]] = {}
        for (comp, var) in scenario.record:
            per_comp.setdefault((comp, _type_of(slaves[comp], var)), []).append((var, self._column_of[(comp, var)]))
        for (comp, kind), items in per_comp.items():
            n = len(items)
            vrs = (ctypes.c_uint * n)(*[slaves[comp].vr[v] for v, _ in items])
            cols = np.array([col for _, col in items])
            raw = slaves[comp].raw
            if kind == "Real":
                values = np.empty(n)
                get = raw.get_real
            else:
                values = np.zeros(n, dtype=np.int32)
                get = raw.get_boolean if kind == "Boolean" else raw.get_integer
            self.records.append((get, raw.component, vrs, values, values.ctypes.data, n, cols, comp))
        self._columns = columns
        self.steppers = [(slaves[n].raw.do_step, slaves[n].raw.component, n, activity(index[n], DO_STEP))
                         for n in names]
        self._exchange_values = [b[6] for b in self.batches if b[10] == "Real"]
        self._initialised = False

    def exchange(self, t: float) -> None:
        where = self.where
        if self.jacobi and self._initialised:
            for get, sc, svr, set_, dc, dvr, values, n, src, dst, kind, _, gcode, scode in self.batches:
                where[0] = gcode
                st = get(sc, svr, n, values)
                if st:
                    self._status(st, src, f"fmi2Get{kind}", t)
            for get, sc, svr, set_, dc, dvr, values, n, src, dst, kind, _, gcode, scode in self.batches:
                where[0] = scode
                st = set_(dc, dvr, n, values)
                if st:
                    self._status(st, dst, f"fmi2Set{kind}", t)
        else:
            for get, sc, svr, set_, dc, dvr, values, n, src, dst, kind, _, gcode, scode in self.batches:
                where[0] = gcode
                st = get(sc, svr, n, values)
                if st:
                    self._status(st, src, f"fmi2Get{kind}", t)
                where[0] = scode
                st = set_(dc, dvr, n, values)
                if st:
                    self._status(st, dst, f"fmi2Set{kind}", t)
        self._initialised = True  # the first exchange (t0) is in dependency order: consistent start
        for values in self._exchange_values:
            if not math.isfinite(sum(values)):
                self._non_finite_exchange(t)

    def _non_finite_exchange(self, t: float) -> None:
        for get, sc, svr, set_, dc, dvr, values, n, src, dst, kind, names, _get_code, _set_code in self.batches:
            for i in range(n):
                if kind == "Real" and not math.isfinite(values[i]):
                    raise _NonFinite(f"FMU {src!r} output {names[i].split(' -> ')[0]} is not finite "
                                     f"({float(values[i])!r}) at t = {t:.9g} s; the run stops at this step")

    def record(self, t: float, row: int) -> None:
        block = self._block
        block[row, 0] = t
        for get, comp, vrs, values, address, n, cols, name in self.records:
            st = get(comp, vrs, n, address)
            if st:
                self._status(st, name, "fmi2GetReal", t)
            block[row, cols] = values
        if not math.isfinite(block[row].sum()):
            bad = int(np.flatnonzero(~np.isfinite(block[row]))[0])
            raise _NonFinite(f"recorded value {self._columns[bad - 1]} is not finite ({float(block[row, bad])!r}) at "
                             f"t = {t:.9g} s (step {row}); the run stops at this step")
        if fmu_layer.errors_logged():
            self._check_logged_errors(t)

def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in ("asmc-cosim", "fmpy", "pythonfmu", "numpy"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "not installed"
    return out
