"""The controller FMU carries the compiled WNN kernel (issue 16); built without a compiler it runs the numpy
code, says so, and gives bit-identical results."""
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
from fmpy import read_model_description

from asmc_cosim.orchestrator.observers import read_csv

ROOT = Path(__file__).resolve().parents[2]


def test_the_controller_fmu_carries_the_kernel_and_the_others_do_not(fmu_paths, fmi3_fmu_paths):
    for paths in (fmu_paths, fmi3_fmu_paths):
        for name, path in paths.items():
            with zipfile.ZipFile(path) as archive:
                carried = [n for n in archive.namelist() if "/model/libwnn_kernel-" in n and n.endswith(".so")]
            tool = read_model_description(str(path)).generationTool
            if name == "AsmcController":
                assert len(carried) == 1 and "+ compiled WNN kernel +" in tool, (carried, tool)
            else:
                assert carried == [] and "WNN" not in tool, (carried, tool)


def _run_with_controller(controller: Path, out: Path) -> dict:
    """2 s of the paper's ASMC loop with this controller FMU, in a process of its own (one build of a
    source per process: the bundled package is imported once)."""
    text = (ROOT / "scenarios" / "paper-constant.toml").read_text()
    text = text.replace("stop = 20.0", "stop = 2.0").replace("steady_start = 10.0", "steady_start = 1.0")
    text = text.replace('fmu = "AsmcController"', f'fmu = "{controller}"')
    scenario = out.with_suffix(".toml")
    scenario.write_text(text)
    done = subprocess.run([sys.executable, "-m", "asmc_cosim.orchestrator.cli", "run", str(scenario), "--variant",
                           "asmc", "--out", str(out), "--quiet", "--no-plots"], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    time_, columns = read_csv(out / "results.csv")
    return {"time": time_, **columns}


def test_a_controller_built_without_a_compiler_runs_numpy_says_so_and_gives_the_same_results(tmp_path, fmu_paths):
    env = {**os.environ, "CC": str(tmp_path / "no-such-cc")}
    built = subprocess.run([sys.executable, "-m", "asmc_cosim.orchestrator.cli", "build", "--out", str(tmp_path),
                            "AsmcController"], capture_output=True, text=True, env=env, timeout=300)
    assert built.returncode == 0, built.stderr
    assert built.stderr.splitlines()[0] == (
        f"asmc-cosim build: AsmcController: $CC ({env['CC']}) names no program, and $CC overrides cc and gcc; its "
        "WNN runs in numpy (about 2.5x slower, the same results)")
    numpy_fmu = tmp_path / "AsmcController.fmu"
    with zipfile.ZipFile(numpy_fmu) as archive:
        assert not [n for n in archive.namelist() if n.endswith(".so") and "wnn" in n]
    assert read_model_description(str(numpy_fmu)).generationTool == \
        "PythonFMU 0.7.0 (WNN in numpy: no compiled kernel) (plain: no C loader, loads in Python hosts only)"
    compiled = _run_with_controller(fmu_paths["AsmcController"], tmp_path / "compiled")
    in_numpy = _run_with_controller(numpy_fmu, tmp_path / "numpy")
    assert len(compiled["time"]) == 2001 and set(compiled) == set(in_numpy)
    for name in compiled:
        assert np.array_equal(compiled[name], in_numpy[name]), name
