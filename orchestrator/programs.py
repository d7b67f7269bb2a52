"""The executor's programs: its FMI calls as types, and the two loops that make them.

A program is a list of calls (:class:`TransferCall`, :class:`StepCall`), the point before which the
exchange buffer is checked for non-finite values, and the recorded row.  The executor
(:mod:`.executor`) builds its programs once per run, on one of two loops with one interface:

- :class:`CompiledLoop`: ``step_loop.c`` makes a program in one call into C (FMI 2.0 instances, whose
  functions are C functions);
- :class:`PythonLoop`: the same program made from Python, one ctypes call each (FMI 3.0 instances, whose
  calls are Python adapters, or no compiler).

``program.run(row, resume)`` makes the calls from ``resume`` on, then the row, and returns
:data:`~.step_loop.DONE` or why it stopped, with the call, its status, or the slot or column, in the loop's
``struct`` (``stopped_at``, ``status``, ``bad``); the executor handles each stop once for both.  The two
loops make the same calls in the same order on the same buffers, so their results are bit-identical
(``tests/master/test_step_loop.py``).
"""
from __future__ import annotations

import ctypes
import math
from functools import partial
from time import perf_counter
from typing import Callable, NamedTuple, Optional, Sequence, Union

import numpy as np

from . import step_loop as compiled
from .fmi import KINDS
from .step_loop import CALL_STATUS, DONE, NONFINITE_COLUMN, NONFINITE_SLOT


class TransferCall(NamedTuple):
    """One get or set of the plan, ready to make: ``function(component, vrs, n, address)``.  A tuple, so
    that the Python loop unpacks it fast; a type, so that nothing tells calls apart by length."""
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


Call = Union[TransferCall, StepCall]
#: A recorded column: (column of the row, kind, slot of its kind's exchange buffer).
Column = tuple[int, str, int]


def described(calls: Sequence[Call]) -> list[tuple[str, str]]:
    """Per call, the (component, FMI call name) its status is reported with."""
    return [(c.name, c.call) if isinstance(c, TransferCall) else (c.name, "DoStep") for c in calls]


# --------------------------------------------------------------------------------------------- compiled


class CompiledLoop(compiled.Loop):
    """:class:`.step_loop.Loop` with the interface of :class:`PythonLoop`."""

    no_row = compiled.NULL

    def program(self, calls: Sequence[Call], check_at: Optional[int], columns: Optional[Sequence[Column]] = None,
                check_row: bool = False) -> "CompiledProgram":
        return CompiledProgram(self, calls, check_at, columns, check_row)

    @staticmethod
    def row_handles(block: np.ndarray) -> list[ctypes.c_void_p]:
        """What ``run`` takes for row i of the block: its address."""
        return [ctypes.c_void_p(block.ctypes.data + i * block.strides[0]) for i in range(len(block))]


class CompiledProgram(compiled.Program):
    """A compiled program of :class:`TransferCall` and :class:`StepCall`."""

    def __init__(self, loop: CompiledLoop, calls: Sequence[Call], check_at: Optional[int],
                 columns: Optional[Sequence[Column]] = None, check_row: bool = False) -> None:
        native = [compiled.NativeCall(c.c_address, c.component.value, c.vrs, c.n.value, c.address.value, c.code,
                                      c.slot, compiled.TRANSFER) if isinstance(c, TransferCall) else
                  compiled.NativeCall(c.c_address, c.component.value, None, 0, None, c.code, c.slot, compiled.STEP)
                  for c in calls]
        super().__init__(loop, native, check_at, columns, check_row)
        self.described = described(calls)
        loop_reference, program, zero, _ = self.arguments()
        #: run(row) from the first call, for the hot path: one call into C
        self.start: Callable = partial(loop.run, loop_reference, program, zero)


# --------------------------------------------------------------------------------------------- Python


class PythonLoop:
    """What one executor's Python programs share: heartbeat word, profile slots, buffers, the block, t and h,
    and where a run stopped (the fields of ``step_loop.c``'s Loop, in ``struct``)."""

    no_row = None
    holds_gil = False

    def __init__(self, where: memoryview, spent: ctypes.Array, buffers: dict[str, np.ndarray], block: np.ndarray,
                 float32: bool) -> None:
        """``float32``: Float32 values are exchanged (their buffer is checked for non-finite values too)."""
        self.where, self.spent, self.buffers, self.block = where, spent, buffers, block
        self.struct = self
        self.t = self.h = 0.0
        self.stopped_at = self.status = self.bad = 0
        # doStep's times as C doubles set in place: converting two Python floats per call costs more
        self.step_t, self.step_h, self.no_set_prior = ctypes.c_double(), ctypes.c_double(), ctypes.c_int(1)
        self._real = buffers["Real"]
        # real.dot(weights): the finiteness test, twice as fast as sum(); weights of 2**-20, not 1, so that
        # values near the largest double (1e308) do not overflow the sum (and warn) unless a million add up
        self._weights = np.full_like(self._real, 2.0 ** -20)
        self._floats32 = buffers["Float32"] if float32 else None

    def program(self, calls: Sequence[Call], check_at: Optional[int], columns: Optional[Sequence[Column]] = None,
                check_row: bool = False) -> "PythonProgram":
        return PythonProgram(self, calls, check_at, columns, check_row)

    @staticmethod
    def row_handles(block: np.ndarray) -> list[int]:
        """What ``run`` takes for row i of the block: i."""
        return list(range(len(block)))

    def exchanged_finite(self) -> bool:
        """Whether every exchanged Real (and Float32) value is finite; the slot is then in ``bad``."""
        if math.isfinite(self._real.dot(self._weights)) and (self._floats32 is None or np.isfinite(self._floats32).all()):
            return True
        bad = np.flatnonzero(~np.isfinite(self._real))
        self.bad = int(bad[0]) if len(bad) else 0
        return False


