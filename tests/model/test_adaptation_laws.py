"""The weight-update laws (issue 17, docs/control.md section 5): the paper's sigma-modification stays the
default and unchanged; the projection law meets the accuracy targets and the checks of its Lyapunov
argument (non-expansive projection, V decreasing outside the bound on the exact model, weights inside
their set, boundedness over 120 s under both disturbances and on the figure-eight)."""
import math

import numpy as np
import pytest

from asmc_cosim.fmus.model import ControllerParams, FigureEightReference, WaveletNetwork, WnnParams
from asmc_cosim.fmus.model import result_metrics, simulate
from asmc_cosim.fmus.model.paper import paper_controller, paper_plant, paper_reference
from asmc_cosim.fmus.model.robot import Disturbance, RobotParams, RobotPlant

#: The paper law's steady RMS position errors [m] before the laws existed, to the last digit (bit-identical
#: runs on this machine; the tolerance only allows another CPU's libm).
PAPER_LAW_STEADY_RMS = {"constant": 0.10307366424341953, "sinusoidal": 0.17546017045914888}
#: The issue's targets for the steady window [10, 20] s [m], and the chattering limit [N m/s].
TARGET_STEADY_RMS = {"constant": 0.02, "sinusoidal": 0.05}
CHATTER_LIMIT = 50.0


def steady(result, key="rms_position_error_steady_m", start=10.0):
    return result_metrics(result, start)[key]


def test_the_default_law_is_the_papers_sigma_modification_unchanged(paper_runs):
    assert ControllerParams().adaptation == "sigma" and WnnParams().adaptation == "sigma"
    for disturbance, expected in PAPER_LAW_STEADY_RMS.items():
        assert steady(paper_runs[disturbance, "asmc"]) == pytest.approx(expected, rel=1e-12, abs=0.0)


@pytest.fixture(scope="module")
def improved_runs():
    return {d: simulate(paper_plant(d), paper_controller("asmc-projection"), paper_reference(), 20.0, 1e-3)
            for d in ("constant", "sinusoidal")}


@pytest.mark.parametrize("disturbance", ["constant", "sinusoidal"])
def test_projection_tracks_to_the_targets_without_more_torque(paper_runs, improved_runs, disturbance):
    improved = result_metrics(improved_runs[disturbance], 10.0)
    paper = result_metrics(paper_runs[disturbance, "asmc"], 10.0)
    assert improved["rms_position_error_steady_m"] <= TARGET_STEADY_RMS[disturbance]
    assert improved["rms_position_error_steady_m"] < paper["rms_position_error_steady_m"] / 3.0
    assert improved["peak_torque_Nm"] <= paper["peak_torque_Nm"] * (1.0 + 1e-9)
    assert improved["torque_variation_rate_steady_Nm_per_s"] < CHATTER_LIMIT


def test_the_projection_never_moves_the_weights_away_from_any_point_of_its_set():
    """The step of the argument: for every theta* in the set, |P(x) - theta*| <= |x - theta*|."""
    params = WnnParams(adaptation="projection", weight_max=1.5, translation_max=2.0, dilation_max=4.0)
    net = WaveletNetwork(params)
    rng = np.random.default_rng(3)
    n, size = params.nodes, 4 * params.nodes
    for _ in range(200):
        outside = rng.normal(size=net.theta.shape) * 3.0
        net.theta[:] = outside
        net.project()
        projected = net.theta.copy()
        assert max(net.weight_norms()) <= params.weight_max * (1 + 1e-12)
        inside = net.theta.copy()
        inside[:, :n] = rng.normal(size=(2, n))
        inside[:, :n] *= rng.uniform(0, params.weight_max, size=(2, 1)) / np.linalg.norm(inside[:, :n], axis=1,
                                                                                         keepdims=True)
        inside[:, n:n + size] = rng.uniform(-2.0, 2.0, size=(2, size))
        inside[:, n + size:] = rng.uniform(params.dilation_min, 4.0, size=(2, size))
        for k in range(2):
            assert (np.linalg.norm(projected[k] - inside[k]) <= np.linalg.norm(outside[k] - inside[k]) + 1e-12)


def _exact_model_run(step: float, stop: float):
    """The paper's experiment on the exact model (plant = nominal model, no disturbance), invert_A law, the
    projection law with the paper's surface and gains (asmc-improved's envelope settings aside)."""
    exact = RobotParams(m=8.0, I=5.0)
    controller = paper_controller("asmc", adaptation="projection", invert_A=True)
    return simulate(paper_plant("none", params=exact), controller, paper_reference(), stop, step)


