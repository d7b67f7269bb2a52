"""FMU side of docs/reliability cases 1-11 through fmpy's FMU2Slave with a capturing logger.

pythonfmu can return only OK, Discard and Fatal from Python (docs/fmi.md): a
refused doStep returns Discard; any other refused call has no effect, logs an
fmi2Error-status message naming the call, the variable and the state, and
(except for an invalid input value) latches the Error state, where doStep
returns Discard until fmi2Reset.  Our C loader returns fmi2Error for every call
that logged such a refusal (pythonfmu alone returns OK: plain builds, tested here
too), whatever the host's loggingOn.
"""
import math
import shutil

import pytest
from fmi_helpers import DISCARD, ERROR, FATAL, OK, LoggedSlave


@pytest.fixture
def open_slaves():
    made = []
    yield made
    for slave in made:
        slave.close()


@pytest.fixture
def plant(fmu_paths, open_slaves):
    slave = LoggedSlave(fmu_paths["RobotPlant"])
    open_slaves.append(slave)
    return slave


@pytest.fixture
def controller(fmu_paths, open_slaves):
    slave = LoggedSlave(fmu_paths["AsmcController"])
    open_slaves.append(slave)
    return slave


def last_error(slave):
    errors = slave.errors()
    assert errors, "no error was logged"
    return errors[-1]


# --- case 1: the state machine ---------------------------------------------------------------
def test_do_step_before_initialisation_is_refused_naming_the_state(plant):
    assert plant.status("doStep", 0.0, 1e-3) == DISCARD
    assert "fmi2DoStep" in last_error(plant) and "state Instantiated" in last_error(plant)
    assert plant.status("setupExperiment", startTime=0.0) == ERROR  # the refusal latched the Error state
    assert "fmi2SetupExperiment refused in state Error" in last_error(plant)
    assert plant.status("doStep", 0.0, 1e-3) == DISCARD
    assert "refused" in last_error(plant)


def test_setup_experiment_twice_is_refused_and_latches_the_error_state(plant):
    plant.fmu.setupExperiment(startTime=0.0)
    assert plant.status("setupExperiment", startTime=1.0) == ERROR  # the loader's status: pythonfmu says OK
    assert "fmi2SetupExperiment refused" in last_error(plant) and "already called" in last_error(plant)
    assert plant.status("enterInitializationMode") == ERROR
    assert "fmi2EnterInitializationMode refused in state Error" in last_error(plant)
    assert plant.status("doStep", 0.0, 1e-3) == DISCARD


def test_exit_initialisation_without_enter_is_refused(plant):
    plant.fmu.setupExperiment(startTime=0.0)
    assert plant.status("exitInitializationMode") == ERROR
    assert "fmi2ExitInitializationMode refused in state Instantiated" in last_error(plant)


def test_terminate_twice_and_do_step_after_terminate_are_refused(plant):
    plant.initialize()
    assert plant.status("doStep", 0.0, 1e-3) == OK
    assert plant.status("terminate") == OK and not plant.errors()
    assert plant.status("doStep", 1e-3, 1e-3) == DISCARD
    assert "state Terminated" in last_error(plant)
    assert plant.status("terminate") == ERROR
    assert "fmi2Terminate refused" in last_error(plant)


# --- case 2: bad step sizes ----------------------------------------------------------------------
@pytest.mark.parametrize("h", [0.0, -1e-3, math.nan, math.inf])
def test_bad_step_size_is_refused(plant, h):
    plant.initialize()
    assert plant.status("doStep", 0.0, h) == DISCARD
    assert "communicationStepSize must be finite and > 0" in last_error(plant)
    assert plant.status("doStep", 0.0, 1e-3) == OK  # nothing was changed: the right call still works


def test_a_refused_step_is_never_reported_as_the_end_of_the_simulation(plant):
    """pythonfmu alone answers fmi2Terminated = true after any refused (False) do_step, so fmpy would end
    the run as a success; the loader answers for our models, which never end a simulation."""
    from fmpy.fmi2 import fmi2Terminated
    plant.initialize()
    assert plant.status("doStep", 0.0, math.nan) == DISCARD
    assert not plant.fmu.getBooleanStatus(fmi2Terminated)


# --- case 3: discontinuous communication points ----------------------------------------------------
def test_discontinuous_current_time_is_refused_with_expected_and_actual(plant):
    plant.initialize(start_time=1.0)
    assert plant.status("doStep", 1.0, 0.5) == OK
    assert plant.status("doStep", 1.25, 0.5) == DISCARD
    assert "expected 1.5, got 1.25" in last_error(plant)
    assert plant.status("doStep", 1.5 * (1 + 1e-13), 0.5) == OK  # within the relative tolerance


