"""FMU build: fmpy validate, declared interface, reproducibility, bundling, cache, CLI."""
import hashlib
import importlib.util
import os
import subprocess
import sys
import zipfile

import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from asmc_cosim.fmus.asmc_controller_fmu import MIXED_UNITS
from asmc_cosim.fmus.build import FMUS, build_all, cached_fmu, package_name
from asmc_cosim.orchestrator.cli import main

INPUTS = {"RobotPlant": ["tau_l", "tau_r"], "ReferenceTrajectory": [],
          "AsmcController": ["x", "y", "theta", "v", "w", "x_r", "y_r", "theta_r", "v_r", "w_r", "vdot_r", "wdot_r"]}


@pytest.mark.parametrize("name", list(FMUS))
def test_fmpy_validate_finds_no_problem(fmu_paths, name):
    assert validate_fmu(str(fmu_paths[name])) == []


@pytest.mark.parametrize("name", list(FMUS))
def test_interface_declares_causality_units_and_capabilities(fmu_paths, name):
    md = read_model_description(str(fmu_paths[name]))
    assert md.fmiVersion == "2.0" and md.coSimulation.modelIdentifier == name
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    inputs = [v.name for v in md.modelVariables if v.causality == "input"]
    assert inputs == INPUTS[name]
    for v in md.modelVariables:
        if v.type == "Real" and not (name == "AsmcController" and v.name in MIXED_UNITS):
            assert v.unit, f"{name}.{v.name} declares no unit"
    units = {u.name for u in md.unitDefinitions}
    assert {v.unit for v in md.modelVariables if v.unit} <= units
    assert md.defaultExperiment.stepSize == "0.001" or float(md.defaultExperiment.stepSize) == 1e-3


def test_plant_and_reference_outputs_do_not_depend_on_inputs(fmu_paths):
    for name in ("RobotPlant", "ReferenceTrajectory"):
        md = read_model_description(str(fmu_paths[name]))
        assert md.outputs and all(u.dependencies == [] for u in md.outputs)


def test_controller_torques_are_declared_direct_feedthrough(fmu_paths):
    md = read_model_description(str(fmu_paths["AsmcController"]))
    inputs = [v for v in md.modelVariables if v.causality == "input"]
    deps = {u.variable.name: u.dependencies for u in md.outputs}
    assert deps["tau_l"] == inputs and deps["tau_r"] == inputs
    assert deps["W_norm1"] == [] and deps["guard_count"] == []  # state only


def test_fixed_and_tunable_parameters_are_marked(fmu_paths):
    plant = {v.name: v for v in read_model_description(str(fmu_paths["RobotPlant"])).modelVariables}
    assert plant["r"].variability == "fixed" and plant["tau_d_amp_l"].variability == "tunable"
    assert plant["m"].variability == plant["I"].variability == "tunable"  # a payload (timed events)
    ctrl = {v.name: v for v in read_model_description(str(fmu_paths["AsmcController"])).modelVariables}
    assert ctrl["q1"].variability == "tunable" and ctrl["lambda1"].variability == "fixed"
    assert ctrl["algorithm"].type == "String" and ctrl["invert_A"].type == "Boolean" and ctrl["nodes"].type == "Integer"


def _digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_two_builds_are_byte_identical(fmu_paths, tmp_path):
    again = build_all(tmp_path)
    for name, path in fmu_paths.items():
        assert _digest(path) == _digest(again[name]), name


def test_each_fmu_bundles_a_uniquely_named_package_and_requirements(fmu_paths):
    packages = set()
    for name, path in fmu_paths.items():
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
            package = package_name(FMUS[name])
            assert f"resources/{package}/model/control.py" in names
            assert f"resources/{package}/fmi/slave.py" in names
            assert "resources/pythonfmu/fmi2slave.py" in names
            assert z.read("resources/requirements.txt").decode().split() == ["numpy"]
            assert z.read("resources/slavemodule.txt").decode().strip() == f"{package}_fmu"
            assert not any(n.startswith("resources/fmus/") for n in names)
        packages.add(package)
    assert len(packages) == 3


