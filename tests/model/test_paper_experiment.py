"""The paper's experiment (spec section 9 and checks 6 and 9) through the direct simulator."""
import numpy as np
import pytest

from asmc_cosim.fmus.model import ControllerParams, result_metrics, simulate
from asmc_cosim.fmus.model.paper import paper_controller, paper_plant, paper_reference

RATIO_LIMIT = {"constant": 0.2, "sinusoidal": 0.5}
SMC_EXPECTED = {"constant": 1.9, "sinusoidal": 0.54}  # spec section 9, independent implementation


def steady_rms(result):
    return result_metrics(result)["rms_position_error_steady_m"]


@pytest.mark.parametrize("disturbance", ["constant", "sinusoidal"])
def test_asmc_beats_smc_as_the_paper_claims(paper_runs, disturbance):
    ratio = steady_rms(paper_runs[disturbance, "asmc"]) / steady_rms(paper_runs[disturbance, "smc"])
    assert ratio < RATIO_LIMIT[disturbance]


@pytest.mark.parametrize("disturbance", ["constant", "sinusoidal"])
def test_smc_error_matches_the_independent_implementation(paper_runs, disturbance):
    assert steady_rms(paper_runs[disturbance, "smc"]) == pytest.approx(SMC_EXPECTED[disturbance], rel=0.05)


def test_smc_settles_at_the_analytic_bias_under_the_constant_disturbance(paper_runs):
    """f = H0^-1 tau_d; in the v channel f1 = 6.25 > p1, so S1 -> -(f1 - p1)/q1 = -3.75."""
    params = ControllerParams()
    H0 = np.array(params.nominal_model().inertia_matrix())
    f1 = np.linalg.solve(H0, paper_plant("constant").disturbance.evaluate(0.0))[0]
    expected = -(f1 - params.p1) / params.q1
    assert expected == pytest.approx(-3.75)
    run = paper_runs["constant", "smc"]
    window = run.time >= 10.0
    assert run["S1"][window].mean() == pytest.approx(expected, rel=0.01)


@pytest.mark.parametrize("disturbance", ["constant", "sinusoidal"])
def test_paper_literal_learning_rate_is_indistinguishable_from_smc(paper_runs, disturbance):
    smc, literal, tuned = (steady_rms(paper_runs[disturbance, v]) for v in ("smc", "asmc-literal", "asmc"))
    assert abs(literal - smc) / smc < 0.05
    assert abs(tuned - smc) / smc > 0.5


def test_every_run_is_finite_with_bounded_smooth_torques(paper_runs):
    for key, run in paper_runs.items():
        assert run.completed
        for name, values in run.signals.items():
            assert np.all(np.isfinite(values)), (key, name)
        metrics = result_metrics(run)
        assert metrics["peak_torque_Nm"] < 300.0, key
        assert metrics["torque_variation_rate_steady_Nm_per_s"] < 50.0, key


def test_pure_sign_switching_chatters_for_the_same_accuracy(paper_runs):
    pure = simulate(paper_plant("constant"), paper_controller("smc", phi_b=0.0, eps_e=0.0, eps_t=0.0),
                    paper_reference(), 20.0, 1e-3)
    smooth = paper_runs["constant", "smc"]
    assert steady_rms(pure) == pytest.approx(steady_rms(smooth), rel=0.05)
    assert result_metrics(pure)["torque_variation_rate_steady_Nm_per_s"] > 1000.0
    assert result_metrics(smooth)["torque_variation_rate_steady_Nm_per_s"] < 10.0


def test_reruns_are_bit_identical(paper_runs):
    again = simulate(paper_plant("sinusoidal"), paper_controller("asmc"), paper_reference(), 20.0, 1e-3)
    for name, values in paper_runs["sinusoidal", "asmc"].signals.items():
        assert np.array_equal(values, again[name]), name
