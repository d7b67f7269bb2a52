"""Supervised execution: the co-simulation runs in a child process watched by this one.

A crashing FMU (segfault, ``os._exit``) or a hanging one cannot take the
command line down: the parent reports which FMU, which call and the
simulation time, keeps the results the child streamed to disk (renaming
``results.csv.part`` and writing ``metadata.json`` with status "crashed" or
"timed out"), exits non-zero and leaves no process and no temporary folder
behind.

The child tells the parent where it is through a *heartbeat*: a small
memory-mapped file holding the completed steps, the last recorded time, the
component and the FMI call in progress (written by the step loop: a few
integer stores per step), and a JSON header with the run's metadata, written
at the start of each run.
"""
from __future__ import annotations

import codecs
import ctypes
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Callable, Mapping, Optional, Sequence

from .heartbeat import CALLS, FINISHED, HEARTBEAT_ENV, SIZE, read_heartbeat
from .stop_signals import STOP_SIGNALS, block_stop_signals, deferred, signal_name

TMP_ENV = "ASMC_COSIM_TMP"
TTY_ENV = "ASMC_COSIM_TTY"
FOLDER_PREFIX = "asmc_supervised_"
DEADLINE_ENV = "ASMC_COSIM_DEADLINE"  # --timeout's deadline (time.monotonic()) for the child's runs
GRACE_S = 3.0  # after the timeout the child stops at a step boundary; a call that has not returned by then: SIGKILL
STOP_GRACE_S = 5.0  # after Ctrl-C, SIGTERM or SIGHUP: the child stops at a step boundary, or is killed


def child_setup() -> None:
    """In the supervised child: temporary folders go where the parent removes them."""
    folder = os.environ.get(TMP_ENV)
    if folder:
        tempfile.tempdir = folder


#: Seconds between progress lines when stderr is not a terminal (a log file, CI): one line each time.
PROGRESS_INTERVAL_S = 5.0


def stderr_is_terminal() -> bool:
    return sys.stderr.isatty() or os.environ.get(TTY_ENV) == "1"


def set_death_signal() -> None:
    """preexec_fn: the child gets SIGKILL if the parent dies (Linux), so nothing is orphaned."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (AttributeError, OSError):
        pass


def die_with_parent() -> None:
    """preexec_fn: :func:`set_death_signal`, and the child's stop signals wait, blocked, until its handlers
    are up."""
    set_death_signal()
    block_stop_signals()


def remove_stale_folders(root: Optional[str] = None, prefix: str = FOLDER_PREFIX) -> None:
    """Folders ``<prefix><pid>_...`` of processes that were killed outright (their PID is gone)."""
    root = root or tempfile.gettempdir()
    try:
        entries = os.listdir(root)
    except OSError:
        return
    for name in entries:
        if not name.startswith(prefix):
            continue
        try:
            pid = int(name[len(prefix):].split("_", 1)[0])
        except ValueError:
            continue
        if not _alive(pid):
            shutil.rmtree(os.path.join(root, name), ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _relay(stream, sink) -> threading.Thread:
    """Copy the child's output as it comes (chunks, not lines: the progress bar has no newline)."""
    decoder = codecs.getincrementaldecoder("utf-8")("replace")
    fd = stream.fileno()

    def pump() -> None:
        while True:
            chunk = os.read(fd, 65536)
            if not chunk:
                break
            sink.write(decoder.decode(chunk))
            sink.flush()
        stream.close()
    thread = threading.Thread(target=pump, daemon=True)
    thread.start()
    return thread


