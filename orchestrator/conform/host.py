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

from ..fmi import DISCARD, ERROR, FATAL, OK, PENDING, STATUS_NAMES, WARNING, KINDS, Binding, binding_for, kind_name
from ..fmi import status_name as fmi_status_name
from ..fmi.binding import python_values
from ..fmu import guard_pythonfmu_exit, logging_callbacks, release_callbacks

__all__ = ["DISCARD", "ERROR", "FATAL", "OK", "PENDING", "STATUS_NAMES", "WARNING", "NULL_INSTANCE", "Call", "Host",
           "status_name", "value_text", "same_bits"]
#: Not an FMI status: instantiate returned NULL.
NULL_INSTANCE = -1

_C = ctypes
_CPTR = _C.c_void_p
_SIZE = _C.c_size_t
_FMI2_TERMINATED, _FMI2_LAST_SUCCESSFUL_TIME = 3, 2  # fmi2StatusKind


def status_name(status: int) -> str:
    return "NULL" if status == NULL_INSTANCE else fmi_status_name(status)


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
        self.binding: Binding = binding_for(model_description.fmiVersion, self.dll, None)

    # --- recording ------------------------------------------------------------------------
    def _on_message(self, status: int, category: str, text: str) -> None:
        self._pending_log.append((status, text))

    def _begin(self, text: str) -> None:
        """Say which call is about to be made (a call log that survives a crash or hang keeps it)."""
        begin = getattr(self.calls, "begin", None)
        if begin is not None:
            begin(f"{self.name}: {text}")

    def _record(self, text: str, status: int) -> Call:
        call = Call(f"{self.name}: {text}", status, self._pending_log)
        self._pending_log = []
        self.calls.append(call)
        return call

    def _call(self, name: str, arguments: str, *args, result=None) -> int:
        """One FMI call on this instance, recorded as ``name(arguments)``, with `` -> result()`` when it
        succeeded; a function the binary does not export counts as Error."""
        text = f"{name}({arguments})"
        self._begin(text)
        function = self.binding.function(name)
        if function is None:
            self._pending_log.append((ERROR, f"the binary does not export {name}"))
            status = ERROR
        else:
            status = function(self.component, *args)
        self._record(text + (f" -> {result()}" if result is not None and status <= WARNING else ""), status)
        return status


    # --- lifecycle ------------------------------------------------------------------------
    def instantiate(self) -> bool:
        """Instantiate (visible false, logging on) through fmpy, which passes the extracted FMU's resources;
        False (and a NULL recorded) when the FMU returns NULL."""
        name = "fmi3InstantiateCoSimulation" if self.fmi3 else "fmi2Instantiate"
        token = "instantiationToken" if self.fmi3 else "fmuGUID"
        text = (f"{name}(instanceName={self.name!r}, {token}={self.md.guid!r}, "
                f"{'resourcePath' if self.fmi3 else 'fmuResourceLocation'}=<the extracted FMU's resources>, "
                f"visible=False, loggingOn=True{', eventModeUsed=False, earlyReturnAllowed=False' if self.fmi3 else ''})")
        self._begin(text)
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
        self._record(text, OK if self.component else NULL_INSTANCE)
        return bool(self.component)

    def setup_experiment(self, start: float, stop: Optional[float] = None) -> int:
        """FMI 2.0 fmi2SetupExperiment (no tolerance); FMI 3.0 keeps the times for fmi3EnterInitializationMode."""
        if self.fmi3:
            self._experiment = (start, stop)
            return OK
        return self._call("fmi2SetupExperiment", f"toleranceDefined=False, startTime={start!r}, "
                          f"stopTimeDefined={stop is not None}, stopTime={stop!r}",
                          0, 0.0, start, stop is not None, 0.0 if stop is None else stop)

    def enter_initialization_mode(self) -> int:
        if self.fmi3:
            start, stop = getattr(self, "_experiment", (0.0, None))
            return self._call("fmi3EnterInitializationMode", f"toleranceDefined=False, startTime={start!r}, "
                              f"stopTimeDefined={stop is not None}, stopTime={stop!r}",
                              False, 0.0, start, stop is not None, 0.0 if stop is None else stop)
        return self._simple("enter_initialization_mode")

    def exit_initialization_mode(self) -> int:
        return self._simple("exit_initialization_mode")

    def terminate(self) -> int:
        return self._simple("terminate")

    def reset(self) -> int:
        return self._simple("reset")

    def _simple(self, operation: str) -> int:
        return self._call(self.binding.function_name(operation), "")

    def free(self) -> None:
        if self.component:
            name = self.binding.function_name("free_instance")
            self._begin(f"{name}()")
            self.binding.function(name)(self.component)
            self._record(f"{name}()", OK)
            self.component = None
        if self._environment is not None:
            release_callbacks(self._environment)
            self._environment = None

    # --- stepping -------------------------------------------------------------------------
    def do_step(self, time: float, step: float) -> int:
        """One step; noSetFMUStatePriorToCurrentPoint is false (the state checks roll back, so the checker
        never promises not to)."""
        arguments = f"currentCommunicationPoint={time!r}, communicationStepSize={step!r}, " \
                    "noSetFMUStatePriorToCurrentPoint=False"
        if self.fmi3:
            flags = [_C.c_bool() for _ in range(3)]
            last = _C.c_double(math.nan)
            status = self._call("fmi3DoStep", arguments, time, step, False, *(_C.byref(f) for f in flags), _C.byref(last),
                                result=lambda: f"eventHandlingNeeded={flags[0].value}, terminateSimulation="
                                               f"{flags[1].value}, earlyReturn={flags[2].value}, "
                                               f"lastSuccessfulTime={last.value!r}")
            self.terminate_requested, self.last_successful_time = flags[1].value, last.value
            return status
        return self._call("fmi2DoStep", arguments, time, step, 0)

    def end_requested(self, status: int) -> Optional[float]:
        """After a doStep that returned ``status``: the FMU's last successful time [s] when it asked to end
        the simulation (FMI 2.0: Discard and fmi2Terminated; FMI 3.0: terminateSimulation), else None."""
        if self.fmi3:
            return self.last_successful_time if status <= WARNING and self.terminate_requested else None
        if status != DISCARD:
            return None
        query, terminated, last = self.termination_status()
        return last if query <= WARNING and terminated else None

    def termination_status(self) -> tuple[int, bool, float]:
        """FMI 2.0: (status of the query, fmi2Terminated, fmi2LastSuccessfulTime) after a Discard;
        FMI 3.0: what the last fmi3DoStep returned."""
        if self.fmi3:
            return OK, self.terminate_requested, self.last_successful_time
        terminated, last = _C.c_int(0), _C.c_double(math.nan)
        status = self._call("fmi2GetBooleanStatus", "s=fmi2Terminated", _FMI2_TERMINATED,
                            _C.byref(terminated), result=lambda: repr(bool(terminated.value)))
        if status > WARNING or not terminated.value:
            return status, bool(terminated.value), math.nan
        status = self._call("fmi2GetRealStatus", "s=fmi2LastSuccessfulTime", _FMI2_LAST_SUCCESSFUL_TIME, _C.byref(last), result=lambda: repr(last.value))
        return status, True, last.value

    # --- values ---------------------------------------------------------------------------
    def _value_function(self, type_name: str, direction: str) -> tuple[str, Any]:
        """The FMI function and C value type for a modelDescription type (the binding's: an FMI 3.0
        Enumeration is set with fmi3SetInt64); NotImplementedError for one the binding has no calls for."""
        kind = kind_name(type_name, self.fmi3)
        if kind not in KINDS or kind == "Binary":
            raise NotImplementedError(f"variables of type {type_name}")
        try:
            return self.binding.value_function_name(direction, kind), self.binding.value_ctype(kind)
        except KeyError:
            raise NotImplementedError(f"variables of type {type_name} in FMI {self.md.fmiVersion}") from None

    def _values_call(self, direction: str, type_name: str, vrs: list[int], data, names: str, result=None) -> int:
        name, _ = self._value_function(type_name, direction)
        refs = (_C.c_uint * len(vrs))(*vrs)
        n = len(vrs)
        listing = vrs[0] if n == 1 else vrs
        arguments = f"vr={listing} ({names}), nvr={n}"
        if direction == "Set":
            arguments += f", value={value_text(_python_values(type_name, data))}"
        extra_args = [n] if self.fmi3 else []
        if self.fmi3:
            arguments += f", nValues={n}"
        return self._call(name, arguments, refs, n, data, *extra_args, result=result)

    def set_value(self, variable, value: Any, value_reference: Optional[int] = None) -> int:
        """Set one scalar variable (or ``value_reference`` with the variable's type, for an unknown one)."""
        _, c_type = self._value_function(variable.type, "Set")
        vr = variable.valueReference if value_reference is None else value_reference
        data = (c_type * 1)(value.encode() if isinstance(value, str) else value)
        names = variable.name if value_reference is None else "not in the XML"
        return self._values_call("Set", variable.type, [vr], data, names)

    def get_value(self, variable, value_reference: Optional[int] = None) -> tuple[int, Any]:
        status, values = self._get(variable.type, [variable.valueReference if value_reference is None
                                                   else value_reference],
                                   variable.name if value_reference is None else "not in the XML")
        return status, values[0]

    def _get(self, type_name: str, vrs: list[int], names: str) -> tuple[int, list]:
        _, c_type = self._value_function(type_name, "Get")
        data = (c_type * len(vrs))()
        status = self._values_call("Get", type_name, vrs, data, names,
                                   result=lambda: value_text(_python_values(type_name, data)))
        return status, _python_values(type_name, data)

    def get_values(self, variables: list) -> tuple[int, list]:
        """Read scalar variables with one call per type (as a master does); the worst status, and the values
        in the order given."""
        by_type: dict[str, list] = {}
        for variable in variables:
            by_type.setdefault(variable.type, []).append(variable)
        worst, found = OK, {}
        for type_name, group in by_type.items():
            status, values = self._get(type_name, [v.valueReference for v in group],
                                       ", ".join(v.name for v in group))
            worst = max(worst, status)
            found.update({v.name: x for v, x in zip(group, values)})
        return worst, [found[v.name] for v in variables]

    # --- FMU state ------------------------------------------------------------------------

    def get_state(self) -> tuple[int, Any]:
        state = _CPTR()
        return self._call(self.binding.function_name("get_state"), "", _C.byref(state)), state

    def set_state(self, state) -> int:
        return self._call(self.binding.function_name("set_state"), "the state got before", state)

    def free_state(self, state) -> int:
        return self._call(self.binding.function_name("free_state"), "", _C.byref(state))

    def serialize_state(self, state) -> tuple[int, bytes]:
        size = _SIZE()
        size_name = self.binding.function_name("state_size")
        status = self._call(size_name, "", state, _C.byref(size), result=lambda: str(size.value))
        if status > WARNING:
            return status, b""
        buffer = (_C.c_char * size.value)()
        status = self._call(self.binding.function_name("serialize_state"), f"size={size.value}", state, buffer, size.value)
        return status, bytes(buffer)

    def deserialize_state(self, data: bytes) -> tuple[int, Any]:
        state = _CPTR()
        name = self.binding.function_name("deserialize_state")
        buffer = (_C.c_char * len(data)).from_buffer_copy(data)
        return self._call(name, f"size={len(data)}", buffer, len(data), _C.byref(state)), state


def _python_values(type_name: str, data) -> list:
    return python_values(type_name if type_name in ("Boolean", "String") else "Real", data)
