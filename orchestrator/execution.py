"""One co-simulation run: instantiate, initialise, step loop, teardown.

The exchange at each communication point is the scenario's exchange plan
(:func:`orchestrator.algorithms.exchange_plan`), run by the one executor
(:mod:`orchestrator.executor`) on preallocated buffers and raw FMI functions.
This module keeps the lifecycle around it: instances, initialisation, the step
counter (t_k = t0 + k h exactly), observers, warnings and teardown.
"""
from __future__ import annotations

import time as wallclock
from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence

import numpy as np

from . import fmu as fmu_layer
from .fmi import ERROR, FATAL, WARNING
from .algorithms import exchange_order, exchange_plan
from .executor import Executor, NonFinite
from .manipulators import InputFeeds
from .provenance import run_metadata
from .realtime import RealTimePacer
from .fmu import FmuError, Slave, TerminatedByFmu
from .errors import SimulationFailed, WriteFailed
from .observers import CsvObserver, MemoryObserver, Observer, Observers, ParquetObserver, TextObserver
from .heartbeat import AFTER_RUN, FINISHED, FREE, TERMINATE, activity, heartbeat
from .scenario import (Scenario, configure, flat_elements, is_array, result_columns, text_columns,
                       text_connections, value_kind)
from .stop_signals import INTERRUPTS, StopAtStepBoundary, StopRequested, deferred

MAX_WARNINGS_KEPT = 1000  # warnings listed in the metadata (all are counted in warning_count)
BLOCK_ROWS = 256  # rows handed to the observers at a time (and on failure, the partial block)


def _profile(loop: Executor, wall_s: float, pacer: Optional[RealTimePacer]) -> dict:
    """Where the run's wall time went [s]: each FMU's calls in the step loop, the real-time sleeps, and the
    master (everything else: setup, initialization, exchange bookkeeping, observers, the FMUs' other calls);
    and which step loop made the calls (compiled or Python: :mod:`.step_loop`)."""
    fmus = loop.profile()
    in_fmus = sum(sum(calls.values()) for calls in fmus.values())
    slept = pacer.slept if pacer is not None else 0.0
    out = {"fmus": fmus, "master_s": wall_s - in_fmus - slept, "wall_s": wall_s, "step_loop": loop.step_loop}
    if pacer is not None:
        out["realtime_sleep_s"] = slept
    return out


def _interrupted(stop_requested: StopAtStepBoundary, last_time: Optional[float]) -> str:
    signal_name = stop_requested.received or "Ctrl-C"
    return (f"interrupted ({signal_name}) at t = {last_time:.9g} s" if last_time is not None else
            f"interrupted ({signal_name}) before the first step")


def _stopped(last_time: Optional[float]) -> str:
    return (f"the run stopped at t = {last_time:.9g} s" if last_time is not None else
            "the run stopped before the first step")


class _PastDeadline(Exception):
    """The run's time limit passed (checked at step boundaries)."""


@dataclass(frozen=True)
class TimeLimit:
    """A wall-clock limit on runs: past ``deadline`` (a ``time.monotonic()`` instant, the same clock in
    every process of the machine) a run stops at the next step boundary with status "timed out".
    ``seconds`` and ``name`` ("--timeout", "case_timeout") are for the message."""

    deadline: float
    seconds: float
    name: str = "its time limit"

    @classmethod
    def starting_now(cls, seconds: float, name: str = "its time limit") -> "TimeLimit":
        return cls(wallclock.monotonic() + seconds, seconds, name)

    def passed(self) -> bool:
        return wallclock.monotonic() > self.deadline

    def message(self, t: float) -> str:
        return f"timed out: the run exceeded {self.name} {self.seconds:g} s at t = {t:.9g} s; stopped at a step boundary"


@dataclass
class RunResult:
    scenario: Scenario
    variant: Optional[str]
    status: str                      # "completed", "failed", "interrupted" or "timed out"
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


