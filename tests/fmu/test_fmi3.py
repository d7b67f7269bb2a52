"""FMI 3.0: the same three FMUs built with pythonfmu3 from the same adapters, and the master running them."""
import json
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import tiers

from asmc_cosim.fmus.build import FMUS
from asmc_cosim.orchestrator.cli import EXIT_OK, main
from asmc_cosim.orchestrator.execution import run
from asmc_cosim.orchestrator.observers import read_csv
from asmc_cosim.orchestrator.scenario_files import load_scenario

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


@pytest.fixture(scope="module")
def fmi3_paths(fmi3_fmu_paths):
    return fmi3_fmu_paths


def test_the_fmi3_fmus_pass_fmpy_validate_and_declare_units_ranges_and_dependencies(fmi3_paths, capsys):
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu
    for name, path in fmi3_paths.items():
        assert validate_fmu(str(path)) == [], name
        md = read_model_description(str(path))
        assert md.fmiVersion == "3.0" and md.coSimulation.modelIdentifier == name
        assert [v.name for v in md.modelVariables if v.causality == "independent"] == ["time"]
    assert main(["validate", *map(str, fmi3_paths.values())]) == EXIT_OK
    assert capsys.readouterr().out.count(": valid") == 3
    md = read_model_description(str(fmi3_paths["AsmcController"]))
    tau = next(v for v in md.modelVariables if v.name == "tau_l")
    assert tau.type == "Float64" and tau.unit == "N.m"
    deps = {o.variable.name: [d.name for d in o.dependencies] for o in md.outputs}
    assert "x" in deps["tau_l"] and deps["W_norm1"] == []
    plant = read_model_description(str(fmi3_paths["RobotPlant"]))
    m = next(v for v in plant.modelVariables if v.name == "m")
    assert m.unit == "kg" and float(m.min) == 5e-324  # > 0, as the model needs (fmus.model.quantity)


def test_the_fmi3_and_fmi2_builds_bundle_the_same_adapter_code(fmi3_paths, fmu_paths):
    """No duplicated adapters: the bundled packages differ only in fmi/flavour.py."""
    for name in FMUS:
        files = {}
        for version, path in (("2", fmu_paths[name]), ("3", fmi3_paths[name])):
            with zipfile.ZipFile(path) as z:
                files[version] = {n.split("/", 2)[2]: z.read(n) for n in z.namelist()
                                  if n.startswith("resources/asmc_") and n.count("/") >= 2 and n.endswith(".py")}
        assert set(files["2"]) == set(files["3"])
        differing = sorted(n for n in files["2"] if files["2"][n] != files["3"][n])
        assert differing == ["fmi/flavour.py"], name


def test_the_paper_scenario_with_fmi3_fmus_equals_the_fmi2_one():
    fmi2 = load_scenario(SCENARIOS / "paper-constant.toml").with_experiment(stop=6.0)
    fmi3 = load_scenario(SCENARIOS / "paper-constant-fmi3.toml").with_experiment(stop=6.0)
    assert {c.archive.fmi_version for c in fmi3.components.values()} == {"3.0"}
    for variant in ("smc", "asmc"):
        a, b = run(fmi2, variant), run(fmi3, variant)
        assert np.array_equal(a.time, b.time)
        for name in a.signals:
            assert np.array_equal(a[name], b[name]), (variant, name)


def test_a_mixed_fmi2_fmi3_scenario_runs_through_the_cli_and_equals_the_fmi2_one(tmp_path):
    versions = {n: c.archive.fmi_version for n, c in load_scenario(SCENARIOS / "mixed-fmi2-fmi3.toml").components.items()}
    assert versions == {"plant": "2.0", "controller": "3.0", "reference": "2.0"}
    for name in ("mixed-fmi2-fmi3", "paper-constant"):
        proc = tiers.cli("run", SCENARIOS / f"{name}.toml", "--variant", "asmc", "--stop", "3", "--out", tmp_path / name,
                         "--quiet", "--no-plots")
        assert proc.returncode == 0, proc.stderr
    t_mixed, mixed = read_csv(tmp_path / "mixed-fmi2-fmi3" / "results.csv")
    t_ref, ref = read_csv(tmp_path / "paper-constant" / "results.csv")
    assert np.array_equal(t_mixed, t_ref) and all(np.array_equal(mixed[k], ref[k]) for k in ref)
    meta = json.loads((tmp_path / "mixed-fmi2-fmi3" / "metadata.json").read_text())
    assert meta["status"] == "completed"


