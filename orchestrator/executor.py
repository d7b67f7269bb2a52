"""One executor for any exchange plan (:func:`orchestrator.algorithms.exchange_plan`).

Every transfer of the plan becomes a prebuilt call of the instance's raw ctypes function on
a preallocated buffer: values read by a get land in their slots, every set reads its slice,
the recorded row is gathered from the slots.  Nothing is allocated per step.

The calls are made by the compiled step loop (:mod:`.step_loop`: one call into C makes a communication
point's exchange and recorded row, another every doStep) where it is available and every instance's
functions are C functions (FMI 2.0); otherwise from Python, one ctypes call each.  Both make the same
calls in the same order on the same buffers, and a status other than OK is handled here, in Python, in
both: the results, errors and warnings are the same.
"""
from __future__ import annotations

import ctypes
import math
from time import perf_counter
from typing import NamedTuple, Optional

import numpy as np

from . import fmu as fmu_layer
from . import step_loop as compiled
from .algorithms import ExchangePlan, Transfer
from .fmi import DISCARD, ERROR, KINDS, TERMINATION_REQUESTED, WARNING
from .fmu import FmuError, Slave, TerminatedByFmu
from .heartbeat import DO_STEP, GET, SET, activity

_DO_STEP, _GET, _SET = range(3)  # profile slots of a component


class TransferCall(NamedTuple):
    """One get or set of the plan, ready to make: ``function(component, vrs, n, address)``.  A tuple, so
    that the Python loop unpacks it as fast as before; a type, so that nothing tells calls apart by length."""
    function: object             # the instance's raw ctypes function
    component: ctypes.c_void_p   # the instance
    vrs: ctypes.Array            # value references
    n: ctypes.c_size_t           # their count
    address: ctypes.c_void_p     # the first buffer slot read or written
    name: str                    # the component's name (for messages)
    call: str                    # the FMI function's name (for messages)
    code: int                    # the heartbeat's activity code
    slot: int                    # the profile slot: 3 i + (1 get, 2 set) for component i
    c_address: Optional[int]     # the function's C address for the compiled loop (None: Python only)


class StepCall(NamedTuple):
    """One component's doStep, ready to make: ``function(component, t, h, noSetFMUStatePriorToCurrentPoint)``."""
    function: object
    component: ctypes.c_void_p
    name: str
    code: int
    slot: int                    # 3 i for component i
    c_address: Optional[int]


class NonFinite(RuntimeError):
    """A value read from an FMU is NaN or infinite: the run stops at this step."""


