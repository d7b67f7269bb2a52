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
from typing import Any, Callable, Optional, Sequence

import numpy as np

from . import fmu as fmu_layer
from .fmi import ERROR, FATAL, WARNING
from asmc_cosim.fmus.signals import Signals  # result["plant.x"], as the direct simulator's results
from .algorithms import exchange_order, exchange_plan, feedthrough_inputs
from .executor import Executor, NonFinite
from .loops import LoopNotConverged
from .step_control import StepRefused, StepSizer
from .manipulators import InputFeeds
from .provenance import run_metadata
from .realtime import RealTimePacer
from .fmu import FmuError, Slave, TerminatedByFmu
from .errors import InputError, SimulationFailed, WriteFailed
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
class RunResult(Signals):
    scenario: Scenario
    variant: Optional[str]
    status: str                      # "completed", "failed", "interrupted" or "timed out"
    message: str
    time: np.ndarray
    signals: dict[str, np.ndarray]
    metadata: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    metrics: Optional[dict] = None   # tracking metrics, when the scenario maps them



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


def _set_value(slave: Slave, var: str, value: Any) -> None:
    """``var`` set to ``value`` (an array: its elements, row-major), a start value's or an event's."""
    values = flat_elements(value) if is_array(slave.variables[var]) else [value]
    slave.call("set", _type_of(slave, var), [slave.vr[var]], values)


