"""Process exit with our FMUs loaded: never an abort, in any host (docs/fmi.md, "At process exit").

pythonfmu's binary releases its interpreter-state shared_ptr twice at exit (a C++ static
destructor, then its __attribute__((destructor))), corrupting the heap at random.  The C loader
empties the pointer from an exit handler that runs first; the master does the same for plain
pythonfmu binaries.  Each check starts many fresh processes, because the corruption shows only
at exit and only sometimes.  The deterministic evidence is valgrind's: the invalid read in
pythonfmu's own binary (the control), none in ours.

The repeated checks start fresh_processes() processes per FMU or command: 50 in the full tier (.ci/run),
a handful in the default tier (tiers.py)."""
import os
import shutil
import subprocess
import sys
import sysconfig
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
import numpy as np
from c_host import build_c_host, host_environment, hosted, run_host
from tiers import fresh_processes

from asmc_cosim.fmus.build import FMUS

ROOT = Path(__file__).resolve().parents[2]
SITE = str(Path(np.__file__).resolve().parent.parent)
LIBPYTHON = str(Path(sysconfig.get_config_var("LIBDIR")) / sysconfig.get_config_var("INSTSONAME"))

#: One FMU through fmpy's high-level entry point: instantiate, 20 steps, terminate, free, exit.
FMPY_RUN = ("import sys; from fmpy import simulate_fmu; "
            "simulate_fmu(sys.argv[1], stop_time=0.02, step_size=1e-3, output_interval=1e-3)")


def run_many(commands: list[list[str]], **kwargs) -> list[subprocess.CompletedProcess]:
    """Run the commands two at a time (the machine has two cores)."""
    with ThreadPoolExecutor(max_workers=2) as pool:
        return list(pool.map(lambda c: subprocess.run(c, capture_output=True, text=True, timeout=300, **kwargs),
                             commands))


def failures(results: list[subprocess.CompletedProcess]) -> list[str]:
    return [f"exit {r.returncode}: {(r.stderr or r.stdout)[-300:]}" for r in results if r.returncode != 0]


@pytest.mark.parametrize("fmi_version", ["2.0", "3.0"])
def test_many_python_processes_per_fmu_run_free_and_exit_without_an_abort(fmi_version, fmu_paths, fmi3_fmu_paths):
    paths = fmu_paths if fmi_version == "2.0" else fmi3_fmu_paths
    commands = [[sys.executable, "-c", FMPY_RUN, str(paths[name])] for name in FMUS for _ in range(fresh_processes())]
    results = run_many(commands)
    assert len(results) == 3 * fresh_processes() and failures(results) == []


@pytest.mark.parametrize("command", ["run", "compare"])
def test_many_cli_runs_exit_without_an_abort(command, tmp_path):
    """The supervised child used to report "crashed (SIGABRT) in termination" after every step was done."""
    scenario = str(ROOT / "scenarios" / "paper-constant.toml")
    cli = [sys.executable, "-m", "asmc_cosim.orchestrator.cli", command, scenario, "--stop", "0.02", "--no-plots", "--quiet"]
    results = run_many([cli + ["--out", str(tmp_path / str(k))] for k in range(fresh_processes())])
    assert len(results) == fresh_processes() and failures(results) == []
    assert all("crashed" not in (r.stdout + r.stderr) for r in results)


@pytest.fixture(scope="module")
def c_host(tmp_path_factory):
    return build_c_host(tmp_path_factory.mktemp("c_host"))


@pytest.mark.parametrize("fmi_version", ["2.0", "3.0"])
def test_many_c_host_processes_per_fmu_exit_without_an_abort(fmi_version, c_host, fmu_paths, fmi3_fmu_paths,
                                                               tmp_path):
    paths = fmu_paths if fmi_version == "2.0" else fmi3_fmu_paths
    fmus = [hosted(paths[name], tmp_path / name) for name in FMUS]
    with ThreadPoolExecutor(max_workers=2) as pool:
        results = list(pool.map(lambda f: run_host(c_host, [f], 20, 1e-3), [f for f in fmus for _ in range(fresh_processes())]))
    assert len(results) == 3 * fresh_processes() and failures(results) == []


def test_a_host_that_embeds_python_without_starting_it_runs_and_exits_cleanly(c_host, fmu_paths, tmp_path):
    """libpython already loaded with global symbols but not initialised (a tool with a Python plugin
    layer): the loader starts it, and the process exits 0, every time."""
    ours = hosted(fmu_paths["AsmcController"], tmp_path / "ours")
    results = [run_host(c_host, [ours], 20, 1e-3, "--libpython", LIBPYTHON) for _ in range(5)]
    assert failures(results) == []


VALGRIND_ERRORS = ("Invalid read", "Invalid write", "Invalid free", "Mismatched free", "definitely lost in")


def valgrind_errors_in(log: str, marker: str) -> list[str]:
    """valgrind's error blocks whose stack or allocation mentions ``marker``."""
    blocks, current = [], []
    for line in log.splitlines():
        text = line.split("== ", 1)[-1]
        if not text.strip():
            if current:
                blocks.append("\n".join(current))
            current = []
        else:
            current.append(text)
    return [b for b in blocks if b.startswith(VALGRIND_ERRORS) and marker in b]


