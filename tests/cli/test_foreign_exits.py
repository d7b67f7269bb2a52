"""Issue 39 item 3: a foreign FMU that ends the process inside fmi2DoStep (exit(0), exit(1), exit(2), or
_Exit(0) with no exit handler) makes a crashed run, exit 1, whatever status the process ends with: the
supervisor trusts an exit status only when the command said it finished with it.  Through the whole CLI."""
import json

import pytest
import tiers

EXITS = {"exit(0)": (10, "exit code 0"), "exit(1)": (11, "exit code 1"), "exit(2)": (12, "exit code 2"),
         "_Exit(0)": (20, "exit code 0")}


def scenario(c_fmus, tmp_path, fail_status: int):
    """The C lag fed by the C integrator; the lag ends the process in its step from t = 0.5 s; two variants."""
    path = tmp_path / "ends.toml"
    path.write_text(f'''
connections = ["integ.y -> lag.u"]
record = ["lag.y", "integ.y"]
[experiment]
stop = 1.0
step = 0.01
[components.integ]
fmu = "{c_fmus['CIntegrator']}"
parameters = {{ u = 1.0 }}
[components.lag]
fmu = "{c_fmus['CLag']}"
parameters = {{ fail_time = 0.5, fail_status = {fail_status} }}
[variants.fast]
"lag.T" = 0.25
[variants.slow]
"lag.T" = 1.0
''')
    return path


def assert_crashed(folder, said):
    meta = json.loads((folder / "metadata.json").read_text())
    assert meta["status"] == "crashed" and meta["completed"] is False, meta
    assert said in meta["message"] and meta["steps_completed"] == 50  # 0 -> 0.5 s
    # the results hold the whole steps written before the end (a crash loses the block still in memory)
    assert meta["rows_recorded"] == len((folder / "results.csv").read_text().splitlines()) - 1


@pytest.mark.parametrize("how", list(EXITS))
def test_a_run_whose_fmu_ends_the_process_is_a_crash_whatever_its_exit_status(c_fmus, tmp_path, how):
    fail_status, status_said = EXITS[how]
    out = tmp_path / "out"
    done = tiers.cli("run", scenario(c_fmus, tmp_path, fail_status), "--out", out, "--quiet", "--no-plots",
                     supervised=True)
    said = (f"the process ended ({status_said}) before the command finished: FMU 'lag' ended it in fmi2DoStep "
            f"after 50 completed steps (last t = 0.5 s)")
    assert done.returncode == 1 and said in done.stderr and "Traceback" not in done.stderr, done.stderr
    assert_crashed(out, said)


@pytest.mark.parametrize("jobs", ["1", "2"])
@pytest.mark.parametrize("how", ["exit(0)", "exit(2)"])
def test_a_compare_whose_fmu_ends_the_process_reports_each_variant_crashed(c_fmus, tmp_path, how, jobs):
    fail_status, status_said = EXITS[how]
    out = tmp_path / "out"
    done = tiers.cli("compare", scenario(c_fmus, tmp_path, fail_status), "--out", out, "--quiet", "--no-plots",
                     "--jobs", jobs, supervised=True)
    assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr
    assert f"the process ended ({status_said}) before the command finished" in done.stderr
    if jobs == "2":  # every variant ran, each in a child of its own
        for variant in ("fast", "slow"):
            assert_crashed(out / variant, "before the command finished")
    else:  # one child runs the variants in turn: the crash of the first ends it
        assert_crashed(out / "fast", "before the command finished")


def sweep_file(c_fmus, tmp_path, fail_status: int):
    """Three cases of the scenario above; the middle one's FMU ends the process at t = 0.5 s."""
    base = scenario(c_fmus, tmp_path, fail_status)
    base.write_text(base.read_text() + '''
[analysis.tracking]
x = "integ.y"
y = "lag.y"
theta = "lag.y"
x_r = "integ.y"
y_r = "lag.y"
theta_r = "lag.y"
tau_l = "lag.y"
tau_r = "lag.y"
steady_start = 0.1
''')
    path = tmp_path / "sweep.toml"
    path.write_text(f'''
[sweep]
name = "ends"
scenario = "{base}"
method = "grid"
[parameters]
"lag.fail_time" = {{ values = [2.0, 0.5, 3.0] }}
''')
    return path


def sweep_state(out):
    from asmc_cosim.orchestrator.sweep.results import read_summary
    meta = json.loads((out / "sweep.json").read_text())
    _, rows = read_summary(out / "summary.csv")
    return meta, {r["case"]: r for r in rows}


