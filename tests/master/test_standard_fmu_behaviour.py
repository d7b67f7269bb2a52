"""What standard FMUs do, handled as fmpy and C masters handle it (issue 15 items 1-4), through the CLI.

The FMU is tests/c_fmus/typed_fmu.c (CStair): inputs of every type, state outputs (so two masters agree
row by row), an Enumeration and a String output, and switches to end the simulation or to discard a
step.  fmpy's ``simulate_fmu`` on the same FMU is the second opinion.
"""
import json

import numpy as np
import pytest
import tiers
from fmpy import simulate_fmu

from asmc_cosim.orchestrator.observers import read_results, read_texts

STEP, STOP = 0.01, 0.1


@pytest.fixture(scope="module")
def stair(tmp_path_factory):
    from c_fmus.build import build_c_fmu
    return build_c_fmu("CStair", tmp_path_factory.mktemp("stair"))


def asmc_cosim(*args, cwd=None):
    return tiers.cli(*args, cwd=cwd)  # in this process: no FMU here crashes or hangs


def scenario(tmp_path, stair, extra="", parameters="", algorithm="gauss-seidel"):
    path = tmp_path / "stair.toml"
    path.write_text(f'[experiment]\nstop = {STOP}\nstep = {STEP}\nalgorithm = "{algorithm}"\n'
                    f'[components.stair]\nfmu = "{stair}"\nparameters = {{ {parameters} }}\n{extra}')
    return path


def fmpy_rows(stair, **kwargs):
    return simulate_fmu(str(stair), stop_time=STOP, step_size=STEP, output_interval=STEP, **kwargs)


def assert_same_rows(ours, theirs):
    time, signals = ours
    assert len(time) == len(theirs)
    np.testing.assert_allclose(time, theirs["time"], rtol=0, atol=1e-15)
    for name in theirs.dtype.names[1:]:
        expected = theirs[name].astype(float)
        if theirs[name].dtype.kind == "f":
            np.testing.assert_allclose(signals[f"stair.{name}"], expected, rtol=0, atol=1e-12, err_msg=name)
        else:  # Integer, Boolean and Enumeration: exactly
            assert np.array_equal(signals[f"stair.{name}"], expected), name


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
@pytest.mark.parametrize("stop_at", [0.055, 0.05])  # inside a step, and on a communication point
def test_an_fmu_that_ends_the_simulation_stops_the_run_cleanly_keeping_every_row_as_fmpy_does(
        tmp_path, stair, algorithm, stop_at):
    out = tmp_path / "out"
    proc = asmc_cosim("run", scenario(tmp_path, stair, parameters=f"stop_at = {stop_at}", algorithm=algorithm),
                      "--out", out)
    assert proc.returncode == 0, proc.stderr
    assert f"terminated by FMU 'stair' at t = {stop_at:g} s" in proc.stdout
    assert "Traceback" not in proc.stderr
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["status"] == "terminated" and meta["completed"] is False
    assert meta["terminated_by"] == {"component": "stair", "time": stop_at}
    assert meta["last_time"] == stop_at
    ours = read_results(out / "results.csv")
    assert_same_rows(ours, fmpy_rows(stair, start_values={"stop_at": stop_at}))
    assert ours[0][-1] == stop_at and np.all(np.diff(ours[0]) > 0)  # the last row once, at the FMU's time


def test_a_discard_without_termination_stays_a_failure(tmp_path, stair):
    out = tmp_path / "out"
    proc = asmc_cosim("run", scenario(tmp_path, stair, parameters="discard_at = 0.03"), "--out", out)
    assert proc.returncode == 1
    assert "fmi2DoStep returned Discard at t = 0.03 s" in proc.stderr
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["status"] == "failed" and "terminated_by" not in meta
    time, _ = read_results(out / "results.csv")
    assert time[-1] == pytest.approx(0.03)  # the rows up to the failed step are kept


