"""The robot's metrics tables as the commands print them: one row per variant (or case), the tracking
metrics of :data:`TABLE_METRICS`, a row for a run that did not complete, and the note on a steady window
that is not the scenario's."""
from __future__ import annotations

import sys

#: Metrics shown in tables (all are written to metrics.json).
TABLE_METRICS = ("rms_position_error_steady_m", "final_position_error_m", "rms_heading_error_steady_rad",
                 "peak_torque_Nm", "torque_variation_rate_steady_Nm_per_s")


class FailedRow(str):
    """A table row for a variant that did not complete: its reason."""


def print_table(rows: dict[str, dict], first: str = "variant") -> None:
    width = max([16, len(first) + 1, *(len(label) + 1 for label in rows)])
    header = f"{first:<{width}}" + "".join(f" {m:>24}" for m in TABLE_METRICS)
    print(header)
    print("-" * len(header))
    for label, metrics in rows.items():
        if metrics is None:
            print(f"{label:<{width}} (no [analysis.tracking] in the scenario)")
            continue
        if isinstance(metrics, FailedRow):
            first_line = metrics.splitlines()[0] if metrics else ""
            print(f"{label:<{width}} did not complete: {first_line[:100]}{'...' if len(first_line) > 100 else ''}")
            continue
        cells = "".join(f" {metrics[m]:>24.4g}" if metrics[m] is not None else f" {'n/a':>24}" for m in TABLE_METRICS)
        print(f"{label:<{width}}{cells}")


def steady_window_note(scenario, metrics: dict) -> None:
    """Say so when the steady window is not the scenario's (a --stop before its steady_start)."""
    wanted = (scenario.analysis.get("tracking") or {}).get("steady_start")
    start = metrics.get("steady_window_start_s") if metrics else None
    if wanted is not None and start is not None and start != wanted:
        print(f"note: the metrics' steady window is [{start:g}, {metrics['steady_window_end_s']:g}] s, the second "
              f"half of this run: the scenario's steady_start = {wanted:g} s is not inside it", file=sys.stderr)