class SupervisedChild:
    """One ``asmc-cosim ARGV --in-process`` child process, watched: its own temporary folder, heartbeat
    and output relays.  :meth:`check` ends it when it outlives a stop signal or its timeout; :meth:`finish`
    reports a crash, timeout or kill and returns the exit code."""

    def __init__(self, argv: Sequence[str], timeout: Optional[float] = None, stated: Optional[float] = None,
                 env: Optional[Mapping[str, str]] = None) -> None:
        self.timeout = timeout  # seconds this child may take; ``stated``: the --timeout messages name
        self.stated = stated if stated is not None else timeout
        self.folder = tempfile.mkdtemp(prefix=f"{FOLDER_PREFIX}{os.getpid()}_")
        self.beat = os.path.join(self.folder, "heartbeat")
        with open(self.beat, "wb") as f:
            f.truncate(SIZE)
        work = os.path.join(self.folder, "tmp")
        os.mkdir(work)
        self.started = time.monotonic()
        env = {**os.environ, HEARTBEAT_ENV: self.beat, TMP_ENV: work,
               TTY_ENV: "1" if sys.stderr.isatty() else "0", "PYTHONUNBUFFERED": "1", **(env or {})}
        if timeout is not None:
            env[DEADLINE_ENV] = repr(self.started + timeout)  # CLOCK_MONOTONIC is one clock for the whole machine
        self.process = subprocess.Popen([sys.executable, "-m", "asmc_cosim.orchestrator.cli", *argv, "--in-process"],
                                        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                        start_new_session=True, preexec_fn=die_with_parent)
        self.relays = [_relay(self.process.stdout, sys.stdout), _relay(self.process.stderr, sys.stderr)]
        self.timed_out, self.killed_after = False, ""
        self.received: list = []  # (signal name, time) of each stop signal passed on to the child

    def forward(self, signum: int) -> None:
        """Pass a stop signal on (the child stops at a step boundary and says which)."""
        self.received.append((signal_name(signum), time.monotonic()))
        _signal_group(self.process, signum)

    def check(self) -> bool:
        """True once the child has ended; a child that did not stop STOP_GRACE_S after a stop signal, or
        that is still running GRACE_S after its timeout (a call that never returns), is killed."""
        if self.process.poll() is not None:
            return True
        now = time.monotonic()
        if self.received and now - self.received[0][1] > STOP_GRACE_S:
            self.killed_after = self.received[0][0]
        elif self.timeout is not None and now - self.started > self.timeout + GRACE_S:
            self.timed_out = True  # past its deadline the child stops at a step boundary by itself
        else:
            return False
        _signal_group(self.process, signal.SIGKILL)
        self.process.wait()
        return True

    def finish(self) -> int:
        """After :meth:`check` is True (or to end it now): kill what the child started, report, clean up."""
        try:
            _signal_group(self.process, signal.SIGKILL)  # anything the child started
            if self.process.poll() is None:
                self.process.wait()
            for relay in self.relays:
                relay.join(timeout=5)
            with deferred():  # a report half written would describe no run
                return _outcome(self.beat, self.process.pid, self.process.returncode, self.timed_out, self.stated,
                                self.killed_after,
                                self.received)
        finally:
            shutil.rmtree(self.folder, ignore_errors=True)


def supervise(argv: Sequence[str], timeout: Optional[float] = None) -> int:
    """Run ``asmc-cosim ARGV --in-process`` in a child process and watch it; return the exit code.

    The child's output is relayed line by line.  Ctrl-C is passed on (the
    child stops at the next step boundary).  Past ``timeout`` seconds the
    child's run stops at the next step boundary by itself ("timed out", the
    deadline is passed in the environment); a call that has not returned
    :data:`GRACE_S` later is killed.  A child killed by a signal or ending
    with an unexpected code is reported as a crash.
    """
    return supervise_all([argv], timeout, parallel=1)[0]