class PythonProgram:
    """``step_loop.c``'s run_program, in Python: the same calls, checks and row (see the module docstring)."""

    def __init__(self, loop: PythonLoop, calls: Sequence[Call], check_at: Optional[int],
                 columns: Optional[Sequence[Column]] = None, check_row: bool = False) -> None:
        self.loop = loop
        self.described = described(calls)
        step_arguments = (loop.step_t, loop.step_h, loop.no_set_prior)
        self._calls = [(c.function, (c.component, c.vrs, c.n, c.address), c.code, c.slot)
                       if isinstance(c, TransferCall) else (c.function, (c.component, *step_arguments), c.code, c.slot)
                       for c in calls]
        self._steps = any(isinstance(c, StepCall) for c in calls)
        self._check_at = len(calls) + 1 if check_at is None else check_at  # past the end: never
        self._row = _PythonRow(loop, columns, check_row) if columns is not None else None
        #: run(row) from the first call, as CompiledProgram.start
        self.start: Callable = self.run

    def run(self, row: Optional[int] = None, resume: int = 0) -> int:
        """Makes the calls from ``resume`` on, then row ``row`` of the block: DONE, or why it stopped."""
        loop = self.loop
        if self._steps:
            loop.step_t.value, loop.step_h.value = loop.t, loop.h
        where, spent, calls, check_at = loop.where, loop.spent, self._calls, self._check_at
        for i in range(resume, len(calls)):
            if i == check_at and not loop.exchanged_finite():
                loop.stopped_at = i
                return NONFINITE_SLOT
            function, arguments, code, slot = calls[i]
            where[0] = code
            start = perf_counter()
            status = function(*arguments)
            spent[slot] += perf_counter() - start
            if status:
                loop.stopped_at, loop.status = i, status
                return CALL_STATUS
        if check_at == len(calls) and resume <= check_at and not loop.exchanged_finite():
            loop.stopped_at = check_at
            return NONFINITE_SLOT
        if self._row is not None and row is not None:
            return self._row.fill(row)
        return DONE


class _PythonRow:
    """A program's recorded row, from the exchange buffers (step_loop.c's row, and the kinds only Python sees)."""

    def __init__(self, loop: PythonLoop, columns: Sequence[Column], check_row: bool) -> None:
        self.loop = loop
        buffers, block = loop.buffers, loop.block
        real = [(col, slot) for col, kind, slot in columns if kind == "Real"]
        self._real = buffers["Real"]
        self._real_cols = np.array([c for c, _ in real], dtype=np.intp)
        self._real_slots = np.array([s for _, s in real], dtype=np.intp)
        self._contiguous = [c for c, _ in real] == list(range(1, 1 + len(real)))
        # Each row of the block and its Real columns as views made once: a view costs more than the copy
        self._rows = list(block)
        self._real_rows = [line[1:1 + len(real)] for line in self._rows]
        # The other recorded kinds, copied as floats (exact: :attr:`.fmi.Kind.exact_in_float64`) or, 64-bit
        # integers, as their bits (observers.py decodes them by the column types)
        kinds = [kind for kind in dict.fromkeys(k for _, k, _ in columns) if kind != "Real"]
        self._int_columns = [(buffers[kind], np.array([c for c, k, _ in columns if k == kind], dtype=np.intp),
                              np.array([s for _, k, s in columns if k == kind], dtype=np.intp),
                              not KINDS[kind].exact_in_float64) for kind in kinds]
        self._check_row = check_row
        bits = {c for c, k, _ in columns if not KINDS[k].exact_in_float64}
        self._number_columns = (np.array([c for c in range(len(columns) + 1) if c not in bits], dtype=np.intp)
                                if bits else None)

    def fill(self, row: int) -> int:
        """Row ``row`` at the loop's t: DONE, or NONFINITE_COLUMN with the column in the loop's ``bad``."""
        line = self._rows[row]
        line[0] = self.loop.t
        if self._contiguous:
            self._real.take(self._real_slots, out=self._real_rows[row])
        else:
            line[self._real_cols] = self._real[self._real_slots]
        for buffer, cols, slots, as_bits in self._int_columns:
            if as_bits:
                line.view(np.int64)[cols] = buffer[slots].view(np.int64)
            else:
                line[cols] = buffer[slots]
        if self._check_row:
            numbers = line if self._number_columns is None else line[self._number_columns]
            if not math.isfinite(numbers.sum()) and not np.isfinite(numbers).all():
                bad = int(np.flatnonzero(~np.isfinite(numbers))[0])
                self.loop.bad = bad if self._number_columns is None else int(self._number_columns[bad])
                return NONFINITE_COLUMN
        return DONE
