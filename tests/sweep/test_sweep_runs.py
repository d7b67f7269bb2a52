"""Sweeps run for real: serially, on a local Dask cluster, and on a `dask scheduler` + two `dask worker`
processes on loopback; failed, crashed and timed-out cases; --resume after a kill."""
import json
import os
import re
import shlex
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from tiers import require_extra

from asmc_cosim.orchestrator.cli import main
from asmc_cosim.orchestrator.sweep import load_sweep, run_sweep
from asmc_cosim.orchestrator.sweep.report import rerun_command, worst_cases
from asmc_cosim.orchestrator.sweep.results import read_summary

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


def _sweep_file(tmp_path, body: str, name: str = "sweep.toml") -> Path:
    path = tmp_path / name
    path.write_text(body)
    return path


SMALL = f"""
[sweep]
name = "small"
scenario = "{SCENARIOS / 'paper-constant.toml'}"
variants = ["smc", "asmc"]
method = "lhs"
samples = 3
seed = 11

[sweep.experiment]
stop = 0.6

[sweep.timeseries]
cases = [2]

[parameters]
"plant.m" = {{ uniform = [6.0, 18.0] }}
"plant.I" = {{ uniform = [1.0, 8.0] }}
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def dask_cluster(tmp_path):
    """A real `dask scheduler` and two `dask worker` processes on loopback; yields the address."""
    from distributed import Client
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    bindir = Path(sys.executable).parent
    dask = str(bindir / "dask") if (bindir / "dask").exists() else "dask"
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)]
    try:
        for _ in range(2):
            procs.append(subprocess.Popen([dask, "worker", address, "--nworkers", "1", "--nthreads", "1",
                                           "--no-dashboard", "--local-directory", str(tmp_path / "workers")],
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                          start_new_session=True))
        deadline = time.monotonic() + 90
        while True:
            try:
                with Client(address, timeout="5s") as client:
                    client.wait_for_workers(2, timeout=60)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
        yield address
    finally:
        for p in reversed(procs):
            os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


def test_serial_local_cluster_and_external_cluster_give_the_same_summary_row_for_row(tmp_path, dask_cluster):
    path = _sweep_file(tmp_path, SMALL)
    outs = {}
    for label, extra in {"serial": ["--workers", "0"], "local1": ["--workers", "1"], "local2": ["--workers", "2"],
                         "external": ["--scheduler", dask_cluster]}.items():
        outs[label] = tmp_path / label
        assert main(["sweep", str(path), "--out", str(outs[label]), "--quiet", "--no-plots", *extra]) == 0
    reference = (outs["serial"] / "summary.csv").read_bytes()
    for label, out in outs.items():
        assert (out / "summary.csv").read_bytes() == reference, label
        assert (out / "timeseries" / "case-000002-asmc.csv").read_bytes() == \
            (outs["serial"] / "timeseries" / "case-000002-asmc.csv").read_bytes()
    columns, rows = read_summary(outs["external"] / "summary.csv")
    assert [(r["case"], r["variant"]) for r in rows] == [(c, v) for c in range(3) for v in ("smc", "asmc")]
    assert columns[:4] == ["case", "variant", "plant.m", "plant.I"]
    assert all(r["status"] == "completed" and r["rms_position_error_m"] > 0 for r in rows)
    pq = require_extra("pyarrow.parquet")
    table = pq.read_table(outs["external"] / "summary.parquet").to_pylist()
    assert [r["plant.m"] for r in table] == [r["plant.m"] for r in rows]
    # Each worker process instantiated the FMUs once and reused them (reset) for its later cases.
    journal = [json.loads(line) for line in (outs["external"] / "cases.jsonl").read_text().splitlines()]
    assert len({r["pid"] for r in journal}) <= 2


def test_a_case_matches_a_plain_run_with_its_rerun_command(tmp_path, capsys):
    path = _sweep_file(tmp_path, SMALL)
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--workers", "0"]) == 0
    printed = capsys.readouterr().out
    assert "6 runs in" in printed and "asmc" in printed
    report = (out / "report" / "report.md").read_text()
    for figure in ("metrics.png", "histograms.png", "scatter.png"):
        assert (out / "report" / figure).stat().st_size > 10_000
    sweep = load_sweep(path)
    _, rows = read_summary(out / "summary.csv")
    worst = worst_cases(rows, "asmc", sweep.converged_metric, 1)[0]
    command = rerun_command(sweep, worst)
    assert command in report
    argv = shlex.split(command)[1:] + ["--out", str(tmp_path / "rerun"), "--no-plots", "--quiet"]
    assert main(argv) == 0
    metrics = json.loads((tmp_path / "rerun" / "metrics.json").read_text())
    for name in sweep.metrics:
        if metrics[name] is not None:
            assert metrics[name] == worst[name], name


def test_a_sampled_communication_step_runs_each_case_at_its_step_as_a_plain_run_does(tmp_path):
    """"experiment.step" is a dimension like a start value: each case is the run `--step` gives, and the
    rerun command names that step."""
    path = _sweep_file(tmp_path, f"""
