"""One executor for any exchange plan (:func:`orchestrator.algorithms.exchange_plan`).

Every transfer of the plan becomes a prebuilt call of the instance's raw ctypes function on
a preallocated buffer: values read by a get land in their slots, every set reads its slice,
the recorded row is gathered from the slots.  Nothing is allocated per step.

The calls are grouped into programs (:mod:`.programs`): a communication point's exchange and recorded
row, every doStep, the extrapolated exchange's halves.  The executor says which program runs when and
handles every stop (a status other than OK, a non-finite value) once; a loop makes the calls: the
compiled step loop (:mod:`.step_loop`: one call into C per program) where it is available and every
instance's functions are C functions (FMI 2.0), otherwise the Python loop, one ctypes call each.  Both
make the same calls in the same order on the same buffers: the results, errors and warnings are the same.
"""
from __future__ import annotations

import ctypes
from functools import partial
from typing import Optional

import numpy as np

from . import fmu as fmu_layer
from . import step_loop as compiled
from .algorithms import ExchangePlan, Transfer
from .fmi import DISCARD, ERROR, KINDS, TERMINATION_REQUESTED, WARNING
from .fmu import FmuError, Slave, TerminatedByFmu
from .heartbeat import DO_STEP, GET, SET, activity
from .loops import LoopSettings, LoopSolver
from .programs import CompiledLoop, PythonLoop, StepCall, TransferCall

_DO_STEP, _GET, _SET = range(3)  # profile slots of a component


class NonFinite(RuntimeError):
    """A value read from an FMU is NaN or infinite: the run stops at this step."""


