"""Issue 13 items 7 (SIGTERM), 11 (SIGHUP) and 13: Ctrl-C, SIGTERM and SIGHUP end a run within seconds as
"interrupted", naming the signal received, with the metadata describing the file exactly; a call that
never returns is killed after the grace period and the completed steps are kept."""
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

from asmc_cosim.orchestrator.observers import read_csv
from asmc_cosim.orchestrator.stop_signals import current_stop_handlers, restore_stop_handlers
from fault_fmu.fault_injector import HANG_MARKER_ENV
from process_helpers import assert_nothing_left


def _start(scenario, out, *extra, env=None):
    return subprocess.Popen([sys.executable, "-m", "asmc_cosim.orchestrator.cli", "run", str(scenario), "--out",
                             str(out), "--quiet", "--no-plots", *extra], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)


def _wait_stepping(proc, out, past: float = 0.0):
    part, deadline = out / "results.csv.part", time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if part.is_file() and part.stat().st_size > 0:
            if past <= 0.0:
                return
            lines = part.read_text().splitlines()
            if len(lines) > 1 and float(lines[-1].split(",")[0]) >= past:
                return
        time.sleep(0.05)
    raise AssertionError(f"the run never reached t = {past} s: {proc.poll()}")


@pytest.mark.parametrize("signum, name, extra", [
    (signal.SIGTERM, "SIGTERM", []), (signal.SIGHUP, "SIGHUP", []), (signal.SIGINT, "Ctrl-C", []),
    (signal.SIGTERM, "SIGTERM", ["--in-process"]), (signal.SIGHUP, "SIGHUP", ["--in-process"]),
], ids=["term", "hup", "int", "term-in-process", "hup-in-process"])
def test_a_stop_signal_ends_the_run_as_interrupted_naming_it(faulty_scenario, tmp_path, signum, name, extra):
    out = tmp_path / "out"
    proc = _start(faulty_scenario(stop=600.0, fault_time=1e9), out, *extra)
    _wait_stepping(proc, out)
    sent = time.monotonic()
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=60)
    assert time.monotonic() - sent < 10 and proc.returncode == 1, err
    assert f"interrupted ({name}) at t = " in err
    meta = json.loads((out / "metadata.json").read_text())
    time_, _ = read_csv(out / "results.csv")
    assert meta["status"] == "interrupted" and f"interrupted ({name})" in meta["message"]
    assert meta["rows_recorded"] == len(time_) and meta["last_time"] == time_[-1]  # the file, exactly
    assert np.array_equal(time_, np.arange(len(time_)) * 0.001)


def test_a_call_that_never_returns_is_killed_after_the_grace_period(faulty_scenario, tmp_path):
    out = tmp_path / "out"
    marker = tmp_path / "hanging"
    proc = _start(faulty_scenario(stop=600.0, fault_time=0.3), out, "--set", "fault.mode=5",  # hangs at 0.3 s
                  env={**os.environ, HANG_MARKER_ENV: str(marker)})
    deadline = time.monotonic() + 120
    while not marker.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)  # not a fixed sleep: on a loaded machine the 300 steps before the hang took over 1 s
    assert marker.exists(), proc.poll()
    time.sleep(0.2)
    sent = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 1 and 4.5 < time.monotonic() - sent < 20, err
    assert "interrupted (SIGTERM); FMU 'fault' did not return within 5 s and was killed, in fmi2DoStep" in err
    meta = json.loads((out / "metadata.json").read_text())
    time_, _ = read_csv(out / "results.csv")
    assert meta["status"] == "interrupted" and meta["rows_recorded"] == len(time_) > 0