def test_enumeration_outputs_are_recorded_with_their_item_names_and_a_string_in_texts_csv(tmp_path, stair):
    out = tmp_path / "out"
    proc = asmc_cosim("run", scenario(tmp_path, stair), "--out", out)
    assert proc.returncode == 0, proc.stderr
    header = (out / "results.csv").read_text().splitlines()[0]
    assert '"stair.mode"' in header and '"stair.b_last"' in header and "label" not in header
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["enumerations"] == {"stair.mode": {"1": "idle", "2": "drive", "3": "brake"}}
    assert meta["not_recordable"] == [] and "not recorded" not in proc.stderr
    # the String output, in a file of its own: one row per results row, the same times
    assert meta["texts"] == {"file": "texts.csv", "column_types": {"stair.label": "String"}}
    time, texts = read_texts(out / "texts.csv")
    results_time, _ = read_results(out / "results.csv")
    assert np.array_equal(time, results_time) and set(texts["stair.label"]) == {"stair"}


def test_a_later_run_without_text_outputs_removes_the_earlier_texts_csv(tmp_path, stair):
    out = tmp_path / "out"
    assert asmc_cosim("run", scenario(tmp_path, stair), "--out", out).returncode == 0
    assert (out / "texts.csv").exists()
    path = scenario(tmp_path, stair)
    path.write_text('record = ["stair.mode"]\n' + path.read_text())  # numbers only
    assert asmc_cosim("run", path, "--out", out).returncode == 0
    assert not (out / "texts.csv").exists()  # a results folder describes one run


SIGNALS = """time,u,ud,n_in,b_in,mode_in
0,0,0,0,0,1
0.02,1,2,3,1,2
0.05,2,4,5,0,3
0.3,3,6,7,1,1
"""


def test_input_signals_feed_every_type_continuous_ones_interpolated_discrete_ones_held_as_fmpy_does(
        tmp_path, stair):
    (tmp_path / "signals.csv").write_text(SIGNALS)
    out = tmp_path / "out"
    proc = asmc_cosim("run", scenario(tmp_path, stair, extra='[inputs.all]\nfile = "signals.csv"\n'), "--out", out)
    assert proc.returncode == 0, proc.stderr
    rows = np.genfromtxt(tmp_path / "signals.csv", delimiter=",", names=True)
    dtype = [("time", float), ("u", float), ("ud", float), ("n_in", np.int32), ("b_in", np.bool_),
             ("mode_in", np.int32)]
    signals = np.array([tuple(r) for r in rows.tolist()], dtype=dtype)
    ours = read_results(out / "results.csv")
    assert_same_rows(ours, fmpy_rows(stair, input=signals))
    # the discrete Real is held: a ramp from 0 to 2 over [0, 0.02] would have added 0.01 by t = 0.02
    assert ours[1]["stair.sum_ud"][2] == 0.0 and ours[1]["stair.sum_u"][2] > 0.0
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["inputs"][0]["held"] == ["stair.ud", "stair.n_in", "stair.b_in", "stair.mode_in"]


@pytest.mark.parametrize("column, value, expected", [
    ("n_in", "1.5", "holds 1.5; the input 'n_in' takes a whole number"),
    ("b_in", "2", "holds 2; the input 'b_in' takes 0 or 1 (a Boolean)"),
    ("mode_in", "7", "holds 7; the input 'mode_in' takes one of the items [1, 2, 3] of Mode"),
])
def test_a_value_an_input_cannot_take_is_named_with_its_file_column_and_row(tmp_path, stair, column, value,
                                                                            expected):
    lines = SIGNALS.splitlines()
    names = lines[0].split(",")
    row = lines[2].split(",")
    row[names.index(column)] = value
    lines[2] = ",".join(row)
    (tmp_path / "signals.csv").write_text("\n".join(lines) + "\n")
    proc = asmc_cosim("run", scenario(tmp_path, stair, extra='[inputs.all]\nfile = "signals.csv"\n'))
    assert proc.returncode == 2
    assert f"input signal {column!r} of signals.csv: row 3 (t = 0.02) {expected}" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_info_aligns_every_column_whatever_the_length_of_a_type_name(stair):
    proc = asmc_cosim("info", stair)
    assert proc.returncode == 0
    table = proc.stdout.splitlines()[3:]
    assert table[0].split()[:6] == ["name", "causality", "variability", "type", "unit", "start"]
    type_at = table[0].index("type")
    unit_at = table[0].index("unit")
    start_end = table[0].index("start") + len("start")
    for line in table[1:]:
        name = line.split()[0]
        assert line[type_at - 1] == " " and line[type_at] != " ", name  # every type starts in the type column
        assert line[unit_at - 1] == " ", name  # ... and ends before the unit column, Enumeration included
        assert line[start_end] == " " if len(line) > start_end else True, name
    assert any(" Enumeration " in line for line in table)