class Executor:
    """Runs an exchange plan on the instances: :meth:`exchange`, :meth:`record` and :meth:`step` per point.

    ``block`` receives the recorded rows; ``where`` gets the activity code of the call in progress
    (the supervisor's heartbeat).  Warnings returned by calls are collected in ``warnings``.
    """

    def __init__(self, plan: ExchangePlan, slaves: dict[str, Slave], block: np.ndarray, where: memoryview,
                 columns: list[str], extrapolate: bool = False, loop_settings: Optional[LoopSettings] = None) -> None:
        """``where``: a one-item memoryview of int64 (the heartbeat); the compiled loop stores into it too.
        ``loop_settings``: how the plan's algebraic loops are solved (:mod:`.loops`)."""
        self.plan = plan
        self.slaves = slaves
        self.where = where
        self.warnings: list[tuple[str, str]] = []
        self._columns = columns
        self.buffers = {kind: np.zeros(max(1, len(slots)), dtype=KINDS[kind].dtype)
                        for kind, slots in plan.layout.items()}
        index = {name: i for i, name in enumerate(slaves)}
        self._first = [self._call(t, index) for t in plan.first]
        self._later = [self._call(t, index) for t in plan.later]
        # Extrapolation (Jacobi: every get, then every set): the Real sets read ``_fed`` =
        # value + (value - previous value) / 2, the inputs' values at the middle of the coming step.
        self._extrapolate = extrapolate
        self._later_gets = [self._call(t, index) for t in plan.later if t.op == "get"]  # also read_outputs()
        if extrapolate:
            real = self.buffers["Real"]
            self._fed, self._previous = np.zeros_like(real), np.zeros_like(real)
            self._later_sets = [self._call(t, index, self._fed if t.kind == "Real" else None)
                                for t in plan.later if t.op == "set"]
        self._record_after = [self._call(t, index) for t in plan.record_after]
        # each algebraic loop's gets and sets, made as programs of their own by its solver
        self._loop_calls = [([self._call(t, index) for t in lp.gets], [self._call(t, index) for t in lp.sets])
                            for lp in plan.loops]
        self._started = False
        self._rows = list(block)
        self._checked_kinds = ("Real", "Float32") if plan.layout.get("Float32") else ("Real",)
        # A recorded Real (or Float32) read after the exchange is not covered by the exchange's finiteness check.
        self._check_row = any(t.kind in ("Real", "Float32") for t in plan.record_after)
        self.steppers = [StepCall(slaves[n].raw.loop_function("do_step"), ctypes.c_void_p(slaves[n].raw.component),
                                  n, activity(index[n], DO_STEP), 3 * index[n] + _DO_STEP,
                                  slaves[n].raw.c_function("do_step"))
                         for n in plan.steps]
        self._step_names = {n: slaves[n].raw.function_name("do_step") for n in plan.steps}
        self._pending_errors = fmu_layer.PENDING_ERRORS
        #: Wall time [s] in each component's doStep, get and set calls: slot 3 i + (0, 1, 2) for component i.
        self.spent = (ctypes.c_double * (3 * len(slaves)))()
        loop = self._compiled_loop(compiled.library(), where)
        if loop is None:
            loop = PythonLoop(where, self.spent, self.buffers, block, float32="Float32" in self._checked_kinds)
        self._programs = _Programs(self, loop)
        self._row_handles = loop.row_handles(block)
        self.loop_solvers = [LoopSolver(loop_settings, self.buffers["Real"], lp.slots, lp.names, lp.connections,
                                        partial(self._execute, gets), partial(self._execute, sets),
                                        [(partial(self._execute, get), partial(self._execute, set_), t.values)
                                         for (get, set_), t in zip(pairs, lp.gets)])
                             for lp, (gets, sets, pairs) in zip(plan.loops, self._programs.loops)]
        #: Which loop makes the calls: "compiled <library>" or "python (<why>)".
        if isinstance(loop, CompiledLoop):
            self.step_loop = compiled.describe() + (", keeping the GIL (every FMU runs Python)"
                                                    if loop.holds_gil else "")
        else:
            self.step_loop = (compiled.describe() if compiled.library() is None
                              else "python (the master integrates a Model Exchange FMU)"
                              if any(s.archive.model_exchange for s in slaves.values())
                              else "python (an instance's calls are Python adapters: FMI 3.0)")

    def _compiled_loop(self, found: "compiled.StepLoopLibrary | None", where: memoryview) -> "CompiledLoop | None":
        """The compiled loop for this plan's calls, or None where it cannot make every call."""
        calls = [*self._first, *self._later, *self._later_gets, *getattr(self, "_later_sets", ()),
                 *self._record_after, *self.steppers, *(c for pair in self._loop_calls for half in pair for c in half)]
        if found is None or any(c.c_address is None for c in calls):
            return None
        # Every FMU runs Python in its calls (pythonfmu's, behind our loader or not): the GIL is kept
        hold_gil = all(slave.archive.kind != "other" for slave in self.slaves.values())
        return CompiledLoop(found, ctypes.c_int64.from_buffer(where), self.spent, self.buffers, hold_gil)

    def profile(self) -> dict[str, dict[str, float]]:
        """Wall time [s] each component spent in its FMI calls of the step loop."""
        return {name: {f"{kind}_s": self.spent[3 * i + k] for k, kind in enumerate(("doStep", "get", "set"))}
                for i, name in enumerate(self.slaves)}

    def _call(self, transfer: Transfer, index: dict[str, int], buffer: np.ndarray | None = None) -> TransferCall:
        """The transfer as a call on ``buffer`` (default: its kind's exchange buffer)."""
        slave = self.slaves[transfer.component]
        raw = slave.raw
        n = len(transfer.variables)
        buffer = self.buffers[transfer.kind] if buffer is None else buffer
        vrs = (ctypes.c_uint * n)(*[slave.vr[v] for v in transfer.variables])
        code = activity(index[transfer.component], GET if transfer.op == "get" else SET)
        values = transfer.values if transfer.counts else None  # arrays: more values than references
        return TransferCall(raw.loop_function(transfer.op, transfer.kind, values), ctypes.c_void_p(raw.component),
                            vrs, ctypes.c_size_t(n),
                            ctypes.c_void_p(buffer.ctypes.data + buffer.itemsize * transfer.slot),
                            transfer.component, raw.value_function_name(transfer.op.capitalize(), transfer.kind), code,
                            3 * index[transfer.component] + (_GET if transfer.op == "get" else _SET),
                            raw.c_function(transfer.op, transfer.kind))

    def _status(self, status: int, name: str, call: str, t: float) -> None:
        slave = self.slaves[name]
        if status == WARNING:
            text = slave.messages[-1].text if slave.messages else ""
            self.warnings.append((name, f"FMU {name!r}: {call} returned Warning at t = {t:.9g} s: {text}"))
            return
        # A non-finite value read earlier in this exchange comes first: the FMU that refuses it as an input
        # (our FMUs return Error) is not the one at fault
        self._check_finite(t)
        logged = slave.take_logged_error() or (slave.messages[-1] if slave.messages else None)
        raise FmuError(name, call, status, t, logged.text if logged else "")

    def exchange_and_record(self, t: float, row: int) -> None:
        """The plan's exchange at communication point ``t`` (the first one in dependency order), then the
        recorded values at ``t`` into row ``row`` of the block."""
        programs = self._programs
        if self.loop_solvers:
            self._exchange_with_loops(t, row)
            return
        if self._started and not self._extrapolate:  # the hot path: one call (into C, on the compiled loop)
            programs.state.t = t
            why = programs.later_start(self._row_handles[row])
            if why != compiled.DONE or self._pending_errors:
                self._execute(programs.later, t, row, why)
            return
        if self._extrapolate and self._started:
            self._execute(programs.extrapolated_gets, t)
            self._extrapolated()
            self._execute(programs.extrapolated_sets, t, row)
        else:
            self._execute(programs.later if self._started else programs.first, t, row)
            if self._extrapolate:
                self._previous[:] = self.buffers["Real"]  # the values at t0: the first extrapolation's previous point
        self._started = True

    def _exchange_with_loops(self, t: float, row: int) -> None:
        """The exchange of a plan with algebraic loops: the transfers before each loop, the loop solved, ...,
        the transfers after the last loop, then the recorded row."""
        programs = self._programs
        for segment, solver in zip(programs.segments, self.loop_solvers):
            self._execute(segment, t)
            solver.solve(t)
        self._execute(programs.segments[-1], t, row)
        self._started = True

    def outputs_read(self) -> tuple[np.ndarray, list[str]]:
        """The Real buffer slots :meth:`read_outputs` fills, and each one's "component.variable" (what step
        control compares)."""
        slots = [t.slot + i for t in self.plan.later if t.op == "get" and t.kind == "Real" for i in range(t.values)]
        return np.array(slots, dtype=np.intp), [".".join(self.plan.layout["Real"][s]) for s in slots]

    def loop_counts(self) -> list[dict]:
        """Per algebraic loop: its connections, the iterations and evaluations over the run, the most at a point."""
        return [{"connections": list(lp.connections), "iterations": solver.iterations,
                 "evaluations": solver.evaluations, "most_iterations_at_a_point": solver.worst_iterations}
                for lp, solver in zip(self.plan.loops, self.loop_solvers)]

    def _extrapolated(self) -> None:
        """``_fed`` = value + (value - previous value) / 2, from the values just read."""
        real, fed, previous = self.buffers["Real"], self._fed, self._previous
        np.subtract(real, previous, out=fed)
        fed *= 0.5
        fed += real
        previous[:] = real

    def _execute(self, program, t: float, row: Optional[int] = None, why: Optional[int] = None) -> None:
        """Makes a program (:mod:`.programs`) at ``t``; each status other than OK, and each non-finite value,
        is handled here, on either loop, after which the program resumes (a Warning) or stops.
        ``why``: the program was just run (its hot path in the callers), and returned this."""
        state = program.loop.struct
        state.t = t
        handle = self._row_handles[row] if row is not None else program.loop.no_row
        resume = 0
        while True:
            if why is None:
                why = program.run(handle, resume)
            if why == compiled.DONE:
                break
            if why == compiled.CALL_STATUS:
                name, call = program.described[state.stopped_at]
                if call == "DoStep":  # a doStep of the program (programs.described)
                    self._step_status(state.status, name, t)
                else:
                    self._status(state.status, name, call, t)
                resume = state.stopped_at + 1  # a Warning: the next call
            elif why == compiled.NONFINITE_SLOT:
                self._check_finite(t)
                raise RuntimeError(f"the step loop found a non-finite slot {state.bad} that is finite")
            else:
                self._row_not_finite(t, self._rows[row], state.bad)
            why = None
        if row is not None and self._pending_errors:
            self._check_logged_errors(t)

    def _check_finite(self, t: float) -> None:
        """NonFinite, naming the FMU and output, when a Real (or Float32) exchanged at ``t`` is NaN or infinite
        (on the paths of a stop only: the loops test the buffer at every point, faster)."""
        for kind in self._checked_kinds:
            values = self.buffers[kind]
            bad_slots = np.flatnonzero(~np.isfinite(values))
            if len(bad_slots):
                bad = int(bad_slots[0])
                comp, var = self.plan.layout[kind][bad]
                raise NonFinite(f"FMU {comp!r} output {var!r} is not finite ({float(values[bad])!r}) at "
                                f"t = {t:.9g} s; the run stops at this step")

    def record(self, t: float, row: int) -> None:
        """Recorded values at ``t`` into row ``row`` of the block (the exchange made: only what it did not
        read is read)."""
        self._execute(self._programs.record, t, row)

    def _row_not_finite(self, t: float, line: np.ndarray, bad: int) -> None:
        raise NonFinite(f"recorded value {self._columns[bad - 1]} is not finite ({float(line[bad])!r}) at "
                        f"t = {t:.9g} s; the run stops at this step")

    def _check_logged_errors(self, t: float) -> None:
        for name, slave in self.slaves.items():
            if slave.error_logged is not None:
                raise FmuError(name, "an FMI call", ERROR, t,
                               "the FMU logged an error: " + slave.take_logged_error().text)

    def read_outputs(self, t: float) -> None:
        """The plan's gets only, no set: what a master may still call after an FMU ended the simulation."""
        self._execute(self._programs.read_outputs, t)

    def step(self, t: float, h: float) -> None:
        """Every component steps over [t, t + h]; :class:`TerminatedByFmu` when one ends the simulation."""
        programs = self._programs
        state = programs.state
        state.t, state.h = t, h
        why = programs.steps_start(programs.no_row)
        if why != compiled.DONE:
            self._execute(programs.steps, t, why=why)

    def _step_status(self, status: int, name: str, t: float) -> None:
        """A doStep's status other than OK: TerminatedByFmu, FmuError, or (a Warning) noted."""
        slave = self.slaves[name]
        # A Discard with an Error logged is a refusal, whatever the status query answers: pythonfmu
        # answers fmi2Terminated = true after every do_step that returned False.
        if status in (DISCARD, TERMINATION_REQUESTED) and slave.error_logged is None:
            ended = slave.raw.termination()
            if ended is not None:
                raise TerminatedByFmu(name, ended, pythonfmu=slave.archive.kind != "other")
        self._status(status, name, self._step_names[name], t)


