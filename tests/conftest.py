"""The tiers (tiers.py), and shared fixtures: the paper's experiment runs once per session and feeds many
tests; the FMUs are built once per session into a cache folder of the session's own."""
import os
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the c_fmus helper package
import pytest
from tiers import DEFAULT_PROCESSES, FULL_PROCESSES, PROCESSES_ENV

#: The session's FMU and kernel cache (ASMC_COSIM_CACHE), made in pytest_configure: never the user's ~/.cache.
SESSION_CACHE_ENV = "ASMC_COSIM_TEST_SESSION_CACHE"


def pytest_addoption(parser):
    parser.addoption("--full", action="store_true",
                     help=f"the whole suite (what .ci/run runs): the tests marked slow too, and every repeated "
                          f"check at its full count of fresh processes ({FULL_PROCESSES}; ${PROCESSES_ENV} "
                          f"overrides either tier's count)")


def pytest_configure(config):
    full = config.getoption("--full")
    os.environ.setdefault(PROCESSES_ENV, str(FULL_PROCESSES if full else DEFAULT_PROCESSES))
    count = os.environ[PROCESSES_ENV]
    if not (count.isdigit() and int(count) >= 1):
        raise pytest.UsageError(f"${PROCESSES_ENV} must be a whole number >= 1, not {count!r}")
    if not hasattr(config, "workerinput"):  # the controller (or a run without xdist): its workers share it
        os.environ[SESSION_CACHE_ENV] = tempfile.mkdtemp(prefix="asmc_cosim_test_cache_")
    # <session>/fmus, as ~/.cache/asmc-cosim/fmus: the SSP cache is its sibling (cache_root().parent / "ssp")
    os.environ["ASMC_COSIM_CACHE"] = os.path.join(os.environ[SESSION_CACHE_ENV], "fmus")


def pytest_unconfigure(config):
    if not hasattr(config, "workerinput"):
        shutil.rmtree(os.environ.pop(SESSION_CACHE_ENV, ""), ignore_errors=True)


def pytest_collection_modifyitems(config, items):
    """The default tier leaves out the tests marked slow, unless -m chooses otherwise."""
    if config.getoption("--full") or config.getoption("-m"):
        return
    slow = [item for item in items if item.get_closest_marker("slow")]
    if slow:
        config.hook.pytest_deselected(items=slow)
        items[:] = [item for item in items if not item.get_closest_marker("slow")]


def pytest_report_header(config):
    tier = "full (--full)" if config.getoption("--full") else "default (not slow; --full runs every test)"
    return f"asmc-cosim tier: {tier}; {os.environ[PROCESSES_ENV]} fresh processes per repeated check"

from asmc_cosim.fmus.model import simulate
from asmc_cosim.fmus.model.paper import STEP, T_STOP, paper_controller, paper_plant, paper_reference


@pytest.fixture(scope="session")
def paper_runs():
    """{(disturbance, variant): ClosedLoopResult} for the paper's 20 s experiment at 1 ms."""
    return {(dist, variant): simulate(paper_plant(dist), paper_controller(variant), paper_reference(), T_STOP, STEP)
            for dist in ("constant", "sinusoidal") for variant in ("smc", "asmc", "asmc-literal")}


@pytest.fixture(scope="session")
def fmu_paths():
    """The three FMUs built from the working tree into the session's cache: the ones every CLI run uses."""
    from asmc_cosim.fmus.build import FMUS, cached_fmu
    return {name: cached_fmu(name) for name in FMUS}


@pytest.fixture(scope="session")
def fmi3_fmu_paths():
    """The three FMUs built for FMI 3.0 (pythonfmu3) from the working tree into the session's cache."""
    from asmc_cosim.fmus.build import FMUS, cached_fmu
    return {name: cached_fmu(name, "3.0") for name in FMUS}


@pytest.fixture(scope="session")
def plain_fmu_paths(tmp_path_factory):
    """The three FMUs as plain pythonfmu builds (no C loader): what pythonfmu alone exports."""
    from asmc_cosim.fmus.build import build_all
    return build_all(tmp_path_factory.mktemp("plain_fmus"), loader=False)


@pytest.fixture(scope="session")
def c_fmus(tmp_path_factory):
    """The C test FMUs (tests/c_fmus/test_fmu.c), compiled with gcc for this session."""
    from c_fmus.build import MODELS, build_c_fmu
    folder = tmp_path_factory.mktemp("c_fmus")
    return {name: build_c_fmu(name, folder) for name in MODELS}


