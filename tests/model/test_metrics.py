"""Tracking metrics on signals with known answers."""
import math

import numpy as np
import pytest

from asmc_cosim.fmus.model import METRIC_DESCRIPTIONS, tracking_metrics


def _metrics(time, ex=0.0, ey=0.0, eth=0.0, tau_l=None, tau_r=None, **kw):
    zeros = np.zeros_like(time)
    tau_l = zeros if tau_l is None else tau_l
    tau_r = zeros if tau_r is None else tau_r
    return tracking_metrics(time, zeros + ex, zeros + ey, zeros + eth, zeros, zeros, zeros, tau_l, tau_r, **kw)


def test_constant_errors():
    t = np.linspace(0, 20, 2001)
    m = _metrics(t, ex=3.0, ey=4.0, eth=0.5)
    assert m["rms_position_error_m"] == pytest.approx(5.0)
    assert m["rms_position_error_steady_m"] == pytest.approx(5.0)
    assert m["final_position_error_m"] == pytest.approx(5.0)
    assert m["rms_heading_error_rad"] == pytest.approx(0.5)
    assert (m["steady_window_start_s"], m["steady_window_end_s"]) == (10.0, 20.0)
    assert math.isnan(m["settling_time_s"])
    assert set(m) == set(METRIC_DESCRIPTIONS)


def test_heading_error_is_wrapped():
    t = np.linspace(0, 1, 11)
    m = _metrics(t, eth=2 * math.pi + 0.1)
    assert m["final_heading_error_rad"] == pytest.approx(0.1)


def test_torque_rms_peak_and_variation_rate():
    t = np.linspace(0, 2, 20001)
    tau = 3.0 * np.sin(2 * np.pi * t)  # over [1, 2]: one period, total variation 4 * 3
    m = _metrics(t, tau_l=tau, tau_r=-tau)
    assert m["rms_torque_Nm"] == pytest.approx(3.0, rel=1e-3)  # sqrt(mean(2 * 9 sin^2)) = 3
    assert m["peak_torque_Nm"] == pytest.approx(3.0, rel=1e-6)
    assert m["torque_variation_rate_steady_Nm_per_s"] == pytest.approx(2 * 12.0, rel=1e-6)


def test_torque_reversals_count_sign_changes_per_second_of_the_steady_window():
    t = np.linspace(0, 2, 20001)
    tau = 3.0 * np.sin(2 * np.pi * 5 * t + 0.1)  # over [1, 2]: 10 sign changes per wheel
    m = _metrics(t, tau_l=tau, tau_r=np.where(t > 1.5, -1.0, 1.0))  # one reversal of the right wheel
    assert m["torque_reversals_steady_per_s"] == pytest.approx(11.0)
    from asmc_cosim.fmus.model.metrics import sign_reversals
    assert sign_reversals(np.array([1.0, 0.0, -2.0, 0.0, 0.0, -1.0, 3.0])) == 2  # a zero between is no reversal
    assert _metrics(t, tau_l=np.full_like(t, 2.0), tau_r=np.zeros_like(t))["torque_reversals_steady_per_s"] == 0.0


def test_settling_time_of_an_exponential_decay():
    t = np.linspace(0, 10, 100001)
    m = _metrics(t, ex=np.exp(-t), settle_tolerance=0.2)
    assert m["settling_time_s"] == pytest.approx(math.log(5.0), abs=1e-4)
    assert _metrics(t, ex=0.01)["settling_time_s"] == 0.0


def test_custom_steady_window_and_bad_inputs():
    t = np.linspace(0, 20, 201)
    m = _metrics(t, ex=np.where(t < 15, 1.0, 0.0), steady_start=15.0)
    assert m["rms_position_error_steady_m"] == 0.0
    with pytest.raises(ValueError, match="steady_start"):
        _metrics(t, steady_start=25.0)
    with pytest.raises(ValueError, match="increasing"):
        _metrics(np.array([0.0, 1.0, 1.0]))
