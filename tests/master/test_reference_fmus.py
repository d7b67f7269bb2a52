"""The Modelica Association's Reference FMUs (../shared/reference-fmus/, FMUs nobody here wrote) through
`asmc-cosim run`: every co-simulation one runs from its DefaultExperiment (Roberts: a short horizon), exit 0, and equals fmpy's
simulate_fmu on every variable the master records; a ScheduledExecution-only FMU is refused, exit 2,
naming it.  Every FMI 3.0 number (Float32, Int8..UInt64, Boolean, Enumeration) is fed, connected and recorded
exactly, and arrays (StateSpace) element by element, in start values, connections and the results; String and
Binary outputs are left out of the results, said on stderr, never a reason to refuse the FMU."""
from pathlib import Path

import numpy as np
import pytest
import tiers

from asmc_cosim.orchestrator.observers import read_csv

CO_SIMULATION = [("2.0", m) for m in ("BouncingBall", "Dahlquist", "Feedthrough", "Resource", "Stair", "VanDerPol")] + \
    [("3.0", m) for m in ("BouncingBall", "Dahlquist", "Feedthrough", "Resource", "Roberts", "Stair", "StateSpace",
                          "VanDerPol")]


def reference_fmu(version: str, model: str) -> Path:
    return tiers.reference_fmu(f"fmi{version[0]}/{model}")


#: Roberts' DefaultExperiment runs to 1e8 s with no stepSize, and its co-simulation integrates with fixed
#: 1e-6 s Euler steps (config.h): 1e14 steps, by any master.  Here 400 steps of 2**-13 s from 0, a grid on
#: which fmpy's step (next point - t) and the master's constant step are the same double: with the
#: DefaultExperiment's start of 1e-5 s they differ in the last bit, and Roberts' count of Euler steps in a
#: communication step with them (issue 39 item 6; the master keeps its constant step, docs/fmi.md).
HORIZONS = {"Roberts": (0.0, 400 * 2.0 ** -13, 2.0 ** -13)}


def fmpy_column(result, variable: str):
    """fmpy's values of a results column: ``y`` or an array's element ``y[2]`` (fmpy keeps arrays whole)."""
    if variable.endswith("]") and "[" in variable:
        name, index = variable[:-1].split("[")
        return result[name][(slice(None), *(int(i) - 1 for i in index.split(",")))]
    return result[variable]


def default_experiment(fmu: Path) -> tuple[float, float, float]:
    """(start, stop, step) [s]: the DefaultExperiment's, the step fmpy's default (stop - start) / 500 if none."""
    from fmpy import read_model_description
    if fmu.stem in HORIZONS:
        return HORIZONS[fmu.stem]
    experiment = read_model_description(str(fmu)).defaultExperiment
    start = float(experiment.startTime or 0.0)
    stop = float(experiment.stopTime)
    step = float(experiment.stepSize) if experiment.stepSize else (stop - start) / 500
    return start, stop, step


@pytest.mark.parametrize("version, model", CO_SIMULATION, ids=[f"fmi{v[0]}-{m}" for v, m in CO_SIMULATION])
def test_every_co_simulation_reference_fmu_runs_from_its_default_experiment_and_equals_fmpy(tmp_path, version,
                                                                                           model):
    from fmpy import simulate_fmu
    fmu = reference_fmu(version, model)
    start, stop, step = default_experiment(fmu)
    scenario = tmp_path / f"{model}.toml"
    scenario.write_text(f'[experiment]\nstart = {start!r}\nstop = {stop!r}\nstep = {step!r}\n\n'
                        f'[components.model]\nfmu = "{fmu}"\n')
    done = tiers.cli("run", scenario, "--out", tmp_path / "out", "--no-plots")
    assert done.returncode == 0, done.stderr
    time, ours = read_csv(tmp_path / "out" / "results.csv")
    theirs = simulate_fmu(str(fmu), start_time=start, stop_time=stop, step_size=step, output_interval=step,
                          fmi_type="CoSimulation")
    recorded = [name for name in ours]
    assert recorded, f"nothing recorded of {model}"
    rows = min(len(time), len(theirs))  # Stair ends itself: both stop at its last successful time
    assert abs(len(time) - len(theirs)) <= 1 and np.array_equal(time[:rows], theirs["time"][:rows])
    for name in recorded:
        variable = name.split(".", 1)[1]
        assert np.array_equal(ours[name][:rows], fmpy_column(theirs, variable)[:rows]), name
    if model == "StateSpace":  # an array output: one column per element
        assert recorded == ["model.y[1]", "model.y[2]", "model.y[3]"]


