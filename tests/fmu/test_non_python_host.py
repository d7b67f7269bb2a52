"""Our FMUs in hosts that have no Python: a minimal C host (tests/c_host), Ecos's C++ program, and
fmu-manipulation-toolbox's container FMU inside the C host.  No LD_PRELOAD anywhere: the C loader
in front of pythonfmu's binary (fmus/loader/loader.c) finds and starts Python by itself."""
import csv
import glob
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from c_host import build_c_host, host_environment, hosted, log_lines, rows, run_host
from tiers import require_extra

from asmc_cosim.fmus.build import FMUS
from asmc_cosim.orchestrator.execution import run
from asmc_cosim.orchestrator.scenario_files import load_scenario
from asmc_cosim.orchestrator.ssp import PARAMETER_SET, export_ssp, load_ssp

ROOT = Path(__file__).resolve().parents[2]
STEPS, STEP = 50, 1e-3
RUNS = ("a", "b", "a2", "c")  # two instances at once, a after reset, c after every instance was freed


@pytest.fixture(scope="session")
def c_host(tmp_path_factory):
    return build_c_host(tmp_path_factory.mktemp("c_host"))


@pytest.fixture(scope="module", params=["2.0", "3.0"])
def hosted_fmus(request, fmu_paths, fmi3_fmu_paths, tmp_path_factory):
    paths = fmu_paths if request.param == "2.0" else fmi3_fmu_paths
    folder = tmp_path_factory.mktemp(f"hosted{request.param[0]}")
    return [hosted(paths[name], folder / name) for name in FMUS]


def fmpy_rows(fmu, steps: int, step: float) -> list[list[float]]:
    """The host's sequence (initialise, then set inputs, step, read outputs) through fmpy."""
    from fmpy.fmi2 import FMU2Slave
    from fmpy.fmi3 import FMU3Slave
    ins, values = list(fmu.inputs), list(fmu.inputs.values())
    if fmu.fmi_version == "2.0":
        slave = FMU2Slave(guid=fmu.token, unzipDirectory=str(fmu.folder), modelIdentifier=fmu.model_identifier,
                          instanceName="fmpy")
        slave.instantiate()
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        set_values, get_values = slave.setReal, slave.getReal
    else:
        slave = FMU3Slave(guid=fmu.token, unzipDirectory=str(fmu.folder), modelIdentifier=fmu.model_identifier,
                          instanceName="fmpy")
        slave.instantiate()
        slave.enterInitializationMode(startTime=0.0)
        slave.exitInitializationMode()
        set_values, get_values = slave.setFloat64, slave.getFloat64
    out, t = [], 0.0
    for k in range(1, steps + 1):
        if ins:
            set_values(ins, values)
        slave.doStep(t, step)
        t = k * step
        out.append([t, *get_values(fmu.outputs)])
    slave.terminate()
    slave.freeInstance()
    return out


def test_the_c_host_runs_every_fmu_through_the_whole_lifecycle_and_agrees_with_fmpy(c_host, hosted_fmus):
    """All three FMUs in one process: two instances at once, reset and rerun, a new instance after the
    last free, then exit.  Every run equals fmpy's to 1e-12 and the process exits 0."""
    proc = run_host(c_host, hosted_fmus, STEPS, STEP)
    assert proc.returncode == 0, proc.stderr[-2000:] + proc.stdout[-2000:]
    table = rows(proc.stdout)
    for fmu in hosted_fmus:
        reference = np.array(fmpy_rows(fmu, STEPS, STEP))
        assert np.abs(reference[:, 1:]).max() > 0, fmu.model_identifier  # the outputs move
        for name in RUNS:
            ours = np.array(table[(fmu.model_identifier, name)])
            assert ours.shape == reference.shape
            np.testing.assert_allclose(ours, reference, rtol=1e-12, atol=1e-12,
                                       err_msg=f"{fmu.model_identifier} run {name}")


@pytest.fixture(scope="module")
def hosted_fmi2(fmu_paths, tmp_path_factory):
    folder = tmp_path_factory.mktemp("hosted_thread")
    return [hosted(fmu_paths[name], folder / name) for name in FMUS]


def test_a_thread_that_never_ran_python_gets_the_loaders_fast_path_and_the_same_results(c_host, hosted_fmi2):
    """The loader's fast path (FMI 2.0) hands each new slave over by thread identifier: on a C thread each
    GIL acquisition makes a new Python thread state, so a thread-local hand-off would be lost there.
    The probe: fmi2GetReal with NULL arrays, refused (3) by the fast path, a crash in pythonfmu's binary."""
    proc = run_host(c_host, hosted_fmi2, STEPS, STEP, "--thread")
    assert proc.returncode == 0, proc.stderr[-2000:] + proc.stdout[-2000:]
    probes = [line for line in proc.stdout.splitlines() if line.startswith("THREAD_NULL_ARRAYS")]
    assert probes == [f"THREAD_NULL_ARRAYS,{fmu.model_identifier},3" for fmu in hosted_fmi2]
    table = rows(proc.stdout)
    for fmu in hosted_fmi2:
        for name in RUNS:  # the main thread's runs, then the same runs on the second thread
            runs = table[(fmu.model_identifier, name)]
            assert len(runs) == 2 * STEPS and runs[:STEPS] == runs[STEPS:], (fmu.model_identifier, name)