#: The bound on |S| [m/s, rad/s] outside which V must not increase: the Taylor remainder of the network
#: (which the adaptation cannot cancel) is of order |S| |W| |theta - theta0|; measured: the last increase
#: outside |S| = 0.1 is at |S| < 0.3.
S_BOUND = 0.3


def test_the_lyapunov_function_decreases_outside_the_bound_on_the_exact_model():
    """V = S.S/2 + sum |theta_k - theta_k0|^2 / (2 lambda_k) (the controller's V output; W* = 0 here).

    At 1 ms, V increases outside the bound only at the first sample, a sampling effect of order h^2:
    at h = 0.125 ms it is gone."""
    run = _exact_model_run(1e-3, 20.0)
    V, S = run["V"], np.hypot(run["S1"], run["S2"])
    increases = np.nonzero((np.diff(V) > 0.0) & (S[:-1] > S_BOUND))[0]
    assert list(increases) == [0]
    assert run["guard_count"][-1] == 0  # the |A22| guard never acted: the algebra of the argument is exact
    assert V[-1] < V[0] / 5.0
    fine = _exact_model_run(1.25e-4, 0.02)
    assert np.all(np.diff(fine["V"]) <= 0.0)


def test_the_weights_stay_inside_an_active_bound():
    """With |W_k| <= 2 (the unbounded law reaches 6.9), the bound acts and holds at every sample."""
    run = simulate(paper_plant("constant"), paper_controller("asmc-projection", weight_max=2.0), paper_reference(),
                   20.0, 1e-3)
    largest = max(run["W_norm1"].max(), run["W_norm2"].max())
    assert 2.0 * (1 - 1e-9) <= largest <= 2.0 * (1 + 1e-12)
    assert steady(run) < 0.05  # still converges, a little less closely (measured 0.023 m)


@pytest.fixture(scope="module")
def long_runs():
    """120 s of the paper's experiment under each disturbance, with the improved variant."""
    runs = {}
    for disturbance in ("constant", "sinusoidal"):
        controller = paper_controller("asmc-projection")
        runs[disturbance] = (simulate(paper_plant(disturbance), controller, paper_reference(), 120.0, 1e-3),
                             controller.network)
    return runs


#: Largest position error over [20, 120] s [m] (measured 0.0047 and 0.054) and RMS over [100, 120] s.
LONG_MAX_ERROR = {"constant": 0.02, "sinusoidal": 0.08}
LONG_LATE_RMS = {"constant": 0.005, "sinusoidal": 0.04}


@pytest.mark.parametrize("disturbance", ["constant", "sinusoidal"])
def test_every_signal_stays_bounded_over_120_seconds(long_runs, disturbance):
    run, network = long_runs[disturbance]
    params = network.params
    error = np.hypot(run["x"] - run["x_r"], run["y"] - run["y_r"])
    after_20, after_100 = run.time >= 20.0, run.time >= 100.0
    assert error[after_20].max() < LONG_MAX_ERROR[disturbance]
    assert math.sqrt(np.mean(error[after_100] ** 2)) < LONG_LATE_RMS[disturbance]
    # the error does not grow back (the paper law's does: 2 cm at 3 s, 11 cm at 12 s)
    late, earlier = error[after_100], error[(run.time >= 40.0) & (run.time < 60.0)]
    assert math.sqrt(np.mean(late ** 2)) <= 1.1 * math.sqrt(np.mean(earlier ** 2))
    # The weights stay in their set, and what moves them slows down: under the constant disturbance the
    # network takes the disturbance over from the switching term (g_hat1 -> -6.25 m/s^2, the disturbance's
    # f1; measured |W_1| 4.95 at 60 s, 5.26 at 120 s, 5.46 at 240 s, the error 0.42 cm, 0.17 cm, 0.03 cm);
    # without leakage they drift slowly inside it under the time-varying one: bounded by the set, not by
    # the law; docs/control.md says so (measured over [60, 120] s: |W_1| 4.53 -> 4.59).  At 0.35 per minute
    # at most, the set's boundary (weight_max = 20) is more than 40 minutes away; under the constant
    # disturbance each half minute moves them less than the one before.
    for norm in (run["W_norm1"], run["W_norm2"]):
        assert norm.max() <= params.weight_max * (1 + 1e-12)
        at = {t: norm[run.time >= t][0] for t in (60.0, 90.0)}
        assert norm[-1] - at[60.0] < 0.35
        if disturbance == "constant":
            assert norm[-1] - at[90.0] <= (at[90.0] - at[60.0]) + 1e-3
    assert np.abs(network.translations).max() <= params.translation_max
    assert params.dilation_min <= network.dilations.min() and network.dilations.max() <= params.dilation_max
    assert np.abs(run["S1"][after_20]).max() < 0.5 and np.abs(run["S2"][after_20]).max() < 0.5


