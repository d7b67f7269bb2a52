"""The FMI functions of a loaded binary, one class per version behind one interface.

fmpy loads the shared library and instantiates (it builds the callbacks and the resource location); every
call after that goes through a :class:`Binding`: each function is declared once, with its argument types,
in :data:`FMI2_FUNCTIONS` or :data:`FMI3_FUNCTIONS`; a value is got or set by its kind
(:mod:`.types`), never by a function name built elsewhere.  Three kinds of caller use it:

- the master's :class:`~orchestrator.fmu.Slave` (lifecycle calls and start values, status checked there);
- the executor's step loop (:meth:`Binding.loop_function`: the raw call on preallocated buffers, or its C
  address for the compiled loop);
- ``conform``'s host (:meth:`Binding.function`: any function by name, its status returned as it is).
"""
from __future__ import annotations

import ctypes
import math
from typing import Any, Callable, Optional, Sequence

from .types import KINDS, OK, WARNING

_C = ctypes
_P = _C.c_void_p
_SIZE = _C.c_size_t
_VALUES = [_P, _SIZE, _P]  # vr[], nvr, value[]

#: Every FMI 2.0 function a binding calls after instantiation: its arguments after the instance, and its
#: result (None: void).
FMI2_FUNCTIONS: dict[str, tuple[list, Any]] = {
    "fmi2SetupExperiment": ([_C.c_int, _C.c_double, _C.c_double, _C.c_int, _C.c_double], _C.c_int),
    "fmi2EnterInitializationMode": ([], _C.c_int),
    "fmi2ExitInitializationMode": ([], _C.c_int),
    "fmi2Terminate": ([], _C.c_int),
    "fmi2Reset": ([], _C.c_int),
    "fmi2FreeInstance": ([], None),
    "fmi2DoStep": ([_C.c_double, _C.c_double, _C.c_int], _C.c_int),
    "fmi2CancelStep": ([], _C.c_int),
    "fmi2GetBooleanStatus": ([_C.c_int, _P], _C.c_int),
    "fmi2GetRealStatus": ([_C.c_int, _P], _C.c_int),
    "fmi2GetFMUstate": ([_P], _C.c_int),
    "fmi2SetFMUstate": ([_P], _C.c_int),
    "fmi2FreeFMUstate": ([_P], _C.c_int),
    "fmi2SerializedFMUstateSize": ([_P, _P], _C.c_int),
    "fmi2SerializeFMUstate": ([_P, _P, _SIZE], _C.c_int),
    "fmi2DeSerializeFMUstate": ([_P, _SIZE, _P], _C.c_int),
    **{f"fmi2{op}{suffix}": (_VALUES, _C.c_int) for op in ("Get", "Set")
       for suffix in ("Real", "Integer", "Boolean", "String")},
}

#: The same for FMI 3.0 (every value function also takes nValues, which counts array elements).
FMI3_FUNCTIONS: dict[str, tuple[list, Any]] = {
    "fmi3EnterInitializationMode": ([_C.c_bool, _C.c_double, _C.c_double, _C.c_bool, _C.c_double], _C.c_int),
    "fmi3ExitInitializationMode": ([], _C.c_int),
    "fmi3Terminate": ([], _C.c_int),
    "fmi3Reset": ([], _C.c_int),
    "fmi3FreeInstance": ([], None),
    "fmi3DoStep": ([_C.c_double, _C.c_double, _C.c_bool, _P, _P, _P, _P], _C.c_int),
    "fmi3GetFMUState": ([_P], _C.c_int),
    "fmi3SetFMUState": ([_P], _C.c_int),
    "fmi3FreeFMUState": ([_P], _C.c_int),
    "fmi3SerializedFMUStateSize": ([_P, _P], _C.c_int),
    "fmi3SerializeFMUState": ([_P, _P, _SIZE], _C.c_int),
    "fmi3DeserializeFMUState": ([_P, _SIZE, _P], _C.c_int),
    **{f"fmi3{op}{suffix}": ([*_VALUES, _SIZE], _C.c_int) for op in ("Get", "Set")
       for suffix in ("Float32", "Float64", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64",
                      "UInt64", "Boolean", "String")},
    "fmi3GetBinary": ([_P, _SIZE, _P, _P, _SIZE], _C.c_int),  # vr[], nvr, valueSizes[], value[], nValues
    "fmi3SetBinary": ([_P, _SIZE, _P, _P, _SIZE], _C.c_int),
}

