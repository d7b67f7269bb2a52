"""Cross-check result files (FMI Cross-Check layout) and the master's CSV input signals they need."""
import csv
import re
import shutil

import numpy as np
import pytest

from asmc_cosim.orchestrator import xcfiles
from asmc_cosim.orchestrator.cli import EXIT_BAD_INPUT, EXIT_OK, EXIT_SIMULATION_FAILED, main
from asmc_cosim.orchestrator.execution import run
from asmc_cosim.orchestrator.scenario import ScenarioError
from asmc_cosim.orchestrator.scenario_files import load_scenario


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("xc")
    assert main(["export-crosscheck", "--out", str(root), "--stop", "4", "--step", "0.01"]) == EXIT_OK
    return {m: xcfiles.model_folder(root, m) for m in xcfiles.MODELS}


def test_every_fmu_gets_a_folder_in_the_cross_check_layout(exported):
    from fmpy.cross_check.validate_vendor_repo import validate_test_fmu
    from fmpy.util import read_ref_opt_file
    for model, folder in exported.items():
        assert folder.parts[-6:-3] == ("2.0", "cs", xcfiles.PLATFORM) and folder.parts[-3] == "asmc-cosim"
        assert validate_test_fmu(str(folder)) == []
        opt = read_ref_opt_file(str(folder / f"{model}_ref.opt"))
        assert (opt["StartTime"], opt["StopTime"], opt["StepSize"]) == (0.0, 4.0, 0.01)
        assert (folder / f"{model}_in.csv").is_file() == (model != "ReferenceTrajectory")
        assert (folder / "ReadMe.md").is_file()
        ref = np.genfromtxt(folder / f"{model}_ref.csv", delimiter=",", names=True)
        assert ref["time"][0] == 0.0 and ref["time"][-1] == 4.0 and len(ref) == 401


def test_our_master_and_fmpy_reproduce_every_reference_in_the_band(exported, capsys):
    for folder in exported.values():
        assert xcfiles.verify(folder, "asmc-cosim") is None
        assert xcfiles.verify(folder, "fmpy") is None
    root = exported["RobotPlant"].parents[5]
    assert main(["verify-crosscheck", str(root)]) == EXIT_OK
    assert capsys.readouterr().out.count("passed") == 6


def test_where_the_algorithms_coincide_fmpy_matches_the_reference_to_round_off(exported):
    """The plant has no feedthrough: fmpy (inputs set at t, then doStep) samples exactly as our master."""
    folder = exported["RobotPlant"]
    ref = np.genfromtxt(folder / "RobotPlant_ref.csv", delimiter=",", names=True)
    time_, outputs = xcfiles.run_folder(folder, "fmpy")
    assert np.array_equal(time_, ref["time"])
    for name in ("x", "y", "theta", "v", "w"):
        assert np.abs(outputs[name] - ref[name]).max() <= 1e-12 * max(1.0, np.abs(ref[name]).max())


def test_a_wrong_reference_is_caught(exported, tmp_path, capsys):
    folder = tmp_path / "RobotPlant"
    shutil.copytree(exported["RobotPlant"], folder)
    path = folder / "RobotPlant_ref.csv"
    rows = list(csv.reader(path.open()))
    col = rows[0].index("x")
    values = [float(r[col]) for r in rows[1:]]
    span = max(values) - min(values)
    for row in rows[200:]:
        row[col] = repr(float(row[col]) + 0.3 * span)  # a step half-way, well outside the band (0.1 of the range)
    with path.open("w", newline="") as f:
        csv.writer(f, lineterminator="\n").writerows(rows)
    assert xcfiles.verify(folder, "asmc-cosim") is not None
    assert main(["verify-crosscheck", str(folder), "--master", "fmpy"]) == EXIT_SIMULATION_FAILED
    assert "FAILED" in capsys.readouterr().out


# --- CSV input signals in scenarios -------------------------------------------------------------------
def _signals(tmp_path, text="time,u\n0,0\n0.5,1\n1,-1\n", name="u.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


def _gain_scenario(c_fmus, write_scenario, inputs_table):
    return write_scenario(f'''
record = ["gain.y"]
[experiment]
stop = 1.2
step = 0.1
[components.gain]
fmu = "{c_fmus['CGain']}"
parameters = {{ k = 3.0 }}
{inputs_table}
''')


def test_input_signals_are_interpolated_linearly_and_held_after_the_last_row(c_fmus, write_scenario, tmp_path):
    path = _signals(tmp_path)
    result = run(load_scenario(_gain_scenario(c_fmus, write_scenario, f'[inputs.drive]\nfile = "{path}"')))
    expected = 3.0 * np.interp(result.time, [0, 0.5, 1.0], [0, 1, -1])
    assert np.allclose(result["gain.y"], expected, rtol=0, atol=1e-12)
    assert result["gain.y"][-1] == -3.0  # held past 1 s
    assert result.metadata["inputs"][0]["connect"] == ["u -> gain.u"]


def test_input_signals_with_explicit_connections(c_fmus, write_scenario, tmp_path):
    path = _signals(tmp_path, "time,\"torque\"\n0,2\n2,2\n")
    result = run(load_scenario(_gain_scenario(c_fmus, write_scenario,
                                              f'[inputs.drive]\nfile = "{path}"\nconnect = ["torque -> gain.u"]')))
    assert np.all(result["gain.y"] == 6.0)


@pytest.mark.parametrize("csv_text, table, message", [
    ("time,u\n0,0\n0,1\n", "", "time must increase strictly (row 3)"),
    ("t,u\n0,0\n", "", "the first column must be 'time'"),
    ("time,u\n0,nan\n", "", "row 2 holds a value that is not finite"),
    ("time,u\n0,1\n", 'connect = ["v -> gain.u"]', "has no column 'v'"),
    ("time,u\n0,1\n", 'connect = ["u -> gain.y"]', "the target must be an input of type Real, Float32, Int8, UInt8, Int16, UInt16, Integer, UInt32, Int64, UInt64, Enumeration, Enumeration (Int64), Boolean, String or Binary (it is a Real output)"),
    ("time,w\n0,1\n", "", "column 'w' matches an input of 0 components"),
])
def test_bad_input_signals_are_rejected_with_file_and_line(c_fmus, write_scenario, tmp_path, csv_text, table,
                                                          message):
    path = _signals(tmp_path, csv_text)
    scenario = _gain_scenario(c_fmus, write_scenario, f'[inputs.drive]\nfile = "{path}"\n{table}')
    with pytest.raises(ScenarioError, match=re.escape(message)) as err:
        load_scenario(scenario)
    assert f"{scenario}:" in str(err.value)


def test_an_input_fed_by_a_connection_and_a_signal_is_rejected(c_fmus, write_scenario, tmp_path):
    path = _signals(tmp_path)
    text = f'''
connections = ["integ.y -> lag.u"]
[experiment]
stop = 1.0
step = 0.1
[components.integ]
fmu = "{c_fmus['CIntegrator']}"
[components.lag]
fmu = "{c_fmus['CLag']}"
[inputs.drive]
file = "{path}"
connect = ["u -> lag.u"]
'''
    with pytest.raises(ScenarioError, match="input lag.u is fed twice: by integ.y -> lag.u and by column 'u'"):
        load_scenario(write_scenario(text))
    assert main(["run", str(write_scenario(text, "again.toml"))]) == EXIT_BAD_INPUT
