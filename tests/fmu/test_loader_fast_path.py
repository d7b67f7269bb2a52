"""The C loader's fast path (fmus/loader/fmi2_fast_path.inc): doStep, getReal and setReal of our FMI 2.0
FMUs call the Python slave directly instead of through pythonfmu's binary.

What they call is what pythonfmu calls, so the FMU's answers are the same (the misuse, conformance and
guard tests run through it).  These tests check what is the fast path's own: that the loader takes the
right Python object (and the new one after a reset), that a plain pythonfmu slave in the same process
is still served by pythonfmu, the last successful time it keeps, and an exception in the slave.
"""
import gc
import math
import sys
import threading

import pytest
from fmi_helpers import DISCARD, ERROR, FATAL, OK, LoggedSlave

HANDOFF = "asmc_cosim_loader_handoff"
INPUTS = ["x", "y", "theta", "v", "w", "x_r", "y_r", "theta_r", "v_r", "w_r", "vdot_r", "wdot_r"]
VALID = [3.0, 4.0, 0.3, 1.0, 0.1, 1.0, 2.0, 0.2, 5.0, -0.1, 0.0, 0.0]
OUTPUTS = ["tau_l", "tau_r", "S1", "S2"]


@pytest.fixture
def open_slaves():
    """Keeps each slave passed to it, and closes them all at the end of the test."""
    made = []

    def keep(slave):
        made.append(slave)
        return slave
    yield keep
    for slave in made:
        slave.close()


def _python_slaves(class_name: str, instance_name: str) -> list:
    """The live Python slave objects of that class and instance name (in this process)."""
    gc.collect()  # a slave is in reference cycles (its variables' getters): freed by the collector only
    return [o for o in gc.get_objects()
            if type(o).__name__ == class_name and getattr(o, "instance_name", None) == instance_name]


def _drive(slave, steps: int = 50) -> list:
    trace = []
    for k in range(steps):
        slave.fmu.setReal([slave.vr[n] for n in INPUTS], [VALID[0] + 0.01 * k, *VALID[1:]])
        trace.append(slave.get(*OUTPUTS))
        assert slave.status("doStep", k * 1e-3, 1e-3) == OK
    return trace


def test_the_loader_takes_the_new_slave_and_leaves_nothing_in_the_handoff(fmu_paths, open_slaves):
    open_slaves(LoggedSlave(fmu_paths["AsmcController"], instance_name="taken"))
    handoff = sys.modules[HANDOFF]  # made by the loader
    assert threading.get_ident() not in handoff.created  # taken at once
    assert len(_python_slaves("AsmcController", "taken")) == 1


def test_a_python_exception_in_the_slave_is_fatal_with_its_text_and_the_instance_survives(fmu_paths, open_slaves):
    slave = open_slaves(LoggedSlave(fmu_paths["AsmcController"], instance_name="broken"))
    slave.initialize()
    (python_slave,) = _python_slaves("AsmcController", "broken")
    python_slave.compute_outputs = lambda: (1.0,)  # an adapter defect: one value for 8 outputs
    slave.fmu.setReal([slave.vr[n] for n in INPUTS], VALID)
    assert slave.status("getReal", [slave.vr["tau_l"]]) == FATAL
    fatal = [m for s, m in slave.messages if s == FATAL]
    assert len(fatal) == 1
    assert fatal[0].startswith("fmi2GetReal raised RuntimeError: AsmcController.compute_outputs returned 1 values")
    # The refusal the slave logged itself comes first, at Error status, as pythonfmu would pass it on.
    assert "compute_outputs returned 1 values" in slave.errors()[0]
    # pythonfmu 0.7.0 releases its object on an exception; the fast path keeps it: reset works.
    assert slave.status("reset") == OK
    del python_slave
    slave.initialize()
    assert len(_drive(slave, 5)) == 5  # the new object after reset, unpatched


def test_after_a_reset_the_fast_path_serves_the_new_slave(fmu_paths, open_slaves):
    slave = open_slaves(LoggedSlave(fmu_paths["AsmcController"], instance_name="reset"))
    slave.initialize(seed=7)
    first = _drive(slave)
    assert slave.status("reset") == OK
    assert threading.get_ident() not in sys.modules[HANDOFF].created
    slave.initialize(seed=7)
    assert _drive(slave) == first
    assert len(_python_slaves("AsmcController", "reset")) == 1  # the old object is gone