def test_every_bundled_source_has_a_hash_checked_pyc_that_python_accepts_after_extraction(fmu_paths):
    """Extraction gives the files new times, so only a hash-checked pyc is used: its flags say so
    and its hash is the source's (what the import system compares)."""
    tag = sys.implementation.cache_tag
    for name, path in fmu_paths.items():
        with zipfile.ZipFile(path) as z:
            sources = [n for n in z.namelist() if n.startswith("resources/") and n.endswith(".py")]
            assert len(sources) > 10, name
            for source in sources:
                folder, _, file = source.rpartition("/")
                pyc = z.read(f"{folder}/__pycache__/{file[:-3]}.{tag}.pyc")
                assert pyc[:4] == importlib.util.MAGIC_NUMBER, source
                assert int.from_bytes(pyc[4:8], "little") == 0b11, source  # hash-based, checked
                assert pyc[8:16] == importlib.util.source_hash(z.read(source)), source


def test_cache_builds_on_first_use_only(tmp_path, monkeypatch):
    monkeypatch.setenv("ASMC_COSIM_CACHE", str(tmp_path / "cache"))
    first = cached_fmu("ReferenceTrajectory")
    stamp = os.stat(first).st_mtime_ns
    second = cached_fmu("ReferenceTrajectory")
    assert first == second and os.stat(second).st_mtime_ns == stamp
    assert validate_fmu(str(first)) == []
    assert not [p for p in first.parent.iterdir() if p.name.startswith(".staging_")]


def test_two_pythons_on_one_machine_get_an_fmu_each_built_for_it(tmp_path, monkeypatch):
    """Issue 39: the loader records the Python that built the FMU (python=sys.executable), so a second
    virtual environment must not reuse the first one's FMU."""
    import site
    import sysconfig
    import venv
    import zipfile
    from pathlib import Path
    monkeypatch.setenv("ASMC_COSIM_CACHE", str(tmp_path / "cache"))
    ours = cached_fmu("ReferenceTrajectory")
    venv.create(tmp_path / "other-venv", symlinks=True)  # a second environment (no pip: it borrows our packages)
    other = tmp_path / "other-venv" / "bin" / "python"
    purelib = Path(subprocess.run([str(other), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                                  capture_output=True, text=True, check=True).stdout.strip())
    (purelib / "borrowed.pth").write_text("\n".join([*site.getsitepackages(), sysconfig.get_path("purelib")]) + "\n")
    monkeypatch.setattr(sys, "executable", str(other))
    theirs = cached_fmu("ReferenceTrajectory")
    assert theirs != ours and ours.is_file() and theirs.is_file()
    assert len([e for e in (tmp_path / "cache").iterdir() if not e.name.startswith(".")]) == 2
    binary = "binaries/linux64/ReferenceTrajectory.so"  # the C loader, which holds the building Python's path
    with zipfile.ZipFile(theirs) as z, zipfile.ZipFile(ours) as o:
        assert str(other).encode() in z.read(binary) and str(other).encode() not in o.read(binary)


def test_cli_build_writes_all_three(tmp_path, capsys):
    assert main(["build", "--out", str(tmp_path)]) == 0
    assert sorted(p.name for p in tmp_path.glob("*.fmu")) == ["AsmcController.fmu", "ReferenceTrajectory.fmu",
                                                              "RobotPlant.fmu"]
    assert "RobotPlant" in capsys.readouterr().out


def test_cli_build_rejects_an_unknown_fmu(tmp_path, capsys):
    assert main(["build", "--out", str(tmp_path), "Nope"]) == 2
    assert "unknown FMU Nope" in capsys.readouterr().err


def test_the_documented_interface_tables_match_the_adapters():
    from pathlib import Path

    from asmc_cosim.fmus.interface_doc import all_tables
    readme = (Path(__file__).resolve().parents[2] / "docs" / "fmus.md").read_text()
    begin, end = "<!-- interface tables: begin -->\n", "\n<!-- interface tables: end -->"
    assert readme[readme.index(begin) + len(begin):readme.index(end)] == all_tables(), \
        "docs/fmus.md's interface tables are stale: paste the output of `python -m asmc_cosim.fmus.interface_doc`"


def test_the_first_use_of_a_source_version_says_which_fmu_it_builds(tmp_path):
    """Issue 35 item 2: building takes seconds, once per FMU and source version: said on stderr, once."""
    import os
    import subprocess
    import sys
    code = "from asmc_cosim.fmus.build import cached_fmu; print(cached_fmu('ReferenceTrajectory'))"
    env = {**os.environ, "ASMC_COSIM_CACHE": str(tmp_path / "cache")}
    first = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert first.returncode == 0, first.stderr
    assert first.stderr.startswith("asmc-cosim: building the ReferenceTrajectory FMU (FMI 2.0") and \
        str(tmp_path / "cache") in first.stderr, first.stderr
    again = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert again.returncode == 0 and again.stderr == "" and again.stdout == first.stdout, again.stderr