#: The fmi2StatusKind values the termination query asks for.
_FMI2_LAST_SUCCESSFUL_TIME, _FMI2_TERMINATED = 2, 3
#: What an FMI 3.0 doStep's loop function returns for an OK step whose terminateSimulation output is true
#: (FMI 2.0 says the same with Discard and fmi2Terminated); not an FMI status.
TERMINATION_REQUESTED = -1
#: The FMI function each operation calls, per version (the FMU-state names differ in more than the prefix).
FMI2_NAMES = {"setup_experiment": "fmi2SetupExperiment", "enter_initialization_mode": "fmi2EnterInitializationMode",
              "exit_initialization_mode": "fmi2ExitInitializationMode", "terminate": "fmi2Terminate",
              "reset": "fmi2Reset", "free_instance": "fmi2FreeInstance", "do_step": "fmi2DoStep",
              "get_state": "fmi2GetFMUstate", "set_state": "fmi2SetFMUstate", "free_state": "fmi2FreeFMUstate",
              "state_size": "fmi2SerializedFMUstateSize", "serialize_state": "fmi2SerializeFMUstate",
              "deserialize_state": "fmi2DeSerializeFMUstate"}
FMI3_NAMES = {"setup_experiment": "fmi3EnterInitializationMode",  # FMI 3.0 passes the times there
              "enter_initialization_mode": "fmi3EnterInitializationMode",
              "exit_initialization_mode": "fmi3ExitInitializationMode", "terminate": "fmi3Terminate",
              "reset": "fmi3Reset", "free_instance": "fmi3FreeInstance", "do_step": "fmi3DoStep",
              "get_state": "fmi3GetFMUState", "set_state": "fmi3SetFMUState", "free_state": "fmi3FreeFMUState",
              "state_size": "fmi3SerializedFMUStateSize", "serialize_state": "fmi3SerializeFMUState",
              "deserialize_state": "fmi3DeserializeFMUState"}
#: A C function returning int whose arguments are passed as the ctypes objects given (no conversion).
_PLAIN_INT_FUNCTION = ctypes.CFUNCTYPE(ctypes.c_int)