def test_the_last_successful_time_follows_the_steps(fmu_paths, open_slaves):
    plant = open_slaves(LoggedSlave(fmu_paths["RobotPlant"], instance_name="timed"))
    assert math.isnan(plant.fmu.getRealStatus(2))  # fmi2LastSuccessfulTime before any step, as pythonfmu
    plant.initialize()
    assert plant.status("doStep", 0.0, 0.25) == OK
    assert plant.fmu.getRealStatus(2) == 0.25
    assert plant.status("doStep", 0.5, 0.25) == DISCARD  # not continuous in time: refused
    assert plant.fmu.getRealStatus(2) == 0.5  # a refused step ends where it began, as pythonfmu says


def test_a_plain_pythonfmu_fmu_in_the_same_process_is_served_by_pythonfmu(fmu_paths, plain_fmu_paths,
                                                                           open_slaves):
    plain = open_slaves(LoggedSlave(plain_fmu_paths["AsmcController"], instance_name="plain"))
    fast = open_slaves(LoggedSlave(fmu_paths["AsmcController"], instance_name="fast"))
    for slave in (plain, fast):
        slave.initialize(seed=3)
    assert _drive(plain) == _drive(fast)
    # pythonfmu answers the plain one: a refused set returns OK there (no loader to map it to Error)
    assert plain.status("setReal", [plain.vr["tau_l"]], [1.0]) == OK
    assert fast.status("setReal", [fast.vr["tau_l"]], [1.0]) == ERROR


def test_instances_made_on_two_threads_each_get_their_own_slave(fmu_paths, open_slaves):
    made = {}

    def make(name):
        made[name] = LoggedSlave(fmu_paths["AsmcController"], instance_name=name)

    threads = [threading.Thread(target=make, args=(name,)) for name in ("left", "right")]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    left, right = open_slaves(made["left"]), open_slaves(made["right"])
    left.initialize(seed=1)
    right.initialize(seed=2)
    traces = _drive(left), _drive(right)
    assert traces[0] != traces[1]  # different seeds: each instance drives its own network
    for name in ("left", "right"):
        assert len(_python_slaves("AsmcController", name)) == 1


@pytest.mark.parametrize("call", ["getReal", "setReal"])
def test_a_null_array_with_references_is_refused_not_a_crash(fmu_paths, open_slaves, call):
    import ctypes
    slave = open_slaves(LoggedSlave(fmu_paths["RobotPlant"], instance_name="null"))
    slave.initialize()
    function = getattr(slave.fmu.dll, f"fmi2{call[0].upper()}{call[1:]}")
    function.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p]
    function.restype = ctypes.c_int
    assert function(slave.fmu.component, None, 2, None) == ERROR
    assert "NULL" in slave.errors()[-1]


def test_a_percent_sign_in_a_message_of_a_step_call_reaches_the_host_once(fmu_paths, open_slaves):
    """Our slaves escape % for pythonfmu's printf-style logging; the fast path undoes it before the loader's
    logger escapes the message for the host, so the host reads the text as written."""
    slave = open_slaves(LoggedSlave(fmu_paths["RobotPlant"], instance_name="pct%name%s"))
    slave.initialize()
    assert slave.status("setReal", [slave.vr["x"]], [1.0]) == ERROR  # an output: refused, through the fast path
    assert slave.errors()[-1].startswith("[pct%name%s] fmi2SetReal refused"), slave.errors()[-1]


def test_a_plain_build_of_our_slave_hands_nothing_over_so_nothing_is_kept(fmu_paths, plain_fmu_paths, open_slaves):
    open_slaves(LoggedSlave(fmu_paths["RobotPlant"], instance_name="loaded"))  # the hand-off module exists
    plain = LoggedSlave(plain_fmu_paths["RobotPlant"], instance_name="plain-only")
    assert threading.get_ident() not in sys.modules[HANDOFF].created
    plain.close()
    gc.collect()
    assert _python_slaves("RobotPlant", "plain-only") == []