# --- case 4: past the stop time ----------------------------------------------------------------------
def test_step_past_stop_time_is_refused(plant):
    plant.initialize(stop_time=2e-3)
    assert plant.status("doStep", 0.0, 1e-3) == OK and plant.status("doStep", 1e-3, 1e-3) == OK
    assert plant.status("doStep", 2e-3, 1e-3) == DISCARD
    assert "past stopTime 0.002" in last_error(plant)


# --- case 5: fixed and tunable parameters -----------------------------------------------------------
def test_fixed_parameter_after_initialisation_is_refused_and_unchanged(plant):
    plant.initialize(r=0.06)
    assert plant.set_status(r=0.07) == ERROR
    message = last_error(plant)
    assert "'r'" in message and "fixed parameter" in message and "state StepComplete" in message
    assert plant.get("r") == [0.06]
    assert plant.status("doStep", 0.0, 1e-3) == DISCARD  # the Error state is latched


def test_a_payload_changes_the_running_plant_and_keeps_its_state(plant):
    """m and I are tunable (a payload picked up): the state is kept, the next step uses the new mass."""
    plant.initialize(tau_d_const_l=1.0, tau_d_const_r=1.0)
    assert plant.status("doStep", 0.0, 1e-3) == OK
    v_before = plant.get("v")[0]
    plant.set(m=24.0)
    assert not plant.errors() and plant.get("v") == [v_before]
    assert plant.status("doStep", 1e-3, 1e-3) == OK
    assert plant.get("vdot_mean")[0] == pytest.approx(v_before / 1e-3 / 2, rel=1e-6)  # twice the mass: half the deceleration


def test_tunable_parameter_changes_the_running_model(plant):
    plant.initialize()
    assert plant.get("tau_d_l") == [0.0]
    plant.set(tau_d_const_l=1.5)
    assert not plant.errors()
    assert plant.get("tau_d_l") == [1.5]
    assert plant.status("doStep", 0.0, 1e-3) == OK
    assert plant.get("v")[0] < 0.0  # the new disturbance acts


# --- case 6: outputs, unknown references, wrong types (never Fatal) -----------------------------------
def test_setting_an_output_is_refused_naming_it(plant):
    plant.initialize()
    assert plant.status("setReal", [plant.vr["x"]], [3.0]) == ERROR
    assert "'x' (value reference 2) is an output" in last_error(plant)
    assert plant.get("x") == [0.0]


def test_setting_an_unknown_or_mistyped_reference_is_refused_not_fatal(controller):
    controller.initialize()
    assert controller.status("setReal", [999], [1.0]) == ERROR
    assert "value reference 999 is not a Real variable" in last_error(controller)
    assert controller.status("setReal", [controller.vr["algorithm"]], [1.0]) == ERROR
    assert f"value reference {controller.vr['algorithm']} is not a Real variable" in last_error(controller)
    assert controller.status("getReal", [999]) == ERROR  # not Fatal: the instance is not lost
    assert "fmi2GetReal refused in state Error: value reference 999 is not a Real" in last_error(controller)
    assert not [s for s, _ in controller.messages if s == FATAL]


def test_a_plain_pythonfmu_build_returns_ok_with_the_refusal_logged(plain_fmu_paths, open_slaves):
    """Without the loader, pythonfmu's OK stands: the refusal is in the log only (docs/fmi.md)."""
    slave = LoggedSlave(plain_fmu_paths["RobotPlant"])
    open_slaves.append(slave)
    slave.initialize()
    assert slave.status("setReal", [slave.vr["x"]], [3.0]) == OK
    assert "'x' (value reference 2) is an output" in last_error(slave)
    assert slave.status("getReal", [999]) == OK and "value reference 999" in last_error(slave)


def test_refusals_return_error_and_reach_the_host_with_logging_off(fmu_paths, open_slaves):
    """The loader has pythonfmu log to it always, and passes every Error-status message on, as the
    Reference FMUs do: a host that instantiates with loggingOn = false still learns why."""
    slave = LoggedSlave(fmu_paths["RobotPlant"], logging_on=False)
    open_slaves.append(slave)
    slave.initialize()
    assert slave.status("setReal", [slave.vr["x"]], [3.0]) == ERROR
    assert [m for _, m in slave.messages] == [
        "[instance] fmi2SetReal refused in state StepComplete: 'x' (value reference 2) is an output and cannot be set"]
    slave.fmu.setDebugLogging(False, [])
    assert slave.status("setReal", [slave.vr["x"]], [3.0]) == ERROR and len(slave.messages) == 2