def test_the_fmi3_guards_refuse_a_wrong_step_and_name_the_fmi3_call(fmi3_paths, tmp_path):
    from fmpy import extract, read_model_description
    from fmpy.fmi3 import FMU3Slave
    path = fmi3_paths["RobotPlant"]
    md = read_model_description(str(path))
    messages = []
    fmu = FMU3Slave(guid=md.guid, unzipDirectory=extract(str(path), str(tmp_path / "x")),
                    modelIdentifier="RobotPlant", instanceName="p")
    from fmpy.fmi3 import fmi3LogMessageCallback
    callback = fmi3LogMessageCallback(lambda env, status, category, message: messages.append((status, message)))
    fmu.instantiate(loggingOn=True, logMessage=callback)
    try:
        fmu.enterInitializationMode(startTime=0.0)
        fmu.exitInitializationMode()
        fmu.doStep(0.0, 0.01)
        from fmpy.fmi1 import FMICallException
        with pytest.raises(FMICallException) as err:
            fmu.doStep(0.5, 0.01)  # does not continue the previous step
        assert err.value.status == 2  # Discard, state unchanged
        text = b" ".join(m for _, m in messages).decode()
        assert "fmi3DoStep(currentCommunicationPoint=0.5" in text and "expected 0.01" in text
        x = md.modelVariables[[v.name for v in md.modelVariables].index("x")].valueReference
        assert np.isfinite(fmu.getFloat64([x])[0])
        fmu.terminate()
    finally:
        fmu.freeInstance()


def test_the_cli_builds_fmi3_fmus(tmp_path):
    assert main(["build", "--out", str(tmp_path), "--fmi", "3.0", "ReferenceTrajectory"]) == EXIT_OK
    from fmpy import read_model_description
    assert read_model_description(str(tmp_path / "ReferenceTrajectory.fmu")).fmiVersion == "3.0"


def test_a_step_past_the_stop_time_is_an_error_in_fmi3_too(fmi3_paths, tmp_path):
    """pythonfmu3 drops fmi3EnterInitializationMode's stopTime; the loader keeps it and refuses a step past
    it with fmi3Error, naming both times; fmi3Reset forgets it."""
    from fmpy import extract, read_model_description
    from asmc_cosim.orchestrator.conform.host import ERROR, OK, Host
    md = read_model_description(str(fmi3_paths["RobotPlant"]))
    calls = []
    host = Host(md, extract(str(fmi3_paths["RobotPlant"]), unzipdir=str(tmp_path / "plant")), "plant", calls)
    assert host.instantiate()
    try:
        host.setup_experiment(0.0, 2e-3)
        assert host.enter_initialization_mode() == OK and host.exit_initialization_mode() == OK
        assert host.do_step(0.0, 1e-3) == OK and host.do_step(1e-3, 1e-3) == OK
        assert host.do_step(2e-3, 1e-3) == ERROR
        assert [m for _, m in calls[-1].logged] == [
            "[plant] fmi3DoStep(currentCommunicationPoint=0.002, communicationStepSize=0.001) refused: the step would "
            "end at 0.0030000000000000001, past stopTime 0.002"]
        assert host.reset() == OK
        host.setup_experiment(0.0)
        assert host.enter_initialization_mode() == OK and host.exit_initialization_mode() == OK
        assert all(host.do_step(k * 1e-3, 1e-3) == OK for k in range(4))
    finally:
        host.free()


def test_a_refused_call_is_named_as_fmi3_names_it(capsys):
    """With a 0.1 s step the plant's speed leaves the controller's declared input range at 0.3 s: the master
    and the FMU name the call fmi3SetFloat64, not by its FMI 2.0 name."""
    code = main(["run", str(SCENARIOS / "paper-constant-fmi3.toml"), "--stop", "0.7", "--step", "0.1", "--no-plots",
                 "--quiet", "--in-process"])
    err = capsys.readouterr().err
    assert code == 1
    assert "FMU 'controller': fmi3SetFloat64 returned Error at t = 0.3 s: [controller] fmi3SetFloat64 refused" in err
