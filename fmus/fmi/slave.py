"""The guarded FMI 2.0 co-simulation slave base shared by every FMU.

pythonfmu enforces none of the FMI state machine, accepts NaN inputs and turns
any Python exception into fmi2Fatal.  This base holds the state machine, the
argument checks and the input guards, so that model adapters never touch the
FMI API: an adapter declares its variables (``VARIABLES``) and implements four
hooks (``build_model``, ``compute_outputs``, ``model_step`` and, when it has
internal state, ``model_get_state`` / ``model_set_state``).

Status policy.  From Python, pythonfmu can return only fmi2OK, fmi2Discard
(``do_step`` returning False) and fmi2Fatal (an exception); it has no path to
fmi2Error.  So:

- doStep that cannot be taken (wrong state, bad h, discontinuous time, past
  stopTime, invalid inputs, a non-finite result, an exception in the model)
  returns fmi2Discard and changes nothing (state rolled back);
- any other refused call (a call the state machine forbids, setting a fixed
  parameter after initialisation, a constant, an output or an unknown value
  reference, a NaN or out-of-range value) has no effect, logs a message with
  status fmi2Error naming the call, the variable and the state, and -- except
  for an invalid input value, which only blocks doStep until a valid value is
  set -- puts the instance in the Error state, where every doStep returns
  fmi2Discard until fmi2Reset;
- fmi2Fatal only where returning would publish a wrong value: a getter that
  cannot produce a finite output.

The full table is in docs/fmi.md.
"""
from __future__ import annotations

import math
import sys
import traceback
from math import isfinite
from _thread import get_ident
from operator import itemgetter, le
from typing import Any, ClassVar, Optional, Sequence

from .flavour import FMI_VERSION
from .flavour import PREFIX as _P
from .flavour import TIME_VARIABLE, TYPES, Causality, SlaveBase, Status, Variability
from ..model.quantity import GREATER_THAN_ZERO
from .variables import Variable

INSTANTIATED = "Instantiated"
INITIALIZATION_MODE = "InitializationMode"
STEP_COMPLETE = "StepComplete"
TERMINATED = "Terminated"
ERROR = "Error"

_CASTS = {"Real": float, "Integer": int, "Boolean": bool, "String": str}
TIME_TOLERANCE = 1e-12  # relative, for the continuity of communication points
_HIGHEST = 1.7976931348623157e308  # largest finite float
_LOWEST = -_HIGHEST
#: The module through which the C loader takes each new FMI 2.0 instance for its fast path of doStep,
#: getReal and setReal (fmus/loader/fmi2_fast_path.inc); it exists only in a process that has the loader,
#: and its dict ``created`` holds None under a thread's identifier while the loader expects a new slave.
LOADER_HANDOFF_MODULE = "asmc_cosim_loader_handoff"