[sweep]
name = "steps"
scenario = "{SCENARIOS / 'paper-constant.toml'}"
variants = ["asmc-improved"]
method = "grid"

[sweep.experiment]
stop = 0.5

[parameters]
"experiment.step" = {{ values = [0.001, 0.005] }}
""")
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--workers", "0", "--quiet", "--no-plots"]) == 0
    sweep = load_sweep(path)
    _, rows = read_summary(out / "summary.csv")
    assert [row["experiment.step"] for row in rows] == [0.001, 0.005]
    metric = sweep.converged_metric
    assert rows[0][metric] != rows[1][metric]
    for row in rows:
        command = rerun_command(sweep, row)
        assert f"--step {row['experiment.step']!r}" in command and "experiment.step" not in command
        folder = tmp_path / f"rerun-{row['case']}"
        assert main(shlex.split(command)[1:] + ["--out", str(folder), "--no-plots", "--quiet"]) == 0
        assert json.loads((folder / "metrics.json").read_text())[metric] == row[metric]


def test_serial_sweep_reuses_one_instance_per_fmu_and_does_not_grow_sys_path(tmp_path):
    sweep = load_sweep(_sweep_file(tmp_path, SMALL.replace("samples = 3", "samples = 8")))
    before = len(sys.path)
    first = run_sweep(sweep, tmp_path / "a", workers=0, plots=False)
    after_first = len(sys.path)
    run_sweep(sweep, tmp_path / "b", workers=0, plots=False)
    assert after_first - before <= 3  # one instantiation per FMU for 16 runs
    assert len(sys.path) == after_first or len(sys.path) - after_first <= 3
    assert first.jobs_run == 16 and first.failed == 0


def _fault_sweep(tmp_path, faulty_scenario, modes, timeout=None) -> Path:
    scenario = faulty_scenario(stop=0.6, fault_time=0.3)
    return _sweep_file(tmp_path, f"""
[sweep]
name = "faults"
scenario = "{scenario}"
method = "grid"
{f'case_timeout = {timeout}' if timeout else ''}

