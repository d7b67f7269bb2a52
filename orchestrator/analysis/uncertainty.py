"""What the controller's networks learn, against the uncertainty they are meant to learn.

The ASMC controller computes torques with its nominal model, tau = H0 a + F0(z), for the acceleration
a = r - g_hat it asks of the robot (control spec section 7): g_hat is its estimate of what the robot will do
beyond the nominal model, Delta = zdot - H0^-1 (tau - F0(z)).  The plant knows what it did: its outputs
``vdot_mean``, ``wdot_mean`` are its mean accelerations over the last step, with the torque held.  So the
true Delta over the step from t_k is zdot_mean(t_k+1) - H0^-1 (tau_k - F0(z_k)), with the nominal model
the controller's own parameters (m0, I0, r0, R0, d0).

Robot-specific (like tracking.py): the plant is the component of ``[analysis.tracking] x``, the controller
that of ``tau_l``.  Nothing is computed (None) where a signal is not recorded or the controller has no
nominal model (a controller from another tool).
"""
from __future__ import annotations

from typing import Mapping, Optional

import numpy as np

from asmc_cosim.fmus.model.robot import RobotParams

from ..scenario import Scenario
from .captions import number_start_value

#: The controller's nominal model: its parameter of each RobotParams field.
NOMINAL = {"m": "m0", "I": "I0", "r": "r0", "R": "R0", "d": "d0"}
#: Per channel: the plant's mean acceleration, the controller's estimate, the label (units) of the panel.
CHANNELS = (("vdot_mean", "g_hat1", "channel 1 (forward) [m/s²]"),
            ("wdot_mean", "g_hat2", "channel 2 (turn) [rad/s²]"))


def nominal_model(scenario: Scenario) -> Optional[RobotParams]:
    """The controller's nominal model from its parameters (as set, else as declared), or None."""
    tracking = scenario.analysis.get("tracking") or {}
    controller = str(tracking.get("tau_l", "")).split(".", 1)[0]
    values = {field: number_start_value(scenario, controller, name) for field, name in NOMINAL.items()}
    if any(value is None for value in values.values()):
        return None
    try:
        return RobotParams(**values)
    except ValueError:  # a value RobotParams refuses: not a nominal model of this robot
        return None


def true_uncertainty(signals: Mapping[str, np.ndarray], tracking: Mapping, nominal: RobotParams
                     ) -> Optional[dict[str, tuple[np.ndarray, np.ndarray]]]:
    """Per channel label: (g_hat, Delta) at the samples, Delta over the step that starts there (NaN at the last
    sample, which starts no step); None where a signal is not recorded."""
    plant = tracking["x"].split(".", 1)[0]
    controller = tracking["tau_l"].split(".", 1)[0]
    names = [f"{plant}.v", f"{plant}.w", tracking["tau_l"], tracking["tau_r"]]
    names += [n for mean, g_hat, _ in CHANNELS for n in (f"{plant}.{mean}", f"{controller}.{g_hat}")]
    if not all(name in signals for name in names):
        return None
    v, w = signals[f"{plant}.v"], signals[f"{plant}.w"]
    (h11, h12), (h21, h22) = nominal.inertia_matrix()
    f_l, f_r = nominal.velocity_terms(v, w)
    tau_l, tau_r = signals[tracking["tau_l"]] - f_l, signals[tracking["tau_r"]] - f_r
    det = h11 * h22 - h12 * h21
    expected = ((h22 * tau_l - h12 * tau_r) / det, (-h21 * tau_l + h11 * tau_r) / det)  # H0^-1 (tau - F0)
    learned = {}
    for (mean, g_hat, label), nominal_acceleration in zip(CHANNELS, expected):
        truth = np.full(len(v), np.nan)
        truth[:-1] = signals[f"{plant}.{mean}"][1:] - nominal_acceleration[:-1]
        learned[label] = (signals[f"{controller}.{g_hat}"], truth)
    return learned


def learned_against_truth(scenario: Scenario, signals: Mapping[str, np.ndarray]
                          ) -> Optional[dict[str, tuple[np.ndarray, np.ndarray]]]:
    """:func:`true_uncertainty` for a run of ``scenario``, with the controller's nominal model; None where
    the scenario has no tracking table, the controller no nominal model, or a signal is not recorded."""
    tracking = scenario.analysis.get("tracking")
    nominal = nominal_model(scenario) if tracking else None
    return true_uncertainty(signals, tracking, nominal) if nominal is not None else None
