"""Issue 16 item 2: the fast paths of the guarded slave and of the step loop keep every guard.

The slave remembers a get's value references once checked and a set of Real inputs with its bounds;
the step loop calls C functions without argument conversion.  Each guard must still fire after the
fast path has served the same call shape, through a real FMU (fmpy) and through the master.
"""
import math

import numpy as np
import pytest
from fmi_helpers import DISCARD, ERROR, OK, LoggedSlave

INPUTS = ["x", "y", "theta", "v", "w", "x_r", "y_r", "theta_r", "v_r", "w_r", "vdot_r", "wdot_r"]
VALID = [3.0, 4.0, 0.3, 1.0, 0.1, 1.0, 2.0, 0.2, 5.0, -0.1, 0.0, 0.0]


@pytest.fixture
def controller(fmu_paths):
    slave = LoggedSlave(fmu_paths["AsmcController"])
    slave.initialize()
    yield slave
    slave.close()


def _set(slave, names, values):
    return slave.status("setReal", [slave.vr[n] for n in names], values)


def _prime(slave):
    """The call shapes of the step loop, served by the fast paths."""
    for _ in range(3):
        assert _set(slave, INPUTS, VALID) == OK
        slave.get("tau_l", "tau_r")
        assert slave.status("doStep", slave.time, 1e-3) == OK
        slave.time += 1e-3


@pytest.fixture
def primed(controller):
    controller.time = 0.0
    _prime(controller)
    return controller


@pytest.mark.parametrize("bad, why", [(math.nan, "is not finite"), (math.inf, "is not finite"),
                                      (-math.inf, "is not finite"), (2e6, "above the declared max"),
                                      (-2e6, "below the declared min")])
def test_a_bad_value_in_a_set_the_fast_path_served_is_refused_and_blocks_do_step(primed, bad, why):
    values = list(VALID)
    values[3] = bad
    assert _set(primed, INPUTS, values) == ERROR
    assert why in primed.errors()[-1] and "'v'" in primed.errors()[-1]
    assert primed.status("doStep", primed.time, 1e-3) == DISCARD  # refused until a valid value is set
    assert "invalid input values" in primed.errors()[-1]
    assert _set(primed, INPUTS, VALID) == OK  # a valid value clears it
    assert primed.status("doStep", primed.time, 1e-3) == OK


def test_a_set_the_fast_path_refuses_is_decided_value_by_value(primed):
    values = [7.0] + VALID[1:3] + [math.nan] + VALID[4:]
    assert _set(primed, INPUTS, values) == ERROR
    assert primed.get("x") == [7.0]  # a valid value of the same call is applied, as the guarded path does
    assert primed.get("v") == [VALID[3]]  # the refused one is not
    assert len(primed.errors()) == 1 and "'v'" in primed.errors()[0]


@pytest.mark.parametrize("kind", ["output", "fixed parameter"])
def test_an_output_or_a_fixed_parameter_in_a_set_of_the_same_length_is_refused(primed, kind):
    other = "tau_l" if kind == "output" else next(
        v.name for v in primed.md.modelVariables
        if v.causality == "parameter" and v.variability == "fixed" and v.type == "Real")
    assert _set(primed, INPUTS[:-1] + [other], VALID) == ERROR
    assert ("is an output" if kind == "output" else "is a fixed parameter") in primed.errors()[-1]


def test_a_get_of_an_unknown_reference_after_a_served_get_is_refused(primed):
    assert primed.status("getReal", [primed.vr["tau_l"], 999]) == ERROR
    assert "value reference 999" in primed.errors()[-1]
    assert primed.status("doStep", primed.time, 1e-3) == DISCARD  # the refusal latched the Error state


def test_a_get_of_another_type_after_a_served_get_is_refused(primed):
    assert primed.status("getReal", [primed.vr["guard_count"]]) == ERROR
    assert "not a Real variable" in primed.errors()[-1]


def test_a_set_with_a_repeated_reference_takes_the_guarded_path_last_value_wins(primed):
    vr = primed.vr["v"]
    assert primed.status("setReal", [vr, vr], [1.0, 2.0]) == OK
    assert primed.status("setReal", [vr, vr], [1.0, math.nan]) == ERROR


def test_a_set_in_the_error_state_after_a_served_set_is_refused(primed):
    assert primed.status("getReal", [999]) == ERROR  # latches Error
    assert _set(primed, INPUTS, VALID) == ERROR
    assert "no variable can be set in this state" in primed.errors()[-1]


def test_a_get_of_other_references_after_a_served_get_returns_those_in_the_order_asked(primed):
    names = ["tau_r", "S1", "tau_l"]  # not contiguous, not ascending: picked one by one
    first = primed.get(*names)
    assert primed.get("tau_l", "tau_r") == [first[2], first[0]]
    assert primed.get(*names) == first and primed.get("S1") == [first[1]]


def test_a_get_of_no_value_is_ok_before_and_after_a_served_get(primed):
    assert primed.status("getReal", []) == OK
    assert primed.status("getReal", [primed.vr["tau_l"]]) == OK and primed.status("getReal", []) == OK
    assert primed.fmu.getReal([]) == [] and primed.errors() == []


