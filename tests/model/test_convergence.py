"""Exact-model convergence and Lyapunov decrease (check 5), step-size convergence, boundedness (check 8)."""
import math

import numpy as np
import pytest

from asmc_cosim.fmus.model import RobotParams, simulate
from asmc_cosim.fmus.model.paper import paper_controller, paper_plant, paper_reference

EXACT = RobotParams(m=8.0, I=5.0)  # the plant equals the controller's nominal model


@pytest.mark.parametrize("invert_A", [False, True], ids=["paper-law", "invert-A-law"])
def test_exact_model_without_disturbance_converges(invert_A):
    run = simulate(paper_plant("none", params=EXACT), paper_controller("smc", invert_A=invert_A),
                   paper_reference(), 20.0, 1e-3)
    after = run.time >= 5.0
    assert np.hypot(run["S1"], run["S2"])[after].max() < 1e-6
    position_lyapunov = 0.5 * (run["rho_e"] ** 2 + run["phi_e"] ** 2)
    assert np.diff(position_lyapunov[after]).max() <= 1e-15  # non-increasing up to round-off
    assert run["position_error"][-1] < 1e-6


def test_asmc_on_the_exact_model_stays_in_a_small_neighbourhood():
    """Adaptation without uncertainty: uniformly ultimately bounded, not asymptotic."""
    run = simulate(paper_plant("none", params=EXACT), paper_controller("asmc"), paper_reference(), 20.0, 1e-3)
    after = run.time >= 5.0
    assert np.hypot(run["S1"], run["S2"])[after].max() < 0.1
    assert run["position_error"][-1] < 5e-3


def test_sampled_closed_loop_converges_at_first_order_in_the_step():
    """Zero-order hold: the trajectory differences halve as the sampling step halves."""
    steps = [4e-3, 2e-3, 1e-3, 0.5e-3]
    grids = []
    for h in steps:
        run = simulate(paper_plant("constant"), paper_controller("smc"), paper_reference(), 4.0, h)
        every = round(4e-3 / h)
        grids.append(np.column_stack([run["x"][::every], run["y"][::every]]))
    diffs = [np.abs(grids[i] - grids[i + 1]).max() for i in range(len(grids) - 1)]
    ratios = [diffs[i] / diffs[i + 1] for i in range(len(diffs) - 1)]
    assert all(1.6 < r < 2.4 for r in ratios), (diffs, ratios)
    assert math.log2(ratios[-1]) == pytest.approx(1.0, abs=0.1)


@pytest.mark.slow
@pytest.mark.parametrize("disturbance", ["constant", "sinusoidal"])
def test_asmc_weights_stay_bounded_over_45_seconds(disturbance):
    controller = paper_controller("asmc")
    run = simulate(paper_plant(disturbance), controller, paper_reference(), 45.0, 1e-3)
    t = run.time
    net = controller.network
    assert net.all_finite()
    assert net.dilations.min() >= net.params.dilation_min
    for norm in ("W_norm1", "W_norm2"):
        early = run[norm][(t >= 15) & (t < 30)].max()
        late = run[norm][t >= 30].max()
        assert late <= 1.5 * early, norm
    assert np.all(np.isfinite(run["V"]))
