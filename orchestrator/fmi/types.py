"""The FMI statuses and the types of value the master moves, in one table for both FMI versions.

A *kind* is a variable's ``type`` as the master names it: FMI 2.0's names, and FMI 3.0's where FMI 2.0 has
none (an FMI 3.0 Float64 is a Real, an Int32 an Integer, so the two versions connect).  Each kind has the
numpy type of the master's buffers and, per version, the suffix of its get/set functions and the C type of
one value.  Everything that moves values (the executor, the input signals, start values, ``conform``)
takes its types from here.
"""
from __future__ import annotations

import ctypes
from dataclasses import dataclass
from typing import Optional

import numpy as np

OK, WARNING, DISCARD, ERROR, FATAL, PENDING = range(6)
STATUS_NAMES = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")


def status_name(status: int) -> str:
    """"OK" ... "Pending"; any other number as "status N"."""
    return STATUS_NAMES[status] if 0 <= status < len(STATUS_NAMES) else f"status {status}"


@dataclass(frozen=True)
class Kind:
    """One type of value.  ``dtype``: numpy type of its buffers (None: not a number, set one value at a
    time and never exchanged in the step loop); ``fmi2``/``fmi3``: (function suffix, C type of one value),
    None where that version has no such type."""
    name: str
    dtype: Optional[type]
    fmi2: Optional[tuple[str, type]]
    fmi3: Optional[tuple[str, type]]

    def for_version(self, fmi3: bool) -> tuple[str, type]:
        found = self.fmi3 if fmi3 else self.fmi2
        if found is None:
            raise KeyError(f"FMI {'3.0' if fmi3 else '2.0'} has no {self.name} variables")
        return found

    @property
    def exact_in_float64(self) -> bool:
        """Every value is a float64 exactly (the results block holds it as it is); 64-bit integers are not."""
        if self.dtype is None:
            return False
        return self.dtype is np.float64 or np.dtype(self.dtype).itemsize < 8

    @property
    def integer(self) -> bool:
        return self.dtype is not None and np.issubdtype(self.dtype, np.integer) and self.name != "Boolean"


_C = ctypes
KINDS: dict[str, Kind] = {k.name: k for k in (
    Kind("Real", np.float64, ("Real", _C.c_double), ("Float64", _C.c_double)),
    Kind("Float32", np.float32, None, ("Float32", _C.c_float)),
    Kind("Int8", np.int8, None, ("Int8", _C.c_int8)),
    Kind("UInt8", np.uint8, None, ("UInt8", _C.c_uint8)),
    Kind("Int16", np.int16, None, ("Int16", _C.c_int16)),
    Kind("UInt16", np.uint16, None, ("UInt16", _C.c_uint16)),
    Kind("Integer", np.int32, ("Integer", _C.c_int), ("Int32", _C.c_int32)),
    Kind("UInt32", np.uint32, None, ("UInt32", _C.c_uint32)),
    Kind("Int64", np.int64, None, ("Int64", _C.c_int64)),
    Kind("UInt64", np.uint64, None, ("UInt64", _C.c_uint64)),
    # FMI 2.0 sets an Enumeration as an Integer; FMI 3.0 as an Int64 (it has no fmi3SetEnumeration)
    Kind("Enumeration", np.int32, ("Integer", _C.c_int), None),
    Kind("Enumeration (Int64)", np.int64, None, ("Int64", _C.c_int64)),
    # fmi2Boolean is a C int, fmi3Boolean a C bool: the buffers are C ints, the FMI 3.0 binding converts
    Kind("Boolean", np.int32, ("Boolean", _C.c_int), ("Boolean", _C.c_bool)),
    Kind("String", None, ("String", _C.c_char_p), ("String", _C.c_char_p)),
    Kind("Binary", None, None, ("Binary", _C.c_void_p)),
)}

#: The kind of each FMI 3.0 type (the others keep their names); Clock has none: the master does not run clocks.
_FMI3_KIND = {"Float64": "Real", "Int32": "Integer", "Enumeration": "Enumeration (Int64)"}
#: The kinds the step loop exchanges and records (numbers).
NUMERIC_KINDS = tuple(name for name, kind in KINDS.items() if kind.dtype is not None)


def kind_name(fmi_type: str, fmi3: bool) -> str:
    """The kind of a modelDescription type (``Float64`` in FMI 3.0: ``Real``); an unknown type keeps its name."""
    return _FMI3_KIND.get(fmi_type, fmi_type) if fmi3 else fmi_type


def integer_range(kind: str) -> tuple[int, int]:
    """The smallest and largest value of an integer kind."""
    info = np.iinfo(KINDS[kind].dtype)
    return int(info.min), int(info.max)