@pytest.fixture(scope="session")
def c_fmu_descriptions(tmp_path_factory):
    """The C test FMUs of test_fmu.c as modelDescriptions alone (no gcc): for tests of what reads only those."""
    from c_fmus.build import MODELS, described_c_fmu
    folder = tmp_path_factory.mktemp("c_fmu_descriptions")
    return {name: described_c_fmu(name, folder) for name in MODELS}


@pytest.fixture
def write_scenario(tmp_path):
    """Write a scenario text to a file in tmp_path; returns its path."""
    def write(text: str, name: str = "scenario.toml"):
        path = tmp_path / name
        path.write_text(text)
        return path
    return write


@pytest.fixture(scope="session")
def fault_fmu(tmp_path_factory):
    """The FaultInjector FMU (tests/fault_fmu), built with pythonfmu for this session."""
    from fault_fmu.build import build_fault_fmu
    return build_fault_fmu(tmp_path_factory.mktemp("fault_fmu"))


#: The paper loop (constant disturbance) with the FaultInjector passing the torques to the plant.
FAULTY_SCENARIO = """
connections = [
    "plant.x -> controller.x", "plant.y -> controller.y", "plant.theta -> controller.theta",
    "plant.v -> controller.v", "plant.w -> controller.w",
    "reference.x_r -> controller.x_r", "reference.y_r -> controller.y_r", "reference.theta_r -> controller.theta_r",
    "reference.v_r -> controller.v_r", "reference.w_r -> controller.w_r",
    "reference.vdot_r -> controller.vdot_r", "reference.wdot_r -> controller.wdot_r",
    "controller.tau_l -> fault.u1", "controller.tau_r -> fault.u2",
    "fault.y1 -> plant.tau_l", "fault.y2 -> plant.tau_r",
]
record = ["plant.x", "plant.y", "plant.theta", "reference.x_r", "reference.y_r", "reference.theta_r",
          "controller.tau_l", "controller.tau_r", "fault.y1"]

[scenario]
name = "faulty"

[experiment]
start = 0.0
stop = STOP
step = 0.001

[components.plant]
fmu = "RobotPlant"
[components.plant.parameters]
x0 = -5.283286514528751
y0 = 5.037547379965636
theta0 = -0.38
tau_d_const_l = 0.5
tau_d_const_r = 2.0

[components.controller]
fmu = "AsmcController"

[components.reference]
fmu = "ReferenceTrajectory"
[components.reference.parameters]
x0 = 0.7071067811865476
y0 = 0.7071067811865475
theta0 = 1.46
v = 5.0
w = -0.1

[components.fault]
fmu = "FAULT_FMU"
[components.fault.parameters]
mode = 0
fault_time = FAULT_TIME

[analysis.tracking]
x = "plant.x"
y = "plant.y"
theta = "plant.theta"
x_r = "reference.x_r"
y_r = "reference.y_r"
theta_r = "reference.theta_r"
tau_l = "controller.tau_l"
tau_r = "controller.tau_r"

[variants.smc]
"controller.algorithm" = "smc"

[variants.asmc]
"controller.algorithm" = "asmc"
"""


@pytest.fixture
def faulty_scenario(tmp_path, fault_fmu):
    """Write the FaultInjector scenario (stop and fault time in s) to tmp_path; returns its path."""
    def write(stop: float = 1.0, fault_time: float = 0.5, name: str = "faulty.toml"):
        path = tmp_path / name
        path.write_text(FAULTY_SCENARIO.replace("FAULT_FMU", str(fault_fmu)).replace("STOP", repr(float(stop)))
                        .replace("FAULT_TIME", repr(float(fault_time))))
        return path
    return write


@pytest.fixture
def mount_tmpfs(tmp_path):
    """mount_tmpfs(options) mounts a tmpfs ("size=400k", "ro,size=64k") in tmp_path and returns its path;
    unmounted at the end.  Needs root (CI runs as root); skipped, with the reason, otherwise."""
    import os
    import subprocess
    mounted = []

    def mount(options: str) -> Path:
        point = tmp_path / f"tmpfs{len(mounted)}"
        point.mkdir()
        if os.geteuid() != 0:
            pytest.skip("mounting a tmpfs needs root (CI runs as root)")
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(point)], capture_output=True,
                              text=True)
        if done.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")
        mounted.append(point)
        return point

    yield mount
    for point in mounted:
        subprocess.run(["umount", "-l", str(point)], check=False)