@pytest.mark.slow
def test_valgrind_finds_no_invalid_access_in_our_binaries_over_the_whole_c_host_lifecycle(
        c_host, fmu_paths, plain_fmu_paths, tmp_path):
    """Two of our FMUs in one C host (two instances each, reset, a new instance after the last
    free, exit) under valgrind: no invalid read, write or free and no definite leak in the loader
    or pythonfmu's binary.  The control: pythonfmu's own binary shows the invalid read at exit."""
    if shutil.which("valgrind") is None:
        pytest.fail("valgrind is missing (.ci/run installs it)")
    fmus = [hosted(fmu_paths[name], tmp_path / name) for name in ("AsmcController", "RobotPlant")]
    ours = run_host(c_host, fmus, 10, 1e-3, prefix=["valgrind", "--leak-check=full",
                                                      f"--log-file={tmp_path / 'ours.log'}"])
    assert ours.returncode == 0, ours.stderr[-2000:]
    log = (tmp_path / "ours.log").read_text()
    assert "ERROR SUMMARY" in log
    assert valgrind_errors_in(log, "/binaries/") == []
    plain = hosted(plain_fmu_paths["AsmcController"], tmp_path / "plain")
    run_host(c_host, [plain], 10, 1e-3, "--libpython", LIBPYTHON, env=host_environment(PYTHONPATH=SITE),
             prefix=["valgrind", f"--log-file={tmp_path / 'plain.log'}"])
    found = valgrind_errors_in((tmp_path / "plain.log").read_text(), "/binaries/")
    assert any("finalizePythonInterpreter" in b and "free'd" in b for b in found), found


def test_the_loader_keeps_sys_path_from_growing_per_instance_in_a_python_host(fmu_paths, plain_fmu_paths):
    """pythonfmu puts the resources folder on sys.path at every instantiate; the loader removes the repeats."""
    # guard_pythonfmu_exit: as in any Python host of a plain pythonfmu FMU, or its exit corrupts the heap at
    # random (a SIGABRT here in 1 CI run of many before the guard was added to this test)
    code = ("import sys; from fmpy import read_model_description, extract; from fmpy.fmi2 import FMU2Slave\n"
            "from asmc_cosim.orchestrator.fmu import guard_pythonfmu_exit\n"
            "md = read_model_description(sys.argv[1]); d = extract(sys.argv[1]); n = len(sys.path)\n"
            "for _ in range(20):\n"
            "    s = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier='RobotPlant', instanceName='a')\n"
            "    s.instantiate(); guard_pythonfmu_exit(s.dll); s.fmi2FreeInstance(s.component)\n"
            "print(len(sys.path) - n)")
    growth = {kind: int(subprocess.run([sys.executable, "-c", code, str(paths["RobotPlant"])], capture_output=True,
                                       text=True, check=True).stdout)
              for kind, paths in (("loader", fmu_paths), ("plain", plain_fmu_paths))}
    assert growth == {"loader": 1, "plain": 20}


#: compare in this process; a SIGINT to itself half-way through the 2nd variant (delivered during a
#: sleep, so valgrind's deferred signal delivery lands it inside the run), then exit.
INTERRUPTED_COMPARE = """
import os, signal, sys, time
from asmc_cosim.orchestrator.api import compare_scenario
from asmc_cosim.orchestrator.execution import SimulationFailed
sent = []
def factory(variant):
    def progress(k, n):
        if variant == "asmc" and k >= n // 2 and not sent:
            sent.append(os.kill(os.getpid(), signal.SIGINT))
            time.sleep(0.2)
    return progress
try:
    compare_scenario(sys.argv[1], out=sys.argv[2], plots=False, progress_factory=factory, stop=0.05)
except SimulationFailed as err:
    print(err.result.variant, err.result.status)
"""


@pytest.mark.slow
def test_valgrind_finds_no_invalid_access_after_ctrl_c_in_the_second_variant_of_compare(tmp_path):
    """Issue 13 item 6: Ctrl-C in the 2nd variant of compare once made the process abort with
    "corrupted double-linked list".  Under valgrind, the interrupted compare (instances of the 1st
    variant freed, the 2nd's freed after the interrupt, exit) shows no invalid access in an FMU binary."""
    if shutil.which("valgrind") is None:
        pytest.fail("valgrind is missing (.ci/run installs it)")
    log = tmp_path / "valgrind.log"
    done = subprocess.run(["valgrind", f"--log-file={log}", sys.executable, "-c", INTERRUPTED_COMPARE,
                           str(ROOT / "scenarios" / "paper-constant.toml"), str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=1800, env={**os.environ, "PYTHONMALLOC": "malloc"})
    assert done.returncode == 0 and done.stdout.strip() == "asmc interrupted", done.stdout + done.stderr[-2000:]
    text = log.read_text()
    assert "ERROR SUMMARY" in text
    assert valgrind_errors_in(text, "/binaries/") == []
