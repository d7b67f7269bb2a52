"""Issue 13, the silently-wrong cases of scenario settings, through the CLI: a value that
cannot be honoured exactly is exit 2 naming it, before anything starts; a value that is honoured shows in
the results and the metadata."""
import json
from pathlib import Path

import pytest
import tiers
from c_fmus.scenarios import lag_scenario

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "scenarios" / "paper-constant.toml"


def _cli(*args, cwd: Path):
    return tiers.cli(*args, cwd=cwd)  # in this process: these are the command's checks, not its supervision


@pytest.mark.parametrize("setting, message", [
    ("controller.seed=4294967301", "'seed' of 'controller' = 4294967301 does not fit FMI's 32-bit Integer"),
    ("controller.nodes=-4294967295", "'nodes' of 'controller' = -4294967295 does not fit FMI's 32-bit Integer"),
    ("controller.nodes=0", "'nodes' of 'controller' = 0 is outside its declared range [1, inf)"),
    ("plant.m=0", "'m' of 'plant' = 0 is outside its declared range (0, inf)"),
    ("controller.m0=0.0", "'m0' of 'controller' = 0.0 is outside its declared range (0, inf)"),
])
def test_an_integer_or_range_violation_is_refused_before_anything_starts(tmp_path, setting, message):
    proc = _cli("run", PAPER, "--set", setting, "--out", tmp_path / "out", cwd=tmp_path)
    assert proc.returncode == 2 and message in proc.stderr and "--set" in proc.stderr, proc.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("setting, message", [
    ('controller.algorithm="smc', "the value '\"smc' is not valid TOML"),  # an unclosed quote: not the text '"smc'
    ("controller.algorithm=[1, 2", "is not valid TOML"),
    ("controller.algorithm=12", "needs quotes to be text: \"12\" (with --set, '\"12\"')"),
])
def test_a_set_value_that_starts_as_toml_must_be_toml_and_a_number_for_a_string_says_to_quote_it(
        tmp_path, setting, message):
    proc = _cli("run", PAPER, "--set", setting, "--out", tmp_path / "out", cwd=tmp_path)
    assert proc.returncode == 2 and message in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert not (tmp_path / "out").exists()


def test_an_integer_beyond_32_bits_in_a_scenario_file_names_the_file_and_line(tmp_path):
    text = PAPER.read_text().replace("[components.controller]\n", "[components.controller]\n", 1)
    text = text.replace('"controller.algorithm" = "smc"', '"controller.algorithm" = "smc"\n"controller.seed" = 2147483648', 1)
    path = tmp_path / "big.toml"
    path.write_text(text)
    proc = _cli("run", path, "--variant", "smc", cwd=tmp_path)
    assert proc.returncode == 2 and "big.toml:" in proc.stderr and "2147483648 does not fit" in proc.stderr, proc.stderr