class TextConnections:
    """The String and Binary connections, before the numbers are exchanged at each communication point, by
    the scenario's algorithm: in dependency order (Gauss-Seidel, and every algorithm's first point: a
    String output that depends directly on a String input set at t passes the new value on at t), or
    Jacobi's every get, then every set (the value a target gets is its source's before any set at t).
    Each source's value is set on its target when it changed."""

    def __init__(self, scenario: Scenario, slaves: dict[str, Slave]) -> None:
        self.links = []
        self.jacobi = scenario.experiment.algorithm == "jacobi"
        self.started = False
        texts = set(map(str, text_connections(scenario)))
        for c in (c for c in exchange_order(scenario) if str(c) in texts):
            kind = scenario.components[c.src].archive.variables[c.src_var].type
            self.links.append((slaves[c.src], slaves[c.src].vr[c.src_var], slaves[c.dst], slaves[c.dst].vr[c.dst_var],
                               kind, str(c)))
        self.last: list = [None] * len(self.links)

    def __bool__(self) -> bool:
        return bool(self.links)

    def apply(self, t: float) -> None:
        if self.jacobi and self.started:
            values = [self._get(i, t) for i in range(len(self.links))]
            for i, value in enumerate(values):
                self._set(i, value, t)
        else:
            for i in range(len(self.links)):
                self._set(i, self._get(i, t), t)
        self.started = True

    def _get(self, i: int, t: float) -> str:
        src, src_vr, _, _, kind, name = self.links[i]
        status, value = src.raw.get_text(kind, src_vr)
        if status > WARNING:
            raise FmuError(src.name, f"{src.raw.value_function_name('Get', kind)} ({name})", status, t, "")
        return value

    def _set(self, i: int, value: str, t: float) -> None:
        if value == self.last[i]:
            return
        _, _, dst, dst_vr, kind, name = self.links[i]
        status = dst.raw.set(kind, [dst_vr], [value])
        if status > WARNING:
            raise FmuError(dst.name, f"{dst.raw.value_function_name('Set', kind)} ({name})", status, t, "")
        self.last[i] = value


class TextReader:
    """Reads the recorded String and Binary outputs at each recorded row, one value at a time, into the
    text sinks' row buffer (:class:`~.observers.TextObserver`); the numbers go through the step loop."""

    def __init__(self, scenario: Scenario, slaves: dict[str, Slave], sinks: Sequence["TextObserver"]) -> None:
        self.sources = [(slaves[comp], comp, slaves[comp].vr[var], kind) for comp, var, kind in text_columns(scenario)]
        self.rows: list = [None] * BLOCK_ROWS
        for sink in sinks:
            sink.values = self.rows  # the same list: a block's row i is its texts' row i

    def read(self, row: int, t: float) -> None:
        values = []
        for slave, name, vr, kind in self.sources:
            status, value = slave.raw.get_text(kind, vr)
            if status > WARNING:
                raise FmuError(name, slave.raw.value_function_name("Get", kind), status, t, "")
            values.append(value)
        self.rows[row] = values


def _type_of(slave: Slave, var: str) -> str:
    """The kind of each value of ``var`` (an array: of its elements)."""
    return value_kind(slave.variables[var])