def test_the_c_host_exits_cleanly_when_it_unloads_the_libraries_first(c_host, hosted_fmus):
    proc = run_host(c_host, hosted_fmus, 5, STEP, "--dlclose")
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_repeated_instances_grow_the_host_process_only_by_pythonfmus_own_leak(c_host, hosted_fmus):
    """300 instantiate/free cycles of the controller after a warm-up.  pythonfmu itself keeps one
    new class object per fmi2Instantiate (measured 5.6 KiB per instance in fmpy with or without
    the loader; pythonfmu3 about 1 KiB); the loader removes the sys.path entry pythonfmu adds per
    instance and adds nothing that grows."""
    controller = next(f for f in hosted_fmus if f.model_identifier == "AsmcController")
    proc = run_host(c_host, [controller], 1, STEP, "--cycles", "300")
    assert proc.returncode == 0, proc.stderr[-2000:]
    before, after = (int(v) for v in proc.stdout.splitlines()[-1].split(",")[1:])
    assert (after - before) / 300 < 12, (before, after)  # KiB per instance


# --- failures are FMI answers: instantiate returns NULL after one logged message ------------------
def refused(proc) -> str:
    """The one message logged before instantiate returned NULL (the host exits 3 for that, not a crash)."""
    assert proc.returncode == 3, (proc.returncode, proc.stderr[-2000:])
    assert proc.stdout.splitlines()[-1] == "instantiate returned NULL"
    messages = log_lines(proc.stdout)
    assert len(messages) == 1, messages
    return messages[0]


def test_a_wrong_guid_or_token_is_refused_naming_both(c_host, hosted_fmus):
    plant = hosted_fmus[0]
    message = refused(run_host(c_host, [plant], 1, STEP, tokens=["{not-this-one}"]))
    name = "GUID" if plant.fmi_version == "2.0" else "instantiation token"
    assert f"the {name} passed to instantiate ({{not-this-one}}) is not this FMU's ({plant.token})" in message


def test_a_libpython_that_cannot_be_loaded_is_refused_naming_the_variable(c_host, hosted_fmus):
    env = host_environment(ASMC_COSIM_LIBPYTHON="/nonexistent/libpython3.11.so.1.0")
    message = refused(run_host(c_host, hosted_fmus[:1], 1, STEP, env=env))
    assert "ASMC_COSIM_LIBPYTHON=/nonexistent/libpython3.11.so.1.0 cannot be loaded" in message
    assert "set it to the path of a libpython3.X.so.1.0 whose Python has numpy" in message


def debian_libpython_without_numpy() -> str:
    """Debian's libpython (.ci/run installs it); its Python has no numpy unless python3-numpy is installed."""
    found = sorted(glob.glob("/usr/lib/x86_64-linux-gnu/libpython3.*.so.1.0"))
    assert found, "Debian's libpython3.X is missing (.ci/run installs libpython3.11)"
    python = "/usr/bin/python" + Path(found[-1]).name[len("libpython"):-len(".so.1.0")]
    if subprocess.run([python, "-c", "import numpy"], capture_output=True).returncode == 0:
        pytest.skip(f"{python} has numpy (python3-numpy installed): cannot stage a Python without it")
    return found[-1]


def test_a_python_without_numpy_is_refused_with_what_to_set(c_host, hosted_fmus):
    """Whatever the PATH says: a venv's python first on it (as in CI) does not lend its numpy to
    Debian's libpython, which is started as /usr/bin/python3.X."""
    libpython = debian_libpython_without_numpy()
    path = f"{Path(sys.executable).parent}:{os.environ.get('PATH', '/usr/bin:/bin')}"
    env = host_environment(ASMC_COSIM_LIBPYTHON=libpython, PATH=path)
    message = refused(run_host(c_host, hosted_fmus[:1], 1, STEP, env=env))
    assert f"numpy cannot be imported by the Python in {libpython} (ModuleNotFoundError: No module named " \
           f"'numpy'): install numpy for that Python, or set PYTHONPATH" in message


