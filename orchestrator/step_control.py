"""A variable communication step with error control and rollback (``[experiment] step_control``).

At each accepted point t the master saves every FMU's state (fmi2GetFMUstate / fmi3GetFMUState) and makes
the step H twice: as two steps of H / 2 (with the exchange at t + H / 2 between them), then, after restoring
the state, as one step of H.  The outputs each way reads at t + H (the exchange's gets, no set) differ by
the local error of the coupling, which holds each input over a step (first order: O(H^2) per step), so

    err = max_i |y_i(H) - y_i(H/2, H/2)| / max(1, |y_i(H/2, H/2)|)

over every exchanged Real output without direct feedthrough (or the ``outputs`` named: an output that is a
mean over the last step, say, differs between the two ways by design).  With err <= tolerance the single step of H is kept (the FMUs are there
already): the result is what the fixed step H gives, which the loose-tolerance test relies on.  Otherwise
the state is restored and H shrinks.  Either way the next H is H min(2, max(0.2, 0.9 sqrt(tolerance / err)))
within [min, max], and the last step ends on the stop time exactly.  A step refused at the minimum stops the
run (exit 1) naming the time, the error and the output it is largest at.

Each attempt costs three doSteps per FMU and a state save and restore: the variable step pays where a fixed
step small enough for the worst moment would be small everywhere.  The results hold the points taken (the
time column); the metadata's ``step_control`` counts the steps accepted and refused and gives the smallest
and largest step taken.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np


@dataclass(frozen=True)
class StepControlSettings:
    """``tolerance`` on the error estimate above (relative to max(1, |y|)); ``min`` and ``max`` [s]: the
    bounds of the communication step (the experiment's ``step`` is the first one); ``outputs``: the
    "component.variable" outputs compared (each one a connection's source), default every exchanged Real
    output without direct feedthrough."""

    tolerance: float
    min: float
    max: float
    outputs: tuple[str, ...] = ()

    def problem(self, step: float) -> Optional[str]:
        """What is wrong with these settings for a first step of ``step`` [s] (as ``[experiment]`` keys), or None."""
        for name in ("tolerance", "min", "max"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value <= 0:
                return f"step_control {name} must be a finite number > 0, got {value!r}"
        if self.tolerance >= 1:
            return f"step_control tolerance must be below 1, got {self.tolerance!r}"
        if not self.min <= step <= self.max:
            return f"step_control needs min <= step <= max (step {step!r} s is the first step), got min " \
                   f"{self.min!r} and max {self.max!r}"
        return None

    def described(self) -> dict:
        return {"tolerance": self.tolerance, "min": self.min, "max": self.max, "outputs": list(self.outputs) or None}


class StepRefused(RuntimeError):
    """The error estimate exceeds the tolerance at the minimum step: the run stops there."""


class StepSizer:
    """The step size: the error of each attempt, acceptance, the next size, and the counts."""

    SAFETY, SHRINK, GROW = 0.9, 0.2, 2.0

    def __init__(self, settings: StepControlSettings, first: float, names: list[str]) -> None:
        self.settings, self.step, self.names = settings, first, names
        self.accepted = self.refused = 0
        self.smallest, self.largest = math.inf, 0.0

    def error(self, single: np.ndarray, halves: np.ndarray) -> tuple[float, int]:
        """The error estimate and the output it is largest at."""
        if not len(single):
            return 0.0, -1
        scaled = np.abs(single - halves) / np.maximum(1.0, np.abs(halves))
        scaled = np.where(np.isfinite(scaled), scaled, math.inf)
        worst = int(np.argmax(scaled))
        return float(scaled[worst]), worst

    def judge(self, t: float, taken: float, error: float, worst: int) -> bool:
        """Whether the step ``taken`` from ``t`` is kept; sets the next step.  Raises StepRefused at the minimum."""
        settings = self.settings
        ok = error <= settings.tolerance
        factor = self.GROW if error == 0 else min(self.GROW, max(self.SHRINK, self.SAFETY *
                                                                     math.sqrt(settings.tolerance / error)))
        if ok:
            self.accepted += 1
            self.smallest, self.largest = min(self.smallest, taken), max(self.largest, taken)
        elif taken <= settings.min * (1 + 1e-12):
            self.refused += 1
            raise StepRefused(f"step control: the error estimate {error:.3g} exceeds the tolerance "
                              f"{settings.tolerance:g} at the minimum step {settings.min:g} s from t = {t:.9g} s "
                              f"(largest at {self.names[worst] if worst >= 0 else '?'}); the run stops at this step")
        else:
            self.refused += 1
        self.step = min(settings.max, max(settings.min, taken * factor))
        return ok

    def next_step(self, t: float, stop: float) -> float:
        """The step from ``t``: the current size, ending on ``stop`` exactly (a remainder below 1e-9 of a step
        is taken with the step before)."""
        left = stop - t
        return left if left <= self.step * (1 + 1e-9) else self.step

    def described(self) -> dict:
        return {**self.settings.described(), "accepted": self.accepted, "refused": self.refused,
                "smallest_step": self.smallest if self.accepted else None,
                "largest_step": self.largest if self.accepted else None}