class Binding:
    """The FMI functions of one instance (``dll``: the loaded library, ``component``: the instance)."""

    version = ""
    functions: dict[str, tuple[list, Any]] = {}
    names: dict[str, str] = {}

    def __init__(self, dll, component) -> None:
        self.dll = dll
        self.component = component
        self._declared: dict[str, Any] = {}

    # --- any function by name ---------------------------------------------------------------
    def function(self, name: str):
        """The function ``name`` of the binary, its arguments (the instance first) and result declared;
        None when the binary does not export it.  Only names of :attr:`functions`."""
        found = self._declared.get(name)
        if found is None:
            argtypes, restype = self.functions[name]
            found = getattr(self.dll, name, None)
            if found is None:
                return None
            found.argtypes, found.restype = [_P, *argtypes], restype
            self._declared[name] = found
        return found

    def call(self, name: str, *args) -> int:
        """``name`` on this instance; its status (a function returning void: OK)."""
        result = self.function(name)(self.component, *args)
        return OK if result is None else result

    def value_function_name(self, op: str, kind: str) -> str:
        """The FMI function that gets (``op`` "Get") or sets ("Set") values of ``kind``."""
        suffix, _ = KINDS[kind].for_version(self.version == "3.0")
        return f"fmi{self.version[0]}{op}{suffix}"

    def value_ctype(self, kind: str):
        """The C type of one value of ``kind`` in this version."""
        return KINDS[kind].for_version(self.version == "3.0")[1]

    # --- lifecycle --------------------------------------------------------------------------
    def enter_initialization_mode(self, start: float, stop: Optional[float]) -> int:
        raise NotImplementedError

    def exit_initialization_mode(self) -> int:
        return self.call(self.names["exit_initialization_mode"])

    def terminate(self) -> int:
        return self.call(self.names["terminate"])

    def reset(self) -> int:
        return self.call(self.names["reset"])

    def free_instance(self) -> None:
        self.call(self.names["free_instance"])

    def function_name(self, operation: str) -> str:
        """The FMI function an operation calls ("do_step": fmi2DoStep; the keys of :data:`FMI2_NAMES`)."""
        return self.names[operation]

    # --- the FMU state (step control's rollback) ------------------------------------------------
    def get_state(self, handle: ctypes.c_void_p) -> int:
        """The FMU's state into ``handle``: a new state where it holds NULL, else the one it holds overwritten."""
        return self.call(self.names["get_state"], _C.byref(handle))

    def set_state(self, handle: ctypes.c_void_p) -> int:
        return self.call(self.names["set_state"], handle)

    def free_state(self, handle: ctypes.c_void_p) -> int:
        return self.call(self.names["free_state"], _C.byref(handle))

    # --- start values, one call per kind ------------------------------------------------------
    def set(self, kind: str, vrs: Sequence[int], values: Sequence[Any]) -> int:
        """Set ``vrs`` to ``values`` (numbers, bool, str, bytes or, Binary, hex digits; an array's elements
        in order)."""
        refs = (_C.c_uint * len(vrs))(*vrs)
        n = len(values)
        if kind == "Binary":
            blobs = [bytes.fromhex(v) if isinstance(v, str) else bytes(v) for v in values]  # hex, as in the XML
            sizes = (_SIZE * n)(*[len(b) for b in blobs])
            buffers = [_C.create_string_buffer(b, len(b)) for b in blobs]
            data = (_P * n)(*[_C.addressof(b) for b in buffers])
            return self.call("fmi3SetBinary", refs, len(vrs), sizes, data, n)
        ctype = self.value_ctype(kind)
        data = (ctype * n)(*[v.encode() if isinstance(v, str) else v for v in values])
        return self._values(self.value_function_name("Set", kind), refs, len(vrs), data, n)

    def _values(self, name: str, refs, nvr: int, values, n: int) -> int:
        raise NotImplementedError

    def get_text(self, kind: str, vr: int) -> tuple[int, str]:
        """(status, value) of the String or Binary variable ``vr``: a String decoded from UTF-8 (a byte that is
        not: U+FFFD), a Binary as hex digits (how the master writes and reads Binary values).  The FMU owns
        the memory it returns until the next call: the value is copied at once."""
        ref = (_C.c_uint * 1)(vr)
        if kind == "Binary":
            sizes, data = (_SIZE * 1)(), (_P * 1)()
            status = self.call("fmi3GetBinary", ref, 1, sizes, data, 1)
            if status > WARNING or not data[0]:
                return status, ""
            return status, _C.string_at(data[0], sizes[0]).hex()
        data = (_C.c_char_p * 1)()
        status = self._values(self.value_function_name("Get", "String"), ref, 1, data, 1)
        return status, python_values("String", data)[0] if status <= WARNING and data[0] is not None else ""

    # --- the step loop's raw calls ------------------------------------------------------------
    def loop_function(self, op: str, kind: Optional[str] = None, values: Optional[int] = None) -> Callable[..., int]:
        """The call the step loop makes: ``op`` "get" or "set" of ``kind`` with the arguments (instance,
        value references, count of references, buffer address), or "do_step" with (instance, t, h, flag);
        all ctypes objects the loop prepared once.  ``values``: how many values the references hold when
        they are not one each (FMI 3.0 arrays)."""
        raise NotImplementedError

    def c_function(self, op: str, kind: Optional[str] = None) -> Optional[int]:
        """The C address of :meth:`loop_function`, for the compiled step loop; None when the loop function
        is a Python adapter."""
        return None

    def termination(self) -> Optional[float]:
        """After a doStep that returned Discard (FMI 2.0) or :data:`TERMINATION_REQUESTED` (FMI 3.0): the
        FMU's last successful time [s] when it asks to end the simulation, else None."""
        raise NotImplementedError


class Fmi2Binding(Binding):
    version = "2.0"
    functions = FMI2_FUNCTIONS
    names = FMI2_NAMES

    def setup_experiment(self, start: float, stop: Optional[float]) -> int:
        return self.call("fmi2SetupExperiment", 0, 0.0, start, stop is not None, 0.0 if stop is None else stop)

    def enter_initialization_mode(self, start: float, stop: Optional[float]) -> int:
        """fmi2SetupExperiment has passed the times already (:meth:`setup_experiment`)."""
        return self.call("fmi2EnterInitializationMode")

    def _values(self, name: str, refs, nvr: int, values, n: int) -> int:
        return self.call(name, refs, nvr, values)

    def loop_function(self, op: str, kind: Optional[str] = None, values: Optional[int] = None) -> Callable[..., int]:
        if values is not None:
            raise ValueError("FMI 2.0 has no arrays: every value reference holds one value")
        # the same C function without argument types, so nothing is converted (measured with callgrind: a
        # quarter fewer instructions per call)
        return _PLAIN_INT_FUNCTION(self.c_function(op, kind))

    def c_function(self, op: str, kind: Optional[str] = None) -> Optional[int]:
        name = "fmi2DoStep" if op == "do_step" else self.value_function_name(op.capitalize(), kind)
        return ctypes.cast(self.function(name), _P).value

    def termination(self) -> Optional[float]:
        terminated, last = _C.c_int(0), _C.c_double(math.nan)
        if self.call("fmi2GetBooleanStatus", _FMI2_TERMINATED, _C.byref(terminated)) != OK or not terminated.value:
            return None
        if self.call("fmi2GetRealStatus", _FMI2_LAST_SUCCESSFUL_TIME, _C.byref(last)) != OK \
                or not math.isfinite(last.value):
            return None
        return last.value


