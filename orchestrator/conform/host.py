"""A host for conformance checks: every FMI call one to one, its status returned (never raised), and
every call and logged message kept in order, so a check can say exactly what it ran and what it saw.

Unlike :class:`asmc_cosim.orchestrator.fmu.Slave` (the master's, which stops at the first problem),
this host makes the forbidden calls on purpose and reports what the FMU answered.  FMI 2.0 and 3.0
co-simulation behind one set of method names (FMI 2.0's names; FMI 3.0 has no setupExperiment: its
times go to fmi3EnterInitializationMode).
"""
from __future__ import annotations

import ctypes
import math
import struct
from dataclasses import dataclass, field
from typing import Any, Optional

from ..fmu import guard_pythonfmu_exit, logging_callbacks, release_callbacks

OK, WARNING, DISCARD, ERROR, FATAL, PENDING = range(6)
STATUS_NAMES = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")
#: Not an FMI status: instantiate returned NULL.
NULL_INSTANCE = -1

_C = ctypes
_CPTR = _C.c_void_p
_SIZE = _C.c_size_t
#: ctypes type of one value, per variable type (FMI 2.0 names and FMI 3.0 names).
VALUE_TYPES = {
    "2.0": {"Real": _C.c_double, "Integer": _C.c_int, "Enumeration": _C.c_int, "Boolean": _C.c_int,
            "String": _C.c_char_p},
    "3.0": {"Float64": _C.c_double, "Float32": _C.c_float, "Int8": _C.c_int8, "UInt8": _C.c_uint8,
            "Int16": _C.c_int16, "UInt16": _C.c_uint16, "Int32": _C.c_int32, "UInt32": _C.c_uint32,
            "Int64": _C.c_int64, "UInt64": _C.c_uint64, "Enumeration": _C.c_int64, "Boolean": _C.c_bool,
            "String": _C.c_char_p},
}
_FMI2_FUNCTION = {"Real": "Real", "Integer": "Integer", "Enumeration": "Integer", "Boolean": "Boolean",
                  "String": "String"}
_FMI2_TERMINATED, _FMI2_LAST_SUCCESSFUL_TIME = 3, 2  # fmi2StatusKind


def status_name(status: int) -> str:
    if status == NULL_INSTANCE:
        return "NULL"
    return STATUS_NAMES[status] if 0 <= status < len(STATUS_NAMES) else f"status {status}"


def value_text(value: Any) -> str:
    """A value as the report shows it; floats exactly (repr round-trips)."""
    if isinstance(value, bytes):
        return repr(value.decode("utf-8", "replace"))
    return repr(value)


def same_bits(a: Any, b: Any) -> bool:
    """Equal, floats compared bit for bit (NaN equals the same NaN, -0.0 differs from 0.0)."""
    if isinstance(a, float) and isinstance(b, float):
        return struct.pack("<d", a) == struct.pack("<d", b)
    return a == b


@dataclass
class Call:
    """One FMI call: what was called, with which arguments, what it returned and logged."""
    text: str
    status: int
    logged: list[tuple[int, str]] = field(default_factory=list)

    def as_dict(self) -> dict:
        return {"call": self.text, "status": status_name(self.status),
                "logged": [{"status": status_name(s), "message": m} for s, m in self.logged]}

    def error_logged(self) -> Optional[str]:
        """The first message logged at Error (or worse) during this call, if any."""
        return next((m for s, m in self.logged if s >= ERROR), None)


