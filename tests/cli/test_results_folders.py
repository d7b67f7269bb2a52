"""Issue 13 items 4 and 5: a results folder describes exactly one run.  An earlier run's files are
cleared (and the user told which), never merged; a second run into a folder being written is refused
with exit 2 naming the holder; a folder holding files we did not write is refused, untouched."""
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
import tiers

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "scenarios" / "paper-constant.toml"


def _cli(*args, **kwargs):
    """The command in this process, or (``supervised=True``) whole, for a crash and the supervisor's own refusal."""
    return tiers.cli(*args, **kwargs)


def test_a_crash_into_the_folder_of_a_successful_run_describes_only_the_crash(faulty_scenario, tmp_path):
    out = tmp_path / "out"
    scenario = faulty_scenario(stop=0.6, fault_time=0.3)
    first = _cli("run", scenario, "--out", out, "--variant", "smc", "--set", "plant.m=11.0")
    assert first.returncode == 0, first.stderr
    assert {p.name for p in out.iterdir()} >= {"results.csv", "metadata.json", "metrics.json", "figure.png"}
    old = json.loads((out / "metadata.json").read_text())
    crash = _cli("run", scenario, "--out", out, "--quiet", "--set", "fault.mode=7",  # a segfault at t = 0.3 s
                 supervised=True)
    assert crash.returncode == 1, crash.stderr
    assert "cleared an earlier run's files in" in crash.stderr and "metrics.json" in crash.stderr
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["status"] == "crashed" and meta["run_id"] != old["run_id"]
    assert meta["overrides"] == {"fault.mode": 7} and meta["variant"] is None  # nothing of the earlier run
    assert not (out / "metrics.json").exists() and not (out / "figure.png").exists()


def test_a_failed_run_leaves_no_earlier_metrics_or_figures(faulty_scenario, tmp_path):
    out = tmp_path / "out"
    scenario = faulty_scenario(stop=0.6, fault_time=0.3)
    assert _cli("run", scenario, "--out", out).returncode == 0
    failed = _cli("run", scenario, "--out", out, "--quiet", "--set", "fault.mode=1")  # raises: fmi2Fatal
    assert failed.returncode == 1
    assert {p.name for p in out.iterdir() if not p.name.startswith(".")} == {"results.csv", "metadata.json"}
    assert json.loads((out / "metadata.json").read_text())["status"] == "failed"


