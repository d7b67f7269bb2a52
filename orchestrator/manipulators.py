"""Scenario manipulators: what changes FMU inputs during a run besides the connections.

Today one: the scenario's CSV input signals (``[inputs.NAME]``), sampled once at every
communication point and set before the exchange.
"""
from __future__ import annotations

import ctypes

import numpy as np

from .fmu import FmuError, Slave
from .scenario import Scenario


class InputFeeds:
    """The scenario's CSV input signals, sampled once at every communication point and set by raw setReal."""

    def __init__(self, scenario: Scenario, slaves: dict[str, Slave], t0: float, h: float, n: int,
                 stop: float) -> None:
        self.feeds = []
        if not scenario.inputs:
            return
        times = t0 + h * np.arange(n + 1)
        times[-1] = stop
        for signals in scenario.inputs:
            values = signals.sampled(times)
            for comp in dict.fromkeys(c for _, c, _ in signals.targets):
                cols = [j for j, (_, c, _) in enumerate(signals.targets) if c == comp]
                matrix = np.ascontiguousarray(values[:, cols])
                raw = slaves[comp].raw
                vrs = (ctypes.c_uint * len(cols))(*[slaves[comp].vr[signals.targets[j][2]] for j in cols])
                self.feeds.append((raw.set_real, ctypes.c_void_p(raw.component), vrs, len(cols), matrix,
                                   matrix.ctypes.data, matrix.strides[0], comp, times))

    def __bool__(self) -> bool:
        return bool(self.feeds)

    def apply(self, k: int) -> None:
        for set_, comp, vrs, n, matrix, base, stride, name, times in self.feeds:
            status = set_(comp, vrs, n, ctypes.c_void_p(base + k * stride))
            if status:
                raise FmuError(name, "fmi2SetReal (input signals)", status, float(times[k]), "")