def test_a_second_stop_signal_raised_inside_an_fmu_call_interrupts_the_run_not_fails_it(faulty_scenario, tmp_path):
    """The first Ctrl-C asks for a stop at the next step boundary; a second one raises at once, and with
    the FMU's Python running (a doStep that sleeps) it is raised inside the FMU's call, which returns
    fmi2Fatal.  That is still the user's stop: "interrupted", not "simulation failed"."""
    out = tmp_path / "out"
    marker = tmp_path / "hanging"
    proc = _start(faulty_scenario(stop=600.0, fault_time=0.3), out, "--set", "fault.mode=5", "--in-process",
                  env={**os.environ, HANG_MARKER_ENV: str(marker)})
    deadline = time.monotonic() + 120
    while not marker.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert marker.exists(), proc.poll()
    proc.send_signal(signal.SIGINT)  # the loop is inside the FMU's doStep: only the flag is set
    time.sleep(0.5)
    assert proc.poll() is None
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, err
    assert "interrupted (Ctrl-C) at t = " in err and "simulation failed" not in err, err
    meta = json.loads((out / "metadata.json").read_text())
    time_, _ = read_csv(out / "results.csv")
    assert meta["status"] == "interrupted" and meta["rows_recorded"] == len(time_) > 0


def _compare_folder_problems(out) -> list[str]:
    """What makes a compare folder inconsistent: a partial or temporary file, a variant folder whose
    metadata does not describe its results exactly, a cut image."""
    problems = [f"left {p}" for p in out.rglob("*") if p.name.endswith((".part", ".tmp"))]
    for meta_path in out.glob("*/metadata.json"):
        meta = json.loads(meta_path.read_text())
        time_, _ = read_csv(meta_path.parent / "results.csv")
        if meta["status"] not in ("completed", "interrupted"):
            problems.append(f"{meta_path}: status {meta['status']}")
        if meta["rows_recorded"] != len(time_) or (len(time_) and meta["last_time"] != time_[-1]):
            problems.append(f"{meta_path}: {meta['rows_recorded']} rows recorded, {len(time_)} in the file")
    for png in out.rglob("*.png"):
        if png.read_bytes()[-8:-4] != b"IEND":
            problems.append(f"cut image {png}")
    return problems


#: Moments of a compare of the paper's variants (smc, smc-robust, asmc, asmc-literal, asmc-improved) and the file that
#: marks each.
MOMENTS = {
    "1st variant stepping": "smc/results.csv.part",
    "1st variant's metrics and figures": "smc/metadata.json",
    "2nd variant stepping": "smc-robust/results.csv.part",
    "3rd variant's figures or the comparison": "asmc/metadata.json",
}


@pytest.mark.parametrize("moment", MOMENTS)
@pytest.mark.parametrize("signum, name", [(signal.SIGINT, "Ctrl-C"), (signal.SIGTERM, "SIGTERM")],
                         ids=["int", "term"])
