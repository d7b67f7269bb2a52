"""NullSlave: a pythonfmu slave that does nothing (y = u on get, an empty do_step).

Built by bench_fmi_overhead.py to measure the floor: what pythonfmu's C++ layer and ctypes cost per
call when the Python side does no work at all.  Our FMUs cannot be cheaper than this per call.
"""
from pythonfmu import Fmi2Causality, Fmi2Slave, Real

_GLOBALS_PINS = [globals()] * (1 << 17)  # pythonfmu 0.7.0 over-releases this dict (docs/fmi.md)


class NullSlave(Fmi2Slave):
    author = "asmc-cosim benchmarks"
    description = "Does nothing: the floor of a pythonfmu FMU's per-call cost"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 0.0
        self.y = 0.0
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        return True
