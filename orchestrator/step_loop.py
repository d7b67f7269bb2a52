"""The executor's step loop compiled (``step_loop.c``): which library a process uses, and its programs.

:func:`library` finds it once per process (:mod:`asmc_cosim.fmus.native`, the one home of the native
code): none when ``ASMC_COSIM_STEP_LOOP=python`` is set (the executor then makes its calls from Python; any
other value than ``python``, ``auto`` or empty is taken as ``python``, with a warning on stderr, and
:func:`describe` names it); else the library compiled from ``step_loop.c`` into the user's cache, once per
source, compiler and platform, hash-checked before it is loaded.  Without a compiler the Python loop runs,
and :func:`describe` says why.  The two make the same calls on the same buffers in
the same order, so their results are bit-identical (``tests/master/test_step_loop.py``).

A :class:`Program` is a list of FMI calls, where the exchange buffer is checked for non-finite values,
and the recorded row; the executor builds its programs once per run and :meth:`Program.run` makes one in
a single call into C.
"""
from __future__ import annotations

import ctypes
from pathlib import Path
from typing import NamedTuple, Optional, Sequence

from asmc_cosim.fmus import native

#: The version of the C interface this binding speaks (``STEP_LOOP_VERSION`` in step_loop.c).
VERSION = 1
#: The environment variable that turns the compiled loop off (value "python").
ENV = "ASMC_COSIM_STEP_LOOP"
SOURCE = Path(__file__).resolve().parent / "step_loop.c"
#: Call kinds (step_loop.c): a get or set of values, or a doStep.
TRANSFER, STEP = 0, 1
#: Why run_program stopped.
DONE, CALL_STATUS, NONFINITE_SLOT, NONFINITE_COLUMN = range(4)
#: Recorded column kinds: the buffer it is copied from.
COLUMN_KINDS = {"Real": 0, "Integer": 1, "Boolean": 2}

_i64, _ptr = ctypes.c_int64, ctypes.c_void_p


class NativeCall(NamedTuple):
    """One call of a :class:`Program`, as C makes it (``CallStruct``)."""
    function: int                  # the C function's address
    component: int                 # the instance's address
    vrs: Optional[ctypes.Array]    # value references (None: a doStep)
    n: int                         # their count
    values: Optional[int]          # the first buffer slot's address (None: a doStep)
    activity: int                  # the heartbeat's activity code
    slot: int                      # the profile slot
    kind: int                      # TRANSFER or STEP


class CallStruct(ctypes.Structure):
    _fields_ = [("function", _ptr), ("component", _ptr), ("vrs", _ptr), ("n", ctypes.c_size_t), ("values", _ptr),
                ("activity", _i64), ("slot", _i64), ("kind", _i64)]


class ColumnStruct(ctypes.Structure):
    _fields_ = [("column", _i64), ("kind", _i64), ("slot", _i64)]


class ProgramStruct(ctypes.Structure):
    _fields_ = [("calls", _ptr), ("count", _i64), ("check_at", _i64), ("columns", _ptr), ("column_count", _i64),
                ("check_row", _i64)]


class LoopStruct(ctypes.Structure):
    _fields_ = [("where", _ptr), ("spent", _ptr), ("real", _ptr), ("real_count", _i64), ("integer", _ptr),
                ("boolean", _ptr), ("t", ctypes.c_double), ("h", ctypes.c_double), ("no_set_prior", _i64),
                ("stopped_at", _i64), ("status", _i64), ("bad", _i64)]


_MIRRORS = (CallStruct, ColumnStruct, ProgramStruct, LoopStruct)  # in step_loop_size_of's order
#: run_program(loop, program, resume, row), its arguments passed as the ctypes objects given: releasing the GIL
#: during the calls, as the Python loop's calls do (a Dask worker's other threads run meanwhile); or keeping it,
#: where every FMU runs Python in its calls (which take the GIL back at once; their Python code still lets the
#: process's other threads run, at the interpreter's switch interval).
_RUN = ctypes.CFUNCTYPE(_i64)
_RUN_HOLDING_GIL = ctypes.PYFUNCTYPE(_i64)


StepLoopUnavailable = native.LibraryUnavailable