def test_a_scheduled_execution_only_fmu_is_refused_naming_it(tmp_path):
    fmu = reference_fmu("3.0", "Clocks")
    scenario = tmp_path / "clocks.toml"
    scenario.write_text(f'[experiment]\nstop = 1.0\nstep = 0.1\n\n[components.clocks]\nfmu = "{fmu}"\n')
    done = tiers.cli("run", scenario)
    assert done.returncode == 2 and "no co-simulation interface (only ScheduledExecution" in done.stderr, done.stderr


#: A CSV feeding every numeric input of FMI 3.0 Feedthrough: each type's extremes, and 64-bit integers
#: above 2**53 (9007199254740993 is the first integer a double cannot hold).
EVERY_TYPE = """time,Float32_continuous_input,Float32_discrete_input,Float64_continuous_input,Float64_discrete_input,\
Int8_input,UInt8_input,Int16_input,UInt16_input,Int32_input,UInt32_input,Int64_input,UInt64_input,Boolean_input,\
Enumeration_input
0,0.1,-1.5,0.25,3.5,-128,255,-32768,65535,-2147483648,4294967295,-9223372036854775808,18446744073709551615,1,2
0.5,3.4e38,2.5,1e300,-7.25,127,0,32767,0,2147483647,0,9223372036854775807,9007199254740993,0,1
1,-0.1,0.5,-0.25,1.0,5,7,9,11,13,15,9007199254740993,9007199254740995,1,2
""".replace("\\\n", "")


#: String and Binary columns for the same rows: text with a comma, quotes and a non-ASCII letter; Binary as hex
#: digits, the empty value included.
TEXTS = ['"héllo, ""you"""', "second", "x"], ["0a0bff", "", "ff00"]