def test_another_python_with_pythonpath_to_numpy_runs_like_the_building_one(c_host, hosted_fmus):
    """The recipe for a machine other than the build machine: any libpython of the same minor
    version, and PYTHONPATH to a site-packages with numpy."""
    libpython = debian_libpython_without_numpy()
    site = str(Path(np.__file__).resolve().parent.parent)
    env = host_environment(ASMC_COSIM_LIBPYTHON=libpython, PYTHONPATH=site)
    other = run_host(c_host, hosted_fmus, 5, STEP, env=env)
    assert other.returncode == 0, other.stdout[-2000:] + other.stderr[-2000:]
    assert rows(other.stdout) == rows(run_host(c_host, hosted_fmus, 5, STEP).stdout)


def test_missing_resources_are_refused_not_a_crash(c_host, hosted_fmus, tmp_path):
    import shutil
    plant = hosted_fmus[0]
    copy = tmp_path / "no_resources"
    shutil.copytree(plant.folder, copy)
    shutil.rmtree(copy / "resources")
    moved = type(plant)(**{**plant.__dict__, "folder": copy})
    message = refused(run_host(c_host, [moved], 1, STEP))
    assert f"the FMU's resources are not at {copy}/resources" in message


def test_a_plain_pythonfmu_binary_cannot_even_be_loaded_by_a_c_host(c_host, plain_fmu_paths, tmp_path):
    """Why the loader exists: pythonfmu's own binary is not linked to libpython."""
    plain = hosted(plain_fmu_paths["RobotPlant"], tmp_path / "plain")
    proc = run_host(c_host, [plain], 1, STEP)
    assert proc.returncode == 2 and "undefined symbol: _Py_NoneStruct" in proc.stderr


# --- third-party C and C++ hosts -----------------------------------------------------------------
def paper_for_one_second(folder: Path, name: str = "paper-constant"):
    """The shipped paper scenario ``name`` (FMI 2.0, or FMI 3.0 FMUs) cut to 1 s."""
    text = (ROOT / "scenarios" / f"{name}.toml").read_text()
    (folder / "paper.toml").write_text(text.replace("stop = 20.0", "stop = 1.0").replace("steady_start = 10.0",
                                                                                         "steady_start = 0.5"))
    return load_scenario(folder / "paper.toml")


@pytest.fixture(scope="module")
def short_paper(tmp_path_factory):
    return paper_for_one_second(tmp_path_factory.mktemp("nph"))


@pytest.mark.parametrize("name", ["paper-constant", "paper-constant-fmi3"])
def test_the_ecos_cpp_program_runs_our_ssp_without_any_preload_like_our_master(name, tmp_path):
    package = export_ssp(paper_for_one_second(tmp_path, name), tmp_path / "paper.ssp", variant="asmc")
    ECOS = Path(require_extra("ecospy").__file__).parent / "binaries" / "ecos"  # the Ecos C++ program
    ECOS.chmod(0o755)
    proc = subprocess.run([str(ECOS), "simulate", "--path", package.name, "--stopTime", "1", "--stepSize", "0.001",
                           "--parameterSet", PARAMETER_SET, "-l", "warn"], cwd=package.parent,
                          env=host_environment(), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    with open(package.parent / "paper.csv", newline="") as f:
        table = list(csv.reader(f))
    header = [h.strip() for h in table[0]]
    last = table[-1]
    ours = run(load_ssp(package, cache=tmp_path / "cache").with_experiment(algorithm="jacobi"))
    time = float(last[header.index("time")])
    k = round(time / 1e-3)  # Ecos's last row is written before its final step
    assert k >= 990 and ours.time[k] == pytest.approx(time)
    for name in ("x", "y", "theta", "v"):  # Ecos writes 6 decimals
        value = float(last[header.index(f"plant::{name}[REAL]")])
        assert value == pytest.approx(ours[f"plant.{name}"][k], abs=1e-5)


def test_an_fmucontainer_holding_our_fmus_runs_in_the_c_host_like_our_master(c_host, short_paper, tmp_path):
    """fmu-manipulation-toolbox's container is a C binary that loads our three FMUs inside it."""
    from asmc_cosim.orchestrator.crosscheck import compared_signals, container_fmu, exposed_name
    sc = short_paper.with_variant("asmc").with_experiment(algorithm="jacobi")
    signals, _ = compared_signals(sc)
    container = hosted(container_fmu(sc, tmp_path / "container", signals), tmp_path / "container_x")
    md_names = {v.valueReference: v.name for v in __import__("fmpy").read_model_description(
        str(container.path)).modelVariables}
    proc = run_host(c_host, [container], 200, sc.experiment.step)
    assert proc.returncode == 0, proc.stderr[-2000:]
    hosted_rows = np.array(rows(proc.stdout)[("container", "a")])
    ours = run(sc)
    for column, vr in enumerate(container.outputs, start=1):
        component, variable = next((c, v) for c, v in signals if exposed_name(c, v) == md_names[vr])
        np.testing.assert_allclose(hosted_rows[:, column], ours[f"{component}.{variable}"][1:201], rtol=1e-12,
                                   atol=1e-12, err_msg=md_names[vr])

