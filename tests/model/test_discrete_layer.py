"""Issue 36: the boundary layer that widens with the step (``gain_bound1``, ``gain_bound2``).

A sampled switching term is a discrete loop: inside the layer one step moves S_i by h b_i p_i / layer
times S_i, with b_i the plant's true over nominal input gain.  Above 2 the sign of S_i (and of the torque)
flips at every step: chattering that a finer step does not show.  The layer max(phi_b, gain_bound_i h p_i)
keeps that factor at b_i / gain_bound_i."""
import math

import numpy as np
import pytest

from asmc_cosim.fmus.model import simulate
from asmc_cosim.fmus.model.control import ControllerParams, TrackingController
from asmc_cosim.fmus.model.paper import IMPROVED, paper_controller, paper_reference
from asmc_cosim.fmus.model.reference import ArcReference
from asmc_cosim.fmus.model.robot import Disturbance, PlantOptions, RobotParams, RobotPlant


def _reversals_per_s(run, after: float = 10.0) -> float:
    """Torque sign reversals per second after ``after`` [s], the more reversing wheel."""
    steady = run.time >= after
    span = run.time[-1] - after
    return max(int(np.sum(np.diff(np.sign(run[name][steady])) != 0)) for name in ("tau_l", "tau_r")) / span


def _low_inertia_run(step: float, **overrides):
    """An envelope case (the map's case 81 of benchmarks/envelope_assumptions.py): I = 1.33 kg m^2, a
    quarter of the nominal 5, so channel 2's input gain is about four times the nominal one."""
    plant = RobotPlant(params=RobotParams(m=8.86, I=1.33),
                       disturbance=Disturbance(amplitude=(1.27, 1.01), omega=(3.59, 3.59), phase=(0.0, -0.5 * math.pi)),
                       options=PlantOptions(torque_limit=20.0), initial_state=(0.449, 1.066, 2.569, 0.0, 0.0))
    return simulate(plant, paper_controller("asmc-improved", **overrides), ArcReference(v=9.55, w=-0.191), 20.0, step)


def test_a_coarse_step_chatters_with_the_fixed_layer_and_not_with_the_widened_one():
    fixed = _low_inertia_run(5e-3, gain_bound1=0.0, gain_bound2=0.0)
    assert _reversals_per_s(fixed) > 150.0  # a sign flip at nearly every one of the 200 steps a second
    widened = _low_inertia_run(5e-3)
    assert _reversals_per_s(widened) < 5.0
    error = widened["position_error"][widened.time >= 10.0]
    assert math.sqrt(np.mean(error ** 2)) < 0.05


def test_the_layer_is_phi_b_until_a_step_is_taken_then_gain_bound_h_p():
    controller = TrackingController(ControllerParams(algorithm="smc", phi_b=1e-4, gain_bound1=4.0, gain_bound2=4.0))
    ref = paper_reference().evaluate(0.0)
    robot = (ref.x + 1e-3, ref.y, ref.theta + 1e-3, ref.v, ref.w)
    first = controller.compute(*robot, *ref)
    narrow = TrackingController(ControllerParams(algorithm="smc", phi_b=1e-4)).compute(*robot, *ref)
    assert (first.tau_l, first.tau_r) == (narrow.tau_l, narrow.tau_r)  # no step taken: phi_b
    assert controller.advance(first, 5e-3)
    # p1 = p2 = 2.5: both layers 4 x 5 ms x 2.5 = 0.05, the layer of a controller with phi_b = 0.05
    wide = TrackingController(ControllerParams(algorithm="smc", phi_b=0.05)).compute(*robot, *ref)
    widened = controller.compute(*robot, *ref)
    assert (widened.tau_l, widened.tau_r) != (first.tau_l, first.tau_r)
    assert widened.tau_l == pytest.approx(wide.tau_l, rel=1e-12) and widened.tau_r == pytest.approx(wide.tau_r, rel=1e-12)
    controller.reset()
    assert controller.last_step == 0.0


@pytest.mark.parametrize("step", [1e-3])
def test_at_the_maps_step_the_shipped_gain_bounds_leave_the_layer_at_phi_b(step):
    """At 1 ms gain_bound_i h p_i is below phi_b in both channels: the 1 ms map is the law without them."""
    params = ControllerParams(**IMPROVED)
    assert params.gain_bound1 * step * params.p1 < params.phi_b
    assert params.gain_bound2 * step * params.p2 < params.phi_b