def run(scenario: Scenario, variant: Optional[str] = None, observers: Sequence[Observer] = (),
        strict: bool = False, progress: Optional[Callable[[int, int], None]] = None,
        metadata: Optional[dict] = None, keep_in_memory: bool = True,
        time_limit: Optional[TimeLimit] = None, realtime: Optional[float] = None) -> RunResult:
    """Co-simulate ``scenario`` (with ``variant`` applied); return the recorded results.

    ``realtime``: pace the loop to the wall clock, this many times faster than real time (1: real
    time; :mod:`.realtime`); the metadata's ``realtime`` says how well it kept up.  The metadata's
    ``profile`` gives the wall time [s] spent in each FMU's doStep, get and set calls and in the master.

    ``keep_in_memory=False`` streams to the observers only (long runs): the
    result then has empty time series.

    Raises :class:`SimulationFailed` (with the partial result) when an FMU
    returns Discard, Error or Fatal, logs an Error-status message, produces a
    non-finite value, or (``strict``) returns Warning.  Every instance is
    freed and every extraction folder removed on every path.
    """
    with CoSimulation(scenario) as simulation:
        return simulation.run(scenario, variant, observers, strict, progress, metadata, keep_in_memory, time_limit,
                              realtime)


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
        self._unused = False  # instances made by instantiate() that no run has used yet: no reset needed

    def __enter__(self) -> "CoSimulation":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Terminate (where allowed) and free every instance; remove the extraction folders.  Never raises
        (a stop signal received meanwhile takes effect after it)."""
        with deferred():
            beat = heartbeat()
            before = beat.where[0]
            for name, slave in self.slaves.items():
                beat.where[0] = activity(self.names.index(name), FREE)  # a crash in it names the FMU and the call
                slave.free(terminate=True)
            beat.where[0] = before
            self.slaves.clear()
            self.usable = False

    def instantiate(self) -> None:
        """Make the instances now, if this object has none yet (else nothing): a sweep worker does it before
        its first case's clock starts, so the case is not charged the FMUs' start-up.  A failure frees
        whatever was made (``usable`` becomes False) and raises :class:`~.fmu.FmuError`."""
        if self.slaves:
            return
        try:
            with deferred():  # an instance is either made and known to close(), or not made
                for name in self.names:
                    self.slaves[name] = Slave(self.archives[name], name, self.folder_root)
                for name in self.names:
                    self.slaves[name].instantiate()
        except FmuError as err:
            self._mark_failed(err)
            self.close()
            raise
        except BaseException:
            self.close()
            raise
        self._unused = True

    def _mark_failed(self, err: FmuError) -> None:
        """What a failed call leaves allowed: nothing after a Fatal, no fmi2Terminate after an Error."""
        failed = self.slaves.get(err.component)
        if failed is not None and err.status >= FATAL:
            failed.mark_dead()
        if failed is not None and err.status >= ERROR:
            failed.terminate_allowed = False

    def _prepare(self, exp) -> None:
        """Fresh instances on the first run, fmi2Reset on later ones; then the experiment setup."""
        if not self.slaves:
            self.instantiate()
        elif not self._unused:
            for name in self.names:
                self.slaves[name].call("reset")
        self._unused = False
        for name in self.names:
            self.slaves[name].call("setup_experiment", exp.start, exp.stop)

    def run(self, scenario: Scenario, variant: Optional[str] = None, observers: Sequence[Observer] = (),
            strict: bool = False, progress: Optional[Callable[[int, int], None]] = None,
            metadata: Optional[dict] = None, keep_in_memory: bool = True,
            time_limit: Optional[TimeLimit] = None, realtime: Optional[float] = None) -> RunResult:
        """One run of ``scenario`` on these instances; arguments and failures as :func:`run`.

        ``time_limit``: past it the run stops at the next step boundary with status "timed out" (the CLI's
        --timeout, a sweep's case_timeout).  A call that does not return is not stopped."""
        if not self.usable:
            raise RuntimeError("this CoSimulation was closed or failed; create a new one")
        if component_key(scenario) != self.key:
            raise ValueError("the scenario's components or FMU files differ from this CoSimulation's")
        scenario = configure(scenario, variant=variant)
        exp = scenario.experiment
        memory = MemoryObserver()
        files = [s for s in observers if isinstance(s, (CsvObserver, ParquetObserver))
                 and not isinstance(s, TextObserver)]
        text_sinks = [s for s in observers if isinstance(s, TextObserver)]
        # memory last: it holds exactly the blocks the files took, even when a write fails
        sinks = Observers([*observers, memory] if keep_in_memory else list(observers))
        column_types = dict(result_columns(scenario))
        columns = list(column_types)
        meta = run_metadata(scenario, metadata)
        if text_sinks:  # where the String and Binary outputs are, and which is which
            meta["texts"] = {"file": text_sinks[0].path.name,
                             "column_types": {f"{c}.{v}": kind for c, v, kind in text_columns(scenario)}}
        if any(kind != "Real" for kind in column_types.values()):  # how to read each column (observers.py)
            meta["column_types"] = {name: kind for name, kind in column_types.items() if kind != "Real"}
        slaves = self.slaves
        status, message, warnings, warning_count = "failed", "", [], 0
        rows_recorded, last_time = 0, None
        started = wallclock.perf_counter()
        loop = pacer = None
        # one row more than a block: the scratch row the points between two recorded rows are read into
        # (output_interval), so that every point makes the same calls whatever is kept
        block = np.empty((BLOCK_ROWS + 1, 1 + len(columns)))
        scratch, every = BLOCK_ROWS, exp.output_every
        skipped = None  # the time of a point the output interval skipped, its values in the scratch row

        def keep_skipped() -> None:
            """A run that stops right after a point the output interval skipped keeps that point's row: its
            last good one.  Not with String or Binary outputs: that point's texts were not read, and after a
            failed step cannot be."""
            nonlocal rows_in_block, rows_recorded, last_time
            if skipped is not None and not text_sinks:
                block[rows_in_block] = block[scratch]
                rows_in_block += 1
                rows_recorded += 1
                last_time = skipped
        rows_in_block = 0
        stop_requested = StopAtStepBoundary()
        deadline = time_limit.deadline if time_limit is not None else None
        beat = heartbeat()  # where the run is, for a supervising parent (supervisor.py)
        try:
            # inside the try: the handlers above are put back whatever fails, and no file is begun before
            # a stop signal only sets the flag
            beat.begin(self.names, meta, str(files[0].path) if files else None)
            beat_steps, beat_time = beat.steps, beat.time
            sinks.start(columns, meta)
            self._prepare(exp)
            for name in self.names:
                slaves[name].call("enter_initialization_mode")
                for var, value in scenario.components[name].parameters.items():
                    values = flat_elements(value) if is_array(slaves[name].variables[var]) else [value]
                    slaves[name].call("set", _type_of(slaves[name], var), [slaves[name].vr[var]], values)
            t0, h, n = exp.start, exp.step, exp.steps
            feeds = InputFeeds(scenario, slaves, t0, h, n, exp.stop)
            feeds.apply(0)  # the inputs' values at t0, before the initial unknowns are computed
            for name in self.names:
                slaves[name].call("exit_initialization_mode")

            plan = exchange_plan(scenario, lambda component, variable: _type_of(slaves[component], variable))
            loop = Executor(plan, slaves, block, beat.where, columns, extrapolate=exp.extrapolation == "linear")
            texts = TextReader(scenario, slaves, text_sinks) if text_sinks else None
            linked = TextConnections(scenario, slaves) or None
            jacobi = exp.algorithm == "jacobi"
            report_every = max(1, n // 200)
            stop = exp.stop
            ended = None
            if realtime is not None:
                pacer = RealTimePacer(realtime, h, n)
                pacer.start()
            for k in range(n + 1):
                t = t0 + k * h if k < n else stop  # integer step counter; the last time is the stop time exactly
                if feeds:
                    feeds.apply(k)
                kept = every == 1 or k % every == 0 or k == n
                # Jacobi records what its gets read, before this point's sets (after the first point, which
                # is in dependency order): the texts too
                texts_first = texts is not None and kept and jacobi and k > 0
                if texts_first:
                    texts.read(rows_in_block, t)
                if linked is not None:
                    linked.apply(t)
                skipped = None  # set only once the point's values are read whole, before the next point's
                loop.exchange_and_record(t, rows_in_block if kept else scratch)
                if not kept:
                    skipped = t
                beat_steps[0] = k + 1
                beat_time[0] = t
                if kept:
                    if texts is not None and not texts_first:
                        texts.read(rows_in_block, t)
                    rows_in_block += 1
                    rows_recorded += 1
                    if rows_in_block == BLOCK_ROWS:
                        rows_in_block = 0
                        sinks.rows(block[:BLOCK_ROWS])
                    last_time = t  # the row at t is recorded: the metadata says so, whatever comes next
                if stop_requested.flag:
                    stop_requested.finish()  # a second signal cannot cut the finishing either
                    keep_skipped()
                    raise StopRequested  # at a step boundary: every sink holds whole steps
                if deadline is not None and wallclock.monotonic() > deadline:
                    keep_skipped()
                    raise _PastDeadline  # a time limit: at a step boundary, like a stop signal
                if k < n:
                    try:
                        loop.step(t, h)
                    except (FmuError, NonFinite):
                        keep_skipped()
                        raise
                    except TerminatedByFmu as request:
                        ended = request
                        if request.time > t:  # the outputs at its last successful time, as fmpy records them
                            loop.read_outputs(request.time)
                            loop.record(request.time, rows_in_block)
                            if texts is not None:
                                texts.read(rows_in_block, request.time)
                            rows_in_block += 1
                            rows_recorded += 1
                            beat_steps[0], beat_time[0], last_time = k + 2, request.time, request.time
                        elif not kept:  # it ends at t, a point the output interval skipped: its row is kept
                            loop.record(t, rows_in_block)
                            if texts is not None:
                                texts.read(rows_in_block, t)
                            rows_in_block += 1
                            rows_recorded += 1
                            last_time = t
                        break
                    if pacer is not None:
                        pacer.wait(k + 1)
                if fmu_layer.PENDING_WARNINGS:
                    for name, logged in fmu_layer.PENDING_WARNINGS:
                        loop.warnings.append((name, f"FMU {name!r} logged a Warning at t = {t:.9g} s: {logged.text}"))
                    fmu_layer.PENDING_WARNINGS.clear()
                if loop.warnings:
                    for name, text in loop.warnings:
                        warning_count += 1
                        if len(warnings) < MAX_WARNINGS_KEPT:
                            warnings.append(text)
                        if strict:
                            raise FmuError(name, "a call (Warning is a failure under --strict)", WARNING,
                                           t, text)
                    loop.warnings.clear()
                if progress is not None and (k % report_every == 0 or k == n):
                    progress(k, n)
            if rows_in_block:  # every recorded row on disk before the FMUs terminate: a crash there loses none
                sinks.rows(block[:rows_in_block])
                rows_in_block = 0
            for index, name in enumerate(self.names):
                beat.where[0] = activity(index, TERMINATE)  # a crash in it names the FMU
                slaves[name].call("terminate")
            if ended is not None:
                status, message = "terminated", str(ended)
                meta["terminated_by"] = {"component": ended.component, "time": ended.time}
            else:
                status, message = "completed", f"completed {n} steps"
        except FmuError as err:
            message = str(err)
            self._mark_failed(err)
            if stop_requested.raised and err.status >= FATAL and "StopRequested" in err.detail:
                # the second stop signal, raised inside that FMU's Python (its Fatal names the exception):
                # the user's stop, not the FMU's failure
                status, message = "interrupted", _interrupted(stop_requested, last_time)
        except NonFinite as err:
            message = str(err)
        except WriteFailed as err:
            message = f"{err}; {_stopped(last_time)}"
        except _PastDeadline:
            status, message = "timed out", time_limit.message(last_time)
        except INTERRUPTS:
            status, message = "interrupted", _interrupted(stop_requested, last_time)
        finally:
            try:
                stop_requested.finish()  # until the files and their metadata are whole, a signal only sets the flag
            except INTERRUPTS:  # a second signal just as the run stopped, before that: it has set the flag
                stop_requested.finish()
            try:
                self.runs += 1
                beat.where[0] = activity(-1, AFTER_RUN)
                if rows_in_block:  # the steps since the last full block (0 after a failed block write)
                    try:
                        sinks.rows(block[:rows_in_block])
                    except WriteFailed as err:
                        status, message = "failed", f"{err}; {_stopped(last_time)}"
                if stop_requested.flag and status in FINISHED:
                    # a stop signal after the last step's check, while the FMUs terminated: every step is on
                    # disk, and the command stops as asked
                    status, message = "interrupted", _interrupted(stop_requested, last_time)
                if status != "completed":
                    self.close()
                wall = wallclock.perf_counter() - started
                meta.update(status=status, message=message or "failed", completed=status == "completed",
                            warnings=warnings, warning_count=warning_count, rows_recorded=sinks.rows_written,
                            last_time=sinks.last_time, wall_time_s=wall)
                stop_requested.status_taken()
                if loop is not None:
                    meta["profile"] = _profile(loop, wall, pacer)
                if pacer is not None:
                    meta["realtime"] = pacer.summary((last_time or exp.start) - exp.start)
                try:
                    sinks.finish(meta)  # the results file, then (MetadataObserver) the metadata describing it
                except WriteFailed as err:
                    kept = next((f.partial_path for f in files if f.partial_path.exists()), None)
                    finishing = f"{err} (finishing the results file" + (f"; the steps written are in {kept})"
                                                                          if kept else ")")
                    status, message = "failed", f"{message}; then {finishing}" if status == "failed" else finishing
                    meta.update(status=status, message=message, completed=False)
            finally:
                stop_requested.restore()
        if stop_requested.late and status in FINISHED:
            raise StopRequested  # after the run was complete and described: the command stops as asked
        time_, signals = memory.arrays()
        result = RunResult(scenario, scenario.variant, status, message, time_, signals, meta, warnings)
        if status not in FINISHED:
            raise SimulationFailed(message, result)
        return result
