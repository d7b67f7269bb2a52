"""Issue 36 item 6: the network's estimate against the true uncertainty, from the plant's own outputs.

The RobotPlant FMU outputs its mean accelerations over the last step (``vdot_mean``, ``wdot_mean``); the true
uncertainty in the controller's channels is what the robot did beyond what the controller's nominal model
expected of the torque: Delta = zdot - H0^-1 (tau - F0).  Checked against the plant's equations of motion
(independent of the FMU: with d = 0 and no friction the acceleration over a step is that of the held torque),
and drawn in the run's figure."""
import math
from pathlib import Path

import numpy as np
import pytest

from asmc_cosim.orchestrator.analysis.uncertainty import learned_against_truth
from asmc_cosim.orchestrator.api import run_scenario
from asmc_cosim.orchestrator.scenario import configure
from asmc_cosim.orchestrator.scenario_files import load_scenario

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
ACTUAL = {"m": 15.0, "I": 1.5}                      # the plant's [kg, kg m^2]; the controller's nominal: 8, 5
R_WHEEL, HALF_TRACK, M0, I0 = 0.05, 0.25, 8.0, 5.0  # m, m, kg, kg m^2


@pytest.fixture(scope="module")
def run():
    overrides = {f"plant.{name}": value for name, value in ACTUAL.items()}
    scenario = configure(load_scenario(SCENARIOS / "paper-sinusoidal.toml"), "asmc-improved",
                         {tuple(k.split(".")): v for k, v in overrides.items()}, stop=2.0)
    result = run_scenario(SCENARIOS / "paper-sinusoidal.toml", "asmc-improved", overrides, stop=2.0, plots=False)
    return scenario, result


def test_the_true_uncertainty_is_the_plants_acceleration_beyond_the_nominal_models(run):
    scenario, result = run
    learned = learned_against_truth(scenario, result.signals)
    s = result.signals
    tau_l, tau_r = s["controller.tau_l"], s["controller.tau_r"]
    net_l, net_r = tau_l - s["plant.tau_d_l"], tau_r - s["plant.tau_d_r"]  # no torque limit in this scenario
    # the plant's equations of motion (d = 0, no friction), and the nominal model's of the commanded torque
    actual = ((net_l + net_r) / (R_WHEEL * ACTUAL["m"]), HALF_TRACK * (net_r - net_l) / (R_WHEEL * ACTUAL["I"]))
    nominal = ((tau_l + tau_r) / (R_WHEEL * M0), HALF_TRACK * (tau_r - tau_l) / (R_WHEEL * I0))
    for (label, (estimate, truth)), a, n, g_hat in zip(learned.items(), actual, nominal, ("g_hat1", "g_hat2")):
        assert np.array_equal(estimate, s[f"controller.{g_hat}"])
        assert math.isnan(truth[-1])  # the last sample starts no step
        # tau_d is the sinusoid's: it varies over a step, so the step's mean acceleration is that of its mean
        disturbance_drift = np.abs(np.diff(s["plant.tau_d_l"])) + np.abs(np.diff(s["plant.tau_d_r"]))
        scale = 1.0 / (R_WHEEL * min(ACTUAL.values()))
        np.testing.assert_array_less(np.abs(truth[:-1] - (a - n)[:-1]), scale * disturbance_drift + 1e-9)
        assert np.ptp(truth[:-1]) > 1.0  # mass and inertia mismatch: an uncertainty that moves with the torque


def test_a_run_figure_draws_the_estimate_against_the_truth_per_channel(run, tmp_path, monkeypatch):
    from asmc_cosim.orchestrator.analysis import plots
    drawn = []
    monkeypatch.setattr(plots, "save_figure", lambda fig, stem, formats=("png",): drawn.append(fig) or [])
    scenario, result = run
    plots.run_figures(result.time, result.signals, scenario.analysis["tracking"], tmp_path / "figure",
                      learned=learned_against_truth(scenario, result.signals))
    panels = [ax for ax in drawn[0].axes if ax.get_title().startswith("learned vs true")]
    assert [ax.get_ylabel() for ax in panels] == ["channel 1 (forward) [m/s²]", "channel 2 (turn) [rad/s²]"]
    for ax in panels:
        assert [line.get_label() for line in ax.lines] == ["true uncertainty (plant)", "network estimate g_hat"]


def test_nothing_is_drawn_where_the_plants_accelerations_are_not_recorded(run):
    scenario, result = run
    signals = {k: v for k, v in result.signals.items() if k != "plant.wdot_mean"}
    assert learned_against_truth(scenario, signals) is None
