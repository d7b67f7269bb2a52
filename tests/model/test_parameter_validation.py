"""Bad parameters raise ValueError naming the parameter; a diverging run reports where it stopped."""
import math

import numpy as np
import pytest

from asmc_cosim.fmus.model import (ArcReference, ControllerParams, Disturbance, FigureEightReference, PlantOptions, RobotParams,
                        RobotPlant, SimulationDiverged, WnnParams, simulate, step_count)
from asmc_cosim.fmus.model.paper import paper_controller, paper_plant, paper_reference


@pytest.mark.parametrize("factory, name", [
    (lambda: RobotParams(m=-1.0), "'m'"),
    (lambda: RobotParams(I=0.0), "'I'"),
    (lambda: RobotParams(r=-0.05), "'r'"),
    (lambda: RobotParams(R=0.0), "'R'"),
    (lambda: RobotParams(m=math.nan), "'m'"),
    (lambda: RobotParams(d=math.inf), "'d'"),
    (lambda: RobotParams(m="heavy"), "'m'"),
    (lambda: Disturbance(constant=(0.5, math.nan)), "disturbance.constant[1]"),
    (lambda: Disturbance(amplitude=(1.0,)), "disturbance.amplitude"),
    (lambda: PlantOptions(torque_limit=-3.0), "torque_limit"),
    (lambda: PlantOptions(wheel_friction=-0.1), "wheel_friction"),
    (lambda: PlantOptions(max_internal_step=0.0), "max_internal_step"),
    (lambda: RobotPlant(initial_state=(0, 0, math.nan, 0, 0)), "initial_state.theta"),
    (lambda: RobotPlant(initial_state=(0, 0, 0)), "initial_state"),
    (lambda: ControllerParams(nodes=0), "'nodes'"),
    (lambda: ControllerParams(nodes=2.5), "'nodes'"),
    (lambda: ControllerParams(m0=-8.0), "'m0'"),
    (lambda: ControllerParams(R0=0.0), "'R0'"),
    (lambda: ControllerParams(k1=math.nan), "'k1'"),
    (lambda: ControllerParams(q1=-1.0), "'q1'"),
    (lambda: ControllerParams(phi_b=math.inf), "'phi_b'"),
    (lambda: ControllerParams(algorithm="pid"), "'algorithm'"),
    (lambda: ControllerParams(lambda1=-0.1), "'lambda1'"),
    (lambda: ControllerParams(seed=-1), "'seed'"),
    (lambda: ControllerParams(dilation_min=3.0), "'dilation_init'"),
    (lambda: WnnParams(input_scale=(1.0, 2.0)), "input_scale"),
    (lambda: ArcReference(v=math.nan), "'v'"),
    (lambda: FigureEightReference(omega=0.0), "'omega'"),
])
def test_bad_parameter_raises_value_error_naming_it(factory, name):
    with pytest.raises(ValueError, match=name.replace("[", r"\[").replace("]", r"\]")):
        factory()


def test_k0_not_above_one_warns_that_the_proof_needs_it():
    with pytest.warns(UserWarning, match="k0"):
        ControllerParams(k0=1.0)


@pytest.mark.parametrize("t_start, t_stop, step, message", [
    (0.0, 1.0, 0.0, "step must be > 0"),
    (0.0, 1.0, -1e-3, "step must be > 0"),
    (0.0, 1.0, math.nan, "step must be finite"),
    (1.0, 1.0, 1e-3, "greater than t_start"),
    (2.0, 1.0, 1e-3, "greater than t_start"),
    (0.0, 1.0, 0.3, "whole number of steps"),
])
def test_bad_horizon_is_rejected(t_start, t_stop, step, message):
    with pytest.raises(ValueError, match=message):
        step_count(t_start, t_stop, step)


def test_horizon_counts_steps_exactly():
    assert step_count(0.0, 20.0, 1e-3) == 20000
    assert step_count(0.1, 0.7, 0.1) == 6


def test_a_diverging_run_stops_at_the_first_non_finite_value_and_keeps_the_rest():
    # A plant 100 times lighter than the nominal model: the sampled loop is unstable.
    plant = paper_plant("constant", params=RobotParams(m=0.08, I=0.05))
    with pytest.raises(SimulationDiverged) as info, np.errstate(all="ignore"):
        simulate(plant, paper_controller("smc"), paper_reference(), 20.0, 1e-3)
    err = info.value
    assert "diverged at t =" in str(err) and repr(err.signal) in str(err)
    assert err.time == pytest.approx(err.step * 1e-3)
    assert err.time < 20.0
    partial = err.partial
    assert not partial.completed and len(partial.time) == err.step
    assert all(np.all(np.isfinite(v)) for v in partial.signals.values())


def test_a_diverging_asmc_run_reports_and_keeps_finite_weights():
    """The WNN refuses a non-finite update; the run still stops at the first non-finite sample."""
    plant = paper_plant("sinusoidal", params=RobotParams(m=0.08, I=0.05))
    controller = paper_controller("asmc")
    with pytest.raises(SimulationDiverged) as info, np.errstate(all="ignore"):  # the overflow is the point
        simulate(plant, controller, paper_reference(), 20.0, 1e-3)
    assert info.value.time < 20.0 and not info.value.partial.completed
    assert all(np.all(np.isfinite(v)) for v in info.value.partial.signals.values())
    assert controller.network.all_finite()
