"""The CLI's other commands and options: validate, info, --set, --variant, --parquet, shipped scenarios."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from tiers import require_extra
import tiers

from asmc_cosim.orchestrator.api import run_scenario
from asmc_cosim.orchestrator.cli import EXIT_BAD_INPUT, EXIT_OK
from asmc_cosim.orchestrator.observers import read_csv
from asmc_cosim.orchestrator.scenario import ScenarioError
from asmc_cosim.orchestrator.scenario_files import load_scenario

ROOT = Path(__file__).resolve().parents[2]


def cli(capsys, *args):
    """The command in this process (run and compare with --in-process)."""
    return tuple(tiers.cli(*args))


def test_validate_reports_valid_fmus(fmu_paths, c_fmus, capsys):
    code, out, err = cli(capsys, "validate", fmu_paths["RobotPlant"], c_fmus["CLag"])
    assert code == EXIT_OK and out.count(": valid") == 2


def test_info_lists_variables_with_units_and_causality(fmu_paths, capsys):
    code, out, err = cli(capsys, "info", fmu_paths["AsmcController"])
    assert code == EXIT_OK
    assert "AsmcController (FMI 2.0, co-simulation" in out
    line = next(l for l in out.splitlines() if l.startswith("tau_l "))
    assert "output" in line and "N.m" in line
    line = next(l for l in out.splitlines() if l.startswith("lambda1 "))
    assert "parameter" in line and "1.0" in line


def short(name, stop=2.0):
    text = (ROOT / "scenarios" / name).read_text()
    return text.replace("stop = 20.0", f"stop = {stop}").replace("steady_start = 10.0", f"steady_start = {stop / 2}")


def test_run_with_set_and_variant_writes_results_metrics_metadata_and_figures(write_scenario, tmp_path, capsys):
    path = write_scenario(short("paper-constant.toml"))
    out_dir = tmp_path / "run"
    code, out, err = cli(capsys, "run", path, "--variant", "smc", "--set", "plant.m=10.0", "--set",
                         "controller.q1=2", "--out", out_dir, "--quiet")
    assert code == EXIT_OK, err
    meta = json.loads((out_dir / "metadata.json").read_text())
    assert meta["variant"] == "smc" and meta["overrides"] == {"plant.m": 10.0, "controller.q1": 2}
    assert meta["parameters"]["plant"]["m"] == 10.0 and meta["parameters"]["controller"]["algorithm"] == "smc"
    metrics = json.loads((out_dir / "metrics.json").read_text())
    assert metrics["steady_window_end_s"] == 2.0 and metrics["rms_position_error_m"] > 0
    for name in ("figure.png", "results.csv"):
        assert (out_dir / name).stat().st_size > 1000
    assert not (out_dir / "figure.svg").exists()  # SVG only on request
    code, _, err = cli(capsys, "run", path, "--variant", "smc", "--out", out_dir, "--quiet", "--svg")
    assert code == EXIT_OK and (out_dir / "figure.svg").stat().st_size > 1000 and (out_dir / "figure.png").is_file()
    time, columns = read_csv(out_dir / "results.csv")
    assert len(time) == 2001 and "controller.tau_l" in columns


def test_bad_set_and_unknown_variant_exit_2(write_scenario, capsys):
    path = write_scenario(short("paper-constant.toml"))
    code, out, err = cli(capsys, "run", path, "--set", "plant.mass=3")
    assert code == EXIT_BAD_INPUT and "'plant' (RobotPlant.fmu) has no variable" in err
    code, out, err = cli(capsys, "run", path, "--set", "plant.m=heavy")
    assert code == EXIT_BAD_INPUT and "is Real; got 'heavy'" in err
    code, out, err = cli(capsys, "run", path, "--variant", "pid")
    assert code == EXIT_BAD_INPUT and "unknown variant 'pid'" in err and "smc, smc-robust, asmc, asmc-literal" in err


def test_parquet_output_holds_the_same_numbers_as_csv(write_scenario, tmp_path):
    pq = require_extra("pyarrow.parquet")
    path = write_scenario(short("paper-sinusoidal.toml", stop=0.5))
    a = run_scenario(path, variant="asmc", out=tmp_path / "csv", plots=False)
    run_scenario(path, variant="asmc", out=tmp_path / "pq", parquet=True, plots=False)
    table = pq.read_table(tmp_path / "pq" / "results.parquet")
    assert table.column_names[0] == "time" and table.num_rows == 501
    assert np.array_equal(table.column("plant.x").to_numpy(), a["plant.x"])
    time, columns = read_csv(tmp_path / "csv" / "results.csv")
    assert np.array_equal(columns["plant.x"], a["plant.x"])  # 17 significant digits: exact


@pytest.mark.parametrize("name", ["paper-constant.toml", "paper-sinusoidal.toml", "nominal.toml", "figure-eight.toml"])
def test_shipped_scenarios_load_and_run(name):
    scenario = load_scenario(ROOT / "scenarios" / name).with_experiment(stop=0.2)
    for variant in [None, *scenario.variants]:
        result = run_scenario(scenario, variant=variant)
        assert result.status == "completed" and np.all(np.isfinite(result["plant.x"]))


def test_shipped_third_party_scenario_runs_with_the_c_plant(c_fmus):
    def resolver(reference, base):
        if reference.endswith("CUnicycle.fmu"):
            assert (base / reference).resolve() == (ROOT / "build" / "c-fmus" / "CUnicycle.fmu").resolve()
            return c_fmus["CUnicycle"]
        from asmc_cosim.orchestrator.scenario_files import default_fmu_resolver
        return default_fmu_resolver(reference, base)
    scenario = load_scenario(ROOT / "scenarios" / "c-unicycle.toml", fmu_resolver=resolver).with_experiment(stop=1.0)
    result = run_scenario(scenario, variant="asmc")
    assert result.metadata["fmus"]["plant"]["model_identifier"] == "CUnicycle"
    ours = run_scenario(load_scenario(ROOT / "scenarios" / "paper-constant.toml").with_experiment(stop=1.0),
                        variant="asmc")
    assert np.abs(result["plant.x"] - ours["plant.x"]).max() < 1e-9


def test_the_c_fmu_builder_runs_as_a_script(tmp_path):
    proc = subprocess.run([sys.executable, str(ROOT / "tests" / "c_fmus" / "build.py"), "--out", str(tmp_path),
                           "CLag"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "CLag.fmu").is_file()


def test_api_override_forms(write_scenario):
    path = write_scenario(short("paper-constant.toml", stop=0.1))
    a = run_scenario(path, overrides={"plant.m": 9.0})
    b = run_scenario(path, overrides=["plant.m=9.0"])
    assert np.array_equal(a["plant.x"], b["plant.x"])
    with pytest.raises(ScenarioError, match="expected component.variable"):
        run_scenario(path, overrides={"m": 9.0})


def test_a_parallel_compare_is_bit_identical_to_a_serial_one(tmp_path):
    """Issue 14: compare runs its variants in parallel processes when it writes --out; each
    variant's files are those of a serial compare, byte for byte, and so are the compare's metrics."""
    scenario = ROOT / "scenarios" / "paper-constant.toml"
    outs = {}
    for label, jobs in (("serial", "1"), ("parallel", "3")):
        outs[label] = tmp_path / label
        done = subprocess.run([sys.executable, "-m", "asmc_cosim.orchestrator.cli", "compare", str(scenario), "--stop",
                               "1", "--out", str(outs[label]), "--jobs", jobs], capture_output=True, text=True,
                              timeout=600)
        assert done.returncode == 0, done.stderr
        assert "asmc-literal" in done.stdout and "rms_position_error_steady_m" in done.stdout
    for variant in ("smc", "smc-robust", "asmc", "asmc-literal", "asmc-improved"):
        assert (outs["serial"] / variant / "results.csv").read_bytes() == \
            (outs["parallel"] / variant / "results.csv").read_bytes()
        assert (outs["serial"] / variant / "metrics.json").read_bytes() == \
            (outs["parallel"] / variant / "metrics.json").read_bytes()
        # drawn in this compare's one process, and by each variant's run: the same figure
        assert (outs["serial"] / variant / "figure.png").read_bytes() == \
            (outs["parallel"] / variant / "figure.png").read_bytes()
    assert (outs["serial"] / "metrics.json").read_bytes() == (outs["parallel"] / "metrics.json").read_bytes()
    # the parallel compare's comparison is drawn in a figure process (issue 35 item 5), the serial one's here
    assert (outs["serial"] / "comparison.png").read_bytes() == (outs["parallel"] / "comparison.png").read_bytes()


def test_progress_lines_reach_a_log_when_stderr_is_not_a_terminal(tmp_path):
    """Issue 14: long commands say where they are in a log (a line every few seconds and at the end)."""
    done = subprocess.run([sys.executable, "-m", "asmc_cosim.orchestrator.cli", "run",
                           str(ROOT / "scenarios" / "paper-constant.toml"), "--stop", "0.5", "--no-plots"],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "progress: run 100.0% (500 of 500 steps)" in done.stderr


def test_version_prints_the_installed_version(capsys):
    """Issue 35 item 7: `asmc-cosim --version`, with the versions of fmpy, pythonfmu and numpy."""
    import platform
    from importlib.metadata import version

    from asmc_cosim.orchestrator.cli import main
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == (
        f"asmc-cosim {version('asmc-cosim')} (fmpy {version('fmpy')}, pythonfmu {version('pythonfmu')}, "
        f"numpy {version('numpy')}, Python {platform.python_version()})")


@pytest.mark.parametrize("options, said", [
    (["--jobs", "2"], "--jobs needs --out"),
    (["--variant", "smc", "--variant", "smc", "--out", "OUT"], "--variant smc is named more than once"),
])
def test_compare_refuses_options_that_cannot_mean_what_they_say(tmp_path, options, said):
    """Issues 34 and 35: --jobs without --out was accepted and ignored; a variant named twice ran once and
    was refused the second time."""
    scenario = Path(__file__).resolve().parents[2] / "scenarios" / "paper-constant.toml"
    done = tiers.cli("compare", scenario, *[str(tmp_path / "out") if o == "OUT" else o for o in options],
                     "--quiet", "--no-plots", supervised=True)
    assert done.returncode == 2 and said in done.stderr, done.stderr


@pytest.mark.parametrize("command, group", [("run", "run_compare"), ("sweep", "sweep"), ("conform", "conform"),
                                            ("info", "fmu_tools"), ("direct", "direct"), ("crosscheck", "interop")])
def test_a_command_imports_its_own_group_of_the_cli_only(command, group):
    """Issue 37 item 4: one module per group of commands, imported only when one of its commands runs."""
    probe = ("import sys; from asmc_cosim.orchestrator.cli import build_parser; "
             f"build_parser({command!r}); "
             "print(sorted(m.rsplit('.', 1)[1] for m in sys.modules if m.startswith('asmc_cosim.orchestrator.cli.')))")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == str(sorted({"common", group}))