class GuardedSlave(SlaveBase):
    """FMI co-simulation slave with the state machine and guards; subclass per FMU.

    FMI 2.0 (pythonfmu) or 3.0 (pythonfmu3), whichever ``flavour.py`` this copy
    of the package was bundled with; the messages name the calls accordingly.
    """

    #: The FMU's variables, in value-reference order.
    VARIABLES: ClassVar[Sequence[Variable]] = ()

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        variables = type(self).VARIABLES
        self._spec = tuple(variables)
        self.vr = {v.name: i for i, v in enumerate(variables)}
        # Outputs hold a typed placeholder until the model can compute them.
        self._values: list = [v.start if v.start is not None else _CASTS[v.type]() for v in variables]
        self._types = tuple(v.type for v in variables)
        self._output_vrs = tuple(i for i, v in enumerate(variables) if v.causality == "output")
        outs = self._output_vrs
        # Outputs are stored by one slice assignment when their value references are contiguous.
        self._output_slice = (slice(outs[0], outs[-1] + 1) if outs and list(outs) == list(range(outs[0], outs[-1] + 1))
                              else None)
        self._numeric_outputs = all(variables[i].type != "String" for i in self._output_vrs)
        self._output_count = len(outs)
        self._vrs_of_type = {t: frozenset(i for i, v in enumerate(variables) if v.type == t) for t in _CASTS}
        # Fast path of fmi2SetReal for inputs: (lowest, highest) accepted value; NaN and +-inf
        # fail the chained comparison and fall back to the fully guarded path.
        self._real_input_bounds = {
            i: (_LOWEST if v.min is None else max(v.min, _LOWEST), _HIGHEST if v.max is None else min(v.max, _HIGHEST))
            for i, v in enumerate(variables) if v.causality == "input" and v.type == "Real"}
        self._invalid_inputs: dict[int, float] = {}
        # Value references a get or set of the step loop checked once (a host asks for the same ones at
        # every step): the last valid get per type, and per set of Real inputs its bounds and where it goes
        self._checked_gets: dict[str, list] = {}
        # The last valid getReal's references and how its values are picked from _values (a slice when they
        # are contiguous and ascending): the fast path of get_real
        self._real_get: tuple[Optional[list], Any] = (None, None)
        self._input_sets: dict[tuple, Optional[tuple]] = {}
        self._state = INSTANTIATED
        self._setup_done = False
        self._start_time = 0.0
        self._stop_time: Optional[float] = None
        self._last_end = math.inf  # the latest end of a step that stopTime allows [s]
        self._time = 0.0
        self._outputs_stale = True
        self._model_built = False
        for i, v in enumerate(variables):
            self._register(i, v)
        self._time_vr = None
        if TIME_VARIABLE:  # FMI 3.0: exactly one independent variable, after the others
            self._time_vr = len(variables)
            self.register_variable(TYPES["Real"]("time", causality=Causality.independent,
                                                 variability=Variability.continuous, getter=lambda: self._time))
        handoff = sys.modules.get(LOADER_HANDOFF_MODULE) if FMI_VERSION == "2.0" else None
        if handoff is not None and handoff.created.get(get_ident(), False) is None:  # the loader expects one
            handoff.created[get_ident()] = self  # taken at once by the loader's fmi2Instantiate or fmi2Reset

    # --- registration ---------------------------------------------------------------
    def _register(self, vr: int, v: Variable) -> None:
        var_class = TYPES[v.type]
        kwargs = dict(causality=Causality[v.causality], variability=Variability[v.variability],
                      description=v.description or None,
                      getter=lambda: self._values[vr], setter=lambda value: None)
        if v.causality != "output":
            kwargs["start"] = v.start
        self.register_variable(var_class(v.name, **kwargs))

    # --- hooks for the model adapters -------------------------------------------------
    def build_model(self) -> None:
        """Create the model objects from the parameter values (``self.value(name)``)."""

    def compute_outputs(self) -> Sequence[Any]:
        """Current outputs, in the order of the output variables of ``VARIABLES`` (one value each: checked)."""
        return ()

    def model_step(self, t: float, h: float) -> Optional[str]:
        """Advance the model from t to t + h [s]; return the name of a non-finite quantity, or None."""
        return None

    def model_get_state(self) -> Any:
        """JSON-able internal state beyond the registered variables (None if there is none)."""
        return None

    def model_set_state(self, state: Any) -> None:
        """Restore what :meth:`model_get_state` returned."""

    def model_snapshot(self) -> Any:
        """A cheap copy of the internal state for rolling back a failed doStep (default: the JSON state)."""
        return self.model_get_state()

    def model_restore(self, snapshot: Any) -> None:
        """Restore a :meth:`model_snapshot`."""
        self.model_set_state(snapshot)

    def tunable_changed(self, name: str) -> None:
        """A tunable parameter changed after initialisation; update the model."""

    # --- helpers for adapters ---------------------------------------------------------
    def value(self, name: str) -> Any:
        """Current value of a variable by name."""
        return self._values[self.vr[name]]

    # --- logging ----------------------------------------------------------------------
    def _error(self, message: str) -> None:
        # pythonfmu hands the text to the FMI logger as its printf *format* string: escape '%'.
        self.log(f"[{self.instance_name}] {message}".replace("%", "%%"), Status.error)

    def _refuse(self, call: str, message: str, latch: bool = True) -> None:
        self._error(f"{call} refused in state {self._state}: {message}")
        if latch:
            self._state = ERROR

    # --- FMI state machine ------------------------------------------------------------
    def setup_experiment(self, start_time: float, stop_time: Optional[float] = None,
                         tolerance: Optional[float] = None) -> None:
        if self._state != INSTANTIATED or self._setup_done:
            what = "it was already called" if self._setup_done else "it is allowed only after instantiation"
            return self._refuse(f"{_P}SetupExperiment", what)
        if not math.isfinite(start_time):
            return self._refuse(f"{_P}SetupExperiment", f"startTime {start_time!r} is not finite")
        if stop_time is not None and not (math.isfinite(stop_time) and stop_time >= start_time):
            return self._refuse(f"{_P}SetupExperiment", f"stopTime {stop_time!r} is not a finite time >= startTime")
        self._setup_done = True
        self._start_time = float(start_time)
        self._set_stop_time(None if stop_time is None else float(stop_time))
        self._time = self._start_time

    def _set_stop_time(self, stop_time: Optional[float]) -> None:
        self._stop_time = stop_time
        self._last_end = math.inf if stop_time is None else stop_time + TIME_TOLERANCE * max(1.0, abs(stop_time))

    def enter_initialization_mode(self) -> None:
        if self._state != INSTANTIATED:
            return self._refuse(f"{_P}EnterInitializationMode", "it is allowed only after instantiation")
        self._state = INITIALIZATION_MODE

    def exit_initialization_mode(self) -> None:
        if self._state != INITIALIZATION_MODE:
            return self._refuse(f"{_P}ExitInitializationMode", "it is allowed only in InitializationMode")
        try:
            self.build_model()
            self._model_built = True
        except ValueError as err:  # a bad parameter value: the model names it
            return self._refuse(f"{_P}ExitInitializationMode", f"invalid parameters: {err}")
        except Exception:
            return self._refuse(f"{_P}ExitInitializationMode", "exception in the model:\n" + traceback.format_exc())
        self._time = self._start_time
        self._outputs_stale = True
        self._state = STEP_COMPLETE

    def terminate(self) -> None:
        if self._state != STEP_COMPLETE:
            return self._refuse(f"{_P}Terminate", "it is allowed only in StepComplete")
        self._state = TERMINATED

    def do_step(self, current_time: float, step_size: float) -> bool:
        # Hot path: every check is a comparison; messages are formatted only on failure.
        if self._state != STEP_COMPLETE:
            return self._step_refused(current_time, step_size, "it is allowed only in StepComplete",
                                      latch=self._state != ERROR)
        if not 0.0 < step_size < math.inf:
            return self._step_refused(current_time, step_size, "communicationStepSize must be finite and > 0")
        expected = self._time
        # |gap| <= TIME_TOLERANCE * max(1, |expected|), without calls; NaN fails both tests
        gap = current_time - expected
        if not (-TIME_TOLERANCE <= gap <= TIME_TOLERANCE or abs(gap) <= TIME_TOLERANCE * abs(expected)):
            return self._step_refused(current_time, step_size, "currentCommunicationPoint must continue the "
                                      f"previous step: expected {expected!r}, got {current_time!r}")
        end = current_time + step_size
        if end > self._last_end:
            return self._step_refused(current_time, step_size,
                                      f"the step would end at {end!r}, past stopTime {self._stop_time!r}")
        if self._invalid_inputs:
            bad = ", ".join(f"{self._spec[vr].name} = {value!r}" for vr, value in self._invalid_inputs.items())
            return self._step_refused(current_time, step_size,
                                      f"invalid input values were refused and not replaced: {bad}")
        saved = self.model_snapshot()
        try:
            bad_quantity = self.model_step(current_time, step_size)
        except Exception:
            self.model_restore(saved)
            return self._step_refused(current_time, step_size, "exception in the model (state rolled back):\n"
                                      + traceback.format_exc(), latch=True)
        if bad_quantity is not None:
            self.model_restore(saved)
            return self._step_refused(current_time, step_size, f"the step produced a non-finite {bad_quantity} at "
                                      f"t = {end!r}; state rolled back to the start of the step")
        self._time = end
        self._outputs_stale = True
        return True

    def _step_refused(self, current_time: float, step_size: float, why: str, latch: bool = False) -> bool:
        call = f"{_P}DoStep(currentCommunicationPoint={current_time!r}, communicationStepSize={step_size!r})"
        if self._state == ERROR:
            self._error(f"{call} refused: the instance is in the Error state ({_P}Reset clears it)")
        else:
            self._refuse(call, why, latch=latch)
        return False  # -> fmi2Discard

    # --- outputs ----------------------------------------------------------------------
    def _refresh_outputs(self) -> None:
        if not self._model_built:
            return self._refresh_initial_outputs()
        values = self.compute_outputs()
        if len(values) != self._output_count or not self._numeric_outputs or not isfinite(sum(values)):
            self._check_outputs(values)  # raises unless the values are good (a String output, a sum's overflow)
        if self._output_slice is not None:
            self._values[self._output_slice] = values
        else:
            self._store_outputs(values)
        self._outputs_stale = False

    def _refresh_initial_outputs(self) -> None:
        """In InitializationMode, before the model is built: initial="calculated" outputs from the
        parameters set so far."""
        if self._state != INITIALIZATION_MODE:
            return  # before initialisation the placeholders stand
        try:
            self.build_model()
        except ValueError:
            return
        values = self.compute_outputs()
        self._check_outputs(values)
        self._store_outputs(values)
        self._outputs_stale = True  # exitInitializationMode rebuilds with the final parameters

    def _store_outputs(self, values: Sequence[Any]) -> None:
        for vr, value in zip(self._output_vrs, values):
            self._values[vr] = value

    def _check_outputs(self, values: Sequence[Any]) -> None:
        """Raises (-> fmi2Fatal) unless ``values`` are one per output and the Real ones finite."""
        if len(values) != len(self._output_vrs):  # a slice assignment of another length would shift every variable
            names = ", ".join(self._spec[vr].name for vr in self._output_vrs)
            message = (f"{type(self).__name__}.compute_outputs returned {len(values)} values for "
                       f"{len(self._output_vrs)} outputs ({names})")
            self._error(message)
            self._state = ERROR
            raise RuntimeError(message)  # -> fmi2Fatal: an adapter defect, no value can be trusted
        numeric = values if self._numeric_outputs else [
            v for vr, v in zip(self._output_vrs, values) if self._types[vr] != "String"]
        # None: finite values whose sum overflows (an Integer or Boolean output given inf is not finite either)
        outputs = zip(self._output_vrs, values)
        bad = None if math.isfinite(sum(numeric)) else next(
            ((vr, v) for vr, v in outputs if self._types[vr] != "String" and not math.isfinite(v)), None)
        if bad is not None:
            vr, value = bad
            message = (f"output {self._spec[vr].name!r} is not finite ({value!r}) at t = {self._time!r}; "
                       "it is never published")
            self._error(message)
            self._state = ERROR
            raise ArithmeticError(message)  # -> fmi2Fatal: no honest value to return

    # --- get --------------------------------------------------------------------------
    def _get(self, vrs: Sequence[int], type_name: str, call: str) -> list:
        if type(vrs) is list and vrs == self._checked_gets.get(type_name):
            pass  # the same references as the last valid get of this type (pythonfmu passes lists)
        elif self._vrs_of_type[type_name].issuperset(vrs):
            self._checked_gets[type_name] = list(vrs)
            if type_name == "Real" and type(vrs) is list:
                self._real_get = (list(vrs), _picker(vrs))
        else:
            # Refused, never Fatal: the loader returns Error for it; placeholders fill the values, which a host
            # must not read after an Error (a plain pythonfmu build returns OK with the error logged)
            vr = next(vr for vr in vrs if vr not in self._vrs_of_type[type_name])
            self._refuse(call, f"value reference {vr} is not a {type_name} variable of this FMU")
            return [_PLACEHOLDERS[type_name]] * len(vrs)
        if self._outputs_stale:
            self._refresh_outputs()
        values = self._values
        return [values[vr] for vr in vrs]

    def get_float64(self, vrs: Sequence[int]) -> list:  # FMI 3.0
        if self._time_vr in vrs:
            return [self._time if vr == self._time_vr else self._get([vr], "Real", f"{_P}GetFloat64")[0]
                    for vr in vrs]
        return self._get(vrs, "Real", f"{_P}GetFloat64")

    def get_int32(self, vrs: Sequence[int]) -> list:  # FMI 3.0
        return self._get(vrs, "Integer", f"{_P}GetInt32")

    def set_float64(self, vrs: Sequence[int], values: Sequence[float]) -> None:  # FMI 3.0
        self.set_real(vrs, values, f"{_P}SetFloat64")

    def set_int32(self, vrs: Sequence[int], values: Sequence[int]) -> None:  # FMI 3.0
        self._set(vrs, values, "Integer", f"{_P}SetInt32")

    def get_real(self, vrs: Sequence[int]) -> list:
        references, pick = self._real_get
        if type(vrs) is list and vrs == references:  # those of the last valid getReal (a host asks for the same)
            if self._outputs_stale:
                self._refresh_outputs()
            return pick(self._values)
        return self._get(vrs, "Real", f"{_P}GetReal")

    def get_integer(self, vrs: Sequence[int]) -> list:
        return self._get(vrs, "Integer", f"{_P}GetInteger")

    def get_boolean(self, vrs: Sequence[int]) -> list:
        return self._get(vrs, "Boolean", f"{_P}GetBoolean")

    def get_string(self, vrs: Sequence[int]) -> list:
        return self._get(vrs, "String", f"{_P}GetString")

    # --- set --------------------------------------------------------------------------
    def _set(self, vrs: Sequence[int], values: Sequence[Any], type_name: str, call: str) -> None:
        tunable_changes = []
        for vr, value in zip(vrs, values):
            if not (0 <= vr < len(self._spec)) or self._types[vr] != type_name:
                self._refuse(call, f"value reference {vr} is not a {type_name} variable of this FMU")
                continue
            spec = self._spec[vr]
            where = f"{spec.name!r} (value reference {vr})"
            if spec.causality == "output":
                self._refuse(call, f"{where} is an output and cannot be set")
                continue
            if self._state == ERROR or self._state == TERMINATED:
                self._refuse(call, f"{where}: no variable can be set in this state")
                continue
            if self._state == STEP_COMPLETE and spec.causality == "parameter" and spec.variability != "tunable":
                self._refuse(call, f"{where} is a fixed parameter; it can be set only before "
                                   f"{_P}ExitInitializationMode (value unchanged)")
                continue
            value = _CASTS[type_name](value)
            problem = _range_problem(spec, value)
            if problem:
                if spec.causality == "input":
                    self._invalid_inputs[vr] = value
                    self._refuse(call, f"{where} = {value!r} {problem}; input unchanged, doStep is refused "
                                       "until a valid value is set", latch=False)
                else:
                    self._refuse(call, f"{where} = {value!r} {problem} (value unchanged)")
                continue
            self._invalid_inputs.pop(vr, None)
            self._values[vr] = value
            self._outputs_stale = True
            if self._state == STEP_COMPLETE and spec.causality == "parameter":
                tunable_changes.append(spec.name)
        for name in tunable_changes:
            try:
                self.tunable_changed(name)
            except ValueError as err:
                self._refuse(call, f"tunable parameter {name!r}: {err}")

    def set_real(self, vrs: Sequence[int], values: Sequence[float], call: str = f"{_P}SetReal") -> None:
        if self._state == STEP_COMPLETE and not self._invalid_inputs:
            # Fast path: Real inputs only, every value within its bounds (NaN fails the test, and so does
            # +-inf: every bound is finite);
            # anything else goes to the guarded path, which decides value by value
            key = tuple(vrs)
            plan = self._input_sets.get(key, False)
            if plan is False:
                plan = self._input_set_plan(key)
            if plan is not None:
                lows, highs, where = plan
                if type(values) is not list:
                    values = list(values)
                if len(values) == len(key) and (all(map(le, map(abs, values), highs)) if lows is None else
                                                all(map(le, lows, values)) and all(map(le, values, highs))):
                    store = self._values
                    if where is not None:
                        store[where] = values
                    else:
                        for vr, value in zip(key, values):
                            store[vr] = value
                    self._outputs_stale = True
                    return
        self._set(vrs, values, "Real", call)

    def _input_set_plan(self, vrs: tuple) -> Optional[tuple]:
        """(lowest values or None, highest values, slice or None) of a set of Real inputs, remembered; None
        (also remembered) when a reference is not a Real input or repeats.  At most 64 remembered.  The
        lowest values are None when each is minus the highest: one test of |value| then does."""
        bounds = self._real_input_bounds
        plan = None
        if vrs and all(vr in bounds for vr in vrs) and len(set(vrs)) == len(vrs):
            contiguous = list(vrs) == list(range(vrs[0], vrs[0] + len(vrs)))
            lows, highs = tuple(bounds[vr][0] for vr in vrs), tuple(bounds[vr][1] for vr in vrs)
            symmetric = all(low == -high for low, high in zip(lows, highs))
            plan = (None if symmetric else lows, highs, slice(vrs[0], vrs[0] + len(vrs)) if contiguous else None)
        if len(self._input_sets) < 64:
            self._input_sets[vrs] = plan
        return plan

    def set_integer(self, vrs: Sequence[int], values: Sequence[int]) -> None:
        self._set(vrs, values, "Integer", f"{_P}SetInteger")

    def set_boolean(self, vrs: Sequence[int], values: Sequence[bool]) -> None:
        self._set(vrs, values, "Boolean", f"{_P}SetBoolean")

    def set_string(self, vrs: Sequence[int], values: Sequence[str]) -> None:
        self._set(vrs, values, "String", f"{_P}SetString")

    # --- FMU state (rollback) ---------------------------------------------------------
    def _get_fmu_state(self) -> dict:
        return {"values": list(self._values), "model": self.model_get_state() if self._model_built else None,
                "machine": [self._state, self._setup_done, self._start_time, self._stop_time, self._time,
                            [[vr, v] for vr, v in self._invalid_inputs.items()], self._model_built]}

    def _set_fmu_state(self, state: dict) -> None:
        self._values = list(state["values"])
        (self._state, self._setup_done, self._start_time, stop_time, self._time,
         invalid, self._model_built) = state["machine"]
        self._set_stop_time(stop_time)
        self._invalid_inputs = {int(vr): v for vr, v in invalid}
        if self._model_built:
            self.build_model()
            self.model_set_state(state["model"])
        self._outputs_stale = True