class Executor:
    """Runs an exchange plan on the instances: :meth:`exchange`, :meth:`record` and :meth:`step` per point.

    ``block`` receives the recorded rows; ``where`` gets the activity code of the call in progress
    (the supervisor's heartbeat).  Warnings returned by calls are collected in ``warnings``.
    """

    def __init__(self, plan: ExchangePlan, slaves: dict[str, Slave], block: np.ndarray, where: memoryview,
                 columns: list[str], extrapolate: bool = False) -> None:
        """``where``: a one-item memoryview of int64 (the heartbeat); the compiled loop stores into it too."""
        self.plan = plan
        self.slaves = slaves
        self.where = where
        self.warnings: list[tuple[str, str]] = []
        self._block = block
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
        self._started = False
        real = [(col + 1, slot) for col, (kind, slot) in enumerate(plan.record) if kind == "Real"]
        self._real_cols = np.array([c for c, _ in real], dtype=np.intp)
        self._real_slots = np.array([s for _, s in real], dtype=np.intp)
        self._contiguous = [c for c, _ in real] == list(range(1, 1 + len(real)))
        # Each row of the block and its Real columns as views made once: a view costs more than the copy
        self._rows = list(block)
        self._real_rows = [row[1:1 + len(real)] for row in self._rows]
        self._floats32 = self.buffers["Float32"] if plan.layout.get("Float32") else None
        # real.dot(weights): the finiteness test, twice as fast as sum(); weights of 2**-20, not 1, so that
        # values near the largest double (1e308) do not overflow the sum (and warn) unless a million add up
        self._ones = np.full_like(self.buffers["Real"], 2.0 ** -20)
        # The other recorded kinds, copied as floats (exact: :attr:`.fmi.Kind.exact_in_float64`) or, 64-bit
        # integers, as their bits (observers.py decodes them by the column types)
        self._int_columns = [(kind, np.array([col + 1 for col, (k, _) in enumerate(plan.record) if k == kind],
                                             dtype=np.intp),
                              np.array([s for k, s in plan.record if k == kind], dtype=np.intp),
                              not KINDS[kind].exact_in_float64)
                             for kind in dict.fromkeys(k for k, _ in plan.record) if kind != "Real"]
        # A recorded Real (or Float32) read after the exchange is not covered by the exchange's finiteness check.
        self._check_row = any(t.kind in ("Real", "Float32") for t in plan.record_after)
        bits = {col + 1 for col, (k, _) in enumerate(plan.record) if not KINDS[k].exact_in_float64}
        self._number_columns = (np.array([c for c in range(len(columns) + 1) if c not in bits], dtype=np.intp)
                                if bits else None)
        self.steppers = [StepCall(slaves[n].raw.loop_function("do_step"), ctypes.c_void_p(slaves[n].raw.component),
                                  n, activity(index[n], DO_STEP), 3 * index[n] + _DO_STEP,
                                  slaves[n].raw.c_function("do_step"))
                         for n in plan.steps]
        self._step_names = {n: slaves[n].raw.function_name("do_step") for n in plan.steps}
        # doStep's times as C doubles set in place: converting two Python floats per call costs more
        self._step_t, self._step_h = ctypes.c_double(), ctypes.c_double()
        self._step_flag = ctypes.c_int(1)  # noSetFMUStatePriorToCurrentPoint
        self._pending_errors = fmu_layer.PENDING_ERRORS
        #: Wall time [s] in each component's doStep, get and set calls: slot 3 i + (0, 1, 2) for component i.
        self.spent = (ctypes.c_double * (3 * len(slaves)))()
        self._where_word = ctypes.c_int64.from_buffer(where)
        self._row_addresses = [ctypes.c_void_p(block.ctypes.data + i * block.strides[0]) for i in range(len(block))]
        self._compiled = self._compile(compiled.library())
        #: Which loop makes the calls: "compiled <library>" or "python (<why>)".
        if self._compiled is not None:
            self.step_loop = compiled.describe() + (", keeping the GIL (every FMU runs Python)"
                                                    if self._compiled.loop.holds_gil else "")
        else:
            self.step_loop = (compiled.describe() if compiled.library() is None
                              else "python (an instance's calls are Python adapters: FMI 3.0)")

    def _compile(self, found: "compiled.StepLoopLibrary | None") -> "_Programs | None":
        """The plan's programs for the compiled loop, or None where it cannot make every call."""
        calls = [*self._first, *self._later, *self._later_gets, *getattr(self, "_later_sets", ()),
                 *self._record_after, *self.steppers]
        if found is None or any(c.c_address is None for c in calls):
            return None
        # Every FMU runs Python in its calls (pythonfmu's, behind our loader or not): the GIL is kept
        hold_gil = all(slave.archive.kind != "other" for slave in self.slaves.values())
        return _Programs(self, compiled.Loop(found, self._where_word, self.spent, self.buffers, hold_gil))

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

    def _run(self, calls: list, t: float) -> None:
        where, spent = self.where, self.spent
        for function, component, vrs, n, address, name, call, code, slot, _ in calls:
            where[0] = code
            start = perf_counter()
            status = function(component, vrs, n, address)
            spent[slot] += perf_counter() - start
            if status:
                self._status(status, name, call, t)

    def exchange_and_record(self, t: float, row: int) -> None:
        """The plan's exchange at communication point ``t`` (the first one in dependency order), then the
        recorded values at ``t`` into row ``row`` of the block."""
        programs = self._compiled
        if programs is None:
            self._exchange(t)
            self.record(t, row)
            return
        if self._started and not self._extrapolate:  # the hot path: one call into C
            programs.loop.struct.t = t
            run, loop, program, zero, _ = programs.later_call
            why = run(loop, program, zero, self._row_addresses[row])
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

    def _extrapolated(self) -> None:
        """``_fed`` = value + (value - previous value) / 2, from the values just read."""
        real, fed, previous = self.buffers["Real"], self._fed, self._previous
        np.subtract(real, previous, out=fed)
        fed *= 0.5
        fed += real
        previous[:] = real

    def _exchange(self, t: float) -> None:
        """The Python loop's exchange at ``t``."""
        real = self.buffers["Real"]
        if self._extrapolate and self._started:
            self._run(self._later_gets, t)
            self._extrapolated()
            self._run(self._later_sets, t)
        else:
            self._run(self._later if self._started else self._first, t)
            if self._extrapolate:
                self._previous[:] = real  # the values at t0: the first extrapolation's previous point
        self._started = True
        self._check_finite(t)

    def _execute(self, program: "_Program", t: float, row: Optional[int] = None, why: Optional[int] = None) -> None:
        """Makes a compiled program at ``t``; each status other than OK, and each non-finite value, is
        handled as the Python loop handles it, after which the program resumes (a Warning) or stops.
        ``why``: the program was just run (its hot path in the callers), and returned this."""
        loop = program.loop.struct
        loop.t = t
        address = self._row_addresses[row] if row is not None else None
        resume = 0
        while True:
            if why is None:
                why = program.run(address, resume)
            if why == compiled.DONE:
                break
            if why == compiled.CALL_STATUS:
                name, call = program.described[loop.stopped_at]
                if call == "DoStep":  # a doStep of the program (_Program.described)
                    self._step_status(loop.status, name, t)
                else:
                    self._status(loop.status, name, call, t)
                resume = loop.stopped_at + 1  # a Warning: the next call
            elif why == compiled.NONFINITE_SLOT:
                self._check_finite(t)
                raise RuntimeError(f"the compiled step loop found a non-finite slot {loop.bad} that is finite")
            else:
                self._row_not_finite(t, self._rows[row], loop.bad)
            why = None
        if row is not None and self._pending_errors:
            self._check_logged_errors(t)

    def _check_finite(self, t: float) -> None:
        """NonFinite, naming the FMU and output, when a Real (or Float32) exchanged at ``t`` is NaN or infinite."""
        real = self.buffers["Real"]
        if not math.isfinite(real.dot(self._ones)):
            self._not_finite("Real", t)
        if self._floats32 is not None and not np.isfinite(self._floats32).all():
            self._not_finite("Float32", t)

    def _not_finite(self, kind: str, t: float) -> None:
        values = self.buffers[kind]
        bad_slots = np.flatnonzero(~np.isfinite(values))
        if not len(bad_slots):
            return  # finite values whose sum overflows
        bad = int(bad_slots[0])
        comp, var = self.plan.layout[kind][bad]
        raise NonFinite(f"FMU {comp!r} output {var!r} is not finite ({float(values[bad])!r}) at t = {t:.9g} s; "
                        "the run stops at this step")

    def record(self, t: float, row: int) -> None:
        """Recorded values at ``t`` into row ``row`` of the block (the exchange made: only what it did not
        read is read)."""
        if self._compiled is not None:
            self._execute(self._compiled.record, t, row)
            return
        if self._record_after:
            self._run(self._record_after, t)
        line = self._rows[row]
        line[0] = t
        real = self.buffers["Real"]
        if self._contiguous:
            real.take(self._real_slots, out=self._real_rows[row])
        else:
            line[self._real_cols] = real[self._real_slots]
        for kind, cols, slots, as_bits in self._int_columns:
            if as_bits:
                line.view(np.int64)[cols] = self.buffers[kind][slots].view(np.int64)
            else:
                line[cols] = self.buffers[kind][slots]
        if self._check_row:
            numbers = line if self._number_columns is None else line[self._number_columns]
            if not math.isfinite(numbers.sum()) and not np.isfinite(numbers).all():
                bad = int(np.flatnonzero(~np.isfinite(numbers))[0])
                self._row_not_finite(t, line, bad if self._number_columns is None else int(self._number_columns[bad]))
        if self._pending_errors:
            self._check_logged_errors(t)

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
        if self._compiled is not None:
            self._execute(self._compiled.read_outputs, t)
        else:
            self._run(self._later_gets, t)

    def step(self, t: float, h: float) -> None:
        """Every component steps over [t, t + h]; :class:`TerminatedByFmu` when one ends the simulation."""
        programs = self._compiled
        if programs is not None:
            struct = programs.loop.struct
            struct.t, struct.h = t, h
            why = programs.steps_run(*programs.steps_arguments)
            if why != compiled.DONE:
                self._execute(programs.steps, t, why=why)
            return
        where, spent = self.where, self.spent
        step_t, step_h, flag = self._step_t, self._step_h, self._step_flag
        step_t.value, step_h.value = t, h
        for do_step, component, name, code, slot, _ in self.steppers:
            where[0] = code
            start = perf_counter()
            status = do_step(component, step_t, step_h, flag)
            spent[slot] += perf_counter() - start
            if status:
                self._step_status(status, name, t)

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