def test_a_pythonfmu_step_that_returns_false_silently_ends_the_simulation_and_one_that_logs_an_error_fails(
        tmp_path, faulty_scenario):
    """pythonfmu 0.7.0 answers fmi2Terminated = true after every do_step that returned False (its binary
    sets the flag there), so a standard master (fmpy) ends the run.  A Discard that came with an Error
    message is a refused step whatever the status query says."""
    path = faulty_scenario(stop=0.6, fault_time=0.3)
    ended = asmc_cosim("run", path, "--set", "fault.mode=10", "--no-plots", "--out", tmp_path / "ended")
    assert ended.returncode == 0, ended.stderr
    assert ("terminated by FMU 'fault' at t = 0.3 s (its do_step returned False, which pythonfmu reports as a "
            "request to end the simulation)") in ended.stdout
    time, _ = read_results(tmp_path / "ended" / "results.csv")
    assert time[-1] == pytest.approx(0.3) and len(time) == 301  # no progress in the last step: no extra row
    refused = asmc_cosim("run", path, "--set", "fault.mode=1", "--no-plots", "--out", tmp_path / "refused")
    assert refused.returncode == 1
    assert "FMU 'fault': fmi2DoStep returned Discard at t = 0.3 s: " in refused.stderr
    assert "step refused at t = 0.3" in refused.stderr


def test_an_fmi3_fmu_that_sets_terminate_simulation_ends_the_run_where_fmpy_ends_it(tmp_path):
    from c_fmus.build import build_c_fmu3
    fmu = build_c_fmu3("CStair3", tmp_path / "fmu")
    path = tmp_path / "stair3.toml"
    path.write_text(f'[experiment]\nstop = {STOP}\nstep = {STEP}\n[components.stair]\nfmu = "{fmu}"\n'
                    'parameters = { stop_at = 0.05 }\n')
    proc = asmc_cosim("run", path, "--out", tmp_path / "out")
    assert proc.returncode == 0, proc.stderr
    assert "terminated by FMU 'stair' at t = 0.05 s (the FMU requested the end of the simulation)" in proc.stdout
    theirs = simulate_fmu(str(fmu), start_values={"stop_at": 0.05}, stop_time=STOP, step_size=STEP,
                          output_interval=STEP)
    assert_same_rows(read_results(tmp_path / "out" / "results.csv"), theirs)


def test_a_binary_that_lacks_an_fmi_function_is_refused_naming_it(tmp_path):
    from c_fmus.build import build_c_fmu3
    fmu = build_c_fmu3("CStair3", tmp_path / "fmu", complete=False)
    path = tmp_path / "stair3.toml"
    path.write_text(f'[experiment]\nstop = {STOP}\nstep = {STEP}\n[components.stair]\nfmu = "{fmu}"\n')
    proc = asmc_cosim("run", path)
    assert proc.returncode == 2
    assert "its binary does not export fmi3ActivateModelPartition, a function every FMI 3.0 FMU must provide" \
        in proc.stderr
    assert "Traceback" not in proc.stderr


def test_an_fmu_that_ends_between_two_recorded_points_keeps_its_last_row(tmp_path, stair):
    """output_interval 0.03 s: rows at 0, 0.03 and where the FMU ends (0.055), which the interval skips."""
    out = tmp_path / "out"
    path = scenario(tmp_path, stair, parameters="stop_at = 0.055")
    path.write_text(path.read_text().replace(f"step = {STEP}\n", f"step = {STEP}\noutput_interval = 0.03\n"))
    proc = asmc_cosim("run", path, "--out", out)
    assert proc.returncode == 0, proc.stderr
    time, _ = read_results(out / "results.csv")
    assert np.allclose(time, [0.0, 0.03, 0.055], rtol=0, atol=1e-15), time