def test_interrupting_compare_at_any_moment_is_interrupted_with_consistent_files(tmp_path, moment, signum, name):
    """Issue 13 item 6: a stop signal while a variant steps, while figures are drawn or between variants
    gives "interrupted", exit 1, no "crashed" and no traceback; every variant folder describes its file."""
    root = Path(__file__).resolve().parents[2]
    out, scratch, tag = tmp_path / "out", tmp_path / "scratch", f"compare-{uuid.uuid4().hex}"
    scratch.mkdir()
    env = {**os.environ, "TMPDIR": str(scratch), "ASMC_TEST_TAG": tag}
    proc = subprocess.Popen([sys.executable, "-m", "asmc_cosim.orchestrator.cli", "compare",
                             str(root / "scenarios" / "paper-constant.toml"), "--out", str(out), "--stop", "1.5"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    marker, deadline = out / MOMENTS[moment], time.monotonic() + 300
    while not marker.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert proc.poll() is None, f"compare ended before {moment}: {proc.communicate()}"
    proc.send_signal(signum)
    stdout, err = proc.communicate(timeout=120)
    assert proc.returncode == 1, (stdout, err)
    assert f"interrupted ({name})" in err and "crashed" not in err and "Traceback" not in err, err
    assert _compare_folder_problems(out) == []
    assert_nothing_left(scratch, tag)


_STOP_IN_A_CALLBACK = """
import cProfile, os, signal, sys, time, weakref
from asmc_cosim.orchestrator.stop_signals import StopRequested, interrupt_on_stop_signals, last_received
interrupt_on_stop_signals()
profiler = cProfile.Profile() if {profiled} else None
if profiler:
    profiler.enable()
ran = []
class Held: pass
def callback(ref):
    os.kill(os.getpid(), signal.{signal})
    for _ in range(100): pass  # the Python handler runs here, inside the callback, which cannot raise
def second_callback(ref):
    ran.append("second")  # a finalizer after it in the same collection still runs
held = Held(); refs = [weakref.ref(held, second_callback), weakref.ref(held, callback)]  # called newest first
try:
    del held
    for _ in range(500):
        time.sleep(0.01)
    print("not interrupted")
except StopRequested:
    print("interrupted", last_received(), ran, sys.getprofile() is not None if profiler else "-")
class Broken:
    def __del__(self): raise ValueError("an ordinary unraisable error")
Broken()
"""


@pytest.mark.parametrize("signame, name", [("SIGTERM", "SIGTERM"), ("SIGINT", "Ctrl-C")])
@pytest.mark.parametrize("profiled", [False, True], ids=["plain", "under-cProfile"])
def test_a_stop_signal_received_inside_a_callback_that_cannot_raise_still_stops_the_command(signame, name,
                                                                                            profiled):
    """CI, issue 19's stop: SIGTERM arrived while the import system ran a weakref callback, was printed as
    "Exception ignored in" and lost. The signal is sent again once the callback returned; the finalizers
    after it still run, a profiler stays on, other unraisable errors are still printed."""
    done = subprocess.run([sys.executable, "-c", _STOP_IN_A_CALLBACK.format(signal=signame, profiled=profiled)],
                          capture_output=True, text=True, timeout=60)
    profiler_on = "True" if profiled else "-"
    assert done.returncode == 0 and done.stdout == f"interrupted {name} ['second'] {profiler_on}\n", done
    assert "StopRequested" not in done.stderr and "an ordinary unraisable error" in done.stderr, done.stderr


def test_a_stop_signal_pending_when_the_child_starts_is_interrupted_and_names_no_unwritten_folder(tmp_path):
    """A supervised child starts with the stop signals blocked; one that came before they are unblocked
    raises there, before anything is set up: "interrupted", exit 1, no traceback, and no claim that files
    were written in an --out folder this command never locked (review of the start-up change)."""
    paper = Path(__file__).resolve().parents[2] / "scenarios" / "paper-constant.toml"
    out = tmp_path / "never-written"

    def blocked_and_pending() -> None:
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        os.kill(os.getpid(), signal.SIGINT)  # pending until the command unblocks it

    proc = subprocess.run([sys.executable, "-m", "asmc_cosim.orchestrator.cli", "run", str(paper), "--out", str(out),
                           "--in-process", "--quiet"], capture_output=True, text=True, timeout=120,
                          preexec_fn=blocked_and_pending)
    assert proc.returncode == 1, proc.stderr
    assert proc.stderr.strip() == "asmc-cosim: interrupted (Ctrl-C)", proc.stderr
    assert not out.exists()


@pytest.mark.parametrize("when", ["rows", "finish"])
def test_a_stop_signal_while_the_run_finishes_its_files_leaves_them_whole_and_described(c_fmus, tmp_path, when):
    """A flake of test_interrupting_compare_at_any_moment (about 1 in 25): a signal that came as the run was
    writing its last rows or closing its files raised there, leaving results.csv.part and no metadata.  Now
    every signal is only noted until the files and their metadata are whole.  One that came before the run
    took its status (the last rows) makes it "interrupted", with every step; one that came after (while the
    files were finished) leaves it "completed" on disk, and the command then stops (StopRequested)."""
    from asmc_cosim.orchestrator.errors import SimulationFailed
    from asmc_cosim.orchestrator.execution import run
    from asmc_cosim.orchestrator.observers import CsvObserver, MetadataObserver, Observer
    from asmc_cosim.orchestrator.stop_signals import StopRequested, interrupt_on_stop_signals

    class SignalOnce(Observer):
        """Sends SIGINT to this process at its first ``when`` call of the run's finishing."""

        def __init__(self) -> None:
            self.sent = 0

        def _signal(self) -> None:
            self.sent += 1
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.01)  # the handler runs here

        def rows(self, block) -> None:
            if when == "rows" and len(block) < 256 and not self.sent:  # the last, partial block: the finishing
                self._signal()

        def finish(self, metadata) -> None:
            if when == "finish" and not self.sent:
                self._signal()

    scenario = _one_second_of_c_fmus(c_fmus, tmp_path)
    previous = current_stop_handlers()
    interrupt_on_stop_signals()
    sinks = [SignalOnce(), CsvObserver(tmp_path / "results.csv"), MetadataObserver(tmp_path / "metadata.json")]
    try:
        with pytest.raises(SimulationFailed if when == "rows" else StopRequested):
            run(scenario, observers=sinks)
    finally:
        restore_stop_handlers(previous)
    meta = json.loads((tmp_path / "metadata.json").read_text())
    if when == "rows":
        assert meta["status"] == "interrupted" and meta["message"] == "interrupted (Ctrl-C) at t = 1 s", meta
    else:
        assert meta["status"] == "completed", meta
    assert not (tmp_path / "results.csv.part").exists()
    time_, _ = read_csv(tmp_path / "results.csv")
    assert len(time_) == meta["rows_recorded"] == 1001 and time_[-1] == 1.0


def _one_second_of_c_fmus(c_fmus, tmp_path):
    """1 s at 1 ms of two C FMUs: 1001 recorded rows, fast."""
    from asmc_cosim.orchestrator.scenario_files import parse_scenario
    return parse_scenario(f'''
connections = ["integ.y -> lag.u"]
record = ["lag.y"]
[experiment]
stop = 1.0
step = 0.001
[components.integ]
fmu = "{c_fmus['CIntegrator']}"
parameters = {{ u = 1.0 }}
[components.lag]
fmu = "{c_fmus['CLag']}"
''', tmp_path / "s.toml")


def test_two_stop_signals_just_as_the_run_stops_leave_the_files_whole_and_the_handlers_back(c_fmus, tmp_path,
                                                                                             monkeypatch):
    """The second of two signals raises at once; when it came just as the run began to finish (review),
    it skipped the finishing: results.csv.part, no metadata, and the run's handler left in place."""
    from asmc_cosim.orchestrator import stop_signals
    from asmc_cosim.orchestrator.errors import SimulationFailed
    from asmc_cosim.orchestrator.execution import run
    from asmc_cosim.orchestrator.observers import CsvObserver, MetadataObserver

    finish, sent = stop_signals.StopAtStepBoundary.finish, []

    def two_signals_first(self) -> None:
        if not sent:
            sent.append(1)
            for _ in range(2):
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.005)
        finish(self)
    monkeypatch.setattr(stop_signals.StopAtStepBoundary, "finish", two_signals_first)
    previous = current_stop_handlers()
    stop_signals.interrupt_on_stop_signals()
    try:
        with pytest.raises(SimulationFailed) as failure:
            run(_one_second_of_c_fmus(c_fmus, tmp_path),
                observers=[CsvObserver(tmp_path / "results.csv"), MetadataObserver(tmp_path / "metadata.json")])
        handler = signal.getsignal(signal.SIGINT)
    finally:
        restore_stop_handlers(previous)
    assert handler is stop_signals._interrupt
    assert failure.value.result.status == "interrupted"
    meta = json.loads((tmp_path / "metadata.json").read_text())
    time_, _ = read_csv(tmp_path / "results.csv")
    assert not (tmp_path / "results.csv.part").exists() and meta["status"] == "interrupted"
    assert len(time_) == meta["rows_recorded"]