class TimedEvents:
    """A run's timed events (:class:`~orchestrator.scenario.Event`): each applied at its communication point,
    before that point's exchange; the metadata's ``events`` entry marks it applied."""

    def __init__(self, scenario: Scenario, slaves: dict[str, Slave], described: list[dict]) -> None:
        exp = scenario.experiment
        steps = [(event.step(exp), event, entry) for event, entry in zip(scenario.events, described)]
        self._due = [due for due in steps if due[0] is not None]  # past a --stop: not reached
        self._slaves = slaves
        self._next = 0
        #: The step index of the next event (-1: none left): the loop compares it with k.
        self.next_step = self._due[0][0] if self._due else -1

    def apply(self, k: int) -> int:
        """Every event due at step ``k``; returns the next one's step (-1: none left)."""
        due = self._due
        while self._next < len(due) and due[self._next][0] == k:
            _, event, entry = due[self._next]
            for (component, var), value in event.values.items():
                _set_value(self._slaves[component], var, value)
            entry["applied"] = True
            self._next += 1
        self.next_step = due[self._next][0] if self._next < len(due) else -1
        return self.next_step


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
    """What a :class:`CoSimulation` can be reused for: the component names, the FMU files (by hash), the
    interface each runs through and a Model Exchange FMU's solver settings."""
    return tuple((name, c.archive.sha256, c.archive.interface, c.integrator) for name, c in scenario.components.items())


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
        self.integrators = {name: c.integrator for name, c in scenario.components.items()}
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
                    self.slaves[name] = Slave(self.archives[name], name, self.folder_root, self.integrators[name])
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
        --timeout, a sweep's case_timeout).  A call that does not return is not stopped.  The run's steps
        are :class:`_Run`'s: initialise, the loop of communication points, the FMUs' terminate; then,
        however it ended, its last rows, its metadata and its result."""
        if not self.usable:
            raise RuntimeError("this CoSimulation was closed or failed; create a new one")
        if component_key(scenario) != self.key:
            raise ValueError("the scenario's components or FMU files differ from this CoSimulation's")
        one = _Run(self, configure(scenario, variant=variant), observers, strict, progress, metadata, keep_in_memory,
                   time_limit, realtime)
        try:
            # inside the try: the stop-signal handlers are put back whatever fails, and no file is begun
            # before a stop signal only sets the flag
            one.initialise()
            one.terminate(one.loop())
        except FmuError as err:
            one.failed_in_fmu(err)
        except (NonFinite, LoopNotConverged, StepRefused) as err:
            one.message = str(err)
        except WriteFailed as err:
            one.message = f"{err}; {_stopped(one.last_time)}"
        except _PastDeadline:
            one.status, one.message = "timed out", time_limit.message(one.last_time)
        except INTERRUPTS:
            one.status, one.message = "interrupted", _interrupted(one.stop_requested, one.last_time)
        finally:
            one.wrap_up()
        return one.result()


class _Run:
    """One run on a :class:`CoSimulation`'s instances, in the steps its ``run`` takes: :meth:`initialise`,
    :meth:`loop` over the communication points, :meth:`terminate`; then, however the run ended,
    :meth:`wrap_up` (the last rows, the metadata, the observers' end) and :meth:`result`.  Its attributes
    are what the steps share: the status so far, the rows recorded, the block of rows not yet handed on."""

    def __init__(self, simulation: CoSimulation, scenario: Scenario, observers: Sequence[Observer], strict: bool,
                 progress: Optional[Callable[[int, int], None]], metadata: Optional[dict], keep_in_memory: bool,
                 time_limit: Optional[TimeLimit], realtime: Optional[float]) -> None:
        self.simulation, self.scenario, self.strict, self.progress = simulation, scenario, strict, progress
        self.time_limit, self.realtime = time_limit, realtime
        self.exp = exp = scenario.experiment
        if realtime is not None and exp.step_control is not None:
            raise InputError("--realtime paces a fixed communication step; the scenario's step_control varies it")
        self.memory = MemoryObserver()
        self.files = [s for s in observers if isinstance(s, (CsvObserver, ParquetObserver))
                      and not isinstance(s, TextObserver)]
        self.text_sinks = [s for s in observers if isinstance(s, TextObserver)]
        # memory last: it holds exactly the blocks the files took, even when a write fails
        self.sinks = Observers([*observers, self.memory] if keep_in_memory else list(observers))
        column_types = dict(result_columns(scenario))
        self.columns = list(column_types)
        self.meta = meta = run_metadata(scenario, metadata)
        if self.text_sinks:  # where the String and Binary outputs are, and which is which
            meta["texts"] = {"file": self.text_sinks[0].path.name,
                             "column_types": {f"{c}.{v}": kind for c, v, kind in text_columns(scenario)}}
        if any(kind != "Real" for kind in column_types.values()):  # how to read each column (observers.py)
            meta["column_types"] = {name: kind for name, kind in column_types.items() if kind != "Real"}
        self.status, self.message, self.warnings, self.warning_count = "failed", "", [], 0
        self.rows_recorded, self.last_time = 0, None
        self.started = wallclock.perf_counter()
        self.executor: Optional[Executor] = None
        self.sizer: Optional[StepSizer] = None  # the step size under step control
        self.pacer: Optional[RealTimePacer] = None
        # one row more than a block: the scratch row the points between two recorded rows are read into
        # (output_interval), so that every point makes the same calls whatever is kept
        self.block = np.empty((BLOCK_ROWS + 1, 1 + len(self.columns)))
        self.scratch, self.every = BLOCK_ROWS, exp.output_every
        self.skipped: Optional[float] = None  # a point the output interval skipped, its values in the scratch row
        self.rows_in_block = 0
        self.stop_requested = StopAtStepBoundary()
        self.deadline = time_limit.deadline if time_limit is not None else None
        self.beat = heartbeat()  # where the run is, for a supervising parent (supervisor.py)

    def initialise(self) -> None:
        """Observers started; instances made or reset; parameters and the inputs at t0 set in initialization
        mode; the exchange plan and the executor that runs it."""
        simulation, scenario, exp = self.simulation, self.scenario, self.exp
        names, slaves = simulation.names, simulation.slaves
        self.beat.begin(names, self.meta, str(self.files[0].path) if self.files else None)
        self.beat_steps, self.beat_time = self.beat.steps, self.beat.time
        self.sinks.start(self.columns, self.meta)
        simulation._prepare(exp)
        for name in names:
            slaves[name].call("enter_initialization_mode")
            for var, value in scenario.components[name].parameters.items():
                _set_value(slaves[name], var, value)
        self.feeds = InputFeeds(scenario, slaves, exp.start, exp.step, exp.steps, exp.stop)
        self.events = TimedEvents(scenario, slaves, self.meta["events"])
        self.feeds.apply(0)  # the inputs' values at t0, before the initial unknowns are computed
        for name in names:
            slaves[name].call("exit_initialization_mode")
        plan = exchange_plan(scenario, lambda component, variable: _type_of(slaves[component], variable))
        self.executor = Executor(plan, slaves, self.block, self.beat.where, self.columns,
                                 extrapolate=exp.extrapolation == "linear", loop_settings=exp.loop)
        self.texts = TextReader(scenario, slaves, self.text_sinks) if self.text_sinks else None
        self.linked = TextConnections(scenario, slaves) or None
        if self.realtime is not None:
            self.pacer = RealTimePacer(self.realtime, exp.step, exp.steps)
            self.pacer.start()

    def loop(self) -> Optional[TerminatedByFmu]:
        """The communication points t_k = t0 + k h (an integer step counter; the last is the stop time
        exactly): inputs, exchange and record, stop checks, the step, warnings, progress.  Returns the
        request of an FMU that ended the run (fmi2Terminated), else None.  With step control:
        :meth:`loop_variable`."""
        if self.exp.step_control is not None:
            return self.loop_variable()
        exp, executor, feeds, texts, linked = self.exp, self.executor, self.feeds, self.texts, self.linked
        t0, h, n, stop, every, scratch = exp.start, exp.step, exp.steps, exp.stop, self.every, self.scratch
        jacobi = exp.algorithm == "jacobi"
        progress, report_every, pacer = self.progress, max(1, n // 200), self.pacer
        beat_steps, beat_time, stop_requested, deadline = self.beat_steps, self.beat_time, self.stop_requested, self.deadline
        events = self.events
        next_event = events.next_step
        for k in range(n + 1):
            t = t0 + k * h if k < n else stop
            if feeds:
                feeds.apply(k)
            if k == next_event:
                next_event = events.apply(k)
            kept = every == 1 or k % every == 0 or k == n
            # Jacobi records what its gets read, before this point's sets (after the first point, which is in
            # dependency order): the texts too
            texts_first = texts is not None and kept and jacobi and k > 0
            if texts_first:
                texts.read(self.rows_in_block, t)
            if linked is not None:
                linked.apply(t)
            self.skipped = None  # set only once the point's values are read whole, before the next point's
            executor.exchange_and_record(t, self.rows_in_block if kept else scratch)
            if not kept:
                self.skipped = t
            beat_steps[0] = k + 1
            beat_time[0] = t
            if kept:  # the row at t is recorded (a full block goes on): the metadata says so, whatever comes next
                if texts is not None and not texts_first:
                    texts.read(self.rows_in_block, t)
                self.rows_in_block += 1
                self.rows_recorded += 1
                if self.rows_in_block == BLOCK_ROWS:
                    self.rows_in_block = 0
                    self.sinks.rows(self.block[:BLOCK_ROWS])
                self.last_time = t
            if stop_requested.flag or (deadline is not None and wallclock.monotonic() > deadline):
                self._stop_here()
            if k < n:  # written out here rather than called: it runs at every step
                try:
                    executor.step(t, h)
                except (FmuError, NonFinite):
                    self.keep_skipped()
                    raise
                except TerminatedByFmu as request:
                    self._record_the_end(request, k, t, kept)
                    return request
                if pacer is not None:
                    pacer.wait(k + 1)
            if fmu_layer.PENDING_WARNINGS or executor.warnings:
                self._take_warnings(t)
            if progress is not None and (k % report_every == 0 or k == n):
                progress(k, n)
        return None

    # --- a variable step (step_control.py) -------------------------------------------------------------
    def loop_variable(self) -> Optional[TerminatedByFmu]:
        """The points a controlled step reaches from the start to the stop: at each the exchange and its row,
        the stop checks, then attempts of a step until one is accepted (:meth:`_step_controlled`)."""
        exp, executor = self.exp, self.executor
        slots, names = self._compared_outputs()
        self.sizer = sizer = StepSizer(exp.step_control, exp.step, names)
        slaves = list(self.simulation.slaves.values())
        t, k, span = exp.start, 0, exp.stop - exp.start
        while True:
            self._controlled_point(t, k)
            if t >= exp.stop:
                return None
            if self.stop_requested.flag or (self.deadline is not None and wallclock.monotonic() > self.deadline):
                self._stop_here()
            try:
                t = self._step_controlled(t, sizer, slaves, slots)
            except TerminatedByFmu as request:
                self._record_the_end(request, k, t, True)
                return request
            k += 1
            if fmu_layer.PENDING_WARNINGS or executor.warnings:
                self._take_warnings(t)
            if self.progress is not None:
                self.progress(round((t - exp.start) / span * exp.steps), exp.steps)

    def _compared_outputs(self) -> tuple[np.ndarray, list[str]]:
        """The Real outputs step control compares, and their names: those the exchange reads that have no
        direct feedthrough (a feedthrough output read after a step without new inputs shows how stale its
        inputs are, a first-order difference of no use as an error estimate; the next exchange recomputes it)."""
        slots, names = self.executor.outputs_read()
        chosen = self.exp.step_control.outputs
        if chosen:
            kept = [names.index(name) for name in chosen]
        else:
            feedthrough = {name: feedthrough_inputs(c.archive.model_description)
                           for name, c in self.scenario.components.items()}
            kept = [i for i, name in enumerate(names) if not feedthrough[name.split(".", 1)[0]].get(name.split(".", 1)[1])]
        return slots[kept], [names[i] for i in kept]

    def _controlled_point(self, t: float, k: int) -> None:
        """The exchange at an accepted point ``t`` and its row."""
        if self.linked is not None:
            self.linked.apply(t)
        self.executor.exchange_and_record(t, self.rows_in_block)
        if self.texts is not None:
            self.texts.read(self.rows_in_block, t)
        self.beat_steps[0], self.beat_time[0] = k + 1, t
        self.rows_in_block += 1
        self.rows_recorded += 1
        if self.rows_in_block == BLOCK_ROWS:
            self.rows_in_block = 0
            self.sinks.rows(self.block[:BLOCK_ROWS])
        self.last_time = t

    def _step_controlled(self, t: float, sizer: StepSizer, slaves: list[Slave], slots: np.ndarray) -> float:
        """Steps from ``t`` until one is accepted; the time it reaches.  Each attempt: the states saved, two
        steps of H / 2 (the exchange between them), the states restored, one step of H; kept when the two
        ways' outputs at t + H agree within the tolerance, else the states restored and H smaller."""
        executor, stop = self.executor, self.exp.stop
        real = executor.buffers["Real"]
        while True:
            h = sizer.next_step(t, stop)
            end = stop if h == stop - t else t + h
            for slave in slaves:
                slave.save_state()
            executor.step(t, h / 2)
            if self.linked is not None:
                self.linked.apply(t + h / 2)
            executor.exchange_and_record(t + h / 2, self.scratch)
            executor.step(t + h / 2, end - (t + h / 2))
            executor.read_outputs(end)
            halves = real[slots]
            for slave in slaves:
                slave.restore_state()
            executor.step(t, end - t)
            executor.read_outputs(end)
            error, worst = sizer.error(real[slots], halves)
            if sizer.judge(t, end - t, error, worst):
                return end
            for slave in slaves:
                slave.restore_state()

    def _stop_here(self) -> None:
        """A stop signal or the time limit, at a step boundary: every sink holds whole steps."""
        if self.stop_requested.flag:
            self.stop_requested.finish()  # a second signal cannot cut the finishing either
            self.keep_skipped()
            raise StopRequested
        self.keep_skipped()
        raise _PastDeadline

    def _record_the_end(self, request: TerminatedByFmu, k: int, t: float, kept: bool) -> None:
        """The row of an FMU's end: at its last successful time, as fmpy records it, when that is past ``t``;
        at ``t`` when the output interval skipped that point."""
        executor, texts = self.executor, self.texts
        if request.time > t:
            executor.read_outputs(request.time)
            executor.record(request.time, self.rows_in_block)
            if texts is not None:
                texts.read(self.rows_in_block, request.time)
            self.rows_in_block += 1
            self.rows_recorded += 1
            self.beat_steps[0], self.beat_time[0], self.last_time = k + 2, request.time, request.time
        elif not kept:
            executor.record(t, self.rows_in_block)
            if texts is not None:
                texts.read(self.rows_in_block, t)
            self.rows_in_block += 1
            self.rows_recorded += 1
            self.last_time = t

    def _take_warnings(self, t: float) -> None:
        """The warnings of this point (statuses and logged Warnings): counted, the first MAX_WARNINGS_KEPT
        kept, each a failure under ``strict``."""
        executor = self.executor
        if fmu_layer.PENDING_WARNINGS:
            for name, logged in fmu_layer.PENDING_WARNINGS:
                executor.warnings.append((name, f"FMU {name!r} logged a Warning at t = {t:.9g} s: {logged.text}"))
            fmu_layer.PENDING_WARNINGS.clear()
        for name, text in executor.warnings:
            self.warning_count += 1
            if len(self.warnings) < MAX_WARNINGS_KEPT:
                self.warnings.append(text)
            if self.strict:
                raise FmuError(name, "a call (Warning is a failure under --strict)", WARNING, t, text)
        executor.warnings.clear()

    def keep_skipped(self) -> None:
        """A run that stops right after a point the output interval skipped keeps that point's row: its last
        good one.  Not with String or Binary outputs: that point's texts were not read, and after a failed
        step cannot be."""
        if self.skipped is not None and not self.text_sinks:
            self.block[self.rows_in_block] = self.block[self.scratch]
            self.rows_in_block += 1
            self.rows_recorded += 1
            self.last_time = self.skipped

    def terminate(self, ended: Optional[TerminatedByFmu]) -> None:
        """Every recorded row on disk, then fmi2Terminate for each FMU (a crash there loses no row); the
        status: completed, or terminated by the FMU that asked (``ended``)."""
        if self.rows_in_block:
            self.sinks.rows(self.block[:self.rows_in_block])
            self.rows_in_block = 0
        for index, name in enumerate(self.simulation.names):
            self.beat.where[0] = activity(index, TERMINATE)  # a crash in it names the FMU
            self.simulation.slaves[name].call("terminate")
        if ended is not None:
            self.status, self.message = "terminated", str(ended)
            self.meta["terminated_by"] = {"component": ended.component, "time": ended.time}
        else:
            steps = self.exp.steps if self.sizer is None else self.sizer.accepted
            self.status, self.message = "completed", f"completed {steps} steps" + (
                "" if self.sizer is None else f" of a controlled size ({self.sizer.refused} refused)")

    def failed_in_fmu(self, err: FmuError) -> None:
        self.message = str(err)
        self.simulation._mark_failed(err)
        if self.stop_requested.raised and err.status >= FATAL and "StopRequested" in err.detail:
            # the second stop signal, raised inside that FMU's Python (its Fatal names the exception): the
            # user's stop, not the FMU's failure
            self.status, self.message = "interrupted", _interrupted(self.stop_requested, self.last_time)

    def wrap_up(self) -> None:
        """However the run ended: the rows not yet handed on, the final status, the instances closed unless
        it completed, the metadata and the observers' end.  A stop signal meanwhile only sets the flag."""
        stop_requested = self.stop_requested
        try:
            stop_requested.finish()  # until the files and their metadata are whole, a signal only sets the flag
        except INTERRUPTS:  # a second signal just as the run stopped, before that: it has set the flag
            stop_requested.finish()
        try:
            self.simulation.runs += 1
            self.beat.where[0] = activity(-1, AFTER_RUN)
            if self.rows_in_block:  # the steps since the last full block (0 after a failed block write)
                try:
                    self.sinks.rows(self.block[:self.rows_in_block])
                except WriteFailed as err:
                    self.status, self.message = "failed", f"{err}; {_stopped(self.last_time)}"
            if stop_requested.flag and self.status in FINISHED:
                # a stop signal after the last step's check, while the FMUs terminated: every step is on disk,
                # and the command stops as asked
                self.status, self.message = "interrupted", _interrupted(stop_requested, self.last_time)
            if self.status != "completed":
                self.simulation.close()
            self._describe()
        finally:
            stop_requested.restore()

    def _describe(self) -> None:
        """The metadata of the run as it ended, then the observers' end (the results file, then the metadata
        describing it); a write that fails there fails the run, naming the file."""
        meta, sinks = self.meta, self.sinks
        wall = wallclock.perf_counter() - self.started
        meta.update(status=self.status, message=self.message or "failed", completed=self.status == "completed",
                    warnings=self.warnings, warning_count=self.warning_count, rows_recorded=sinks.rows_written,
                    last_time=sinks.last_time, wall_time_s=wall)
        self.stop_requested.status_taken()
        if self.executor is not None:
            meta["profile"] = _profile(self.executor, wall, self.pacer)
            if self.executor.loop_solvers:
                meta["algebraic_loops"] = self.executor.loop_counts()
        if self.sizer is not None:
            meta["step_control"] = self.sizer.described()
        if self.pacer is not None:
            meta["realtime"] = self.pacer.summary((self.last_time or self.exp.start) - self.exp.start)
        try:
            sinks.finish(meta)
        except WriteFailed as err:
            kept = next((f.partial_path for f in self.files if f.partial_path.exists()), None)
            finishing = f"{err} (finishing the results file" + (f"; the steps written are in {kept})" if kept else ")")
            self.message = f"{self.message}; then {finishing}" if self.status == "failed" else finishing
            self.status = "failed"
            meta.update(status=self.status, message=self.message, completed=False)

    def result(self) -> RunResult:
        """The run's result; SimulationFailed (carrying it) unless it completed or an FMU ended it."""
        if self.stop_requested.late and self.status in FINISHED:
            raise StopRequested  # after the run was complete and described: the command stops as asked
        time_, signals = self.memory.arrays()
        result = RunResult(self.scenario, self.scenario.variant, self.status, self.message, time_, signals,
                           self.meta, self.warnings)
        if self.status not in FINISHED:
            raise SimulationFailed(self.message, result)
        return result
