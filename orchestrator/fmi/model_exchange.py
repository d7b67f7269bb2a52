"""Model Exchange FMUs as components: the master integrates them over each communication step.

A Model Exchange FMU computes derivatives and event indicators; the importer owns the solver, the time and
the events (FMI 2.0 section 3, FMI 3.0 section 3).  Behind :class:`ModelExchangeBinding` such an FMU looks
like a co-simulation FMU to the executor: its gets and sets are the same FMI calls, and its "doStep" over
[t, t + h] is :class:`Integrator`'s ``step``, which follows fmpy's Model Exchange loop
(``fmpy.simulation.simulateME``) within the step:

- integrate to the next stop: the step's end, or the FMU's next time event if it comes first (the solver
  stops at state events itself: event indicators crossing zero);
- ``setTime``; ``completedIntegratorStep`` where the FMU asks for it (step events);
- at a time, state or step event: event mode, the discrete states updated until the FMU needs no more
  (``fmi2NewDiscreteStates``, ``fmi3UpdateDiscreteStates``), continuous-time mode, the solver restarted;
- an FMU that asks to end the simulation ends the run at that time (as a co-simulation FMU's
  terminateSimulation does).

Inputs and parameters: a value the master sets at a communication point (an exchanged input, an input
file's, a timed event's) is an input event: the FMU enters event mode before the first such set (FMI lets
discrete inputs and tunable parameters change only there), and the next step begins with the event update
and restarts the solver, whose history assumed the old values.  An FMU nothing sets is integrated across
communication points without a restart, exactly as fmpy integrates it (``tests/master/test_model_exchange.py``
compares the two).

The solvers are fmpy's: ``cvode`` (SUNDIALS CVODE, BDF with a dense linear solver, the library fmpy ships;
relative tolerance, absolute tolerance = relative tolerance x the states' nominal values, a maximum step)
and ``euler`` (explicit, fixed step: each communication step in equal sub-steps of at most ``step``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Optional

from fmpy.fmi1 import FMICallException

from .binding import FMI2_NAMES, FMI3_NAMES, TERMINATION_REQUESTED, Fmi2Binding, Fmi3Binding
from .types import ERROR, OK, WARNING, status_name

#: The solvers a Model Exchange component can have.
METHODS = ("cvode", "euler")
#: The most Euler sub-steps one communication step may take (a smaller ``step`` is refused as it runs).
MAX_SUB_STEPS = 1e8


@dataclass(frozen=True)
class IntegratorSettings:
    """How the master integrates one Model Exchange component.

    ``method``: "cvode" (default) or "euler".  ``relative_tolerance`` (cvode; default the modelDescription's
    DefaultExperiment tolerance, else 1e-5: fmpy's rule);
    ``max_step`` [s] (cvode; default (stop - start) / 50, fmpy's); ``step`` [s] (euler: the largest sub-step;
    default the communication step, one Euler step per communication step).
    """

    method: str = "cvode"
    relative_tolerance: Optional[float] = None
    max_step: Optional[float] = None
    step: Optional[float] = None

    def problem(self) -> Optional[str]:
        """What is wrong with these settings, or None."""
        if self.method not in METHODS:
            return f"solver method {self.method!r} is not one of {', '.join(METHODS)}"
        for name in ("relative_tolerance", "max_step", "step"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, (int, float)) and not isinstance(value, bool)
                                          and math.isfinite(value) and value > 0):
                return f"solver {name} must be a finite number > 0, got {value!r}"
        if self.method == "euler" and (self.max_step is not None or self.relative_tolerance is not None):
            return (f"solver {'max_step' if self.max_step is not None else 'relative_tolerance'} is a cvode "
                    "setting; euler takes step (its fixed sub-step)")
        if self.method == "cvode" and self.step is not None:
            return "solver step is an euler setting; cvode takes relative_tolerance and max_step"
        if self.relative_tolerance is not None and not 0 < self.relative_tolerance < 1:
            return f"solver relative_tolerance must be in (0, 1), got {self.relative_tolerance!r}"
        return None

    def tolerance(self, md) -> float:
        """The relative tolerance CVode uses: the setting, else the FMU's DefaultExperiment tolerance, else 1e-5."""
        if self.relative_tolerance is not None:
            return self.relative_tolerance
        declared = getattr(md.defaultExperiment, "tolerance", None) if md.defaultExperiment is not None else None
        return float(declared) if declared else 1e-5

    def maximum_step(self, start: float, stop: Optional[float]) -> float:
        """CVode's largest internal step [s]: the setting, else (stop - start) / 50 (fmpy's)."""
        if self.max_step is not None:
            return self.max_step
        return (stop - start) / 50 if stop is not None and stop > start else math.inf

    def described(self, md, start: float, stop: Optional[float], step: float) -> dict:
        """The settings as the run uses them (defaults resolved), for its metadata."""
        if self.method == "euler":
            return {"method": "euler", "step": min(self.step, step) if self.step is not None else step}
        return {"method": "cvode", "relative_tolerance": self.tolerance(md), "max_step": self.maximum_step(start, stop)}


class StepFailed(Exception):
    """A call of the integration step failed: ``status`` and the FMI function (or the solver) named."""

    def __init__(self, call: str, status: int, detail: str = "") -> None:
        text = f"{call} failed: {detail}" if call == "CVode" else \
            f"{call} returned {status_name(status)}" + (f": {detail}" if detail else "")
        super().__init__(text)
        self.call, self.status, self.detail = call, status, detail


class _NoInputSignals:
    """fmpy's solvers apply input signals in their root function; the master sets the inputs itself."""

    def apply(self, time: float, **_) -> None:
        pass


class Integrator:
    """One Model Exchange instance's solver, time and event handling over the runs (:meth:`start` per run).

    ``model``: fmpy's FMU2Model or FMU3Model on the instance (its FMI calls raise fmpy's FMICallException);
    ``md``: the modelDescription."""

    def __init__(self, model, md, settings: IntegratorSettings) -> None:
        self.model, self.md, self.settings = model, md, settings
        self.fmi3 = md.fmiVersion == "3.0"
        self.solver = None
        self.time = math.nan
        self.next_event: Optional[float] = None
        self.ended_at: Optional[float] = None
        #: the FMU's mode: "initialization" (start values go in as they come), "continuous" (integrating),
        #: "event" (the master set a value at a communication point: the step begins with its event update)
        self.mode = "initialization"

    def before_set(self) -> None:
        """The master sets an input or a parameter: in continuous-time mode the FMU enters event mode first
        (FMI lets discrete inputs and tunable parameters change only there; every value set at a
        communication point is an input event, handled at the next step's start)."""
        if self.mode == "continuous":
            self.model.enterEventMode()
            self.mode = "event"

    # --- the run's start and events ---------------------------------------------------------------
    def start(self, start: float, stop: Optional[float]) -> None:
        """After exitInitializationMode (the FMU is in event mode): the discrete states, continuous-time
        mode, a new solver at ``start``."""
        self.time, self.ended_at, self.solver = start, None, None
        if self._update_discrete_states():
            raise StepFailed("the initial event update", ERROR, f"the FMU asked to end the simulation in "
                                                                f"{self._update_name()}")
        self.model.enterContinuousTimeMode()
        self.mode = "continuous"
        self.solver = self._make_solver(start, stop)

    def _update_name(self) -> str:
        return "fmi3UpdateDiscreteStates" if self.fmi3 else "fmi2NewDiscreteStates"

    def _update_discrete_states(self) -> bool:
        """Event mode's iteration until the FMU needs no more; True when it asks to end the simulation.
        Remembers the next time event."""
        update = self.model.updateDiscreteStates if self.fmi3 else self.model.newDiscreteStates
        needed, terminate = True, False
        while needed and not terminate:
            needed, terminate, _, _, defined, next_time = update()
        self.next_event = next_time if defined else None
        return terminate

    def _event(self, time: float) -> bool:
        """An event at ``time``: event mode (where the FMU is not in it already), the discrete states,
        continuous-time mode, the solver restarted.  True when the FMU asks to end the simulation."""
        if self.mode != "event":
            self.model.enterEventMode()
            self.mode = "event"
        if self._update_discrete_states():
            return True
        self.model.enterContinuousTimeMode()
        self.mode = "continuous"
        self.solver.reset(time)
        return False

    def _make_solver(self, start: float, stop: Optional[float]):
        md, model, settings = self.md, self.model, self.settings
        arguments = dict(nx=md.numberOfContinuousStates, nz=md.numberOfEventIndicators,
                         get_x=model.getContinuousStates, set_x=model.setContinuousStates,
                         get_dx=model.getContinuousStateDerivatives if self.fmi3 else model.getDerivatives,
                         get_z=model.getEventIndicators, input=_NoInputSignals())
        if settings.method == "euler":
            from fmpy.simulation import ForwardEuler
            return ForwardEuler(**arguments)
        return _checked_cvode()(get_nominals=model.getNominalsOfContinuousStates, set_time=model.setTime,
                                startTime=start, maxStep=settings.maximum_step(start, stop),
                                relativeTolerance=settings.tolerance(md), **arguments)

    # --- one communication step ---------------------------------------------------------------------
    def step(self, t: float, h: float) -> int:
        """Integrate over [t, t + h] (the master's doStep): OK, or TERMINATION_REQUESTED with ``ended_at``
        set.  A failed call raises :class:`StepFailed`."""
        target = t + h
        # times this near are one: a billionth of the step, and the rounding of times this large (a rule
        # relative to the time, as math.isclose's, would take whole steps as done at large times)
        self.close = 1e-9 * h + 4 * math.ulp(abs(target))
        if abs(self.time - t) > self.close:
            raise StepFailed("the integration step", ERROR, f"asked to start at t = {t!r} s, but the FMU is "
                                                            f"at {self.time!r} s")
        self.time = t  # the master's time (t0 + k h) and the FMU's sum of steps may differ in the last bits
        if self.mode == "event" and self._event(self.time):  # values set at this point
            return self._ended(self.time)
        if self.settings.method == "euler" and self.settings.step is not None \
                and h / self.settings.step > MAX_SUB_STEPS:
            raise StepFailed("the integration step", ERROR, f"euler step {self.settings.step!r} s makes "
                                                            f"{h / self.settings.step:.3g} sub-steps of a "
                                                            f"{h!r} s communication step (at most {MAX_SUB_STEPS:g})")
        while target - self.time > self.close:
            if self._integrate_to(self._next_stop(target)):
                return self._ended(self.time)
        return OK

    def _next_stop(self, target: float) -> float:
        """Where the solver goes next: the step's end, the next Euler sub-step, or the next time event."""
        stop = target
        if self.settings.method == "euler" and self.settings.step is not None:
            left = target - self.time
            pieces = max(1, math.ceil(left / self.settings.step - 1e-9))
            if pieces > 1:
                stop = self.time + left / pieces
        if self.next_event is not None and stop - self.next_event > self.close:
            stop = self.next_event
        return stop

    def _integrate_to(self, stop: float) -> bool:
        """One solver call to ``stop`` (or the state event before it) and the events there; True when the
        FMU asks to end the simulation."""
        time_event = self.next_event is not None and abs(stop - self.next_event) <= self.close
        try:
            state_event, _, self.time = self.solver.step(self.time, stop)
        except RuntimeError:  # CVode's own failure (too much work, a step too small)
            code, _, _, message = getattr(self.solver, "error_info", None) or (None, "", "", "")
            raise StepFailed("CVode", ERROR, f"{message} (CVode code {code}; it takes at most 500 internal steps "
                                             "per call: a larger max_step or a smaller communication step helps "
                                             "where that was the cause)") from None
        self.model.setTime(self.time)
        step_event = False
        if self.md.modelExchange.needsCompletedIntegratorStep:
            step_event, terminate = self.model.completedIntegratorStep()
            if terminate:
                return True
        if time_event or state_event or step_event:
            return self._event(self.time)
        return False

    def _ended(self, time: float) -> int:
        self.ended_at = time
        return TERMINATION_REQUESTED


_CHECKED_CVODE = None


def _checked_cvode():
    """fmpy's CVodeSolver whose callbacks report a failed FMI call to CVode (fmpy's return 0 whatever
    happened, and an exception inside a ctypes callback is only printed); made at first use, as fmpy's
    sundials module loads its libraries on import."""
    global _CHECKED_CVODE
    if _CHECKED_CVODE is None:
        from fmpy.sundials import CVodeSolver

        class CheckedCVode(CVodeSolver):
            failure: Optional[StepFailed] = None

            def _guarded(self, callback, *arguments) -> int:
                try:
                    return callback(self, *arguments)
                except FMICallException as err:
                    self.failure = StepFailed(err.function, err.status)
                    return -1  # unrecoverable: CVode returns at once

            def f(self, t, y, ydot, user_data):
                return self._guarded(CVodeSolver.f, t, y, ydot, user_data)

            def g(self, t, y, gout, user_data):
                return self._guarded(CVodeSolver.g, t, y, gout, user_data)

            def step(self, t, tNext):
                self.failure = None
                try:
                    return super().step(t, tNext)
                except RuntimeError:
                    if self.failure is not None:
                        raise self.failure from None
                    raise

        _CHECKED_CVODE = CheckedCVode
    return _CHECKED_CVODE


class ModelExchangeBinding:
    """The binding of a Model Exchange instance: the version's binding for gets, sets and the lifecycle, and
    the master's integration as its doStep (a Python function: such an instance runs the Python loop)."""

    def _integrating(self, model, md, settings: IntegratorSettings) -> None:
        self.integrator = Integrator(model, md, settings)
        self.failure: Optional[StepFailed] = None
        #: where a failure's description goes (the Slave logs it as the FMU's Error message)
        self.report: Callable[[str], None] = lambda text: None
        self._times: tuple[float, Optional[float]] = (0.0, None)
        self.names = {**self.names, "do_step": f"the master's {settings.method} integration step"}

    def setup_experiment(self, start: float, stop: Optional[float]) -> int:
        self._times = (start, stop)
        return super().setup_experiment(start, stop)

    def exit_initialization_mode(self) -> int:
        status = super().exit_initialization_mode()
        if status > WARNING:
            return status
        return self._guarded(self.integrator.start, *self._times) or status

    def _guarded(self, call, *arguments) -> int:
        """``call``'s status; a failed FMI call's status, kept in :attr:`failure` with its name."""
        self.failure = None
        try:
            return call(*arguments) or OK
        except FMICallException as err:
            self.failure = StepFailed(err.function, err.status)
        except StepFailed as err:
            self.failure = err
        self.report(str(self.failure))
        # any failure stops the run (a Discard here is no request to end it, as a doStep's would be)
        return max(self.failure.status, ERROR)

    def set(self, kind: str, vrs, values) -> int:
        return self._guarded(self.integrator.before_set) or super().set(kind, vrs, values)

    def loop_function(self, op: str, kind: Optional[str] = None, values: Optional[int] = None):
        if op == "set":
            setter, guarded, before = super().loop_function(op, kind, values), self._guarded, self.integrator.before_set

            def set_in_event_mode(*arguments) -> int:
                return guarded(before) or setter(*arguments)
            return set_in_event_mode
        if op != "do_step":
            return super().loop_function(op, kind, values)
        step, guarded = self.integrator.step, self._guarded
        # the Python loop passes t and h as ctypes doubles (programs.PythonLoop)
        return lambda component, t, h, flag: guarded(step, t.value, h.value)

    def c_function(self, op: str, kind: Optional[str] = None) -> Optional[int]:
        return None if op == "do_step" else super().c_function(op, kind)

    def termination(self) -> Optional[float]:
        return self.integrator.ended_at

    def reset(self) -> int:
        self.integrator.solver, self.integrator.mode = None, "initialization"
        return super().reset()


class Fmi2ModelExchange(ModelExchangeBinding, Fmi2Binding):
    names = FMI2_NAMES

    def __init__(self, dll, component, model, md, settings: IntegratorSettings) -> None:
        Fmi2Binding.__init__(self, dll, component)
        self._integrating(model, md, settings)


class Fmi3ModelExchange(ModelExchangeBinding, Fmi3Binding):
    names = FMI3_NAMES

    def __init__(self, dll, component, model, md, settings: IntegratorSettings) -> None:
        Fmi3Binding.__init__(self, dll, component)
        self._integrating(model, md, settings)


def model_exchange_binding(model, md, settings: IntegratorSettings) -> ModelExchangeBinding:
    """The binding of a Model Exchange instance (``model``: fmpy's FMU2Model or FMU3Model, instantiated)."""
    cls = Fmi3ModelExchange if md.fmiVersion == "3.0" else Fmi2ModelExchange
    return cls(model.dll, model.component, model, md, settings)