def test_feedthrough_fed_from_a_csv_of_every_type_round_trips_every_value_as_fmpy_does(tmp_path):
    """Issue 39 item 2: every FMI 3.0 type in (CSV), through the FMU, out (results.csv; String and Binary in
    texts.csv), exact: each number output equals the input fmpy's simulate_fmu feeds, integers above 2**53
    digit for digit; each String and Binary output equals the CSV's value of its row (fmpy records neither
    type, so the CSV is the reference there)."""
    import csv
    from fmpy import read_model_description, simulate_fmu
    fmu = reference_fmu("3.0", "Feedthrough")
    lines = EVERY_TYPE.splitlines()
    strings, binaries = TEXTS
    (tmp_path / "inputs.csv").write_text("\n".join([lines[0] + ",String_input,Binary_input"] +
                                                   [f"{line},{a},{b}" for line, a, b in zip(lines[1:], strings,
                                                                                          binaries)]) + "\n")
    scenario = tmp_path / "feedthrough.toml"
    scenario.write_text(f'[experiment]\nstop = 1.5\nstep = 0.25\n\n[components.feed]\nfmu = "{fmu}"\n\n'
                        '[inputs.all]\nfile = "inputs.csv"\n')
    done = tiers.cli("run", scenario, "--out", tmp_path / "out", "--no-plots")
    assert done.returncode == 0, done.stderr
    assert "not recorded" not in done.stderr, done.stderr  # every output of every type is recorded
    with open(tmp_path / "out" / "texts.csv", newline="") as f:
        texts = list(csv.reader(f))
    assert texts[0] == ["time", "feed.String_output", "feed.Binary_output"]
    row_of_time = [0, 0, 1, 1, 2, 2, 2]  # each CSV row held until the next (0, 0.5, 1; the points 0.25 apart)
    read_back = next(csv.reader([",".join(strings)]))
    assert [line[1] for line in texts[1:]] == [read_back[r] for r in row_of_time]
    assert [line[2] for line in texts[1:]] == [binaries[r] for r in row_of_time]
    text = (tmp_path / "out" / "results.csv").read_text().splitlines()
    header = [h.strip('"') for h in text[0].split(",")]
    rows = [dict(zip(header, line.split(","))) for line in text[1:]]
    assert rows[2]["feed.UInt64_output"] == "9007199254740993" and rows[0]["feed.UInt64_output"] == \
        "18446744073709551615" and rows[4]["feed.Int64_output"] == "9007199254740993"  # no double in between

    types = {v.name: v.type for v in read_model_description(str(fmu)).modelVariables}
    names = EVERY_TYPE.splitlines()[0].split(",")[1:]
    dtypes = [("time", np.float64)] + [(n, np.dtype({"Boolean": "bool", "Enumeration": "int64"}.get(
        types[n], types[n].lower()))) for n in names]
    lines = [line.split(",") for line in EVERY_TYPE.splitlines()[1:]]
    signals = np.array([tuple(float(x) if np.dtype(t).kind == "f" else int(x) for x, (_, t) in zip(line, dtypes))
                        for line in lines], dtype=dtypes)
    outputs = [n.replace("_input", "_output") for n in names]
    reference = simulate_fmu(str(fmu), stop_time=1.5, output_interval=0.25, input=signals, output=outputs)
    # fmpy records after each doStep the outputs of the inputs set before it (at the previous point); the
    # master records at each point after setting that point's inputs: its row k is fmpy's row k + 1
    for name in outputs:
        ours = [row[f"feed.{name}"] for row in rows][:-1]
        theirs = reference[name][1:]
        if theirs.dtype.kind == "f":
            assert [float(x) for x in ours] == [float(x) for x in theirs], name  # float32 widened exactly
        else:
            assert [int(x) for x in ours] == [int(x) for x in theirs], name


def test_connections_of_every_type_pass_values_exactly_and_a_type_mismatch_names_both_ends(tmp_path):
    fmu = reference_fmu("3.0", "Feedthrough")
    scenario = tmp_path / "connected.toml"
    scenario.write_text(f'''connections = ["source.UInt64_output -> sink.UInt64_input",
               "source.Float32_continuous_output -> sink.Float32_continuous_input",
               "source.Enumeration_output -> sink.Enumeration_input", "source.Int8_output -> sink.Int8_input"]
record = ["sink.UInt64_output", "sink.Float32_continuous_output", "sink.Enumeration_output", "sink.Int8_output"]
[experiment]
stop = 0.2
step = 0.1
[components.source]
fmu = "{fmu}"
parameters = {{ UInt64_input = 18446744073709551613, Float32_continuous_input = 0.1, Enumeration_input = 2, Int8_input = -7 }}
[components.sink]
fmu = "{fmu}"
''')
    done = tiers.cli("run", scenario, "--out", tmp_path / "out", "--no-plots", "--quiet")
    assert done.returncode == 0, done.stderr
    last = (tmp_path / "out" / "results.csv").read_text().splitlines()[-1].split(",")
    assert last[1:] == ["18446744073709551613", "0.10000000149011612", "2", "-7"]
    mismatch = tmp_path / "mismatch.toml"
    mismatch.write_text(scenario.read_text().replace('"source.Int8_output -> sink.Int8_input"',
                                                     '"source.Int8_output -> sink.UInt8_input"'))
    refused = tiers.cli("run", mismatch)
    assert refused.returncode == 2 and ("type mismatch, source.Int8_output is Int8 and sink.UInt8_input is UInt8"
                                        in refused.stderr), refused.stderr