def test_a_run_whose_observer_fails_to_start_puts_the_handlers_back(c_fmus, tmp_path):
    """An observer that cannot start (a folder that cannot be written, say) ends the run: the command's own
    handler is back, so a later Ctrl-C still interrupts (review: it was swallowed by the run's handler)."""
    from asmc_cosim.orchestrator import stop_signals
    from asmc_cosim.orchestrator.errors import SimulationFailed
    from asmc_cosim.orchestrator.execution import run
    from asmc_cosim.orchestrator.observers import Observer

    class CannotStart(Observer):
        path = "the results file"

        def start(self, columns, metadata) -> None:
            raise OSError(30, "Read-only file system")
    previous = current_stop_handlers()
    stop_signals.interrupt_on_stop_signals()
    try:
        with pytest.raises(SimulationFailed) as failure:
            run(_one_second_of_c_fmus(c_fmus, tmp_path), observers=[CannotStart()])
        handler = signal.getsignal(signal.SIGINT)
    finally:
        restore_stop_handlers(previous)
    assert handler is stop_signals._interrupt
    assert str(failure.value) == ("cannot write the results file: Read-only file system; the run stopped before the "
                                  "first step")


def test_a_command_run_inside_a_callers_process_gives_back_its_stop_signal_handlers(tmp_path, capsys):
    """``main([...])`` from a caller's program (a notebook, a test) installs the command's handlers for the
    command only: afterwards a SIGTERM is the caller's again, not a StopRequested raised in whatever runs
    (found when a SIGTERM to pytest did not stop it)."""
    from asmc_cosim.orchestrator.cli import main
    from asmc_cosim.orchestrator.stop_signals import STOP_SIGNALS
    def callers_handler(signum, frame):
        pass
    before = current_stop_handlers()
    try:
        for signum in STOP_SIGNALS:
            signal.signal(signum, callers_handler)
        hook = sys.unraisablehook
        assert main(["direct", "--variant", "smc", "--stop", "0.01"]) == 0
        assert all(signal.getsignal(signum) is callers_handler for signum in STOP_SIGNALS)
        assert sys.unraisablehook is hook
    finally:
        restore_stop_handlers(before)


