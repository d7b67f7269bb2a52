"""Tracking metrics from recorded time series (SI units; key names carry the unit).

Position error e_p = hypot(x - x_r, y - y_r) [m]; heading error wrapped to
(-pi, pi] [rad].  The steady window is [steady_start, end of run]; by default
it starts half-way (for the paper's 20 s run: [10, 20] s).
"""
from __future__ import annotations

import math

import numpy as np

#: Metric keys and what they mean (documented in README and docs/control.md).
METRIC_DESCRIPTIONS = {
    "rms_position_error_m": "RMS Euclidean position error over the whole run",
    "rms_position_error_steady_m": "RMS Euclidean position error over the steady window",
    "max_position_error_steady_m": "largest position error in the steady window",
    "final_position_error_m": "position error at the last sample",
    "rms_heading_error_rad": "RMS wrapped heading error over the whole run",
    "rms_heading_error_steady_rad": "RMS wrapped heading error over the steady window",
    "final_heading_error_rad": "wrapped heading error at the last sample",
    "rms_torque_Nm": "RMS of the torque vector norm sqrt(tau_l^2 + tau_r^2)",
    "peak_torque_Nm": "largest |tau_l| or |tau_r|",
    "torque_variation_rate_steady_Nm_per_s": "chattering index: total variation of tau_l plus tau_r "
                                            "over the steady window, divided by its length",
    "torque_reversals_steady_per_s": "chattering count: sign reversals of tau_l plus tau_r per second over "
                                     "the steady window (a zero between two signs is no reversal)",
    "settling_time_s": "first time after which the position error stays below the tolerance (NaN if never)",
    "steady_window_start_s": "start of the steady window",
    "steady_window_end_s": "end of the steady window",
}


def wrapped(angle: np.ndarray) -> np.ndarray:
    """Angles wrapped to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(angle, dtype=float), 2.0 * np.pi)


def sign_reversals(values: np.ndarray) -> int:
    """How often ``values`` changes sign (exact zeros skipped: +, 0, - is one reversal)."""
    signs = np.sign(values)
    signs = signs[signs != 0]
    return int(np.count_nonzero(signs[1:] != signs[:-1]))


def _rms(values: np.ndarray) -> float:
    """Root mean square.  Where the squares overflow (values near 1e308) it is taken again scaled by the
    largest magnitude, without a warning: the same number wherever the plain formula holds."""
    if not len(values):
        return math.nan
    with np.errstate(over="ignore"):
        plain = float(np.sqrt(np.mean(np.square(values))))
    if math.isfinite(plain) or not np.all(np.isfinite(values)):
        return plain
    scale = float(np.max(np.abs(values)))
    return scale * float(np.sqrt(np.mean(np.square(values / scale))))


def tracking_metrics(time, x, y, theta, x_r, y_r, theta_r, tau_l, tau_r,
                     steady_start: float | None = None, settle_tolerance: float = 0.2) -> dict[str, float]:
    """Every metric of :data:`METRIC_DESCRIPTIONS` from the sampled signals.

    Args:
        time: sample times [s], increasing.
        x, y, theta, x_r, y_r, theta_r: robot and reference poses [m, rad].
        tau_l, tau_r: commanded torques [N m].
        steady_start: start of the steady window [s]; default the run's midpoint.
        settle_tolerance: position error bound of the settling time [m], default 0.2.
    """
    time = np.asarray(time, dtype=float)
    if time.ndim != 1 or len(time) < 2:
        raise ValueError("metrics need at least two samples")
    if not np.all(np.diff(time) > 0):
        raise ValueError("metrics need strictly increasing sample times")
    pos_err = np.hypot(np.asarray(x) - x_r, np.asarray(y) - y_r)
    head_err = wrapped(np.asarray(theta) - theta_r)
    tau_l, tau_r = np.asarray(tau_l, dtype=float), np.asarray(tau_r, dtype=float)
    t_end = float(time[-1])
    start = 0.5 * (time[0] + t_end) if steady_start is None else float(steady_start)
    if not time[0] <= start < t_end:
        raise ValueError(f"steady_start {start!r} s must lie in [{time[0]!r}, {t_end!r}) s")
    steady = time >= start - 1e-12
    outside = np.nonzero(pos_err >= settle_tolerance)[0]
    if len(outside) == 0:
        settling = float(time[0])
    elif outside[-1] == len(time) - 1:
        settling = math.nan
    else:
        settling = float(time[outside[-1] + 1])
    window = t_end - float(time[steady][0])
    variation = float(np.abs(np.diff(tau_l[steady])).sum() + np.abs(np.diff(tau_r[steady])).sum())
    reversals = sign_reversals(tau_l[steady]) + sign_reversals(tau_r[steady])
    return {
        "rms_position_error_m": _rms(pos_err),
        "rms_position_error_steady_m": _rms(pos_err[steady]),
        "max_position_error_steady_m": float(pos_err[steady].max()),
        "final_position_error_m": float(pos_err[-1]),
        "rms_heading_error_rad": _rms(head_err),
        "rms_heading_error_steady_rad": _rms(head_err[steady]),
        "final_heading_error_rad": float(head_err[-1]),
        "rms_torque_Nm": _rms(np.hypot(tau_l, tau_r)),
        "peak_torque_Nm": float(max(np.abs(tau_l).max(), np.abs(tau_r).max())),
        "torque_variation_rate_steady_Nm_per_s": variation / window if window > 0 else math.nan,
        "torque_reversals_steady_per_s": reversals / window if window > 0 else math.nan,
        "settling_time_s": settling,
        "steady_window_start_s": float(time[steady][0]),
        "steady_window_end_s": t_end,
    }


def result_metrics(result, steady_start: float | None = None, settle_tolerance: float = 0.2) -> dict[str, float]:
    """:func:`tracking_metrics` of anything indexable by signal name (a ClosedLoopResult, a dict of arrays)."""
    return tracking_metrics(result["time"], result["x"], result["y"], result["theta"],
                            result["x_r"], result["y_r"], result["theta_r"],
                            result["tau_l"], result["tau_r"], steady_start, settle_tolerance)