def supervise_all(argvs: Sequence[Sequence[str]], timeout: Optional[float] = None, parallel: int = 1,
                  watch: Optional[Callable[[dict, list], None]] = None,
                  env: Optional[Mapping[str, str]] = None) -> list[int]:
    """Run each command as :func:`supervise` does, ``parallel`` at a time; return their exit codes in order.
    ``env``: variables set in each child's environment besides this process's.
    A stop signal goes to every running child, and no further one is started.  ``watch(running, codes)``
    is called at every look at the children (every POLL_S at most): the running :class:`SupervisedChild`
    by index, and the exit code of each command so far (None: not ended)."""
    remove_stale_folders()
    command_started = time.monotonic()  # the timeout is the whole command's: a later child gets what is left
    pending = list(enumerate(argvs))
    running: dict[int, SupervisedChild] = {}
    codes: list[Optional[int]] = [None] * len(argvs)
    stopped: list[int] = []
    late: list = []  # never started: the timeout had passed

    def forward(signum, frame) -> None:
        stopped.append(signum)
        for child in running.values():
            child.forward(signum)

    previous = {}
    if threading.current_thread() is threading.main_thread():
        previous = {sig: signal.signal(sig, forward) for sig in STOP_SIGNALS}
    try:
        while pending or running:
            while pending and len(running) < parallel and not stopped:
                left = None if timeout is None else timeout - (time.monotonic() - command_started)
                if left is not None and left <= 0:  # the command's deadline passed: start no more
                    late.extend(pending)
                    pending.clear()
                    break
                index, argv = pending.pop(0)
                running[index] = SupervisedChild(argv, left, timeout, env)
            if stopped and not running:
                break
            _wait_any(running.values(), POLL_S)
            for index, child in list(running.items()):
                if child.check():
                    codes[index] = child.finish()
                    del running[index]
            if watch is not None:
                watch(running, codes)
    finally:
        _restore_signals(previous)
        for index, child in running.items():  # an exception in this loop: nothing may be left running
            child.check()
            codes[index] = child.finish()
    if stopped and pending:
        print(f"asmc-cosim: interrupted ({signal_name(stopped[0])}); not started: "
              f"{', '.join(' '.join(argv) for _, argv in pending)}", file=sys.stderr)
    if late:
        print(f"asmc-cosim: --timeout {timeout:g} s passed; not started: "
              f"{', '.join(' '.join(argv) for _, argv in late)}", file=sys.stderr)
    return [code if code is not None else EXIT_NOT_RUN for code in codes]


#: Seconds between two looks at the running children (their deadlines, the stop signals passed on).
POLL_S = 0.1


def _wait_any(children, seconds: float) -> None:
    """Return after ``seconds``, or as soon as the first of ``children`` ends: a one-step run is then seen
    at once, not after a polling interval (the others are looked at every ``seconds``)."""
    try:
        next(iter(children)).process.wait(timeout=seconds)
    except subprocess.TimeoutExpired:
        pass


#: The exit code :func:`supervise_all` gives a command never started (a stop signal came first).
EXIT_NOT_RUN = 1


def _outcome(beat: str, pid: int, code: int, timed_out: bool, timeout: Optional[float], killed_after: str,
             received: list) -> int:
    """The exit code of the supervised run of child ``pid``; a crash, timeout or kill is reported
    (:func:`_report`)."""
    if not killed_after and code < 0 and any(name == signal_name(-code) for name, _ in received):
        # ended by the default action of the very signal passed on (before its handlers were up): a stop
        return _report(read_heartbeat(beat), pid, code, False, timeout, signal_name(-code), killed=False)
    state = read_heartbeat(beat)
    if timed_out or killed_after or state["finished_with"] != code:
        # an exit status is the command's only when the command said it finished with it: an FMU that calls
        # exit() or _exit() ends the process with a status of its own choosing, and a signal says nothing
        return _report(state, pid, code, timed_out, timeout, killed_after)
    return code




