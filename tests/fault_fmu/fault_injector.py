"""FaultInjector: passes two Reals through (y = u) and misbehaves on demand.

A plain pythonfmu slave on purpose (not the project's guarded base): it
behaves like any third-party pythonfmu FMU, so a Python exception becomes
fmi2Fatal.  From ``fault_time`` [s] on, doStep does what ``mode`` says
(and with ``ASMC_TEST_SLOW_START_S`` set, the first instantiation in a process sleeps that long):

    0 nothing   1 log an Error and return Discard (a refused step)   2 raise an exception
    3 output NaN   4 output +Inf   5 hang (sleep forever)   6 os._exit(3)   7 segfault
    8 log a Warning and go on   9 slow: 50 ms of wall time per step
    10 return False silently, which pythonfmu 0.7.0 reports as Discard with fmi2Terminated true:
       the FMU ends the simulation
"""
import ctypes
import math
import os
import time

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Status

_GLOBALS_PINS = [globals()] * (1 << 17)  # pythonfmu 0.7.0 over-releases this dict (docs/fmi.md)

#: A file that mode 5 creates as it starts to hang (when this environment variable names one).
HANG_MARKER_ENV = "ASMC_TEST_HANG_MARKER"
#: Seconds the first instantiation in a process sleeps (when this environment variable is set): a slow
#: start-up.  Only the first: pythonfmu's fmi2Reset makes the Python object again.
SLOW_START_ENV = "ASMC_TEST_SLOW_START_S"
_STARTED = []

MODES = {"none": 0, "discard": 1, "raise": 2, "nan": 3, "inf": 4, "hang": 5, "exit": 6, "segfault": 7,
         "warning": 8, "slow": 9, "end": 10}


class FaultInjector(Fmi2Slave):
    author = "asmc-cosim tests"
    description = "Pass-through that fails on demand (tests only)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        if not _STARTED:
            _STARTED.append(True)
            time.sleep(float(os.environ.get(SLOW_START_ENV, "0")))
        self.u1 = 0.0
        self.u2 = 0.0
        self.mode = 0
        self.fault_time = 0.0
        self._bad = None
        self.register_variable(Real("u1", causality=Fmi2Causality.input))
        self.register_variable(Real("u2", causality=Fmi2Causality.input))
        self.register_variable(Real("y1", causality=Fmi2Causality.output, getter=self._y1))
        self.register_variable(Real("y2", causality=Fmi2Causality.output, getter=self._y2))
        self.register_variable(Integer("mode", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.fixed))
        self.register_variable(Real("fault_time", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.fixed))

    def _y1(self):
        return self._bad if self._bad is not None else self.u1

    def _y2(self):
        return self.u2

    def do_step(self, current_time, step_size):
        if self.mode == 0 or current_time < self.fault_time - 1e-12:
            return True
        if self.mode == 1:
            self.log(f"step refused at t = {current_time}", status=Fmi2Status.error)
            return False
        if self.mode == 10:
            return False
        if self.mode == 2:
            raise RuntimeError(f"injected fault at t = {current_time}")
        if self.mode == 3:
            self._bad = math.nan
        elif self.mode == 4:
            self._bad = math.inf
        elif self.mode == 5:
            marker = os.environ.get(HANG_MARKER_ENV)
            if marker:  # tells a test that the hang has begun, whatever the machine's load
                open(marker, "w").close()
            while True:
                time.sleep(1.0)
        elif self.mode == 6:
            os._exit(3)
        elif self.mode == 7:
            ctypes.string_at(0)
        elif self.mode == 8:
            self.log(f"injected warning at t = {current_time}", status=Fmi2Status.warning)
        elif self.mode == 9:
            time.sleep(0.05)
        return True