def test_stop_reaches_an_ssp_package_and_zero_is_a_value(tmp_path):
    assert _cli("export-ssp", PAPER, "-o", tmp_path / "paper.ssp", "--variant", "asmc", cwd=tmp_path).returncode == 0
    proc = _cli("run", tmp_path / "paper.ssp", "--stop", "0.25", "--out", tmp_path / "short", "--no-plots", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    meta = json.loads((tmp_path / "short" / "metadata.json").read_text())
    assert meta["stop"] == 0.25 and meta["steps"] == 250 and meta["rows_recorded"] == 251
    assert len((tmp_path / "short" / "results.csv").read_text().splitlines()) == 252
    for args in (("run", PAPER, "--stop", "0"), ("run", tmp_path / "paper.ssp", "--stop", "0"),
                 ("compare", PAPER, "--stop", "0")):
        proc = _cli(*args, "--out", tmp_path / "zero", cwd=tmp_path)
        assert proc.returncode == 2 and "stop (0.0) must be greater than start (0.0)" in proc.stderr, (args, proc.stderr)
    assert not (tmp_path / "zero").exists()


def test_a_step_that_does_not_divide_the_horizon_exactly_is_refused(tmp_path):
    proc = _cli("run", PAPER, "--stop", "1e8", "--step", "0.03", cwd=tmp_path)
    assert proc.returncode == 2 and "is not a whole number of steps of 0.03 s" in proc.stderr, proc.stderr


def test_a_sub_step_too_fine_to_finish_is_refused_not_hung(tmp_path):
    proc = _cli("run", PAPER, "--set", "plant.max_internal_step=1e-300", cwd=tmp_path)
    assert proc.returncode == 2 and "'max_internal_step' of 'plant' = 1e-300 is outside its declared range [1e-06, inf)" \
        in proc.stderr, proc.stderr


def test_a_scenario_or_sweep_file_that_is_not_utf8_is_named(tmp_path):
    scenario = tmp_path / "latin1.toml"
    scenario.write_bytes(PAPER.read_text().replace("paper-constant", "papér").encode("latin-1"))
    proc = _cli("run", scenario, cwd=tmp_path)
    assert proc.returncode == 2 and f"{scenario}: the scenario file is not UTF-8 text" in proc.stderr, proc.stderr
    sweep = tmp_path / "latin1-sweep.toml"
    sweep.write_bytes(f'[sweep]\nscenario = "{PAPER}"\nname = "é"\n'.encode("latin-1"))
    proc = _cli("sweep", sweep, "--workers", "0", cwd=tmp_path)
    assert proc.returncode == 2 and "the sweep file is not UTF-8 text" in proc.stderr, proc.stderr


def test_a_negative_worker_count_is_refused_not_hung(tmp_path):
    sweep = ROOT / "scenarios" / "sweeps" / next(p.name for p in (ROOT / "scenarios" / "sweeps").glob("*.toml"))
    proc = _cli("sweep", sweep, "--workers", "-1", "--out", tmp_path / "s", cwd=tmp_path)
    assert proc.returncode == 2 and "--workers: must be >= 0" in proc.stderr, proc.stderr


def test_an_internal_error_is_exit_1_with_the_traceback_never_bad_input(tmp_path, capsys, monkeypatch):
    """A ValueError from a defect during a run is not the user's input (it was exit 2 before)."""
    from asmc_cosim.orchestrator import executor
    from asmc_cosim.orchestrator.cli import EXIT_SIMULATION_FAILED, main

    def broken_step(self, t, h):
        raise ValueError("a defect planted by the test")

    monkeypatch.setattr(executor.Executor, "step", broken_step)
    code = main(["run", str(PAPER), "--stop", "0.01", "--in-process", "--quiet"])
    err = capsys.readouterr().err
    assert code == EXIT_SIMULATION_FAILED
    assert "internal error (ValueError: a defect planted by the test)" in err and "Traceback" in err
    assert "error: a defect" not in err  # not reported as bad input


def _altered(source: Path, target: Path, drop=(), replace=None) -> Path:
    """A copy of an FMU without the entries ``drop`` and with ``replace(name, data)`` applied to each entry."""
    import zipfile
    with zipfile.ZipFile(source) as src, zipfile.ZipFile(target, "w") as dst:
        for name in src.namelist():
            if not any(name.startswith(prefix) for prefix in drop):
                data = src.read(name)
                dst.writestr(name, replace(name, data) if replace else data)
    return target


@pytest.mark.parametrize("case, message", [
    ("no binary", "no binary for this platform: binaries/linux64/CLag.so is missing (the archive has no binaries)"),
    ("not ELF", "binaries/linux64/CLag.so is not a loadable shared library for this machine: no ELF header"),
    ("wrong identifier", "binaries/linux64/CLagX.so is missing (the archive has binaries/linux64/CLag.so)"),
    ("no guid", "the modelDescription has no guid"),
])
def test_an_fmu_the_master_cannot_load_is_found_before_anything_starts(c_fmus, tmp_path, case, message):
    fmu = tmp_path / "broken.fmu"
    if case == "no binary":
        _altered(c_fmus["CLag"], fmu, drop=("binaries/",))
    elif case == "not ELF":
        _altered(c_fmus["CLag"], fmu, replace=lambda n, d: b"not a library" if n.endswith(".so") else d)
    elif case == "wrong identifier":
        _altered(c_fmus["CLag"], fmu, replace=lambda n, d: d.replace(b'modelIdentifier="CLag"', b'modelIdentifier="CLagX"')
                 if n == "modelDescription.xml" else d)
    else:
        import re
        _altered(c_fmus["CLag"], fmu, replace=lambda n, d: re.sub(rb' guid="[^"]*"', b"", d)
                 if n == "modelDescription.xml" else d)
    scenario = tmp_path / "s.toml"
    scenario.write_text(f'[experiment]\nstop = 0.1\nstep = 0.01\n[components.lag]\nfmu = "{fmu}"\n')
    run = _cli("run", scenario, "--out", tmp_path / "out", cwd=tmp_path)
    assert run.returncode == 2 and message in run.stderr and "s.toml:4: component 'lag'" in run.stderr, run.stderr
    assert not (tmp_path / "out").exists() and "Traceback" not in run.stderr
    validate = _cli("validate", fmu, cwd=tmp_path)
    assert validate.returncode == 1 and message in validate.stdout, (validate.stdout, validate.stderr)


HUGE = "1" + "0" * 400  # an integer no double can hold


def _write_sweep(tmp_path, line: str, parameters: str = '"plant.m" = { uniform = [6.0, 18.0] }') -> Path:
    path = tmp_path / "sweep.toml"
    path.write_text(f'[sweep]\nname = "s"\nscenario = "{PAPER}"\nmethod = "lhs"\n{line}\n\n[parameters]\n{parameters}\n')
    return path


@pytest.mark.parametrize("case, message", [
    ("--set", "--set plant.m: parameter 'm' of 'plant' must be a finite number a double can hold, got 1000"),
    ("--stop", "--stop 1e+300: [experiment] the horizon 1e+300 s holds 1e+303 steps of 0.001 s; at most 2**53"),
    ("scenario stop", "stop must be a finite number a double can hold, got 1000"),
    ("sweep bound", "uniform of 'plant.m' must be a list of 2 finite numbers a double can hold"),
    ("sweep samples", "samples must be"),
    ("sweep variants", "variants must be a list of variant names"),
    ("inputs file", "[inputs.drive] file must be the name of a CSV file, got 5"),
    ("inputs connect", "[inputs.drive] connect must be a list"),
], ids=lambda v: v if " " not in v or v.startswith(("-", "s", "i")) else None)
def test_numbers_and_types_no_double_or_table_can_hold_are_exit_2_naming_the_item(tmp_path, case, message):
    """Issue 13 item 15: integers too large for a float anywhere, and wrong TOML types, are bad input
    (exit 2, naming the item and, from a file, the file and line), never an internal error."""
    if case == "--set":
        args = ["run", PAPER, "--set", f"plant.m={HUGE}"]
    elif case == "--stop":
        args = ["run", PAPER, "--stop", "1" + "0" * 300]
    elif case == "scenario stop":
        path = tmp_path / "s.toml"
        path.write_text(PAPER.read_text().replace("stop = 20.0", f"stop = {HUGE}", 1))
        args = ["run", path]
    elif case.startswith("sweep"):
        line, parameters = {"sweep bound": ("samples = 2", f'"plant.m" = {{ uniform = [6.0, {HUGE}] }}'),
                            "sweep samples": ('samples = "ten"', None),
                            "sweep variants": ('variants = "smc"', None)}[case]
        args = ["sweep", _write_sweep(tmp_path, line, *([parameters] if parameters else [])), "--workers", "0"]
    else:
        spec = 'file = 5' if case == "inputs file" else 'file = "drive.csv"\nconnect = "u -> plant.x0"'
        path = tmp_path / "s.toml"
        path.write_text(PAPER.read_text() + f"\n[inputs.drive]\n{spec}\n")
        args = ["run", path]
    proc = _cli(*args, "--out", tmp_path / "out", cwd=tmp_path)
    assert proc.returncode == 2 and message in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    if case not in ("--set", "--stop"):
        assert f"{args[1]}:" in proc.stderr  # the file (and line)
    assert not (tmp_path / "out").exists()


def test_an_out_folder_that_cannot_be_written_is_refused_before_anything_starts(tmp_path):
    (tmp_path / "afile").write_text("x")
    proc = _cli("run", PAPER, "--out", tmp_path / "afile" / "sub", cwd=tmp_path)
    assert proc.returncode == 2 and f"{tmp_path / 'afile'} is a file" in proc.stderr, proc.stderr
    proc = _cli("export-ssp", PAPER, "-o", tmp_path / "afile" / "x.ssp", cwd=tmp_path)
    assert proc.returncode == 2 and f"{tmp_path / 'afile'} is a file" in proc.stderr, proc.stderr
    (tmp_path / "adir").mkdir()
    proc = _cli("export-ssp", PAPER, "-o", tmp_path / "adir", cwd=tmp_path)
    assert proc.returncode == 2 and "is a folder; give the name of the .ssp file" in proc.stderr, proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adir", "afile"]  # no adir.part, nothing else


def test_an_out_folder_on_a_read_only_file_system_is_refused_before_anything_starts(tmp_path, mount_tmpfs):
    mount = mount_tmpfs("ro,size=64k")
    for command in ("run", "compare"):
        proc = _cli(command, PAPER, "--out", mount / "out", cwd=tmp_path)
        assert proc.returncode == 2 and f"{mount} is read-only (a read-only file system)" in proc.stderr, proc.stderr


def test_an_ssp_attribute_error_names_the_file_once(tmp_path):
    import zipfile
    package = tmp_path / "p.ssp"
    assert _cli("export-ssp", PAPER, "-o", package, cwd=tmp_path).returncode == 0
    with zipfile.ZipFile(package) as z:
        entries = {name: z.read(name) for name in z.namelist()}
    entries["SystemStructure.ssd"] = entries["SystemStructure.ssd"].replace(b'stopTime="20.0"', b'stopTime="abc"')
    with zipfile.ZipFile(package, "w") as z:
        for name, data in entries.items():
            z.writestr(name, data)
    proc = _cli("run", package, cwd=tmp_path)
    assert proc.returncode == 2 and "DefaultExperiment stopTime='abc' is not a finite number" in proc.stderr, \
        proc.stderr
    assert proc.stderr.count(str(package)) == 1


@pytest.mark.parametrize("loop", ["compiled", "python"])
def test_outputs_near_the_largest_double_run_without_an_overflow_warning(c_fmus, tmp_path, loop):
    """Two outputs of about 1e308 are finite: the master's finiteness test and the metrics do not overflow
    (the Python loop's numpy warned "overflow encountered in dot" on every step).  Warnings are errors in
    this child."""
    import os
    import subprocess
    import sys
    scenario = tmp_path / "huge.toml"
    scenario.write_text(lag_scenario(c_fmus, "x0 = 1.5e308", integ_u=1.5e308))
    proc = subprocess.run([sys.executable, "-W", "error::RuntimeWarning", "-m", "asmc_cosim.orchestrator.cli", "run",
                           str(scenario), "--out", str(tmp_path / "out"), "--in-process", "--quiet"],
                          capture_output=True, text=True, timeout=120,
                          env={**os.environ, **({"ASMC_COSIM_STEP_LOOP": "python"} if loop == "python" else {})})
    assert proc.returncode == 0 and "Warning" not in proc.stderr, proc.stderr
    rows = (tmp_path / "out" / "results.csv").read_text().splitlines()
    assert len(rows) == 102 and rows[-1].startswith("1,")
    from asmc_cosim.fmus.model.metrics import _rms
    import numpy as np
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert _rms(np.array([1.5e308, 1.5e308])) == 1.5e308 and _rms(np.array([3.0, 4.0])) == np.sqrt(12.5)


def test_an_ssp_export_keeps_the_output_interval_and_the_extrapolation(tmp_path):
    """export-ssp dropped [experiment] output_interval (and extrapolation): the package ran at full rate."""
    scenario = tmp_path / "thin.toml"
    scenario.write_text(PAPER.read_text().replace('algorithm = "gauss-seidel"', 'algorithm = "jacobi"\n'
                                                  'output_interval = 0.05\nextrapolation = "linear"'))
    proc = _cli("export-ssp", scenario, "-o", tmp_path / "thin.ssp", "--variant", "asmc", cwd=ROOT / "scenarios")
    assert proc.returncode == 0, proc.stderr
    for source, out in ((scenario, "from-toml"), (tmp_path / "thin.ssp", "from-ssp")):
        proc = _cli("run", source, "--variant", "asmc", "--stop", "0.5", "--out", tmp_path / out, "--no-plots",
                    "--quiet", cwd=ROOT / "scenarios") if source == scenario else \
            _cli("run", source, "--stop", "0.5", "--out", tmp_path / out, "--no-plots", "--quiet", cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
        meta = json.loads((tmp_path / out / "metadata.json").read_text())
        assert (meta["output_interval"], meta["output_every"], meta["rows_recorded"]) == (0.05, 50, 11), meta
        assert meta["extrapolation"] == "linear", meta
    assert (tmp_path / "from-ssp" / "results.csv").read_bytes() == (tmp_path / "from-toml" / "results.csv").read_bytes()
