"""Issue 34 items 1, 2 and 8: a setting that cannot take effect, an ambiguous or out-of-range input file and
a binary that cannot load are refused with exit 2 before anything is instantiated, naming what and where."""
import zipfile
from pathlib import Path

import pytest
import tiers


def chain(c_fmus, tmp_path, extra: str = "") -> "Path":
    """The C integrator feeding the C lag (lag.u is fed by the connection)."""
    path = tmp_path / "chain.toml"
    path.write_text(f'''connections = ["integ.y -> lag.u"]
[experiment]
stop = 0.1
step = 0.01
[components.integ]
fmu = "{c_fmus['CIntegrator']}"
[components.lag]
fmu = "{c_fmus['CLag']}"
{extra}''')
    return path


FED = "lag.u is an input fed by connection 'integ.y -> lag.u', which sets it at every communication point"


@pytest.mark.parametrize("where", ["--set", "variant", "file", "sweep"])
def test_a_start_value_of_an_input_a_connection_feeds_is_refused(c_fmus, tmp_path, where):
    if where == "--set":
        done = tiers.cli("run", chain(c_fmus, tmp_path), "--set", "lag.u=5", "--out", tmp_path / "out")
        said = f"--set lag.u: {FED}"
    elif where == "variant":
        done = tiers.cli("compare", chain(c_fmus, tmp_path, '[variants.big]\n"lag.u" = 5.0\n'), "--out", tmp_path / "o")
        said = f"variant 'big': lag.u: {FED}"
    elif where == "file":
        done = tiers.cli("run", chain(c_fmus, tmp_path, "parameters = { u = 5.0 }\n"), "--out", tmp_path / "out")
        said = f"start value of lag.u: {FED}"
    else:
        tracking = "\n".join(f'{k} = "integ.y"' for k in ("x", "y", "theta", "x_r", "y_r", "theta_r", "tau_l",
                                                           "tau_r"))
        scenario = chain(c_fmus, tmp_path, f"[analysis.tracking]\n{tracking}\nsteady_start = 0.05\n")
        sweep = tmp_path / "sweep.toml"
        sweep.write_text(f'[sweep]\nname = "s"\nscenario = "{scenario}"\nmethod = "grid"\n'
                         '[parameters]\n"lag.u" = { values = [1.0, 2.0] }\n')
        done = tiers.cli("sweep", sweep, "--workers", "0", "--out", tmp_path / "s")
        said = FED
    assert done.returncode == 2 and said in done.stderr and "Traceback" not in done.stderr, done.stderr
    assert not (tmp_path / "out" / "results.csv").exists()


def test_a_start_value_of_an_input_an_input_file_feeds_is_refused(c_fmus, tmp_path):
    (tmp_path / "u.csv").write_text("time,lag.u\n0,1\n1,2\n")
    scenario = tmp_path / "lag.toml"
    scenario.write_text(f'[experiment]\nstop = 0.1\nstep = 0.01\n[components.lag]\nfmu = "{c_fmus["CLag"]}"\n'
                        '[inputs.u]\nfile = "u.csv"\n')
    done = tiers.cli("run", scenario, "--set", "lag.u=3")
    assert done.returncode == 2 and "lag.u is an input fed by column 'lag.u' of u.csv" in done.stderr, done.stderr


def conform_scenario(tmp_path, csv_text: str):
    from c_fmus.build import build_conform_fmu
    fmu = build_conform_fmu("", tmp_path / "fmus")
    (tmp_path / "in.csv").write_text(csv_text)
    scenario = tmp_path / "c.toml"
    scenario.write_text(f'[experiment]\nstop = 0.3\nstep = 0.1\n[components.c]\nfmu = "{fmu}"\n'
                        '[inputs.in]\nfile = "in.csv"\nconnect = ["u -> c.u"]\n')
    return scenario


@pytest.mark.parametrize("csv_text, said", [
    ("time,u,u\n0,1,2\n", "in.csv: column 'u' appears more than once in the header"),
    ("time,u\n0,1\n0.1,20\n", "row 3 (t = 0.1) holds 20, outside the input 'u''s declared range [-10, 10]"),
    ("time,u\n0,1\n\n0.1,2,3\n", "in.csv: line 4 holds 3 values; the header names 2 columns"),
    ("time,u\n", "in.csv: no rows of values under the header"),
])
def test_an_ambiguous_or_out_of_range_input_file_is_refused_before_anything_runs(tmp_path, csv_text, said):
    done = tiers.cli("run", conform_scenario(tmp_path, csv_text), "--out", tmp_path / "out")
    assert done.returncode == 2 and said in done.stderr and "fmi2SetReal" not in done.stderr, done.stderr


@pytest.mark.parametrize("command", ["validate", "info", "run", "conform"])
def test_a_binary_with_an_elf_magic_and_garbage_behind_it_is_refused_before_it_is_loaded(c_fmus, tmp_path, command):
    broken = tmp_path / "Garbage.fmu"
    with zipfile.ZipFile(c_fmus["CLag"]) as source, zipfile.ZipFile(broken, "w") as target:
        for item in source.infolist():
            data = source.read(item)
            if item.filename.endswith(".so"):
                data = b"\x7fELF" + b"\xde\xad\xbe\xef" * 100
            target.writestr(item, data)
    if command == "run":
        scenario = tmp_path / "g.toml"
        scenario.write_text(f'[experiment]\nstop = 0.1\nstep = 0.01\n[components.g]\nfmu = "{broken}"\n')
        done = tiers.cli("run", scenario, supervised=True)
    elif command == "conform":  # its table shortens what the FMU did: the JSON report has all of it
        done = tiers.cli(command, broken, "--json", tmp_path / "r.json", supervised=True)
        import json
        done.stdout += json.loads((tmp_path / "r.json").read_text())["checks"][1]["observed"]
    else:
        done = tiers.cli(command, broken, supervised=True)
    said = "is not a loadable shared library for this machine: not a 64-bit little-endian ELF file"
    printed = " ".join((done.stdout + done.stderr).split())
    assert said in printed and "Traceback" not in done.stderr, (done.stdout, done.stderr)
    assert done.returncode in ((1,) if command in ("validate", "conform") else (2,)), done.returncode


def test_an_input_file_with_a_byte_order_mark_reads_as_without(tmp_path):
    """A spreadsheet's UTF-8 export starts with a byte-order mark: it is not part of the first column's name."""
    plain = tmp_path / "plain"
    plain.mkdir()
    done = tiers.cli("run", conform_scenario(plain, "time,u\n0,1\n0.1,2\n"), "--out", plain / "out", "--quiet")
    assert done.returncode == 0, done.stderr
    marked = tmp_path / "marked"
    marked.mkdir()
    done = tiers.cli("run", conform_scenario(marked, "\ufefftime,u\n0,1\n0.1,2\n"), "--out", marked / "out",
                     "--quiet")
    assert done.returncode == 0, done.stderr
    assert (marked / "out" / "results.csv").read_bytes() == (plain / "out" / "results.csv").read_bytes()


def test_a_variable_recorded_twice_is_named(c_fmus, tmp_path):
    path = chain(c_fmus, tmp_path)
    path.write_text('record = ["lag.y", "integ.y", "lag.y"]\n' + path.read_text())
    done = tiers.cli("run", path, "--out", tmp_path / "out")
    assert done.returncode == 2 and "lag.y is recorded twice" in done.stderr, done.stderr
