"""Case 23 and the supervision of issue 7: every failure mode of the FaultInjector FMU through the CLI,
with the exit code, the message, the results and metadata on disk, and no process or temporary folder
left behind."""
import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
from tiers import require_extra

from asmc_cosim.orchestrator.observers import read_csv
from process_helpers import assert_nothing_left, tagged_processes

FAULT_AT = 0.3  # s; the runs stop at 0.6 s


def _cli(args, scratch: Path, tag: str, timeout: float = 120):
    env = {**os.environ, "TMPDIR": str(scratch), "ASMC_TEST_TAG": tag}
    return subprocess.run([sys.executable, "-m", "asmc_cosim.orchestrator.cli", *map(str, args)], capture_output=True,
                          text=True, env=env, timeout=timeout)


@pytest.fixture
def scratch(tmp_path):
    folder = tmp_path / "scratch"
    folder.mkdir()
    return folder


@pytest.mark.parametrize("mode, extra, status, messages, on_disk", [
    (1, [], "failed", ["FMU 'fault': fmi2DoStep returned Discard at t = 0.3 s"], 301),
    (2, [], "failed", ["FMU 'fault': fmi2DoStep returned Fatal at t = 0.3 s", "injected fault at t = 0.3"], 301),
    (3, [], "failed", ["FMU 'fault' output 'y1' is not finite (nan) at t = 0.301 s"], 301),
    (4, [], "failed", ["FMU 'fault' output 'y1' is not finite (inf) at t = 0.301 s"], 301),
    (8, ["--strict"], "failed", ["FMU 'fault' logged a Warning at t = 0.3 s: injected warning at t = 0.3"], 301),
    (5, ["--timeout", "6"], "timed out",
     ["timed out: the run exceeded --timeout 6 s and was killed 3 s later, in fmi2DoStep after 300 completed "
      "steps (last t = 0.3 s): FMU 'fault' had not returned"], 256),
    (6, [], "crashed", ["the process ended (exit code 3) before the command finished: FMU 'fault' ended it in "
                        "fmi2DoStep after 300 completed steps"], 256),
    (7, [], "crashed", ["FMU 'fault' crashed the run (signal SIGSEGV) in fmi2DoStep after 300 completed steps"],
     256),
], ids=["discard", "raise", "nan", "inf", "warning-strict", "hang", "hard-exit", "segfault"])
def test_each_failure_mode_exits_1_names_the_fmu_and_keeps_the_steps_on_disk(
        faulty_scenario, tmp_path, scratch, mode, extra, status, messages, on_disk):
    tag = uuid.uuid4().hex
    out = tmp_path / "out"
    started = time.monotonic()
    proc = _cli(["run", faulty_scenario(stop=0.6, fault_time=FAULT_AT), "--out", out, "--quiet", "--no-plots",
                 "--set", f"fault.mode={mode}", *extra], scratch, tag)
    assert proc.returncode == 1, proc.stderr
    for message in messages:
        assert message in proc.stderr
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["status"] == status and meta["completed"] is False
    assert messages[0] in meta["message"]
    time_, columns = read_csv(out / "results.csv")
    assert len(time_) == meta["rows_recorded"] == on_disk  # crashes lose the block still in memory
    assert np.array_equal(time_, np.arange(on_disk) * 0.001)
    assert np.all(np.isfinite(columns["plant.x"]))
    assert not (out / "results.csv.part").exists()
    if status == "timed out":
        assert time.monotonic() - started < 6 + 15  # SIGINT, then SIGKILL after the grace period
    assert_nothing_left(scratch, tag)


@pytest.mark.parametrize("mode, status, on_disk", [(7, "crashed", 256), (6, "crashed", 256), (1, "failed", 301)],
                         ids=["segfault", "hard-exit", "discard"])
def test_parquet_after_a_crash_is_readable_and_described_like_csv(faulty_scenario, tmp_path, scratch, mode, status,
                                                                  on_disk):
    """Issue 13 item 12: never an unreadable results.parquet; the complete blocks are kept and the metadata
    describes them exactly, as for CSV."""
    pq = require_extra("pyarrow.parquet")
    tag = uuid.uuid4().hex
    out = tmp_path / "out"
    proc = _cli(["run", faulty_scenario(stop=0.6, fault_time=FAULT_AT), "--out", out, "--quiet", "--no-plots",
                 "--parquet", "--set", f"fault.mode={mode}"], scratch, tag)
    assert proc.returncode == 1, proc.stderr
    meta = json.loads((out / "metadata.json").read_text())
    table = pq.read_table(out / "results.parquet")
    assert meta["status"] == status and table.num_rows == meta["rows_recorded"] == on_disk
    assert np.array_equal(table["time"].to_numpy(), np.arange(on_disk) * 0.001)
    assert meta["last_time"] == table["time"].to_numpy()[-1]
    assert sorted(p.name for p in out.iterdir()) == [".asmc-cosim.lock", "metadata.json", "results.parquet"]
    assert_nothing_left(scratch, tag)


