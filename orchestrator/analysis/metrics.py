"""Tracking metrics of a recorded run, from the scenario's [analysis.tracking] mapping."""
from __future__ import annotations

from typing import Mapping, Optional

from fmus.model.metrics import tracking_metrics

from ..scenario import TRACKING_SIGNALS


def tracking_metrics_of(time, signals: Mapping, tracking: Optional[Mapping]) -> Optional[dict[str, float]]:
    """Metrics of :func:`fmus.model.metrics.tracking_metrics` (flat keys, SI units), or None without a mapping."""
    if not tracking or len(time) < 2:
        return None
    columns = [signals[tracking[name]] for name in TRACKING_SIGNALS]
    return tracking_metrics(time, *columns, steady_start=tracking.get("steady_start"))