STATE_SPACE = """connections = ["a.y -> b.u"]
record = ["a.y", "b.u", "b.y"]
[experiment]
stop = 1.0
step = 0.125
[components.a]
fmu = "{fmu}"
[components.a.parameters]
A = [[0, 1, 0], [0, 0, 1], [-1, -2, -3]]
x0 = [0.5, 0.0, -0.25]
[components.b]
fmu = "{fmu}"
"""


def test_array_start_values_and_connections_move_every_element_as_fmpy_does(tmp_path):
    """Issue 39 item 2, arrays: a matrix start value (nested, row-major), a vector connection and the
    recorded arrays, each element a column; component a equals fmpy's run with the same start values, and
    b's input equals a's output at every point (the connection moves all three elements, in order)."""
    from fmpy import simulate_fmu
    fmu = reference_fmu("3.0", "StateSpace")
    scenario = tmp_path / "arrays.toml"
    scenario.write_text(STATE_SPACE.format(fmu=fmu))
    done = tiers.cli("run", scenario, "--out", tmp_path / "out", "--no-plots")
    assert done.returncode == 0, done.stderr
    time, ours = read_csv(tmp_path / "out" / "results.csv")
    assert list(ours) == [f"{c}.{v}[{i}]" for c, v in (("a", "y"), ("b", "u"), ("b", "y")) for i in (1, 2, 3)]
    theirs = simulate_fmu(str(fmu), stop_time=1.0, step_size=0.125, output_interval=0.125, fmi_type="CoSimulation",
                          start_values={"A": [0, 1, 0, 0, 0, 1, -1, -2, -3], "x0": [0.5, 0.0, -0.25]})
    for i in range(3):
        assert np.array_equal(ours[f"a.y[{i + 1}]"], theirs["y"][:, i]), i
        assert np.array_equal(ours[f"b.u[{i + 1}]"], ours[f"a.y[{i + 1}]"]), i
    assert not np.array_equal(ours["a.y[1]"], ours["a.y[2]"])  # the elements are distinct signals


@pytest.mark.parametrize("setting, message", [
    ("a.A=[1, 2]", "is a Float64 array of shape 3x3: give a list of its 9 values (row-major)"),
    ('a.x0=[1, 2, "x"]', "parameter 'x0[3]' of 'a' is Real"),
    ("a.A=3", "is a Float64 array of shape 3x3"),
    ("a.n=2", "is a structural parameter (the extent of arrays); this master keeps its start value"),
])
def test_a_wrong_array_start_value_is_refused_naming_the_element(tmp_path, setting, message):
    scenario = tmp_path / "arrays.toml"
    scenario.write_text(STATE_SPACE.format(fmu=reference_fmu("3.0", "StateSpace")))
    done = tiers.cli("run", scenario, "--out", tmp_path / "out", "--set", setting)
    assert done.returncode == 2 and message in done.stderr, done.stderr


def test_an_array_connected_to_a_scalar_and_an_array_in_an_ssp_are_refused(tmp_path):
    fmu = reference_fmu("3.0", "StateSpace")
    feed = reference_fmu("3.0", "Feedthrough")
    scenario = tmp_path / "mixed.toml"
    scenario.write_text(f'connections = ["a.y -> f.Float64_continuous_input"]\n[experiment]\nstop = 1.0\nstep = 0.5\n'
                        f'[components.a]\nfmu = "{fmu}"\n[components.f]\nfmu = "{feed}"\n')
    done = tiers.cli("run", scenario)
    assert done.returncode == 2 and "type mismatch, a.y is Float64 array and f.Float64_continuous_input is Real" \
        in done.stderr, done.stderr
    arrays = tmp_path / "arrays.toml"
    arrays.write_text(STATE_SPACE.format(fmu=fmu))
    done = tiers.cli("export-ssp", arrays, "--out", tmp_path / "arrays.ssp")
    assert done.returncode == 2 and "SSP 1.0 has no arrays" in done.stderr and not (tmp_path / "arrays.ssp").exists()