class _Programs:
    """An executor's programs, built once per run on its loop (compiled or Python: :mod:`.programs`)."""

    def __init__(self, executor: Executor, loop: "CompiledLoop | PythonLoop") -> None:
        e = executor
        self.state, self.no_row = loop.struct, loop.no_row
        columns = [(col + 1, kind, slot) for col, (kind, slot) in enumerate(e.plan.record)]
        record = dict(columns=columns, check_row=e._check_row)
        self.first = loop.program([*e._first, *e._record_after], len(e._first), **record)
        self.later = loop.program([*e._later, *e._record_after], len(e._later), **record)
        if e._extrapolate:
            self.extrapolated_gets = loop.program(e._later_gets, None)
            self.extrapolated_sets = loop.program([*e._later_sets, *e._record_after], len(e._later_sets), **record)
        self.record = loop.program(e._record_after, None, **record)
        # a plan with algebraic loops: its exchange in segments, one before each loop and the last with the row
        # (all of first's transfers checked for finite values there), and each loop's gets and sets
        self.segments, self.loops = [], []
        if e.plan.loops:
            cuts = [0, *(lp.at for lp in e.plan.loops), len(e._first)]
            self.segments = [loop.program(e._first[a:b], None) for a, b in zip(cuts, cuts[1:-1])]
            self.segments.append(loop.program([*e._first[cuts[-2]:], *e._record_after], len(e._first) - cuts[-2],
                                              **record))
            # each loop's gets and sets together (Newton's evaluation), and each (get, set) pair (a fixed-point sweep)
            self.loops = [(loop.program(gets, None), loop.program(sets, None),
                           [(loop.program([get], None), loop.program([set_], None)) for get, set_ in zip(gets, sets)])
                          for gets, sets in e._loop_calls]
        self.read_outputs = loop.program(e._later_gets, None)
        self.steps = loop.program(e.steppers, None)
        # The two calls of every step, ready to make
        self.later_start, self.steps_start = self.later.start, self.steps.start