# --- case 7: instantiation ---------------------------------------------------------------------------
def instantiate_logged(fmu_path, unzip_dir, guid):
    """fmi2Instantiate through fmpy; return (the instance or None, the messages logged)."""
    from fmpy import read_model_description
    from fmpy.fmi2 import FMU2Slave
    from asmc_cosim.orchestrator.fmu import logging_callbacks, release_callbacks
    messages = []
    callbacks, environment = logging_callbacks(lambda status, category, text: messages.append((status, text)))
    md = read_model_description(str(fmu_path))
    fmu = FMU2Slave(guid=guid or md.guid, unzipDirectory=str(unzip_dir),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="refused")
    try:
        fmu.instantiate(loggingOn=True, callbacks=callbacks)
    except Exception:
        return None, messages
    finally:
        release_callbacks(environment)
    fmu.freeInstance()
    return fmu, messages


def test_missing_resources_are_refused_by_the_loader_with_a_message(fmu_paths, tmp_path):
    """The loader checks the resources folder before pythonfmu's binary sees it (below: that binary
    crashes without one)."""
    from fmpy import extract
    folder = extract(str(fmu_paths["RobotPlant"]), unzipdir=str(tmp_path / "unzipped"))
    shutil.rmtree(tmp_path / "unzipped" / "resources")
    instance, messages = instantiate_logged(fmu_paths["RobotPlant"], folder, None)
    assert instance is None
    assert messages == [(ERROR, f"the FMU's resources are not at {folder}/resources (from the resources location "
                                f"file://{folder}/resources): pass the extracted FMU's resources folder")]


def test_a_wrong_guid_is_refused_by_the_loader_naming_both(fmu_paths, tmp_path):
    from fmpy import extract, read_model_description
    folder = extract(str(fmu_paths["RobotPlant"]), unzipdir=str(tmp_path / "unzipped"))
    wrong = "{00000000-0000-0000-0000-000000000000}"
    instance, messages = instantiate_logged(fmu_paths["RobotPlant"], folder, wrong)
    assert instance is None
    guid = read_model_description(str(fmu_paths["RobotPlant"])).guid
    assert messages == [(ERROR, f"the GUID passed to instantiate ({wrong}) is not this FMU's ({guid}): the host "
                                f"read the modelDescription.xml of another build of RobotPlant")]


def test_plain_pythonfmu_crashes_without_resources_so_the_master_checks_too(plain_fmu_paths, tmp_path):
    """Documented limitation of a plain pythonfmu FMU (docs/fmi.md): with no resources folder,
    pythonfmu's C++ findClass returns NULL without a Python error and the binary dereferences it
    (SIGSEGV) before any of the FMU's Python runs.  Run in a child process; our master checks the
    folder first, for anyone's pythonfmu FMU."""
    import signal
    import subprocess
    import sys
    from fmpy import extract
    folder = extract(str(plain_fmu_paths["RobotPlant"]), unzipdir=str(tmp_path / "unzipped"))
    shutil.rmtree(tmp_path / "unzipped" / "resources")
    code = ("import sys; sys.path.insert(0, sys.argv[3]); from fmi_helpers import LoggedSlave; "
            "LoggedSlave(sys.argv[1], unzip_dir=sys.argv[2])")
    proc = subprocess.run([sys.executable, "-c", code, str(plain_fmu_paths["RobotPlant"]), folder,
                           str(__import__("pathlib").Path(__file__).parents[1])], capture_output=True, text=True)
    assert proc.returncode == -signal.SIGSEGV, (proc.returncode, proc.stderr[-500:])


def test_a_wrong_guid_is_not_detectable_inside_a_plain_pythonfmu_fmu(plain_fmu_paths, open_slaves):
    """Documented limitation of a plain pythonfmu FMU (docs/fmi.md): its binary never passes the
    GUID to Python.  Our loader checks it, and our master checks it against the modelDescription."""
    slave = LoggedSlave(plain_fmu_paths["RobotPlant"], guid="{00000000-0000-0000-0000-000000000000}")
    open_slaves.append(slave)
    slave.initialize()
    assert slave.status("doStep", 0.0, 1e-3) == OK


# --- case 8: NaN and out-of-range inputs -------------------------------------------------------------
@pytest.mark.parametrize("value, reason", [(math.nan, "is not finite"), (math.inf, "is not finite"),
                                           (2e6, "above the declared max"), (-2e6, "below the declared min")])
