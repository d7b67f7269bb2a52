"""Get/set FMU state covers all internal state (weights, integrator, machine): rollback is exact."""
import math

import pytest
from fmi_helpers import OK, LoggedSlave

from asmc_cosim.fmus.model.paper import paper_reference

CONTROLLER_INPUTS = ["x", "y", "theta", "v", "w", "x_r", "y_r", "theta_r", "v_r", "w_r", "vdot_r", "wdot_r"]


def _controller_step(slave, k, h=1e-3):
    t = k * h
    ref = paper_reference().evaluate(t)
    robot = (3.0 + math.sin(t), 4.0 - t, 0.3 * t, 1.0 + t, 0.1)
    slave.fmu.setReal([slave.vr[n] for n in CONTROLLER_INPUTS], [*robot, *ref])
    values = slave.fmu.getReal([slave.vr[n] for n in ("tau_l", "tau_r", "g_hat1", "g_hat2", "W_norm1", "V")])
    assert slave.status("doStep", t, h) == OK
    return values


def _plant_step(slave, k, h=1e-3):
    slave.set(tau_l=10 * math.sin(k * h), tau_r=5.0)
    assert slave.status("doStep", k * h, h) == OK
    return slave.get("x", "y", "theta", "v", "w", "tau_d_l")


def _reference_step(slave, k, h=1e-3):
    assert slave.status("doStep", k * h, h) == OK
    return slave.get("x_r", "y_r", "theta_r", "w_r", "wdot_r")


CASES = {
    "AsmcController": (_controller_step, {"seed": 3}),
    "RobotPlant": (_plant_step, {"tau_d_amp_l": 2.0, "tau_d_omega_l": 2.0, "v0": 1.0}),
    "ReferenceTrajectory": (_reference_step, {"trajectory": "figure_eight"}),
}


@pytest.fixture(params=list(CASES))
def case(request, fmu_paths):
    slave = LoggedSlave(fmu_paths[request.param])
    step, start = CASES[request.param]
    slave.initialize(**start)
    yield slave, step
    slave.close()


def test_get_state_run_set_state_rerun_is_bit_identical(case):
    slave, step = case
    for k in range(50):
        step(slave, k)
    state = slave.fmu.getFMUstate()
    first = [step(slave, 50 + k) for k in range(100)]
    slave.fmu.setFMUstate(state)
    second = [step(slave, 50 + k) for k in range(100)]
    slave.fmu.freeFMUstate(state)
    assert first == second
    assert first[0] != first[-1]  # the runs did move


def test_serialised_state_restores_in_a_fresh_instance(case, fmu_paths):
    slave, step = case
    for k in range(50):
        step(slave, k)
    state = slave.fmu.getFMUstate()
    blob = slave.fmu.serializeFMUstate(state)
    slave.fmu.freeFMUstate(state)
    first = [step(slave, 50 + k) for k in range(50)]
    other = LoggedSlave(fmu_paths[slave.md.coSimulation.modelIdentifier], instance_name="other")
    try:
        restored = other.fmu.deSerializeFMUstate(blob)
        other.fmu.setFMUstate(restored)
        other.fmu.freeFMUstate(restored)
        second = [step(other, 50 + k) for k in range(50)]
    finally:
        other.close()
    assert first == second


def test_state_includes_the_time_continuity_check(fmu_paths):
    slave = LoggedSlave(fmu_paths["RobotPlant"])
    try:
        slave.initialize()
        state = slave.fmu.getFMUstate()
        for k in range(10):
            _plant_step(slave, k)
        slave.fmu.setFMUstate(state)
        assert slave.status("doStep", 0.0, 1e-3) == OK  # time went back with the state
    finally:
        slave.close()


def test_state_includes_the_step_the_boundary_layer_widens_with(fmu_paths):
    """With gain_bound2 the layer of channel 2 is gain_bound2 h p2 at the last step h: a state saved after
    a 5 ms step gives, restored after a 1 ms step, the torques of the 5 ms layer."""
    slave = LoggedSlave(fmu_paths["AsmcController"])
    try:
        slave.initialize(algorithm="smc", phi_b=1e-4, gain_bound2=4.0)
        ref = paper_reference().evaluate(0.0)
        robot = (ref.x + 1e-3, ref.y, ref.theta + 1e-3, ref.v, ref.w)  # S inside both layers

        def torques():
            slave.fmu.setReal([slave.vr[n] for n in CONTROLLER_INPUTS], [*robot, *ref])
            return slave.get("tau_l", "tau_r")

        assert slave.status("doStep", 0.0, 5e-3) == OK
        saved, at_5ms = slave.fmu.getFMUstate(), torques()
        assert slave.status("doStep", 5e-3, 1e-3) == OK
        at_1ms = torques()
        slave.fmu.setFMUstate(saved)
        slave.fmu.freeFMUstate(saved)
        assert at_1ms != at_5ms and torques() == at_5ms
    finally:
        slave.close()