class _Program(compiled.Program):
    """A compiled program with, per call, the (component, FMI call name) its status is reported with."""

    def __init__(self, loop: compiled.Loop, calls: "list[TransferCall | StepCall]", check_at: Optional[int],
                 columns=None, check_row: bool = False) -> None:
        native = [compiled.NativeCall(c.c_address, c.component.value, c.vrs, c.n.value, c.address.value, c.code,
                                      c.slot, compiled.TRANSFER) if isinstance(c, TransferCall) else
                  compiled.NativeCall(c.c_address, c.component.value, None, 0, None, c.code, c.slot, compiled.STEP)
                  for c in calls]
        super().__init__(loop, native, check_at, columns, check_row)
        self.described = [(c.name, c.call) if isinstance(c, TransferCall) else (c.name, "DoStep") for c in calls]


class _Programs:
    """An executor's programs for the compiled loop, built once per run."""

    def __init__(self, executor: Executor, loop: compiled.Loop) -> None:
        e = executor
        self.loop = loop
        columns = [(col + 1, kind, slot) for col, (kind, slot) in enumerate(e.plan.record)]
        record = dict(columns=columns, check_row=e._check_row)
        self.first = _Program(loop, [*e._first, *e._record_after], len(e._first), **record)
        self.later = _Program(loop, [*e._later, *e._record_after], len(e._later), **record)
        if e._extrapolate:
            self.extrapolated_gets = _Program(loop, e._later_gets, None)
            self.extrapolated_sets = _Program(loop, [*e._later_sets, *e._record_after], len(e._later_sets), **record)
        self.record = _Program(loop, e._record_after, None, **record)
        self.read_outputs = _Program(loop, e._later_gets, None)
        self.steps = _Program(loop, e.steppers, None)
        # The two calls of every step, ready to make: (run, its four arguments)
        self.later_call = (loop.run, *self.later.arguments())
        self.steps_run, self.steps_arguments = loop.run, self.steps.arguments()
