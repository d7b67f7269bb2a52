"""Real-time pacing of the step loop (``run --realtime [FACTOR]``), for hardware-in-the-loop and controller tests.

Communication point k is due at ``origin + k h / factor`` of the wall clock (absolute deadlines, so
sleeps never accumulate error).  The loop sleeps only what is left of each step; a step whose work
ends after its deadline is an overrun.  Pacing never changes a value: a paced run is bit-identical
to an unpaced one.
"""
from __future__ import annotations

import time

import numpy as np


class RealTimePacer:
    """Sleeps to each communication point's deadline and keeps the lateness of every point.

    ``factor``: 1 is real time, 2 twice as fast as real time.  ``h`` [s] is the communication step.
    """

    def __init__(self, factor: float, h: float, steps: int) -> None:
        if not factor > 0.0:
            raise ValueError(f"real-time factor must be > 0, got {factor!r}")
        self.factor, self.interval = factor, h / factor  # wall seconds per step
        self.lateness = np.zeros(steps)  # s past each point's deadline when the loop went on (>= 0)
        self.overruns = 0                # points whose step work ended after the deadline
        self.origin = 0.0
        self.slept = 0.0                 # s of wall time spent sleeping
        self.steps_paced = 0

    def start(self) -> None:
        """The wall-clock origin: communication point 0 is now."""
        self.origin = time.monotonic()

    def wait(self, k: int) -> None:
        """Until communication point ``k`` (>= 1) is due; note how late the loop goes on."""
        deadline = self.origin + k * self.interval
        now = time.monotonic()
        if now < deadline:
            time.sleep(deadline - now)
            woke = time.monotonic()
            self.slept += woke - now
            now = woke
        else:
            self.overruns += 1
        self.lateness[k - 1] = max(now - deadline, 0.0)
        self.steps_paced = k

    def summary(self, simulated_s: float) -> dict:
        """The figures the metadata and the end-of-run line report (times in seconds)."""
        late = self.lateness[:self.steps_paced]
        wall = time.monotonic() - self.origin
        return {"factor": self.factor, "steps_paced": int(self.steps_paced), "overruns": int(self.overruns),
                "worst_lateness_s": float(late.max()) if late.size else 0.0,
                "median_lateness_s": float(np.median(late)) if late.size else 0.0,
                "p99_lateness_s": float(np.percentile(late, 99)) if late.size else 0.0,
                "achieved_factor": simulated_s / wall if wall > 0 else float("nan")}


def describe(summary: dict) -> str:
    """One line for the end of a run."""
    return (f"real time x{summary['factor']:g}: achieved x{summary['achieved_factor']:.3f}; "
            f"{summary['overruns']} of {summary['steps_paced']} steps late "
            f"(worst {summary['worst_lateness_s'] * 1e3:.2f} ms, median lateness "
            f"{summary['median_lateness_s'] * 1e3:.3f} ms)")
