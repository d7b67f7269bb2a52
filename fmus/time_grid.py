"""The communication grid, one rule for the master and the direct simulator.

Both step with an integer counter, t_k = start + k * step, the last point being the stop time exactly;
the horizon must hold a whole number of steps.  Generic (nothing robot-specific): the master's core may
import it (tests/master/test_layers.py), and ``fmus.model.closed_loop`` does.
"""
from __future__ import annotations

import math

EPSILON = 2.0 ** -52  # the double's machine epsilon
MAX_STEPS = 2 ** 53  # t_k = t0 + k h is exact while k is; beyond it a double cannot count the steps


def communication_steps(start: float, stop: float, step: float, names: tuple[str, str] = ("start", "stop"),
                        whole: bool = True) -> int:
    """The number n of communication steps of ``step`` [s] from ``start`` to ``stop`` [s].

    n * step may differ from stop - start only by the rounding of the two (a few units in the last place of
    the horizon, and 1e-9 of a step), and n is at most 2**53.  Raises ValueError otherwise, naming the
    arguments as ``names`` (start's, stop's) say.  ``whole=False`` (a variable step, whose first step need
    not divide the horizon): the steps of ``step`` it takes to reach the stop, the last one shorter.
    """
    start_name, stop_name = names
    for name, value in ((start_name, start), (stop_name, stop), ("step", step)):
        if not math.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value!r}")
    if step <= 0.0:
        raise ValueError(f"step must be > 0, got {step!r}")
    horizon = stop - start
    if horizon <= 0.0:
        raise ValueError(f"{stop_name} ({stop!r}) must be greater than {start_name} ({start!r})")
    ratio = horizon / step
    if not math.isfinite(ratio) or ratio > MAX_STEPS:
        raise ValueError(f"the horizon {horizon!r} s holds {ratio:.3g} steps of {step!r} s; at most 2**53 "
                         "can be counted exactly")
    if not whole:
        return max(1, math.ceil(ratio - 1e-9))
    steps = round(ratio)
    if steps < 1 or abs(steps * step - horizon) > 8.0 * EPSILON * horizon + 1e-9 * step:
        raise ValueError(f"the horizon {horizon!r} s is not a whole number of steps of {step!r} s")
    return steps


def point_at_or_after(start: float, step: float, steps: int, time: float) -> int:
    """The index k of the first communication point t_k = start + k * step at or after ``time`` [s] (a time
    within 1e-9 of a step before a point is taken as on it: 10.0 is point 10000 of a 1 ms grid, though
    0.001 * 10000 rounds otherwise); 0 for a time before the start, and ``steps`` + 1 for one after the stop
    (no point of the grid is)."""
    k = math.ceil((time - start) / step - 1e-9)
    return min(max(k, 0), steps + 1)
