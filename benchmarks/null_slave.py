"""NullSlave: a pythonfmu slave that does nothing (16 Real inputs, 16 Real outputs, an empty do_step).

Built by the benchmarks to measure the floor: what pythonfmu's C++ layer and ctypes cost per call when
the Python side does no work at all.  ``get_real`` returns a list made once and ``set_real`` ignores its
values, so a call costs pythonfmu's conversions of the values and one Python method call, no more.
Our FMUs cannot be cheaper than this per call with the same number of values.
"""
from pythonfmu import Fmi2Causality, Fmi2Slave, Real

_GLOBALS_PINS = [globals()] * (1 << 17)  # pythonfmu 0.7.0 over-releases this dict (docs/fmi.md)

SIZE = 16  # inputs u0..u15, outputs y0..y15


class NullSlave(Fmi2Slave):
    author = "asmc-cosim benchmarks"
    description = "Does nothing: the floor of a pythonfmu FMU's per-call cost"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._outputs = [0.0] * SIZE
        for i in range(SIZE):
            setattr(self, f"u{i}", 0.0)
            setattr(self, f"y{i}", 0.0)
            self.register_variable(Real(f"u{i}", causality=Fmi2Causality.input))
        for i in range(SIZE):
            self.register_variable(Real(f"y{i}", causality=Fmi2Causality.output))

    def get_real(self, vrs):
        return self._outputs  # pythonfmu reads the first len(vrs) items

    def set_real(self, vrs, values):
        pass

    def do_step(self, current_time, step_size):
        return True