def test_a_second_run_into_a_folder_being_written_is_refused_naming_the_holder(faulty_scenario, tmp_path):
    out = tmp_path / "out"
    scenario = faulty_scenario(stop=600.0, fault_time=1e9)
    first = subprocess.Popen([sys.executable, "-m", "asmc_cosim.orchestrator.cli", "run", str(scenario), "--out", str(out),
                              "--quiet", "--no-plots"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not (out / "results.csv.part").exists() and time.monotonic() < deadline:
            time.sleep(0.1)  # the first run is stepping
        assert (out / "results.csv.part").exists()
        second = _cli("run", scenario, "--out", out, "--quiet", supervised=True)
        assert second.returncode == 2 and "another run is writing there (pid " in second.stderr, second.stderr
        in_process = _cli("run", scenario, "--out", out, "--quiet", "--in-process")
        assert in_process.returncode == 2 and "another run is writing there" in in_process.stderr
        assert (out / "results.csv.part").exists() and not (out / "metadata.json").exists()  # untouched
    finally:
        first.send_signal(2)
        first.communicate(timeout=60)
    assert first.returncode == 1
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["status"] == "interrupted" and meta["rows_recorded"] > 0


def test_a_compare_clears_the_variant_folders_of_an_earlier_compare(tmp_path):
    out = tmp_path / "cmp"
    assert _cli("compare", PAPER, "--out", out, "--stop", "0.2", "--no-plots", "--quiet").returncode == 0
    assert {p.name for p in out.iterdir() if p.is_dir()} == {"smc", "smc-robust", "asmc", "asmc-literal", "asmc-improved"}
    again = _cli("compare", PAPER, "--out", out, "--stop", "0.2", "--no-plots", "--quiet", "--variant", "smc")
    assert again.returncode == 0, again.stderr
    assert "cleared an earlier compare's variant folders" in again.stderr
    assert {p.name for p in out.iterdir() if p.is_dir()} == {"smc"}
    assert list(json.loads((out / "metrics.json").read_text())) == ["smc"]


def test_a_folder_with_files_we_did_not_write_is_refused_untouched(tmp_path):
    out = tmp_path / "theirs"
    out.mkdir()
    (out / "results.csv").write_text("mine\n")
    (out / "metadata.json").write_text('{"author": "someone else"}\n')
    proc = _cli("run", PAPER, "--out", out, "--stop", "0.1", "--in-process")
    assert proc.returncode == 2 and "not written by asmc-cosim" in proc.stderr, proc.stderr
    assert (out / "results.csv").read_text() == "mine\n" and sorted(p.name for p in out.iterdir()) == [
        "metadata.json", "results.csv"]


@pytest.mark.parametrize("command", ["run", "compare"])
@pytest.mark.parametrize("old, new, message", [
    ("[variants.smc]", '[variants."../escaped"]', "variant name '../escaped' cannot be used as a file or folder name"),
    ("[variants.smc]", '[variants."a\\u0007b"]', "variant name 'a\\x07b' cannot be used as a file or folder name"),
    ("[components.plant]", '[components."pl.ant"]', "component name 'pl.ant' cannot be used"),
    ("[components.plant]", f'[components.{"p" * 250}]', "component name 'ppppp"),
], ids=["variant-dotdot", "variant-control", "component-dot", "component-250"])
def test_a_name_from_a_scenario_cannot_place_output_outside_the_folder(tmp_path, command, old, new, message):
    """Issue 13 items 10 and 15: names that become file or folder names are refused (exit 2, naming the
    file and line), never mapped; nothing is written."""
    scenario = tmp_path / "evil.toml"
    scenario.write_text(PAPER.read_text().replace(old, new, 1))
    proc = _cli(command, scenario, "--out", tmp_path / "out", "--stop", "0.1", "--no-plots", "--quiet")
    assert proc.returncode == 2 and message in proc.stderr and f"{scenario}:" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["evil.toml"]


def test_a_sweep_name_cannot_place_its_default_folder_outside_results(tmp_path):
    sweep = tmp_path / "evil.toml"
    sweep.write_text(f"""
[sweep]
name = "../../escaped"
scenario = "{PAPER}"
method = "lhs"
samples = 2

[parameters]
"plant.m" = {{ uniform = [6.0, 18.0] }}
""")
    proc = _cli("sweep", sweep, "--workers", "0", "--quiet", "--no-plots", cwd=tmp_path)
    assert proc.returncode == 2 and "sweep name '../../escaped' cannot be used as a file or folder name" in proc.stderr
    assert f"{sweep}:3" in proc.stderr, proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["evil.toml"] and not (tmp_path.parent / "escaped").exists()


def test_other_run_folders_below_out_are_never_touched(tmp_path):
    """Runs kept as results/<name> stay, whatever later runs into results/ itself do."""
    results = tmp_path / "results"
    assert _cli("run", PAPER, "--out", results / "kept", "--stop", "0.1", "--no-plots", "--quiet").returncode == 0
    before = sorted(p.name for p in (results / "kept").iterdir())
    assert _cli("run", PAPER, "--out", results, "--stop", "0.1", "--no-plots", "--quiet").returncode == 0
    assert _cli("compare", PAPER, "--out", results, "--stop", "0.1", "--no-plots", "--quiet",
                "--variant", "smc").returncode == 0
    assert sorted(p.name for p in (results / "kept").iterdir()) == before
