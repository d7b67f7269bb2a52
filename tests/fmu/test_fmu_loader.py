"""The C loader in front of pythonfmu's binary (fmus/loader): how the FMUs are packaged, the build
without a compiler, and results bit-identical to the plain pythonfmu FMUs in every master."""
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from tiers import require_extra
from fmpy import read_model_description

from asmc_cosim.fmus.build import FMUS
from asmc_cosim.orchestrator.cli import EXIT_OK, main
from asmc_cosim.orchestrator.crosscheck import RUNNERS, compared_signals
from asmc_cosim.orchestrator.execution import run
from asmc_cosim.orchestrator.scenario_files import load_scenario
from asmc_cosim.orchestrator.ssp import export_ssp

ROOT = Path(__file__).resolve().parents[2]
BINARIES = {"2.0": "binaries/linux64", "3.0": "binaries/x86_64-linux"}


@pytest.mark.parametrize("fmi_version", ["2.0", "3.0"])
def test_each_fmu_ships_the_loader_as_its_binary_and_pythonfmus_beside_it(fmi_version, fmu_paths, fmi3_fmu_paths,
                                                                          capsys):
    paths = fmu_paths if fmi_version == "2.0" else fmi3_fmu_paths
    for name, path in paths.items():
        with zipfile.ZipFile(path) as archive:
            loader = archive.read(f"{BINARIES[fmi_version]}/{name}.so")
            real = archive.read(f"{BINARIES[fmi_version]}/libpythonfmu-export.so")
        assert b"ASMC_COSIM_LIBPYTHON" in loader and b"ASMC_COSIM_LIBPYTHON" not in real
        assert read_model_description(str(path)).generationTool.endswith("+ asmc-cosim C loader (loads in any FMI host)")
        assert main(["info", str(path)]) == EXIT_OK
        assert "binary: pythonfmu behind the asmc-cosim C loader: loads in any FMI host" in capsys.readouterr().out


def test_the_loader_exports_every_fmi_function_and_nothing_else(fmu_paths, fmi3_fmu_paths, tmp_path):
    """Every function of fmi2Functions.h / fmi3Functions.h, as pythonfmu's binary exports them, plus the
    model-exchange ones that some hosts look up."""
    for version, paths in (("2.0", fmu_paths), ("3.0", fmi3_fmu_paths)):
        with zipfile.ZipFile(paths["RobotPlant"]) as archive:
            archive.extract(f"{BINARIES[version]}/RobotPlant.so", tmp_path / version)
            archive.extract(f"{BINARIES[version]}/libpythonfmu-export.so", tmp_path / version)

        def exported(binary):
            out = subprocess.run(["nm", "-D", "--defined-only", str(binary)], capture_output=True, text=True,
                                 check=True).stdout
            return {line.split()[-1] for line in out.splitlines()}
        ours = exported(tmp_path / version / BINARIES[version] / "RobotPlant.so")
        theirs = exported(tmp_path / version / BINARIES[version] / "libpythonfmu-export.so")
        prefix = "fmi2" if version == "2.0" else "fmi3"
        assert all(symbol.startswith(prefix) for symbol in ours), sorted(ours)
        assert {s for s in theirs if s.startswith(prefix)} <= ours
        assert len(ours) == (44 if version == "2.0" else 75)


def test_without_a_compiler_the_build_gives_the_plain_fmu_and_says_so_in_one_line_per_part(tmp_path):
    env = {**os.environ, "CC": "/nonexistent/cc"}
    proc = subprocess.run([sys.executable, "-m", "asmc_cosim.orchestrator.cli", "build", "--out", str(tmp_path), "RobotPlant"],
                          capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stderr
    no_compiler = "asmc-cosim build: RobotPlant: $CC (/nonexistent/cc) names no program, and $CC overrides cc and gcc"
    assert proc.stderr.splitlines() == [
        f"{no_compiler}; its robot model runs in Python (the co-simulated paper run about 1.4x slower, the same results)",
        f"{no_compiler}; built the plain pythonfmu FMU, which loads in Python hosts only"]
    path = tmp_path / "RobotPlant.fmu"
    assert read_model_description(str(path)).generationTool == \
        "PythonFMU 0.7.0 (robot model in Python: no compiled kernel) (plain: no C loader, loads in Python hosts only)"
    with zipfile.ZipFile(path) as archive:
        assert "binaries/linux64/libpythonfmu-export.so" not in archive.namelist()
    info = subprocess.run([sys.executable, "-m", "asmc_cosim.orchestrator.cli", "validate", str(path)], capture_output=True,
                          text=True)
    assert info.returncode == 0 and "binary: plain pythonfmu: loads only in a Python host" in info.stdout


@pytest.fixture(scope="module")
def packages(fmu_paths, plain_fmu_paths, tmp_path_factory):
    """The 1 s paper loop (ASMC), as a scenario and an SSP, once with the loader FMUs, once with the plain ones."""
    text = (ROOT / "scenarios" / "paper-constant.toml").read_text()
    text = text.replace("stop = 20.0", "stop = 1.0").replace("steady_start = 10.0", "steady_start = 0.5")
    made = {}
    for kind, paths in (("loader", fmu_paths), ("plain", plain_fmu_paths)):
        folder = tmp_path_factory.mktemp(kind)
        kind_text = text
        for name in FMUS:
            kind_text = kind_text.replace(f'fmu = "{name}"', f'fmu = "{paths[name]}"')
        (folder / "paper.toml").write_text(kind_text)
        scenario = load_scenario(folder / "paper.toml").with_variant("asmc").with_experiment(algorithm="jacobi")
        made[kind] = scenario, export_ssp(scenario, folder / "paper.ssp")
    return made


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_our_master_gives_bit_identical_results_with_the_loader(packages, algorithm):
    results = {kind: run(scenario.with_experiment(algorithm=algorithm)) for kind, (scenario, _) in packages.items()}
    assert results["plain"].signals and results["plain"].status == "completed"
    for name in results["plain"].signals:
        assert np.array_equal(results["loader"][name], results["plain"][name]), name


@pytest.mark.parametrize("master", ["ecospy", "libcosimpy", "fmucontainer"])
def test_third_party_masters_give_bit_identical_results_with_the_loader(packages, master):
    from asmc_cosim.orchestrator.extras import MASTER_MODULES
    require_extra(MASTER_MODULES[master])
    outputs = {}
    for kind, (scenario, package) in packages.items():
        compared, _ = compared_signals(scenario)
        exp = scenario.experiment
        outputs[kind] = RUNNERS[master](scenario, package, exp.steps, exp.step, compared)
    assert outputs["loader"].shape[0] >= 999 and np.array_equal(outputs["loader"], outputs["plain"])
