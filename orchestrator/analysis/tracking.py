"""The robot's ``[analysis.tracking]`` table: which recorded signals are the pose, the reference and the torques.

The master carries the table without reading it; the scenario front ends
check it here (every signal named, recorded, the steady window inside the run).
"""
from __future__ import annotations

import math
from typing import Any, Callable, Mapping

from ..scenario import Scenario, ScenarioError

TRACKING_SIGNALS = ("x", "y", "theta", "x_r", "y_r", "theta_r", "tau_l", "tau_r")
ANALYSES = ("tracking",)


def check_analysis(analysis: Mapping[str, Any], scenario: Scenario, at: Callable[..., str],
                   window: bool = True) -> None:
    """Raise :class:`ScenarioError` for an unknown analysis or a tracking table that does not fit the scenario.

    ``at(*needles)`` gives the location ("file:line") of the first needle found.
    ``window``: also require steady_start inside the run (a scenario file's own
    table; a package exported from a shortened run keeps the original value,
    and the metrics then use the default window, as after ``--stop``).
    """
    unknown = set(analysis) - set(ANALYSES)
    if unknown:
        raise ScenarioError(f"{at('[analysis')}: unknown analysis {sorted(unknown)[0]!r} (known: tracking)")
    tracking = analysis.get("tracking")
    if tracking is None:
        return
    if not isinstance(tracking, Mapping):
        raise ScenarioError(f"{at('tracking')}: [analysis] tracking must be a table ([analysis.tracking] with "
                            f"{', '.join(TRACKING_SIGNALS)}), not {tracking!r}")
    missing = [s for s in TRACKING_SIGNALS if s not in tracking]
    if missing:
        raise ScenarioError(f"{at('[analysis.tracking]')}: [analysis.tracking] needs {', '.join(missing)}")
    for signal in TRACKING_SIGNALS:
        text = tracking[signal]
        what = f"[analysis.tracking] {signal}"
        if not isinstance(text, str) or "." not in text:
            raise ScenarioError(f"{at(str(text))}: {what} {text!r} must be \"component.variable\"")
        comp, var = text.split(".", 1)
        if comp not in scenario.components:
            raise ScenarioError(f"{at(text)}: {what} {text!r}: unknown component {comp!r} "
                                f"(components: {', '.join(scenario.components)})")
        if (comp, var) not in scenario.record:
            raise ScenarioError(f"{at(text)}: {what} = {text!r} is not recorded; add it to record")
    if "steady_start" in tracking:
        value, exp = tracking["steady_start"], scenario.experiment
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ScenarioError(f"{at('steady_start =', 'steady_start')}: [analysis.tracking] steady_start must be "
                                f"a finite number, got {value!r}")
        if window and not exp.start <= value < exp.stop:
            raise ScenarioError(f"{at('steady_start')}: [analysis.tracking] steady_start = {value!r} must lie "
                                f"in [start, stop) = [{exp.start!r}, {exp.stop!r})")