[parameters]
"fault.mode" = {{ values = {modes} }}
"plant.m" = {{ values = [8.0, 12.0] }}
""", name="faults.toml")


def test_a_case_that_raises_inside_an_fmu_is_recorded_failed_and_the_others_complete(tmp_path, faulty_scenario):
    path = _fault_sweep(tmp_path, faulty_scenario, [0, 2, 1, 3])
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--workers", "2", "--quiet", "--no-plots"]) == 0
    _, rows = read_summary(out / "summary.csv")
    by_mode = {(r["fault.mode"], r["plant.m"]): r for r in rows}
    assert len(rows) == 8
    for m in (8.0, 12.0):
        assert by_mode[(0, m)]["status"] == "completed" and by_mode[(0, m)]["final_position_error_m"] > 0
        raised = by_mode[(2, m)]
        assert raised["status"] == "failed" and "injected fault at t = 0.3" in raised["message"]
        assert "Fatal" in raised["message"] and "'fault'" in raised["message"]
        assert by_mode[(1, m)]["status"] == "failed" and "Discard" in by_mode[(1, m)]["message"]
        assert by_mode[(3, m)]["status"] == "diverged" and "not finite" in by_mode[(3, m)]["message"]
        assert not by_mode[(2, m)]["converged"]
    # The failed cases do not change the others: the mode-0 rows equal a serial run's.
    serial = tmp_path / "serial"
    assert main(["sweep", str(path), "--out", str(serial), "--workers", "0", "--quiet", "--no-plots"]) == 0
    assert (serial / "summary.csv").read_bytes() == (out / "summary.csv").read_bytes()


def test_a_crashing_or_hanging_fmu_costs_its_case_only(tmp_path, faulty_scenario):
    path = _fault_sweep(tmp_path, faulty_scenario, [0, 7, 5, 6], timeout=4)
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--workers", "2", "--quiet", "--no-plots"]) == 0
    _, rows = read_summary(out / "summary.csv")
    status = {(r["fault.mode"], r["plant.m"]): r for r in rows}
    for m in (8.0, 12.0):
        assert status[(0, m)]["status"] == "completed"
        assert status[(7, m)]["status"] == "crashed" and "worker process died" in status[(7, m)]["message"]
        assert status[(6, m)]["status"] == "crashed"
        assert status[(5, m)]["status"] == "timed out" and "case_timeout 4 s" in status[(5, m)]["message"]


@pytest.mark.slow  # 20 s of time-outs; the default tier keeps the crashing and hanging cases' test
def test_a_case_over_its_timeout_is_timed_out_and_only_that_case(tmp_path, faulty_scenario):
    """Issue 13 item 16: a slow case (50 ms per step from 0.3 s: 15 s) stops at a step boundary as
    "timed out" without ending its worker; a hung one is ended after the grace; every other case on
    the same two workers completes, and no completed case took longer than the timeout."""
    path = _fault_sweep(tmp_path, faulty_scenario, [9, 0, 5, 0], timeout=6)  # normal cases: well under 6 s
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--workers", "2", "--quiet", "--no-plots"]) == 0
    _, rows = read_summary(out / "summary.csv")
    status = {(r["fault.mode"], r["plant.m"]): r for r in rows}
    journal = {(r["case"], r["variant"]): r for r in _journal_lines(out)}
    for m in (8.0, 12.0):
        slow, hung = status[(9, m)], status[(5, m)]
        # Where it stops depends on the machine's speed (the first 0.3 s run at full speed), but it cannot
        # reach the stop at 0.6 s: the 300 slow steps alone take 15 s.
        reached = re.search(r"exceeded case_timeout 6 s at t = ([0-9.]+) s", slow["message"])
        assert slow["status"] == "timed out" and reached and 0.3 <= float(reached.group(1)) < 0.6, slow["message"]
        assert "stopped at a step boundary" in slow["message"]
        assert hung["status"] == "timed out" and "did not return" in hung["message"]
        assert status[(0, m)]["status"] == "completed"
    assert [r["status"] for r in rows].count("completed") == 4 and len(rows) == 8
    assert all(r["wall_s"] <= 6.0 for r in journal.values() if r["status"] == "completed")


def _journal_lines(out: Path) -> list[dict]:
    path = out / "cases.jsonl"
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.endswith("}")]


def test_resume_after_a_kill_runs_only_the_missing_cases(tmp_path):
    path = _sweep_file(tmp_path, SMALL.replace("samples = 3", "samples = 8").replace("stop = 0.6", "stop = 1.5"))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "asmc_cosim.orchestrator.cli", "sweep", str(path), "--out", str(out),
                             "--workers", "1", "--quiet", "--no-plots"], start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while len(_journal_lines(out)) < 3:
        assert proc.poll() is None, "the sweep ended before it could be killed"
        assert time.monotonic() < deadline
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its Dask workers, mid-case
    proc.wait()
    done_before = {(r["case"], r["variant"]) for r in _journal_lines(out)}
    assert 3 <= len(done_before) < 16
    assert main(["sweep", str(path), "--out", str(out), "--workers", "0", "--resume", "--quiet", "--no-plots"]) == 0
    lines = _journal_lines(out)
    keys = [(r["case"], r["variant"]) for r in lines]
    assert len(keys) == len(set(keys)) == 16          # nothing computed twice
    assert set(keys[:len(done_before)]) == done_before  # the earlier lines are kept as they were
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["status"] == "completed" and meta["jobs_run"] == 16 - len(done_before)
    fresh = tmp_path / "fresh"
    assert main(["sweep", str(path), "--out", str(fresh), "--workers", "0", "--quiet", "--no-plots"]) == 0
    assert (fresh / "summary.csv").read_bytes() == (out / "summary.csv").read_bytes()


@pytest.mark.parametrize("signum, name, workers", [(signal.SIGTERM, "SIGTERM", "1"), (signal.SIGINT, "Ctrl-C", "1"),
                                                   (signal.SIGHUP, "SIGHUP", "0")], ids=["term", "int", "hup-serial"])
def test_a_stop_signal_ends_a_sweep_as_interrupted_and_sweep_json_says_so(tmp_path, signum, name, workers):
    """Issue 13 item 11: sweep.json never stays "running" after the sweep ended, whatever signal ended it;
    the summary holds the cases done, and --resume finishes the rest."""
    path = _sweep_file(tmp_path, SMALL.replace("samples = 3", "samples = 8").replace("stop = 0.6", "stop = 1.5"))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "asmc_cosim.orchestrator.cli", "sweep", str(path), "--out", str(out),
                             "--workers", workers, "--quiet", "--no-plots"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while len(_journal_lines(out)) < 2:
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.1)
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 1 and f"sweep interrupted ({name})" in err and "Traceback" not in err, err
    meta = json.loads((out / "sweep.json").read_text())
    _, rows = read_summary(out / "summary.csv")
    assert meta["status"] == "interrupted" and meta["jobs_done"] == len(rows) == len(_journal_lines(out)) >= 2


def test_a_second_sweep_into_the_same_folder_needs_resume_and_the_same_sweep(tmp_path, capsys):
    path = _sweep_file(tmp_path, SMALL)
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--workers", "0", "--quiet", "--no-plots"]) == 0
    assert main(["sweep", str(path), "--out", str(out), "--workers", "0", "--quiet", "--no-plots"]) == 2
    assert "pass --resume" in capsys.readouterr().err
    assert main(["sweep", str(path), "--out", str(out), "--workers", "0", "--resume", "--no-plots"]) == 0
    assert "0 runs in" in capsys.readouterr().out
    changed = _sweep_file(tmp_path, SMALL.replace("seed = 11", "seed = 12"),
                          name="other.toml")
    assert main(["sweep", str(changed), "--out", str(out), "--workers", "0", "--resume", "--quiet"]) == 2
    assert "different sweep" in capsys.readouterr().err


def test_a_worker_without_the_fmu_files_gets_them_shipped(tmp_path):
    from dataclasses import replace

    from asmc_cosim.orchestrator.sweep import worker
    from asmc_cosim.orchestrator.sweep.engine import case_jobs, case_scenario
    sweep = load_sweep(_sweep_file(tmp_path, SMALL))
    scenario = case_scenario(sweep)
    blobs = {c.archive.sha256: Path(c.archive.path).read_bytes() for c in scenario.components.values()}
    elsewhere = replace(scenario, components={
        n: replace(c, archive=replace(c.archive, path=tmp_path / "on-another-machine" / f"{n}.fmu"))
        for n, c in scenario.components.items()})
    job = case_jobs(sweep)[0]
    try:
        shipped = worker.run_case(job, elsewhere, blobs)
        worker._LOCAL.clear()
        worker.close_sessions()
        local = worker.run_case(job, scenario, None)
    finally:
        worker._LOCAL.clear()
        worker.close_sessions()
    assert shipped["status"] == "completed"
    timings = ("wall_s", "startup_s", "cosim_s", "rss_mib", "pid")
    assert {k: v for k, v in shipped.items() if k not in timings} == {k: v for k, v in local.items() if k not in timings}
    missing = worker.run_case(job, elsewhere, None)
    worker._LOCAL.clear()
    assert missing["status"] == "failed" and "not found on this worker" in missing["message"]


def test_an_unreachable_scheduler_is_one_line_naming_the_address_after_the_timeout(tmp_path):
    """Issue 14: not 30 s of silence and a Dask traceback."""
    path = _sweep_file(tmp_path, SMALL)
    address = f"tcp://127.0.0.1:{_free_port()}"  # nothing listens there
    started = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "asmc_cosim.orchestrator.cli", "sweep", str(path), "--out",
                           str(tmp_path / "out"), "--scheduler", address, "--scheduler-timeout", "2", "--quiet"],
                          capture_output=True, text=True, timeout=120)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert f"--scheduler {address}: no Dask scheduler answered within 2 s" in lines[0]
    assert time.monotonic() - started < 30


def test_limit_runs_the_first_cases_only_and_the_report_says_it_is_partial(tmp_path):
    path = _sweep_file(tmp_path, SMALL.replace("samples = 3", "samples = 8"))
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--workers", "0", "--limit", "2", "--quiet"]) == 0
    _, rows = read_summary(out / "summary.csv")
    assert [(r["case"], r["variant"]) for r in rows] == [(0, "smc"), (0, "asmc"), (1, "smc"), (1, "asmc")]
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["limit"] == 2 and meta["jobs_total"] == 4 and meta["status"] == "completed"
    assert "**Partial report: --limit 2: 4 of the sweep's 16 runs.**" in (out / "report" / "report.md").read_text()
    assert main(["sweep", str(path), "--out", str(out), "--workers", "0", "--resume", "--quiet", "--no-plots"]) == 0
    _, rows = read_summary(out / "summary.csv")
    assert len(rows) == 16  # --resume runs the rest


def test_a_learning_rate_grid_sets_both_rates_and_reports_accuracy_against_effort(tmp_path):
    """The shape of scenarios/sweeps/learning-rate-*.toml, short: lambda1 = lambda2 through `also`; the
    report has the trade-off figure and, for a sweep this small, a table of every run."""
    path = _sweep_file(tmp_path, f"""