@pytest.mark.parametrize("column, cell, message", [
    ("Binary_input", "0a0", "row 3 (t = 0.5) holds '0a0'; the input 'Binary_input' is Binary: written as pairs of "
                            "hex digits"),
    ("Int8_input", "many", "row 3 (t = 0.5) holds 'many', not a number"),
    ("Float64_continuous_input", "nan", "row 3 holds a value that is not finite"),
])
def test_a_bad_cell_of_a_text_or_number_column_is_refused_naming_row_and_value(tmp_path, column, cell, message):
    fmu = reference_fmu("3.0", "Feedthrough")
    (tmp_path / "inputs.csv").write_text(f"time,{column}\n0,01\n0.5,{cell}\n")  # 01: a number and hex
    scenario = tmp_path / "feedthrough.toml"
    scenario.write_text(f'[experiment]\nstop = 1.0\nstep = 0.5\n\n[components.feed]\nfmu = "{fmu}"\n\n'
                        '[inputs.all]\nfile = "inputs.csv"\n')
    done = tiers.cli("run", scenario, "--out", tmp_path / "out")
    assert done.returncode == 2 and f"input signal {column!r} of inputs.csv: {message}" in done.stderr, done.stderr
    assert not (tmp_path / "out").exists()


def test_string_and_binary_connections_pass_each_value_and_export_as_valid_ssp(tmp_path):
    """Issue 39 item 2: a String and a Binary connection between two Feedthrough FMUs move the value (b's
    outputs, in texts.csv, are a's start values, non-ASCII and non-UTF-8 bytes included), in a run and
    through an SSP package that validates against the SSP 1.0 schemas."""
    import csv
    from fmpy.ssp.ssd import read_ssd
    fmu = reference_fmu("3.0", "Feedthrough")
    scenario = tmp_path / "texts.toml"
    scenario.write_text(f'''connections = ["a.String_output -> b.String_input", "a.Binary_output -> b.Binary_input",
               "a.Int8_output -> b.Int8_input"]
record = ["b.String_output", "b.Binary_output", "b.Int8_output"]
[experiment]
stop = 1.0
step = 0.5
[components.a]
fmu = "{fmu}"
parameters = {{ String_input = "from a: é", Binary_input = "c0ffee00ff", Int8_input = -7 }}
[components.b]
fmu = "{fmu}"
''')
    done = tiers.cli("export-ssp", scenario, "-o", tmp_path / "texts.ssp")
    assert done.returncode == 0, done.stderr
    read_ssd(str(tmp_path / "texts.ssp"), validate=True)  # raises on a schema violation
    for source, out in ((scenario, tmp_path / "run"), (tmp_path / "texts.ssp", tmp_path / "ssp-run")):
        done = tiers.cli("run", source, "--step", "0.5", "--out", out, "--no-plots")
        assert done.returncode == 0, done.stderr
        with open(out / "texts.csv", newline="") as f:
            rows = list(csv.reader(f))
        assert rows[1:] == [[t, "from a: é", "c0ffee00ff"] for t in ("0", "0.5", "1")], rows
        _, numbers = read_csv(out / "results.csv")
        assert list(numbers["b.Int8_output"]) == [-7, -7, -7]


CHAIN = """connections = [{links}]
record = ["f3.String_output", "f3.Float64_discrete_output"]
[experiment]
stop = 1.0
step = 0.25
algorithm = "{algorithm}"
[components.f1]
fmu = "{fmu}"
[components.f2]
fmu = "{fmu}"
[components.f3]
fmu = "{fmu}"
[inputs.n]
file = "n.csv"
connect = ["s -> f1.String_input", "x -> f1.Float64_discrete_input"]
"""