class Host:
    """One FMU instance driven call by call.  ``calls`` is shared between instances of one check, so
    the sequence shows their interleaving (each call names its instance)."""

    def __init__(self, model_description, unzip_dir: str, instance_name: str, calls: list[Call]) -> None:
        self.md = model_description
        self.fmi3 = model_description.fmiVersion == "3.0"
        self.name = instance_name
        self.calls = calls
        self.component = None
        self._pending_log: list[tuple[int, str]] = []
        self._environment = None
        self.variables = {v.name: v for v in model_description.modelVariables}
        self.terminate_requested = False       # FMI 3.0: the last doStep's terminateSimulation
        self.last_successful_time = math.nan   # FMI 3.0: the last doStep's lastSuccessfulTime
        from fmpy.fmi2 import FMU2Slave
        from fmpy.fmi3 import FMU3Slave
        slave_class = FMU3Slave if self.fmi3 else FMU2Slave
        self._slave = slave_class(guid=model_description.guid, unzipDirectory=unzip_dir,
                                  modelIdentifier=model_description.coSimulation.modelIdentifier,
                                  instanceName=instance_name)
        self.dll = self._slave.dll

    # --- recording ------------------------------------------------------------------------
    def _on_message(self, status: int, category: str, text: str) -> None:
        self._pending_log.append((status, text))

    def _record(self, text: str, status: int) -> Call:
        call = Call(f"{self.name}: {text}", status, self._pending_log)
        self._pending_log = []
        self.calls.append(call)
        return call

    def _starting(self, name: str) -> None:
        """Say which call is about to be made (a call log that survives a crash or hang keeps it)."""
        starting = getattr(self.calls, "starting", None)
        if starting is not None:
            starting(f"{self.name}: {name}")

    def _raw(self, name: str, argtypes: list, *args) -> int:
        self._starting(name)
        function = getattr(self.dll, name, None)
        if function is None:
            return ERROR
        function.argtypes, function.restype = [_CPTR] + argtypes, _C.c_int
        return function(self.component, *args)

    def _prefix(self) -> str:
        return "fmi3" if self.fmi3 else "fmi2"

    # --- lifecycle ------------------------------------------------------------------------
    def instantiate(self) -> bool:
        """Instantiate with logging on; False (and a NULL call recorded) when the FMU returns NULL."""
        name = "fmi3InstantiateCoSimulation" if self.fmi3 else "fmi2Instantiate"
        self._starting(name)
        try:
            if self.fmi3:
                from fmpy.fmi3 import fmi3LogMessageCallback
                self._log3 = fmi3LogMessageCallback(lambda env, status, category, message: self._on_message(
                    status, "", message.decode("utf-8", "replace") if message else ""))
                self._slave.instantiate(loggingOn=True, logMessage=self._log3)
            else:
                self._callbacks, self._environment = logging_callbacks(self._on_message)
                self._slave.instantiate(loggingOn=True, callbacks=self._callbacks)
            self.component = self._slave.component
        except Exception:
            self.component = None
        else:
            guard_pythonfmu_exit(self.dll)  # as any Python host must (plain pythonfmu binaries; orchestrator.fmu)
        self._record(f"{name}()", OK if self.component else NULL_INSTANCE)
        return bool(self.component)

    def setup_experiment(self, start: float, stop: Optional[float] = None) -> int:
        """FMI 2.0 fmi2SetupExperiment; FMI 3.0 keeps the times for fmi3EnterInitializationMode."""
        if self.fmi3:
            self._experiment = (start, stop)
            return OK
        status = self._raw("fmi2SetupExperiment", [_C.c_int, _C.c_double, _C.c_double, _C.c_int, _C.c_double],
                           0, 0.0, start, stop is not None, 0.0 if stop is None else stop)
        self._record(f"fmi2SetupExperiment(startTime={start!r}, stopTime={stop!r})", status)
        return status

    def enter_initialization_mode(self) -> int:
        if self.fmi3:
            start, stop = getattr(self, "_experiment", (0.0, None))
            status = self._raw("fmi3EnterInitializationMode",
                               [_C.c_bool, _C.c_double, _C.c_double, _C.c_bool, _C.c_double],
                               False, 0.0, start, stop is not None, 0.0 if stop is None else stop)
            self._record(f"fmi3EnterInitializationMode(startTime={start!r}, stopTime={stop!r})", status)
            return status
        return self._simple("EnterInitializationMode")

    def exit_initialization_mode(self) -> int:
        return self._simple("ExitInitializationMode")

    def terminate(self) -> int:
        return self._simple("Terminate")

    def reset(self) -> int:
        return self._simple("Reset")

    def _simple(self, what: str) -> int:
        name = f"{self._prefix()}{what}"
        status = self._raw(name, [])
        self._record(f"{name}()", status)
        return status

    def free(self) -> None:
        if self.component:
            name = f"{self._prefix()}FreeInstance"
            self._starting(name)
            function = getattr(self.dll, name)
            function.argtypes, function.restype = [_CPTR], None
            function(self.component)
            self._record(f"{name}()", OK)
            self.component = None
        if self._environment is not None:
            release_callbacks(self._environment)
            self._environment = None

    # --- stepping -------------------------------------------------------------------------
    def do_step(self, time: float, step: float) -> int:
        if self.fmi3:
            flags = [_C.c_bool() for _ in range(3)]
            last = _C.c_double(math.nan)
            status = self._raw("fmi3DoStep", [_C.c_double, _C.c_double, _C.c_bool] + [_CPTR] * 4, time, step, True,
                               *(_C.byref(f) for f in flags), _C.byref(last))
            self.terminate_requested, self.last_successful_time = flags[1].value, last.value
            extra = (f" -> terminateSimulation={flags[1].value}, lastSuccessfulTime={last.value!r}"
                     if flags[1].value else "")
            self._record(f"fmi3DoStep(currentCommunicationPoint={time!r}, communicationStepSize={step!r}){extra}",
                         status)
            return status
        status = self._raw("fmi2DoStep", [_C.c_double, _C.c_double, _C.c_int], time, step, 1)
        self._record(f"fmi2DoStep(currentCommunicationPoint={time!r}, communicationStepSize={step!r})", status)
        return status

    def termination_status(self) -> tuple[int, bool, float]:
        """FMI 2.0: (status of the query, fmi2Terminated, fmi2LastSuccessfulTime) after a Discard;
        FMI 3.0: what the last fmi3DoStep returned."""
        if self.fmi3:
            return OK, self.terminate_requested, self.last_successful_time
        terminated, last = _C.c_int(0), _C.c_double(math.nan)
        status = self._raw("fmi2GetBooleanStatus", [_C.c_int, _CPTR], _FMI2_TERMINATED, _C.byref(terminated))
        self._record(f"fmi2GetBooleanStatus(fmi2Terminated) -> {bool(terminated.value)}", status)
        if status != OK or not terminated.value:
            return status, bool(terminated.value), math.nan
        status = self._raw("fmi2GetRealStatus", [_C.c_int, _CPTR], _FMI2_LAST_SUCCESSFUL_TIME, _C.byref(last))
        self._record(f"fmi2GetRealStatus(fmi2LastSuccessfulTime) -> {last.value!r}", status)
        return status, True, last.value

    # --- values ---------------------------------------------------------------------------
    def _value_function(self, variable, direction: str) -> tuple[str, Any]:
        version = "3.0" if self.fmi3 else "2.0"
        c_type = VALUE_TYPES[version].get(variable.type)
        if c_type is None:
            raise NotImplementedError(f"variables of type {variable.type}")
        kind = variable.type if self.fmi3 else _FMI2_FUNCTION[variable.type]
        return f"{self._prefix()}{direction}{kind}", c_type

    def set_value(self, variable, value: Any, value_reference: Optional[int] = None) -> int:
        """Set one variable (or ``value_reference`` with the variable's type, for an unknown reference)."""
        name, c_type = self._value_function(variable, "Set")
        vr = variable.valueReference if value_reference is None else value_reference
        data = (c_type * 1)(value.encode() if isinstance(value, str) else value)
        refs = (_C.c_uint * 1)(vr)
        extra = [_SIZE] if self.fmi3 else []
        status = self._raw(name, [_CPTR, _SIZE, _CPTR] + extra, refs, 1, data, *([1] if self.fmi3 else []))
        self._record(f"{name}(vr={vr} ({variable.name if value_reference is None else 'not in the XML'}), "
                     f"value={value_text(value)})", status)
        return status

    def get_value(self, variable, value_reference: Optional[int] = None, record: bool = True) -> tuple[int, Any]:
        name, c_type = self._value_function(variable, "Get")
        vr = variable.valueReference if value_reference is None else value_reference
        data = (c_type * 1)()
        refs = (_C.c_uint * 1)(vr)
        extra = [_SIZE] if self.fmi3 else []
        status = self._raw(name, [_CPTR, _SIZE, _CPTR] + extra, refs, 1, data, *([1] if self.fmi3 else []))
        value = data[0]
        if variable.type == "Boolean":
            value = bool(value)
        if record:
            self._record(f"{name}(vr={vr} ({variable.name if value_reference is None else 'not in the XML'}))"
                         f" -> {value_text(value)}", status)
        return status, value

    def get_values(self, variables: list) -> tuple[int, list]:
        """Read several variables; one call recorded, with every value; the worst status."""
        worst, values = OK, []
        for variable in variables:
            status, value = self.get_value(variable, record=False)
            worst, values = max(worst, status), values + [value]
        listing = ", ".join(f"{v.name}={value_text(x)}" for v, x in zip(variables, values))
        self._record(f"{self._prefix()}Get*({listing})", worst)
        return worst, values

    # --- FMU state ------------------------------------------------------------------------
    def _state_name(self, what: str) -> str:
        return f"{self._prefix()}{what}{'FMUState' if self.fmi3 else 'FMUstate'}"

    def get_state(self) -> tuple[int, Any]:
        state = _CPTR()
        name = self._state_name("Get")
        status = self._raw(name, [_CPTR], _C.byref(state))
        self._record(f"{name}()", status)
        return status, state

    def set_state(self, state) -> int:
        name = self._state_name("Set")
        status = self._raw(name, [_CPTR], state)
        self._record(f"{name}()", status)
        return status

    def free_state(self, state) -> int:
        name = self._state_name("Free")
        status = self._raw(name, [_CPTR], _C.byref(state))
        self._record(f"{name}()", status)
        return status

    def serialize_state(self, state) -> tuple[int, bytes]:
        size = _SIZE()
        size_name = "fmi3SerializedFMUStateSize" if self.fmi3 else "fmi2SerializedFMUstateSize"
        status = self._raw(size_name, [_CPTR, _CPTR], state, _C.byref(size))
        self._record(f"{size_name}() -> {size.value}", status)
        if status > WARNING:
            return status, b""
        buffer = (_C.c_char * size.value)()
        name = self._state_name("Serialize")
        status = self._raw(name, [_CPTR, _CPTR, _SIZE], state, buffer, size.value)
        self._record(f"{name}(size={size.value})", status)
        return status, bytes(buffer)

    def deserialize_state(self, data: bytes) -> tuple[int, Any]:
        state = _CPTR()
        name = "fmi3DeserializeFMUState" if self.fmi3 else "fmi2DeSerializeFMUstate"
        buffer = (_C.c_char * len(data)).from_buffer_copy(data)
        status = self._raw(name, [_CPTR, _SIZE, _CPTR], buffer, len(data), _C.byref(state))
        self._record(f"{name}(size={len(data)})", status)
        return status, state
