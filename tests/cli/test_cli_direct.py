"""``asmc-cosim direct``: the paper's experiment from the command line."""
import json
import subprocess
import sys

from asmc_cosim.orchestrator.cli import EXIT_BAD_INPUT, EXIT_OK, main


def test_direct_run_writes_metrics(tmp_path, capsys):
    code = main(["direct", "--disturbance", "constant", "--variant", "smc", "--variant", "asmc",
                 "--stop", "2", "--out", str(tmp_path)])
    assert code == EXIT_OK
    table = json.loads((tmp_path / "metrics.json").read_text())
    assert set(table["constant"]) == {"smc", "asmc"}
    assert table["constant"]["smc"]["steady_window_end_s"] == 2.0
    out = capsys.readouterr().out
    assert "rms_position_error_steady_m" in out
    assert "WNN step: compiled kernel " in out  # CI has a compiler (tests/model/test_wnn_kernel.py)
    assert "Plant step and sliding surface: compiled " in out  # tests/model/test_robot_kernel.py


def test_bad_horizon_exits_2_with_a_message(capsys):
    assert main(["direct", "--stop", "1", "--step", "0.3"]) == EXIT_BAD_INPUT
    assert "whole number of steps" in capsys.readouterr().err


def test_bad_option_exits_2(capsys):
    assert main(["direct", "--step", "-1"]) == EXIT_BAD_INPUT
    assert "must be > 0" in capsys.readouterr().err


def test_console_script_runs_as_a_module():
    proc = subprocess.run([sys.executable, "-m", "asmc_cosim.orchestrator.cli", "direct", "--variant", "smc",
                           "--disturbance", "sinusoidal", "--stop", "1"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "sinusoidal" in proc.stdout
    assert "WNN step" not in proc.stdout  # no WNN ran (review of the kernel)
    assert "Plant step and sliding surface: compiled " in proc.stdout


def test_direct_offers_every_variant_of_the_model_and_the_improved_one_runs(tmp_path):
    from asmc_cosim.fmus.model.paper import VARIANTS
    from asmc_cosim.orchestrator.cli.direct import DIRECT_VARIANTS
    assert tuple(VARIANTS) == DIRECT_VARIANTS
    assert main(["direct", "--disturbance", "constant", "--variant", "asmc-improved", "--stop", "1",
                 "--out", str(tmp_path)]) == EXIT_OK
    assert set(json.loads((tmp_path / "metrics.json").read_text())["constant"]) == {"asmc-improved"}