def _chain(tmp_path, reverse: bool, algorithm: str = "gauss-seidel") -> list[list[str]]:
    import csv
    links = [f'"f{i}.{v}_output -> f{i + 1}.{v}_input"' for i in (1, 2) for v in ("String", "Float64_discrete")]
    (tmp_path / "n.csv").write_text("time,s,x\n0,a,1\n0.5,b,2\n")
    scenario = tmp_path / f"chain-{reverse}-{algorithm}.toml"
    scenario.write_text(CHAIN.format(links=", ".join(reversed(links) if reverse else links), algorithm=algorithm,
                                     fmu=reference_fmu("3.0", "Feedthrough")))
    out = tmp_path / f"out-{reverse}-{algorithm}"
    done = tiers.cli("run", scenario, "--out", out, "--no-plots")
    assert done.returncode == 0, done.stderr
    _, numbers = read_csv(out / "results.csv")
    with open(out / "texts.csv", newline="") as f:
        return [row[1] for row in list(csv.reader(f))[1:]], list(numbers["f3.Float64_discrete_output"])


def test_string_connections_follow_the_algorithm_whatever_order_they_are_written_in(tmp_path):
    """A chain f1 -> f2 -> f3 of String (and Float64) connections: Gauss-Seidel passes the value down the
    chain at the point it changes, in any order of the connections list; Jacobi lags one point per link, as
    it does for the numbers."""
    forward, reverse = _chain(tmp_path, False), _chain(tmp_path, True)
    assert forward == reverse == (["a", "a", "b", "b", "b"], [1.0, 1.0, 2.0, 2.0, 2.0])
    texts, numbers = _chain(tmp_path, False, "jacobi")
    assert texts == ["a", "a", "a", "a", "b"] and numbers == [1.0, 1.0, 1.0, 1.0, 2.0], (texts, numbers)


@pytest.mark.parametrize("cells, message", [
    ('0,"unterminated\n0.5,b\n', "line 3: unexpected end of data (a quoted cell must end with a quote)"),
    ('0,"a"b\n', "line 2: "),
    ("0,a\x00b\n", "an FMI string cannot hold a NUL character"),
])
def test_a_string_column_that_cannot_be_read_as_written_is_refused(tmp_path, cells, message):
    (tmp_path / "s.csv").write_text("time,String_input\n" + cells)
    scenario = tmp_path / "s.toml"
    scenario.write_text(f'[experiment]\nstop = 1.0\nstep = 0.5\n[components.f]\nfmu = "{reference_fmu("3.0", "Feedthrough")}"\n'
                        '[inputs.s]\nfile = "s.csv"\n')
    done = tiers.cli("run", scenario, "--out", tmp_path / "out")
    assert done.returncode == 2 and message in done.stderr, done.stderr


def test_a_string_cell_keeps_its_spaces_and_a_binary_value_is_hex_pairs_only(tmp_path):
    import csv
    fmu = reference_fmu("3.0", "Feedthrough")
    (tmp_path / "s.csv").write_text('time,String_input\n0,"  padded  "\n')
    scenario = tmp_path / "s.toml"
    scenario.write_text(f'[experiment]\nstop = 1.0\nstep = 0.5\n[components.f]\nfmu = "{fmu}"\n[inputs.s]\nfile = "s.csv"\n')
    done = tiers.cli("run", scenario, "--out", tmp_path / "out", "--no-plots")
    assert done.returncode == 0, done.stderr
    with open(tmp_path / "out" / "texts.csv", newline="") as f:
        assert [row[1] for row in list(csv.reader(f))[1:]] == ["  padded  "] * 3
    done = tiers.cli("run", scenario, "--set", 'f.Binary_input="00 FF"', "--out", tmp_path / "out2")
    assert done.returncode == 2 and "is Binary, written as pairs of hex digits" in done.stderr, done.stderr
