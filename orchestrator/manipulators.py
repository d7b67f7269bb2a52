"""Scenario manipulators: what changes FMU inputs during a run besides the connections.

Today one: the scenario's CSV input signals (``[inputs.NAME]``), sampled once at every
communication point and set before the exchange, each type through its own setter (a String or Binary
only when its value changes).
"""
from __future__ import annotations

import ctypes

import numpy as np

from .fmi import KINDS, NUMERIC_KINDS, WARNING
from .fmu import FmuError, Slave
from .scenario import TEXT_TYPES, Scenario


class InputFeeds:
    """The scenario's CSV input signals, sampled once at every communication point (interpolated or held,
    see :class:`~.scenario.InputSignals`) and set by the raw setter of each type."""

    def __init__(self, scenario: Scenario, slaves: dict[str, Slave], t0: float, h: float, n: int,
                 stop: float) -> None:
        self.feeds = []
        self.texts: list = []  # String and Binary inputs: (slave, kind, value reference, values, times)
        self._last_texts: list = []
        if not scenario.inputs:
            return
        times = t0 + h * np.arange(n + 1)
        times[-1] = stop
        for signals in scenario.inputs:
            for kind in NUMERIC_KINDS:
                chosen, values = signals.sampled(times, kind)
                targets = [signals.targets[j] for j in chosen]
                for comp in dict.fromkeys(t.component for t in targets):
                    cols = [i for i, t in enumerate(targets) if t.component == comp]
                    matrix = np.ascontiguousarray(values[:, cols], dtype=KINDS[kind].dtype)
                    raw = slaves[comp].raw
                    vrs = (ctypes.c_uint * len(cols))(*[slaves[comp].vr[targets[i].variable] for i in cols])
                    self.feeds.append((raw.loop_function("set", kind), ctypes.c_void_p(raw.component), vrs,
                                       ctypes.c_size_t(len(cols)), matrix, matrix.ctypes.data, matrix.strides[0],
                                       comp, times, raw.value_function_name("Set", kind)))
            for kind in TEXT_TYPES:  # one value at a time through the binding, when it changes
                chosen, values = signals.sampled(times, kind)
                for i, j in enumerate(chosen):
                    target = signals.targets[j]
                    slave = slaves[target.component]
                    self.texts.append((slave, kind, slave.vr[target.variable], values[:, i], times))
        self._last_texts: list = [None] * len(self.texts)

    def __bool__(self) -> bool:
        return bool(self.feeds or self.texts)

    def apply(self, k: int) -> None:
        for set_, comp, vrs, n, matrix, base, stride, name, times, call in self.feeds:
            status = set_(comp, vrs, n, ctypes.c_void_p(base + k * stride))
            if status:
                raise FmuError(name, f"{call} (input signals)", status, float(times[k]), "")
        for i, (slave, kind, vr, values, times) in enumerate(self.texts):
            if values[k] != self._last_texts[i]:
                status = slave.raw.set(kind, [vr], [values[k]])
                if status > WARNING:
                    raise FmuError(slave.name, f"{slave.raw.value_function_name('Set', kind)} (input signals)",
                                   status, float(times[k]), "")
                self._last_texts[i] = values[k]
