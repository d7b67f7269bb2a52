"""Tracking metrics of a recorded run, from the scenario's [analysis.tracking] mapping."""
from __future__ import annotations

from typing import Mapping, Optional

from asmc_cosim.fmus.model.metrics import tracking_metrics

from .tracking import TRACKING_SIGNALS


def tracking_metrics_of(time, signals: Mapping, tracking: Optional[Mapping]) -> Optional[dict[str, float]]:
    """Metrics of :func:`fmus.model.metrics.tracking_metrics` (flat keys, SI units), or None without a mapping.

    A ``steady_start`` outside the run (a run shortened with ``--stop``) falls
    back to the default steady window, the second half of the run.
    """
    if not tracking or len(time) < 2:
        return None
    columns = [signals[tracking[name]] for name in TRACKING_SIGNALS]
    return tracking_metrics(time, *columns, steady_start=steady_window_start(time, tracking))


def steady_window_start(time, tracking: Mapping) -> float:
    """Start of the steady window [s]: the scenario's steady_start when it lies inside the run, else the
    run's midpoint (the window is then the second half of the run)."""
    steady_start = tracking.get("steady_start")
    if steady_start is not None and time[0] <= steady_start < time[-1]:
        return float(steady_start)
    return 0.5 * (float(time[0]) + float(time[-1]))