def _python_controller(tmp_path, slave_class=None):
    """A controller slave made in this process, as a Python host makes one, in StepComplete."""
    from asmc_cosim.fmus.asmc_controller_fmu import AsmcControllerSlave
    slave = (slave_class or AsmcControllerSlave)(instance_name="controller", resources=str(tmp_path), visible=False)
    slave.setup_experiment(0.0, None)
    slave.enter_initialization_mode()
    slave.exit_initialization_mode()
    return slave


def test_a_get_of_a_reference_that_is_not_an_int_is_refused_before_any_get_was_served(tmp_path):
    slave = _python_controller(tmp_path)
    assert slave.get_real([None]) == [math.nan] and slave._state == "Error"
    assert "value reference None is not a Real variable" in slave._get_log_queue()[-1].msg


def test_an_integer_output_given_a_non_finite_value_by_its_adapter_is_never_published(tmp_path):
    from asmc_cosim.fmus.asmc_controller_fmu import AsmcControllerSlave

    class Broken(AsmcControllerSlave):
        def compute_outputs(self):
            return (*super().compute_outputs()[:-1], math.inf)  # guard_count, an Integer

    slave = _python_controller(tmp_path, Broken)
    with pytest.raises(ArithmeticError, match="output 'guard_count' is not finite"):
        slave.get_integer([slave.vr["guard_count"]])


@pytest.mark.parametrize("time, gap, taken", [(0.5, 0.9e-12, True), (0.5, 1.1e-12, False), (0.5, -1.1e-12, False),
                                              (2000.0, 1.9e-9, True), (2000.0, -2.1e-9, False),
                                              (0.5, math.nan, False)])
def test_a_step_must_continue_the_previous_one_within_1e_12_relative_to_max_1_t(tmp_path, time, gap, taken):
    """currentCommunicationPoint may differ from where the previous step ended by 1e-12 max(1, |t|)."""
    from asmc_cosim.fmus.reference_trajectory_fmu import ReferenceTrajectorySlave
    slave = ReferenceTrajectorySlave(instance_name="reference", resources=str(tmp_path), visible=False)
    slave.setup_experiment(time - 1e-3, None)
    slave.enter_initialization_mode()
    slave.exit_initialization_mode()
    assert slave.do_step(time - 1e-3, 1e-3)
    assert slave.do_step(slave._time + gap, 1e-3) is taken


def test_the_stop_time_comes_with_a_restored_state(fmu_paths):
    """A state serialized by an instance whose stopTime is 2 ms, restored into one without a stopTime: the
    restored instance refuses to step past 2 ms."""
    short, free = LoggedSlave(fmu_paths["AsmcController"]), LoggedSlave(fmu_paths["AsmcController"])
    try:
        short.initialize(stop_time=0.002)
        free.initialize()
        assert short.status("doStep", 0.0, 1e-3) == OK
        state = short.fmu.serializeFMUstate(short.fmu.getFMUstate())
        assert free.status("doStep", 0.0, 1e-3) == OK and free.status("doStep", 1e-3, 1e-3) == OK
        free.fmu.setFMUstate(free.fmu.deSerializeFMUstate(state))
        assert free.status("doStep", 1e-3, 1e-3) == OK  # from the restored time, up to stopTime
        assert free.status("doStep", 2e-3, 1e-3) == DISCARD and "past stopTime 0.002" in free.errors()[-1]
    finally:
        short.close(), free.close()


def _chain(c_fmus, stop: float, integrator: str, gain: str):
    """The C chain integ.y -> gain.u, both outputs recorded, with the given parameter tables."""
    from asmc_cosim.orchestrator.scenario_files import parse_scenario
    return parse_scenario(f'''
connections = ["integ.y -> gain.u"]
record = ["integ.y", "gain.y"]
[experiment]
stop = {stop}
step = 0.001
[components.integ]
fmu = "{c_fmus['CIntegrator']}"
parameters = {{ {integrator} }}
[components.gain]
fmu = "{c_fmus['CGain']}"
parameters = {{ {gain} }}
''')


def test_the_master_still_stops_at_a_non_finite_value_and_names_it(c_fmus):
    """The step loop's finiteness test (a dot product now) names the FMU, the output and the time."""
    from asmc_cosim.orchestrator.execution import SimulationFailed, run
    with pytest.raises(SimulationFailed) as failed:
        run(_chain(c_fmus, 0.01, "u = 1.0", "nan_time = 0.004"))
    assert "FMU 'gain' output 'y' is not finite (nan) at t = 0.004" in str(failed.value)
    assert failed.value.result.time[-1] == pytest.approx(0.003)  # the steps before it are kept


@pytest.mark.filterwarnings("ignore:overflow encountered")
def test_finite_values_whose_sum_overflows_are_not_taken_for_non_finite(c_fmus):
    from asmc_cosim.orchestrator.execution import run
    result = run(_chain(c_fmus, 0.003, "y0 = 1.5e308", "k = 1.0"))
    assert result.status == "completed"
    assert np.all(result.signals["gain.y"] == 1.5e308)


def test_a_get_with_the_references_in_a_numpy_array_works_in_python():
    """A Python caller of the slave class may pass an array (the cached-references test compared lists)."""
    from asmc_cosim.fmus.robot_plant_fmu import RobotPlantSlave
    slave = RobotPlantSlave(instance_name="direct", resources="/tmp", logger=None, visible=False)
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    slave.exit_initialization_mode()
    vrs = [slave.vr["x"], slave.vr["y"]]
    assert slave.get_real(vrs) == slave.get_real(np.array(vrs)) == slave.get_real(vrs) == [0.0, 0.0]