@pytest.mark.slow
def test_a_stop_signal_while_the_fmus_are_built_leaves_nothing_in_tmpdir(tmp_path):
    """The first run on a machine builds the FMUs (pythonfmu, gcc for the loader and the kernels): SIGTERM at
    moments through that build ends the run as interrupted, and neither the build's folders nor its tools'
    own temporary files (gcc's ``cc*.s``, left by a gcc killed outright) stay in $TMPDIR."""
    scenario = Path(__file__).resolve().parents[2] / "scenarios" / "paper-constant.toml"
    for index, moment in enumerate([0.6 + 0.6 * i for i in range(8)]):
        tmpdir, cache = tmp_path / f"tmp{index}", tmp_path / f"cache{index}"
        tmpdir.mkdir()
        env = {**os.environ, "TMPDIR": str(tmpdir), "ASMC_COSIM_CACHE": str(cache)}
        proc = _start(scenario, tmp_path / f"out{index}", "--stop", "0.01", env=env)
        time.sleep(moment)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
        where = f"SIGTERM {moment:.1f} s after the start: exit {proc.returncode}, stderr {err!r}"
        assert "Traceback" not in err, where
        assert proc.returncode == 0 or proc.returncode == 1 and "interrupted (SIGTERM)" in err, where
        time.sleep(0.5)  # anything the process's children still do
        assert sorted(p.name for p in tmpdir.rglob("*")) == [], where


_STOP_IN_AN_IMPORT = """
import os, signal, sys, threading, time
sys.path.insert(0, sys.argv[1])
from asmc_cosim.orchestrator import stop_signals
from asmc_cosim.orchestrator.stop_signals import StopRequested, interrupt_on_stop_signals
stop_signals.MAX_IMPORT_WAIT_S = float(sys.argv[2])
interrupt_on_stop_signals()
threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGTERM)).start()
start = time.monotonic()
try:
    import slow_module
    time.sleep(0.5)  # the command's own code after the import: where the stop is taken
    print("not interrupted")
except StopRequested:
    print("interrupted", "slow_module" in sys.modules, round(time.monotonic() - start, 1))
"""


@pytest.mark.parametrize("wait_s, expected", [(5.0, "interrupted True 1.0"), (0.3, "interrupted False 0.5")],
                         ids=["after-the-import", "an-import-that-hangs-is-cut"])
def test_a_stop_signal_during_an_import_takes_effect_once_the_import_is_done(tmp_path, wait_s, expected):
    """A stop raised inside an import breaks the module (matplotlib's ft2font: "ImportError: initialization
    failed", or a fatal GIL error, seen when a compare was stopped as a variant began its figures): the stop
    waits for the import to finish, and raises in the importing code; an import that takes longer than
    MAX_IMPORT_WAIT_S is cut all the same."""
    (tmp_path / "slow_module.py").write_text("import time\nfor _ in range(20):\n    time.sleep(0.05)\n")
    done = subprocess.run([sys.executable, "-c", _STOP_IN_AN_IMPORT, str(tmp_path), str(wait_s)],
                          capture_output=True, text=True, timeout=60)
    assert done.stdout.strip() == expected, (done.stdout, done.stderr)