@pytest.mark.parametrize("how", ["exit(0)", "exit(2)", "_Exit(0)"])
def test_a_serial_sweep_whose_fmu_ends_the_process_is_a_crash_and_resumes(c_fmus, tmp_path, how):
    fail_status, status_said = EXITS[how]
    out, path = tmp_path / "out", sweep_file(c_fmus, tmp_path, fail_status)
    done = tiers.cli("sweep", path, "--workers", "0", "--out", out, "--quiet", "--no-plots", supervised=True)
    said = f"the process ended ({status_said}) before the command finished: FMU 'lag' ended it in fmi2DoStep"
    assert done.returncode == 1 and said in done.stderr and "Traceback" not in done.stderr, done.stderr
    meta, rows = sweep_state(out)
    assert meta["status"] == "crashed" and said in meta["message"] and "--resume" in meta["message"], meta
    assert rows[0]["status"] == "completed" and rows[1]["status"] == "crashed" and 2 not in rows
    assert rows[1]["lag.fail_time"] == 0.5 and said in rows[1]["message"]
    # --resume runs the case the crash left, and keeps the crashed one as it is (as a Dask sweep does)
    done = tiers.cli("sweep", path, "--workers", "0", "--out", out, "--quiet", "--no-plots", "--resume",
                     supervised=True)
    assert done.returncode == 0, done.stderr
    meta, rows = sweep_state(out)
    assert meta["status"] == "completed" and [rows[c]["status"] for c in range(3)] == ["completed", "crashed",
                                                                                      "completed"]


@pytest.mark.slow  # a local Dask cluster: 10 s
def test_a_dask_sweep_whose_fmu_ends_its_worker_costs_that_case_only(c_fmus, tmp_path):
    tiers.require_extra("distributed")
    out = tmp_path / "out"
    done = tiers.cli("sweep", sweep_file(c_fmus, tmp_path, EXITS["exit(0)"][0]), "--workers", "2", "--out", out,
                     "--quiet", "--no-plots", supervised=True)
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr
    meta, rows = sweep_state(out)
    assert meta["status"] == "completed" and [rows[c]["status"] for c in range(3)] == ["completed", "crashed",
                                                                                      "completed"]
    assert "worker process died while running case 1 (base)" in rows[1]["message"]


def test_a_run_killed_from_outside_says_killed_not_an_fmu_crash(c_fmus, tmp_path):
    """SIGKILL to the supervised child (as the out-of-memory killer sends it): no FMU call raises it."""
    import subprocess
    import sys
    import time
    path = scenario(c_fmus, tmp_path, 0)
    path.write_text(path.read_text().replace("stop = 1.0", "stop = 30.0").replace("fail_time = 0.5", "fail_time = 99"))
    out = tmp_path / "out"
    parent = subprocess.Popen([sys.executable, "-m", "asmc_cosim.orchestrator.cli", "run", str(path), "--out",
                               str(out), "--quiet", "--no-plots", "--realtime", "10"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not (out / "results.csv.part").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)
        children = subprocess.run(["pgrep", "-P", str(parent.pid)], capture_output=True, text=True).stdout.split()
        assert len(children) == 1, children
        subprocess.run(["kill", "-KILL", children[0]], check=True)
        _, stderr = parent.communicate(timeout=60)
    finally:
        parent.kill()
    assert parent.returncode == 1 and "the run was killed (signal SIGKILL, sent from outside" in stderr, stderr
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["status"] == "crashed" and "killed (signal SIGKILL" in meta["message"]


def test_a_crash_in_terminate_after_the_last_step_keeps_every_row_and_names_the_call(c_fmus, tmp_path):
    """Issue 34 item 7: the rows still in memory are written before the FMUs terminate."""
    path = scenario(c_fmus, tmp_path, 30)
    out = tmp_path / "out"
    done = tiers.cli("run", path, "--out", out, "--quiet", "--no-plots", supervised=True)
    assert done.returncode == 1, done.stderr
    assert "FMU 'lag' crashed the run (signal SIGSEGV) in termination after 100 completed steps" in done.stderr, \
        done.stderr
    meta = json.loads((out / "metadata.json").read_text())
    rows = (out / "results.csv").read_text().splitlines()
    assert meta["status"] == "crashed" and len(rows) == 1 + 101 and meta["rows_recorded"] == 101, meta
    assert rows[-1].startswith("1,")  # the last step's row, t = 1 s


@pytest.mark.parametrize("command", ["run", "compare"])
def test_a_crash_in_free_instance_after_a_complete_run_is_a_crash_in_the_metadata_too(c_fmus, tmp_path, command):
    """Issue 34: an FMU aborting in fmi2FreeInstance, after the results and a "completed" metadata were
    written: exit 1, and metadata.json's status says "crashed" as the exit code does; every row is kept; the
    message names the FMU and the call (before, "the co-simulation crashed the run ... in the work after the
    run (metrics, figures)")."""
    path = scenario(c_fmus, tmp_path, 31)
    out = tmp_path / "out"
    done = tiers.cli(command, path, "--out", out, "--quiet", "--no-plots", supervised=True)
    assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr
    assert "FMU 'lag' crashed the run (signal SIGABRT) in the teardown" in done.stderr, done.stderr
    folder = out if command == "run" else out / "fast"
    meta = json.loads((folder / "metadata.json").read_text())
    rows = (folder / "results.csv").read_text().splitlines()
    # the status says how the command ended, as the exit code does; run_status that every step was done
    assert meta["status"] == "crashed" and meta["run_status"] == "completed", meta
    assert "fmi2FreeInstance" in meta["message"] and len(rows) == 1 + 101 and meta["rows_recorded"] == 101, meta