def test_the_same_values_track_the_figure_eight_they_were_not_chosen_on():
    """scenarios/figure-eight.toml in the direct simulator: the paper law's steady error is 0.133 m."""
    plant = RobotPlant(params=RobotParams(), disturbance=Disturbance.paper_sinusoidal(),
                       initial_state=(6.0, 9.0, 0.0, 0.0, 0.0))
    run = simulate(plant, paper_controller("asmc-projection"), FigureEightReference(), 40.0, 1e-3)
    metrics = result_metrics(run, 20.0)
    assert metrics["rms_position_error_steady_m"] < 0.05  # measured 0.022
    assert metrics["torque_variation_rate_steady_Nm_per_s"] < CHATTER_LIMIT


@pytest.mark.parametrize("mass, inertia", [(6.0, 1.0), (18.0, 8.0)])
@pytest.mark.parametrize("disturbance", ["constant", "sinusoidal"])
def test_the_corners_of_the_shipped_mass_inertia_range_converge(mass, inertia, disturbance):
    """Corners of the mass-inertia sweeps (6-18 kg, 1-8 kg m^2), each no worse than the paper law's
    median over the sweep (0.102 m constant, 0.176 m sinusoidal at the paper's own robot)."""
    run = simulate(paper_plant(disturbance, params=RobotParams(m=mass, I=inertia)),
                   paper_controller("asmc-projection"), paper_reference(), 20.0, 1e-3)
    assert steady(run) < {"constant": 0.02, "sinusoidal": 0.05}[disturbance]


def test_bad_adaptation_parameters_are_named():
    with pytest.raises(ValueError, match="'adaptation' must be one of sigma, e-modification, projection"):
        ControllerParams(adaptation="leaky")
    with pytest.raises(ValueError, match="'translation_max' .* must be >= 'translation_range' .* 'projection'"):
        ControllerParams(adaptation="projection", translation_max=0.5)
    with pytest.raises(ValueError, match="'dilation_max' .* must be >= 'dilation_init' .* 'projection'"):
        ControllerParams(adaptation="projection", dilation_max=1.0)
    # the laws that never use the bounds accept every setting they accepted before the bounds existed
    for law in ("sigma", "e-modification"):
        ControllerParams(adaptation=law, translation_range=4.0, dilation_init=12.0)
    with pytest.raises(ValueError, match="'weight_max' must be > 0"):
        ControllerParams(weight_max=0.0)


def test_the_fair_baseline_takes_its_gains_from_chwas_condition_and_the_scenarios_carry_them():
    """Issue 36 item 3: smc-robust's switching gains are 1.2 x the bound of H0^-1 tau_d over the paper's
    two disturbances (f1 <= (0.5 + 2) or (2 + 2) N m / (r0 m0), f2 <= R0 (...) / (r0 I0)), and every scenario
    with the variant carries exactly them."""
    import tomllib
    from pathlib import Path
    from asmc_cosim.fmus.model.paper import ROBUST_GAINS
    assert ROBUST_GAINS == (12.0, 4.8)  # 1.2 x 4 N m / (0.05 m x 8 kg), 1.2 x 0.25 m x 4 N m / (0.05 m x 5 kg m^2)
    assert ROBUST_GAINS[0] > 6.25 > 2.5  # above the constant disturbance's f1, which the paper's p1 is below
    scenarios = Path(__file__).resolve().parents[2] / "scenarios"
    carrying = {}
    for path in sorted(scenarios.glob("*.toml")):
        variant = tomllib.loads(path.read_text()).get("variants", {}).get("smc-robust")
        if variant is not None:
            carrying[path.name] = (variant["controller.p1"], variant["controller.p2"])
    assert set(carrying) == {"paper-constant.toml", "paper-sinusoidal.toml", "paper-constant-fmi3.toml",
                             "mixed-fmi2-fmi3.toml", "figure-eight.toml", "payload.toml"}
    assert set(carrying.values()) == {ROBUST_GAINS}
