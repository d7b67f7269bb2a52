"""Issue 35 item 4: thinner results.  ``[experiment] output_interval`` (and ``--output-interval``) records every
k-th communication point and the last; every point still makes the same FMI calls, so each kept row is bit
for bit the row of a full-rate run.  The interval must be a whole multiple of the step; the metrics are
computed from the kept rows, and the metadata and a note on stderr say so."""
import json
from pathlib import Path

import numpy as np
import tiers
from c_fmus.scenarios import lag_scenario

from asmc_cosim.orchestrator.observers import read_csv

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "scenarios" / "paper-constant.toml"


def test_the_kept_rows_are_those_of_a_full_rate_run_and_the_last_point_is_kept(tmp_path):
    full, thin = tmp_path / "full", tmp_path / "thin"
    # 1.005 s: the last point (1.005) is not on the 0.01 s grid and is kept all the same
    common = ("run", PAPER, "--variant", "asmc", "--stop", "1.005", "--no-plots")
    assert tiers.cli(*common, "--out", full).returncode == 0
    done = tiers.cli(*common, "--out", thin, "--output-interval", "0.01")
    assert done.returncode == 0, done.stderr
    assert "the results hold every 10th communication point (output_interval 0.01 s) and the last" in done.stderr
    t_full, a = read_csv(full / "results.csv")
    t_thin, b = read_csv(thin / "results.csv")
    kept = list(range(0, len(t_full), 10)) + [len(t_full) - 1]
    assert len(t_thin) == 102 and t_thin[-1] == 1.005 and np.array_equal(t_thin, t_full[kept])
    assert all(np.array_equal(b[name], a[name][kept]) for name in a)
    meta = json.loads((thin / "metadata.json").read_text())
    assert (meta["output_interval"], meta["output_every"], meta["rows_recorded"], meta["steps"]) == (0.01, 10, 102, 1005)


def test_an_interval_that_is_not_a_whole_multiple_of_the_step_is_refused(tmp_path):
    done = tiers.cli("run", PAPER, "--output-interval", "0.0015", "--out", tmp_path / "out")
    assert done.returncode == 2 and "--output-interval 0.0015: [experiment] output_interval = 0.0015 s is not a " \
        "whole multiple of the step 0.001 s (it is 1.5 steps)" in done.stderr, done.stderr
    scenario = tmp_path / "paper.toml"
    scenario.write_text(PAPER.read_text().replace('algorithm = "gauss-seidel"',
                                                  'algorithm = "gauss-seidel"\noutput_interval = -1'))
    done = tiers.cli("run", scenario, cwd=ROOT / "scenarios")
    assert done.returncode == 2 and "paper.toml:" in done.stderr and "output_interval must be a number > 0, got -1" \
        in done.stderr, done.stderr


def test_a_parallel_compare_passes_the_interval_to_every_variant(tmp_path):
    out = tmp_path / "cmp"
    done = tiers.cli("compare", PAPER, "--stop", "0.5", "--output-interval", "0.05", "--variant", "smc", "--variant",
                     "asmc", "--out", out, "--jobs", "2", "--no-plots", supervised=True)
    assert done.returncode == 0, done.stderr
    for name in ("smc", "asmc"):
        time, _ = read_csv(out / name / "results.csv")
        assert len(time) == 11 and json.loads((out / name / "metadata.json").read_text())["output_every"] == 50


def test_a_run_that_fails_between_two_kept_points_keeps_its_last_good_point(c_fmus, tmp_path):
    """Nothing already computed is lost: the lag returns Error in its step from t = 0.53 s; with every
    5th point kept, the last good point (0.53 s, read before that step) is kept too, equal to the
    full-rate run's row there.  Before, the thinned file ended at 0.5 s."""
    scenario = tmp_path / "fails.toml"
    scenario.write_text(lag_scenario(c_fmus, "fail_time = 0.53\nfail_status = 3"))
    full, thin = tmp_path / "full", tmp_path / "thin"
    assert tiers.cli("run", scenario, "--out", full, "--quiet").returncode == 1
    done = tiers.cli("run", scenario, "--out", thin, "--quiet", "--output-interval", "0.05")
    assert done.returncode == 1 and "Error" in done.stderr, done.stderr
    t_full, a = read_csv(full / "results.csv")
    t_thin, b = read_csv(thin / "results.csv")
    assert t_full[-1] == t_thin[-1] == 0.53 and len(t_thin) == 12  # 0, 0.05, ..., 0.5 and 0.53
    assert all(b[name][-1] == a[name][-1] for name in a)
    meta = json.loads((thin / "metadata.json").read_text())
    assert meta["status"] == "failed" and meta["last_time"] == 0.53 and meta["rows_recorded"] == 12