[sweep]
name = "rates"
scenario = "{SCENARIOS / 'paper-constant.toml'}"
variants = ["asmc", "asmc-improved"]
method = "grid"

[sweep.experiment]
stop = 0.6

[parameters]
"controller.lambda1" = {{ values = [0.3, 3.0], also = ["controller.lambda2"] }}
""")
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--workers", "0", "--quiet", "--svg"]) == 0
    _, rows = read_summary(out / "summary.csv")
    assert [(r["case"], r["variant"], r["controller.lambda1"], r["controller.lambda2"]) for r in rows] == [
        (0, "asmc", 0.3, 0.3), (0, "asmc-improved", 0.3, 0.3), (1, "asmc", 3.0, 3.0), (1, "asmc-improved", 3.0, 3.0)]
    assert len({r["rms_position_error_steady_m"] for r in rows}) == 4  # the rate and the law both act
    report = (out / "report" / "report.md").read_text()
    assert "![trade-off](tradeoff.png)" in report and "## Every run" in report
    # issue 36: per variant the distribution of the steady error, peak error, effort and chattering
    assert "## Distributions over the completed runs" in report and "| variant | runs | diverged |" in report
    assert "steady RMS position error [cm]: median, p95, worst" in report and "| asmc-improved | 2 | 0 | 0 |" in report
    assert "| 1 | lambda1=lambda2=3 | asmc-improved | completed |" in report
    for suffix in ("png", "svg"):
        assert (out / "report" / f"tradeoff.{suffix}").stat().st_size > 5_000
    assert "controller.lambda2=3.0" in rerun_command(load_sweep(path), rows[3])


def test_a_second_sweep_into_a_folder_a_sweep_is_writing_is_refused(c_fmus, tmp_path):
    """Issue 34 item 6: sweep folders are locked like run folders (both ran, into one journal)."""
    tracking = "\n".join(f'{k} = "lag.y"' for k in ("x", "y", "theta", "x_r", "y_r", "theta_r", "tau_l", "tau_r"))
    scenario = tmp_path / "slow.toml"
    scenario.write_text(f'''[experiment]
stop = 200.0
step = 0.0001
[components.lag]
fmu = "{c_fmus['CLag']}"
[analysis.tracking]
{tracking}
steady_start = 1.0
''')
    sweep = _sweep_file(tmp_path, f'[sweep]\nname = "slow"\nscenario = "{scenario}"\nmethod = "grid"\n'
                               '[parameters]\n"lag.T" = { values = [1.0, 2.0, 3.0] }\n')
    out = tmp_path / "out"
    first = subprocess.Popen([sys.executable, "-m", "asmc_cosim.orchestrator.cli", "sweep", str(sweep), "--workers",
                              "0", "--out", str(out), "--quiet", "--no-plots"], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while not (out / "sweep.json").exists() and first.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert first.poll() is None, first.communicate()
        second = subprocess.run([sys.executable, "-m", "asmc_cosim.orchestrator.cli", "sweep", str(sweep),
                                 "--workers", "0", "--out", str(out), "--resume", "--quiet", "--no-plots"],
                                capture_output=True, text=True, timeout=120)
        assert second.returncode == 2 and "another run is writing there" in second.stderr, second.stderr
    finally:
        if first.poll() is None:
            os.killpg(first.pid, signal.SIGKILL)
        first.wait()


def test_a_workers_start_up_is_not_charged_to_its_first_case(tmp_path, faulty_scenario, monkeypatch):
    """Issue 34 item 6: instantiating takes 3 s here (the FMU sleeps), each case well under a second; with
    case_timeout 2 s every case completes, and the journal says what the start-up cost."""
    monkeypatch.setenv("ASMC_TEST_SLOW_START_S", "3")  # inherited by the local cluster's worker processes
    path = _fault_sweep(tmp_path, faulty_scenario, [0], timeout=2)
    for label, workers in (("serial", "0"), ("dask", "2")):
        out = tmp_path / label
        assert main(["sweep", str(path), "--out", str(out), "--workers", workers, "--quiet", "--no-plots"]) == 0
        journal = _journal_lines(out)
        assert [r["status"] for r in journal] == ["completed", "completed"], journal
        first = {}
        for row in journal:  # the first case on each process paid the start-up, the others none
            first.setdefault(row["pid"], row)
        assert all(r["startup_s"] >= 3.0 for r in first.values())
        assert all(r["startup_s"] == 0.0 for r in journal if r not in first.values())


def test_a_worker_teardown_waits_for_the_running_case_before_freeing_its_instances(tmp_path, faulty_scenario):
    """Issue 34 item 6: Dask calls the payload's teardown from its event loop while the case's thread may be
    stepping or still making the instances; freeing them under it crashed the case (or the worker).  Here
    the teardown comes in the middle of a slow case (50 ms per step): it waits, the case completes, and
    the instances are freed after it.  In a child process: on a regression the free under a running
    doStep can end the process."""
    script = tmp_path / "teardown.py"
    script.write_text(f"""