def test_invalid_input_is_refused_and_blocks_the_step_until_replaced(plant, value, reason):
    plant.initialize()
    plant.set(tau_l=5.0)
    assert plant.status("doStep", 0.0, 1e-3) == OK
    before = plant.get("x", "v")
    assert plant.set_status(tau_l=value) == ERROR
    assert "'tau_l'" in last_error(plant) and reason in last_error(plant)
    assert plant.get("tau_l") == [5.0]
    assert plant.status("doStep", 1e-3, 1e-3) == DISCARD
    assert "tau_l" in last_error(plant)
    assert plant.get("x", "v") == before  # state unchanged
    plant.set(tau_l=1.0)
    assert plant.status("doStep", 1e-3, 1e-3) == OK


def test_out_of_range_parameter_is_refused(plant):
    plant.fmu.setupExperiment(startTime=0.0)
    plant.fmu.enterInitializationMode()
    assert plant.set_status(m=-3.0) == ERROR
    assert "'m'" in last_error(plant) and "is not > 0" in last_error(plant)


def test_invalid_parameter_combination_is_reported_at_exit_initialisation(fmu_paths, open_slaves):
    slave = LoggedSlave(fmu_paths["ReferenceTrajectory"])
    open_slaves.append(slave)
    slave.fmu.setupExperiment(startTime=0.0)
    slave.fmu.enterInitializationMode()
    slave.set(trajectory="spiral")
    assert slave.status("exitInitializationMode") == ERROR
    assert "fmi2ExitInitializationMode refused" in last_error(slave) and "'trajectory'" in last_error(slave)
    assert slave.status("doStep", 0.0, 1e-3) == DISCARD


# --- case 9: an exception inside the model ------------------------------------------------------------
def test_exception_in_the_model_is_logged_with_its_text_and_only_reset_recovers(plant):
    plant.initialize(I=1e-308)  # the turn rate overflows, theta becomes inf, cos(inf) raises
    plant.set(tau_l=-1e6, tau_r=1e6)
    assert plant.status("doStep", 0.0, 1e-3) == DISCARD
    message = last_error(plant)
    assert "exception in the model" in message and "ValueError" in message and "math domain error" in message
    assert not [s for s, _ in plant.messages if s == FATAL]
    assert plant.status("doStep", 0.0, 1e-3) == DISCARD
    assert "Error state" in last_error(plant)
    assert plant.set_status(tau_l=0.0) == ERROR
    assert "state Error" in last_error(plant)
    assert plant.status("reset") == OK
    plant.initialize()
    assert plant.status("doStep", 0.0, 1e-3) == OK


# --- case 10: no non-finite output is ever published with OK ------------------------------------------
def test_a_non_finite_step_result_is_rolled_back_and_never_published(plant):
    plant.initialize(m=1e-300)
    plant.set(tau_l=1e6, tau_r=1e6)
    assert plant.status("doStep", 0.0, 1e-3) == DISCARD
    assert "non-finite plant state" in last_error(plant) and "rolled back" in last_error(plant)
    values = plant.get("x", "y", "theta", "v", "w")
    assert all(math.isfinite(v) for v in values) and values == [0.0] * 5


# --- case 11: reset and rerun are bit-identical ----------------------------------------------------
def _drive_controller(slave, steps=300):
    from asmc_cosim.fmus.model.paper import paper_reference
    ref = paper_reference()
    inputs = ["x", "y", "theta", "v", "w", "x_r", "y_r", "theta_r", "v_r", "w_r", "vdot_r", "wdot_r"]
    outputs = [slave.vr[n] for n in ("tau_l", "tau_r", "S1", "S2", "g_hat1", "g_hat2", "W_norm1", "V")]
    slave.initialize(seed=7)
    trace = []
    for k in range(steps):
        t = k * 1e-3
        r = ref.evaluate(t)
        robot = (3.0 + math.sin(t), 4.0 - t, 0.3 * t, 1.0 + t, 0.1)
        slave.fmu.setReal([slave.vr[n] for n in inputs], [*robot, *r])
        trace.append(slave.fmu.getReal(outputs))
        assert slave.status("doStep", t, 1e-3) == OK
    return trace


def test_reset_and_rerun_give_bit_identical_outputs(controller):
    first = _drive_controller(controller)
    assert controller.status("reset") == OK
    second = _drive_controller(controller)
    assert first == second
    assert first[-1][4] != 0.0  # the network did adapt


def test_log_messages_reach_the_host_literally_even_with_printf_directives(fmu_paths, open_slaves):
    """pythonfmu passes the message as the FMI logger's format string; '%' must be escaped."""
    slave = LoggedSlave(fmu_paths["ReferenceTrajectory"])
    open_slaves.append(slave)
    slave.fmu.setupExperiment(startTime=0.0)
    slave.fmu.enterInitializationMode()
    slave.set(trajectory="100%s%n%d")
    assert slave.status("exitInitializationMode") == ERROR
    assert "'100%s%n%d'" in last_error(slave)