class Fmi3Binding(Binding):
    """FMI 3.0: the value functions take the value count twice and fmi3DoStep returns four more values;
    the loop functions adapt them to FMI 2.0's call shapes.  fmi3Boolean is one byte: Boolean values go
    through a C bool buffer."""

    version = "3.0"
    functions = FMI3_FUNCTIONS
    names = FMI3_NAMES

    def __init__(self, dll, component) -> None:
        super().__init__(dll, component)
        # The FMU writes these four outputs at every doStep: they live as long as the instance.
        self.step_outputs = (_C.c_bool(), _C.c_bool(), _C.c_bool(), _C.c_double())

    def setup_experiment(self, start: float, stop: Optional[float]) -> int:
        """FMI 3.0 has no fmi3SetupExperiment: the times go to fmi3EnterInitializationMode."""
        return OK

    def enter_initialization_mode(self, start: float, stop: Optional[float]) -> int:
        return self.call("fmi3EnterInitializationMode", False, 0.0, start, stop is not None,
                         0.0 if stop is None else stop)

    def _values(self, name: str, refs, nvr: int, values, n: int) -> int:
        return self.call(name, refs, nvr, values, n)

    def loop_function(self, op: str, kind: Optional[str] = None, values: Optional[int] = None) -> Callable[..., int]:
        if op == "do_step":
            do_step = self.function("fmi3DoStep")
            outputs = self.step_outputs
            refs = tuple(_C.addressof(x) for x in outputs)

            def step(c, t, h, flag):
                status = do_step(c, t, h, True, *refs)
                return TERMINATION_REQUESTED if status == OK and outputs[1].value else status
            return step
        function = self.function(self.value_function_name(op.capitalize(), kind))
        if kind == "Boolean":
            return lambda c, v, n, a: _booleans(function, c, v, n, a, read=op == "get", values=values)
        if values is not None:
            return lambda c, v, n, a: function(c, v, n, a, values)
        return lambda c, v, n, a: function(c, v, n, a, n)

    def termination(self) -> Optional[float]:
        _, terminate, _, last = self.step_outputs
        return last.value if terminate.value and math.isfinite(last.value) else None


def binding_for(fmi_version: str, dll, component) -> Binding:
    """The binding of an instance of an FMI ``fmi_version`` ("2.0" or "3.0") FMU."""
    return (Fmi3Binding if fmi_version == "3.0" else Fmi2Binding)(dll, component)


def python_values(kind: str, data) -> list:
    """A ctypes array of values of ``kind`` as Python values (bool, str, numbers)."""
    values = list(data)
    if kind == "Boolean":
        return [bool(v) for v in values]
    if kind == "String":
        return [v.decode("utf-8", "replace") if isinstance(v, bytes) else v for v in values]
    return values


def _booleans(function, component, vrs, n, address, read: bool, values: Optional[int] = None) -> int:
    """An FMI 3.0 Boolean get or set on the loop's C-int buffer, through a C bool buffer; ``values`` the
    number of values when the ``n`` references are arrays."""
    nvr = n.value if isinstance(n, _SIZE) else int(n)
    count = nvr if values is None else values
    if isinstance(address, _C.Array):
        ints = address
    else:
        ints = (_C.c_int * count).from_address(address.value if isinstance(address, _P) else int(address))
    flags = (_C.c_bool * count)(*([] if read else [bool(x) for x in ints]))
    status = function(component, vrs, nvr, flags, count)
    if read:
        for i in range(count):
            ints[i] = int(flags[i])
    return status