import threading, time, json
from asmc_cosim.orchestrator.scenario_files import load_scenario
from asmc_cosim.orchestrator.sweep import worker
from asmc_cosim.orchestrator.sweep.worker import CaseJob
scenario = load_scenario({str(faulty_scenario(stop=0.1, fault_time=0.0))!r})
job = CaseJob(case=0, variant=None, overrides={{"fault.mode": 9}}, metrics=(), converged_metric="none",
              converged_below=0.0)
rows = []
case = threading.Thread(target=lambda: rows.append(worker.run_case(job, scenario)))
case.start()
while not any(s.slaves and not s._unused for s in list(worker._SESSIONS.values())):
    time.sleep(0.01)  # the case is stepping
time.sleep(0.2)
began = time.monotonic()
freed = worker.close_sessions()
waited = time.monotonic() - began
case.join()
print(json.dumps({{"freed": freed, "waited": waited, "status": rows[0]["status"], "message": rows[0]["message"],
                  "sessions": len(worker._SESSIONS)}}))
""")
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout.splitlines()[-1])
    assert report["status"] == "completed", report
    assert report["freed"] and report["sessions"] == 0 and report["waited"] > 0.5, report


def test_a_teardown_that_cannot_wait_leaves_the_freeing_to_the_case(tmp_path, faulty_scenario):
    """With a bound on the wait (``wait_s``) the teardown returns without freeing anything under the case,
    and the case frees its instances when it returns."""
    from asmc_cosim.orchestrator.scenario_files import load_scenario
    from asmc_cosim.orchestrator.sweep import worker
    from asmc_cosim.orchestrator.sweep.worker import CaseJob
    import threading
    scenario = load_scenario(faulty_scenario(stop=0.1, fault_time=0.0))
    job = CaseJob(case=0, variant=None, overrides={"fault.mode": 9}, metrics=(), converged_metric="none",
                  converged_below=0.0)
    rows = []
    case = threading.Thread(target=lambda: rows.append(worker.run_case(job, scenario)))
    case.start()
    try:
        while not worker._SESSIONS:
            time.sleep(0.01)
        assert worker.close_sessions(wait_s=0.05) is False
        case.join(timeout=60)
        assert rows[0]["status"] == "completed" and not worker._SESSIONS
    finally:
        case.join(timeout=60)
        worker.close_sessions()


@pytest.mark.slow  # about 40 s: ten sweeps on a two-worker cluster
def test_sweeps_stopped_at_random_moments_end_cleanly_and_leave_nothing_in_tmpdir(tmp_path):
    """Issue 34 item 6: SIGTERM at seeded random moments (while the cluster starts, while cases run, while
    it closes): each sweep ends "interrupted" (or completed), with our one-line message last, no
    traceback, and nothing left in $TMPDIR (Dask's lock files and worker folders went into a folder of
    our own, removed however the sweep ended)."""
    import random
    path = _sweep_file(tmp_path, SMALL.replace("samples = 3", "samples = 12").replace("stop = 0.6", "stop = 1.5"))
    moments = random.Random(34).sample([0.3 + 0.25 * i for i in range(16)], 10)
    for index, moment in enumerate(moments):
        tmpdir = tmp_path / f"tmp{index}"
        tmpdir.mkdir()
        out = tmp_path / f"out{index}"
        proc = subprocess.Popen([sys.executable, "-m", "asmc_cosim.orchestrator.cli", "sweep", str(path), "--out",
                                 str(out), "--workers", "2", "--quiet", "--no-plots"], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env={**os.environ, "TMPDIR": str(tmpdir)})
        time.sleep(moment)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
        lines = err.strip().splitlines()
        where = f"SIGTERM {moment:.2f} s after the start: exit {proc.returncode}, stderr {err!r}"
        assert "Traceback" not in err and "ERROR" not in err, where
        assert proc.returncode == 0 and not lines or proc.returncode == 1 and \
            lines[-1].startswith("asmc-cosim:") and "interrupted (SIGTERM)" in lines[-1], where
        time.sleep(0.5)  # anything the process's children still do
        assert sorted(p.name for p in tmpdir.rglob("*")) == [], where
        if (out / "sweep.json").is_file():
            assert json.loads((out / "sweep.json").read_text())["status"] in ("interrupted", "completed"), where
