"""Case 13: every FMU uses its own code in a shared process, and runs where the project is not installed."""
import json
import math
import subprocess
import sys
import venv
from pathlib import Path

import pytest
from fmi_helpers import OK, LoggedSlave

import asmc_cosim.fmus.model.control
from asmc_cosim.fmus.build import FMUS, package_name

PIP = ["-m", "pip", "install", "--quiet", "--disable-pip-version-check"]


def test_three_fmus_and_the_master_share_one_process_each_with_its_own_code(fmu_paths):
    """Each FMU imports its bundled package, named after the FMU and its source hash, so it never
    picks up the host's ``fmus`` or another FMU's copy; an identical build may share one copy."""
    slaves = {name: LoggedSlave(path, instance_name=name) for name, path in fmu_paths.items()}
    try:
        for name, slave in slaves.items():
            slave.initialize()
            assert slave.status("doStep", 0.0, 1e-3) == OK
        packages = {name: package_name(FMUS[name]) for name in slaves}
        assert len(set(packages.values())) == 3
        host = Path(asmc_cosim.fmus.model.control.__file__).resolve()
        for name, package in packages.items():
            module = sys.modules[f"{package}.model.control"]
            assert module is not asmc_cosim.fmus.model.control
            assert f"/resources/{package}/model/control.py" in Path(module.__file__).as_posix(), name
            adapter = sys.modules[f"{package}.{FMUS[name].adapter_module}"]
            assert Path(adapter.__file__).resolve() != host.parent.parent / f"{FMUS[name].adapter_module}.py"
    finally:
        for slave in slaves.values():
            slave.close()


def test_many_instantiations_in_one_process(fmu_paths):
    """pythonfmu 0.7.0 over-releases the entry module's globals at each instantiate (see fmus/build.py)."""
    for i in range(40):
        slave = LoggedSlave(fmu_paths["ReferenceTrajectory"], instance_name=f"r{i}")
        slave.initialize()
        assert slave.status("doStep", 0.0, 0.1) == OK
        slave.close()


def _make_venv(folder: Path, *packages: str) -> Path:
    venv.create(folder, with_pip=True)
    python = folder / "bin" / "python"
    subprocess.run([str(python), *PIP, *packages], check=True, capture_output=True, text=True)
    return python


@pytest.fixture(scope="module")
def bare_python(tmp_path_factory):
    """A fresh virtual environment with fmpy and numpy only: neither this project nor pythonfmu."""
    return _make_venv(tmp_path_factory.mktemp("venv-fmpy"), "fmpy==0.3.32", "numpy")


RUNNER = r"""
import importlib.util, json, sys
assert all(importlib.util.find_spec(name) is None for name in ("asmc_cosim", "fmus", "pythonfmu"))
from fmpy import simulate_fmu
paths = json.loads(sys.argv[1])
plant = simulate_fmu(paths["RobotPlant"], stop_time=1.0, step_size=1e-3,
                     start_values={"v0": 1.0, "w0": 0.2, "tau_d_const_l": 0.5})
ref = simulate_fmu(paths["ReferenceTrajectory"], stop_time=1.0, step_size=1e-3)
ctrl = simulate_fmu(paths["AsmcController"], stop_time=1.0, step_size=1e-3,
                    start_values={"x": 3.0, "y": 4.0, "x_r": 1.0, "v_r": 5.0})
print(json.dumps({"plant_x": plant["x"][-1], "ref_x": ref["x_r"][-1], "tau_l": ctrl["tau_l"][-1],
                  "W_norm1": ctrl["W_norm1"][-1]}))
"""


@pytest.mark.slow  # a virtual environment of its own (15 s)
def test_each_fmu_runs_in_an_environment_without_the_project(bare_python, fmu_paths):
    proc = subprocess.run([str(bare_python), "-c", RUNNER, json.dumps({k: str(v) for k, v in fmu_paths.items()})],
                          capture_output=True, text=True, cwd="/")
    assert proc.returncode == 0, proc.stderr[-2000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    from asmc_cosim.fmus.model import ArcReference, Disturbance, RobotPlant
    plant = RobotPlant(disturbance=Disturbance(constant=(0.5, 0.0)), initial_state=(0, 0, 0, 1.0, 0.2))
    for k in range(1000):
        plant.step(k * 1e-3, 1e-3, 0.0, 0.0)
    assert got["plant_x"] == pytest.approx(plant.state[0], abs=1e-12)
    assert got["ref_x"] == pytest.approx(ArcReference().evaluate(1.0).x, abs=1e-12)
    assert math.isfinite(got["tau_l"]) and got["W_norm1"] > 0.0


@pytest.mark.slow  # pip installs into a virtual environment (10 s)
def test_pythonfmu_deploy_installs_the_fmus_requirements(tmp_path, fmu_paths):
    python = _make_venv(tmp_path / "venv-deploy", "pythonfmu==0.7.0")
    check = [str(python), "-c", "import numpy"]
    assert subprocess.run(check, capture_output=True).returncode != 0
    deploy = subprocess.run([str(python), "-m", "pythonfmu", "deploy", "-f", str(fmu_paths["RobotPlant"])],
                            capture_output=True, text=True)
    assert deploy.returncode == 0, deploy.stderr[-2000:]
    assert subprocess.run(check, capture_output=True).returncode == 0
