"""The FMUs carry the compiled kernels (issue 16): the controller the WNN kernel and the robot kernel (its
sliding surface), the plant the robot kernel (its RK4 step), the reference none; built without a compiler an
FMU runs the Python code, says so, and gives bit-identical results."""
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
from fmpy import read_model_description

from asmc_cosim.orchestrator.observers import read_csv

ROOT = Path(__file__).resolve().parents[2]


#: The kernels each FMU carries: (the library's stem, its name in generationTool).
CARRIED = {"AsmcController": [("libwnn_kernel", "WNN kernel"), ("librobot_kernel", "robot kernel")],
           "RobotPlant": [("librobot_kernel", "robot kernel")], "ReferenceTrajectory": []}


def test_each_fmu_carries_the_kernels_of_its_model_and_no_other(fmu_paths, fmi3_fmu_paths):
    for paths in (fmu_paths, fmi3_fmu_paths):
        for name, path in paths.items():
            with zipfile.ZipFile(path) as archive:
                carried = sorted(n.rsplit("/", 1)[1].rsplit("-", 1)[0] for n in archive.namelist()
                                 if "/model/lib" in n and n.endswith(".so"))
            tool = read_model_description(str(path)).generationTool
            expected = CARRIED[name]
            assert carried == sorted(stem for stem, _ in expected), (name, carried)
            assert "".join(f" + compiled {kernel}" for _, kernel in expected) + " + asmc-cosim C loader" in tool, tool
            assert "no compiled kernel" not in tool, tool


def _run_with(controller: Path, plant: Path, out: Path) -> dict:
    """2 s of the paper's ASMC loop with these controller and plant FMUs, in a process of its own (one build
    of a source per process: the bundled package is imported once)."""
    text = (ROOT / "scenarios" / "paper-constant.toml").read_text()
    text = text.replace("stop = 20.0", "stop = 2.0").replace("steady_start = 10.0", "steady_start = 1.0")
    text = text.replace('fmu = "AsmcController"', f'fmu = "{controller}"').replace('fmu = "RobotPlant"',
                                                                                 f'fmu = "{plant}"')
    scenario = out.with_suffix(".toml")
    scenario.write_text(text)
    done = subprocess.run([sys.executable, "-m", "asmc_cosim.orchestrator.cli", "run", str(scenario), "--variant",
                           "asmc", "--out", str(out), "--quiet", "--no-plots"], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    time_, columns = read_csv(out / "results.csv")
    return {"time": time_, **columns}


ROBOT_MODEL_IN_PYTHON = "its robot model runs in Python (the co-simulated paper run about 1.4x slower, the same results)"


def test_fmus_built_without_a_compiler_run_the_python_code_say_so_and_give_the_same_results(tmp_path, fmu_paths):
    env = {**os.environ, "CC": str(tmp_path / "no-such-cc")}
    built = subprocess.run([sys.executable, "-m", "asmc_cosim.orchestrator.cli", "build", "--out", str(tmp_path),
                            "AsmcController", "RobotPlant"], capture_output=True, text=True, env=env, timeout=300)
    assert built.returncode == 0, built.stderr
    no_compiler = f"$CC ({env['CC']}) names no program, and $CC overrides cc and gcc"
    said = built.stderr.splitlines()
    assert said[:2] == [
        f"asmc-cosim build: AsmcController: {no_compiler}; its WNN runs in numpy (about 2.5x slower, the same results)",
        f"asmc-cosim build: AsmcController: {no_compiler}; {ROBOT_MODEL_IN_PYTHON}"], said
    assert f"asmc-cosim build: RobotPlant: {no_compiler}; {ROBOT_MODEL_IN_PYTHON}" in said
    python_fmus = {name: tmp_path / f"{name}.fmu" for name in ("AsmcController", "RobotPlant")}
    for path in python_fmus.values():
        with zipfile.ZipFile(path) as archive:
            assert not [n for n in archive.namelist() if n.endswith(".so") and "kernel" in n]
    assert read_model_description(str(python_fmus["AsmcController"])).generationTool == \
        "PythonFMU 0.7.0 (WNN in numpy: no compiled kernel) (robot model in Python: no compiled kernel) (plain: no C " \
        "loader, loads in Python hosts only)"
    compiled = _run_with(fmu_paths["AsmcController"], fmu_paths["RobotPlant"], tmp_path / "compiled")
    in_python = _run_with(python_fmus["AsmcController"], python_fmus["RobotPlant"], tmp_path / "python")
    assert len(compiled["time"]) == 2001 and set(compiled) == set(in_python)
    for name in compiled:
        assert np.array_equal(compiled[name], in_python[name]), name