def _signal_group(child: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(child.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def _restore_signals(previous: dict) -> None:
    for sig, handler in previous.items():
        signal.signal(sig, handler)


def rows_kept(rows: int) -> str:
    """"N recorded rows kept": the results' rows (the one at the start time and one per completed step), not
    steps."""
    return f"{rows} recorded row{'' if rows == 1 else 's'} kept"


def describe_exit(code: int) -> str:
    if code < 0:
        try:
            return f"signal {signal.Signals(-code).name}"
        except ValueError:
            return f"signal {-code}"
    return f"exit code {code}"


def _report(state: dict, pid: int, code: int, timed_out: bool, timeout: Optional[float], interrupted_by: str = "",
            killed: bool = True) -> int:
    """Name the FMU and call, finish the partial results on disk, remove the files the child ``pid`` was
    writing when it ended (a figure, a JSON), write the metadata; return exit code 1.

    ``interrupted_by``: the stop signal after which the child did not end within the grace period and was
    killed, or (``killed`` False) that ended the child itself."""
    components = state.get("components") or []
    index, call = state.get("component", -1), CALLS.get(state.get("call", 0), "an FMI call")
    who = f"FMU {components[index]!r}" if 0 <= index < len(components) else "the co-simulation"
    steps, last = state.get("steps", 0), state.get("last_time")  # steps: communication points reached, t0 too
    done = max(steps - 1, 0)  # the doSteps that completed
    where = f"in {call} after {done} completed step{'' if done == 1 else 's'}" + (f" (last t = {last:.9g} s)"
                                                                               if steps else "")
    if interrupted_by and not killed:
        status, message = "interrupted", (f"interrupted ({interrupted_by}) {where}" if steps else
                                          f"interrupted ({interrupted_by}) before the first step")
    elif interrupted_by:
        status, message = "interrupted", (f"interrupted ({interrupted_by}); {who} did not return within "
                                          f"{STOP_GRACE_S:g} s and was killed, {where}")
    elif timed_out:
        status, message = "timed out", (f"timed out: the run exceeded --timeout {timeout:g} s and was killed "
                                        f"{GRACE_S:g} s later, {where}: {who} had not returned")
    elif state.get("finished_with") is None and code >= 0:
        status, message = "crashed", (f"the process ended ({describe_exit(code)}) before the command finished: "
                                      f"{who} ended it {where}")
    elif code == -signal.SIGKILL:  # no fault in a call raises SIGKILL: another process or the kernel sent it
        status, message = "crashed", (f"the run was killed (signal SIGKILL, sent from outside: another process, or "
                                      f"the kernel's out-of-memory killer) {where}, while {who} was in it")
    else:
        status, message = "crashed", f"{who} crashed the run ({describe_exit(code)}) {where}"
    print(f"asmc-cosim: {message}", file=sys.stderr)
    if state.get("sweep"):  # a serial sweep: its journal, summary and sweep.json say how it ended
        from .sweep.engine import record_crash
        record_crash(state["sweep"], status, message)
        print(f"asmc-cosim: the sweep's cases done are in {state['sweep']['folder']}/ (rerun with --resume)",
              file=sys.stderr)
        return 1
    results = state.get("results")
    if results and state.get("metadata") is not None:
        # imported here, not at the top: a supervising parent that finds nothing to repair never loads numpy
        from .observers import finish_partial, read_results, remove_partial_writes, write_json
        final = Path(results)
        finish_partial(final)  # only complete steps: a block the crash cut short is dropped
        remove_partial_writes(final.parent, pid)
        rows, last_on_disk = 0, None
        if final.exists():
            try:
                time_, _ = read_results(final)
                rows, last_on_disk = len(time_), (float(time_[-1]) if len(time_) else None)
            except Exception:
                pass
        meta_path = final.parent / "metadata.json"
        base = state["metadata"]
        if meta_path.exists():  # the child stopped cleanly after our SIGINT and wrote its own: this run's only
            try:
                written = json.loads(meta_path.read_text())
            except ValueError:
                written = {}
            if isinstance(written, dict) and written.get("run_id") == base.get("run_id"):
                base = {**base, **written}
        exit_ = (f"killed {STOP_GRACE_S:g} s after {interrupted_by}" if interrupted_by and killed else
                 f"timeout after {timeout:g} s" if timed_out else describe_exit(code))
        if base.get("status") in FINISHED:  # the run itself was complete on disk: only the work after it stopped
            # the status says how the command ended, as its exit code does; run_status that every step was done
            meta = {**base, "status": status, "run_status": base["status"], "message": message,
                    "outputs": f"{status} after the run completed: {message}", "exit": exit_}
        else:
            meta = {**base, "status": status, "message": message, "completed": False, "rows_recorded": rows,
                    "last_time": last_on_disk, "steps_completed": done, "exit": exit_}
        write_json(meta_path, meta)
        print(f"asmc-cosim: run {status}, {rows_kept(rows)} in {final}", file=sys.stderr)  # as metadata.json says
    return 1