class StepLoopLibrary:
    """A loaded step_loop library."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        native.check_hash(self.path)  # before dlopen, which a file cut short would crash
        try:
            library = ctypes.CDLL(str(self.path))
            version = library.step_loop_version()
            size_of = library.step_loop_size_of
            size_of.restype = ctypes.c_size_t
            sizes = [size_of(i) for i in range(len(_MIRRORS))]
            address = ctypes.cast(library.run_program, _ptr).value
            self.run_program, self.run_program_holding_gil = _RUN(address), _RUN_HOLDING_GIL(address)
        except (OSError, AttributeError) as why:
            raise StepLoopUnavailable(f"{self.path} does not load: {why}") from None
        expected = [ctypes.sizeof(m) for m in _MIRRORS]
        if version != VERSION or sizes != expected:
            raise StepLoopUnavailable(f"{self.path} is version {version} with records of {sizes} bytes; this "
                                      f"code needs version {VERSION} with {expected}")
        self._library = library  # run_program needs it loaded

    def __repr__(self) -> str:
        return f"StepLoopLibrary({str(self.path)!r})"


#: The library this process uses (:mod:`asmc_cosim.fmus.native`); no FMU carries it.
CODE = native.NativeCode(SOURCE, "step loop", ENV, "python", StepLoopLibrary)


def library() -> Optional[StepLoopLibrary]:
    """The compiled step loop of this process, or None (the Python loop); found once (module docstring)."""
    return CODE.default()


def describe() -> str:
    """Which step loop this process's executors use, and why (the run metadata's ``profile``)."""
    return CODE.describe("compiled")


def overridden(found: Optional[StepLoopLibrary]):
    """Within the block, new executors use ``found`` (None: the Python loop); for the tests and benchmarks."""
    return CODE.overridden(found)


class Loop:
    """The state one executor's programs share with C: heartbeat word, profile slots, buffers, t and h."""

    def __init__(self, found: StepLoopLibrary, where: ctypes.c_int64, spent: ctypes.Array, buffers: dict,
                 hold_gil: bool = False) -> None:
        """``hold_gil``: the programs keep the GIL (every FMU's calls run Python: see ``_RUN_HOLDING_GIL``)."""
        self.found = found
        self.run = found.run_program_holding_gil if hold_gil else found.run_program
        self.holds_gil = hold_gil
        self.struct = s = LoopStruct()
        self._where = where  # the objects whose memory the struct points into stay alive with it
        self._buffers = buffers
        s.where, s.spent = ctypes.addressof(where), ctypes.addressof(spent)
        real = buffers["Real"]
        s.real, s.real_count = real.ctypes.data, len(real)
        s.integer, s.boolean = buffers["Integer"].ctypes.data, buffers["Boolean"].ctypes.data
        s.no_set_prior = 1
        self.reference = ctypes.byref(s)


class Program:
    """FMI calls made by one call into C: ``calls`` are :class:`NativeCall`; before call ``check_at`` (``len(calls)``: after
    the last; None: never) the exchange buffer is checked; ``columns`` [(column, kind, slot)] fill the row."""

    def __init__(self, loop: Loop, calls: Sequence[NativeCall], check_at: Optional[int],
                 columns: Optional[Sequence[tuple[int, str, int]]] = None, check_row: bool = False) -> None:
        self.loop = loop
        self._calls = (CallStruct * max(1, len(calls)))()
        self._keep = [c[2] for c in calls]  # the value-reference arrays the structs point to
        for struct, (function, component, vrs, n, address, code, slot, kind) in zip(self._calls, calls):
            struct.function, struct.component = function, component
            struct.vrs = ctypes.addressof(vrs) if vrs is not None else None
            struct.n, struct.values, struct.activity, struct.slot, struct.kind = n, address, code, slot, kind
        self._columns = (ColumnStruct * max(1, len(columns or ())))()
        for struct, (column, kind, slot) in zip(self._columns, columns or ()):
            struct.column, struct.kind, struct.slot = column, COLUMN_KINDS[kind], slot
        self.struct = p = ProgramStruct()
        p.calls, p.count = ctypes.addressof(self._calls), len(calls)
        p.check_at = -1 if check_at is None else check_at
        p.columns = ctypes.addressof(self._columns) if columns is not None else None
        p.column_count, p.check_row = len(columns or ()), int(check_row)
        self.reference = ctypes.byref(p)
        self._run, self._loop_reference = loop.run, loop.reference

    def run(self, row: Optional[ctypes.c_void_p] = None, resume: int = 0) -> int:
        """Makes the calls from ``resume`` on (and the row at ``row``): DONE, or why it stopped, with the call
        and status, or the slot or column, in the loop's struct."""
        return self._run(self._loop_reference, self.reference, _i64(resume) if resume else ZERO,
                         row if row is not None else NULL)

    def arguments(self) -> tuple:
        """run_program's arguments from the start, without a row (for a hot loop that calls ``loop.run``)."""
        return self._loop_reference, self.reference, ZERO, NULL


ZERO, NULL = _i64(0), ctypes.c_void_p(None)