def test_a_slow_run_past_its_timeout_stops_at_a_step_boundary_as_timed_out_with_nothing_lost(
        faulty_scenario, tmp_path, scratch):
    """Issue 14: --timeout on a slow run (20 ms per step from 0.3 s) is "timed out after --timeout", said
    once, blaming no FMU call; the steps are all on disk (none lost to a kill)."""
    tag = uuid.uuid4().hex
    out = tmp_path / "out"
    # 8 s: the start-up and the 300 fast steps must fit well inside it, also on a loaded machine (with 3 s the
    # run once timed out before the slow steps began)
    proc = _cli(["run", faulty_scenario(stop=600.0, fault_time=FAULT_AT), "--out", out, "--quiet", "--no-plots",
                 "--set", "fault.mode=9", "--timeout", "8"], scratch, tag)
    assert proc.returncode == 1, proc.stderr
    assert "timed out: the run exceeded --timeout 8 s at t = " in proc.stderr
    assert "stopped at a step boundary" in proc.stderr and "Ctrl-C" not in proc.stderr and "fmi2" not in proc.stderr
    assert proc.stderr.count("recorded rows kept") == 1
    meta = json.loads((out / "metadata.json").read_text())
    time_, _ = read_csv(out / "results.csv")
    assert meta["status"] == "timed out" and meta["rows_recorded"] == len(time_) > 301
    assert meta["last_time"] == time_[-1]
    assert_nothing_left(scratch, tag)


def test_a_completed_supervised_run_equals_an_in_process_run_and_leaves_nothing(faulty_scenario, tmp_path, scratch):
    tag = uuid.uuid4().hex
    scenario = faulty_scenario(stop=0.6)
    for label, extra in (("supervised", []), ("in-process", ["--in-process"])):
        proc = _cli(["run", scenario, "--out", tmp_path / label, "--no-plots", *extra], scratch, tag)
        assert proc.returncode == 0, proc.stderr
        assert "completed 600 steps" in proc.stdout  # the child's output reaches the user
    assert (tmp_path / "supervised" / "results.csv").read_bytes() == (tmp_path / "in-process" / "results.csv").read_bytes()
    meta = json.loads((tmp_path / "supervised" / "metadata.json").read_text())
    assert meta["status"] == "completed" and meta["last_time"] == 0.6
    assert_nothing_left(scratch, tag)


def test_in_process_mode_is_not_protected_from_a_crashing_fmu(faulty_scenario, tmp_path, scratch):
    """The debugging mode runs the FMUs in the CLI's own process: a segfault ends it."""
    proc = _cli(["run", faulty_scenario(stop=0.6, fault_time=FAULT_AT), "--out", tmp_path / "out", "--quiet",
                 "--set", "fault.mode=7", "--in-process"], scratch, uuid.uuid4().hex)
    assert proc.returncode == -signal.SIGSEGV
    assert (tmp_path / "out" / "results.csv.part").exists() and not (tmp_path / "out" / "metadata.json").exists()


def test_timeout_needs_supervision(faulty_scenario, tmp_path, scratch):
    proc = _cli(["run", faulty_scenario(), "--timeout", "5", "--in-process"], scratch, uuid.uuid4().hex)
    assert proc.returncode == 2 and "--timeout needs the supervised mode" in proc.stderr


def test_bad_input_is_rejected_before_anything_is_instantiated_and_leaves_nothing(faulty_scenario, tmp_path, scratch):
    tag = uuid.uuid4().hex
    proc = _cli(["run", faulty_scenario(), "--set", "fault.mode=1.5"], scratch, tag)
    assert proc.returncode == 2 and "'mode' of 'fault' is Integer; got 1.5" in proc.stderr
    assert_nothing_left(scratch, tag)


def test_killing_the_supervisor_kills_its_child_and_the_next_run_clears_the_folder(faulty_scenario, tmp_path,
                                                                                  scratch):
    tag = uuid.uuid4().hex
    out = tmp_path / "out"
    env = {**os.environ, "TMPDIR": str(scratch), "ASMC_TEST_TAG": tag}
    proc = subprocess.Popen([sys.executable, "-m", "asmc_cosim.orchestrator.cli", "run", str(faulty_scenario(stop=600.0)),
                             "--out", str(out), "--quiet", "--no-plots"], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    partial = out / "results.csv.part"
    deadline = time.monotonic() + 60
    while not (partial.exists() and partial.stat().st_size > 100_000):
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.05)
    proc.kill()
    proc.wait()
    deadline = time.monotonic() + 10
    while tagged_processes(tag) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert tagged_processes(tag) == []  # the child died with its parent (no orphan)
    time_, _ = read_csv(partial)
    assert len(time_) % 256 == 0 and np.array_equal(time_, np.arange(len(time_)) * 0.001)
    stale = [p.name for p in scratch.iterdir()]
    assert len(stale) == 1 and stale[0].startswith(f"asmc_supervised_{proc.pid}_")  # SIGKILL: no cleanup possible
    done = _cli(["run", faulty_scenario(stop=0.05, name="short.toml"), "--quiet", "--no-plots"], scratch,
                uuid.uuid4().hex)
    assert done.returncode == 0
    assert list(scratch.iterdir()) == []  # the next supervised run removed the dead supervisor's folder