#: What a refused get returns in place of values (never read by a host that checks the status).
_PLACEHOLDERS = {"Real": math.nan, "Integer": 0, "Boolean": False, "String": ""}


def _picker(vrs: Sequence[int]):
    """A function of the value list that returns a new list of the values at ``vrs``: one slice when they
    are contiguous and ascending."""
    vrs = list(vrs)
    if not vrs:
        return lambda values: []
    if vrs == list(range(vrs[0], vrs[0] + len(vrs))):
        return itemgetter(slice(vrs[0], vrs[0] + len(vrs)))
    if len(vrs) == 1:
        return lambda values, vr=vrs[0]: [values[vr]]
    pick = itemgetter(*vrs)
    return lambda values: list(pick(values))


def _range_problem(spec: Variable, value: Any) -> str:
    """Why a value is not acceptable for a variable, or '' if it is."""
    if spec.type != "Real":
        return ""
    if not math.isfinite(value):
        return "is not finite"
    if spec.min is not None and value < spec.min:
        if spec.min == GREATER_THAN_ZERO:
            return f"is not > 0 (declared min {spec.min!r}, the smallest positive double)"
        return f"is below the declared min {spec.min!r}"
    if spec.max is not None and value > spec.max:
        return f"is above the declared max {spec.max!r}"
    return ""
