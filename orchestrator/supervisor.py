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
from typing import Optional, Sequence

from .heartbeat import CALLS, HEARTBEAT_ENV, SIZE, read_heartbeat
from .observers import finish_partial, read_results, write_json
from .stop_signals import STOP_SIGNALS, deferred, signal_name

TMP_ENV = "ASMC_COSIM_TMP"
TTY_ENV = "ASMC_COSIM_TTY"
FOLDER_PREFIX = "asmc_supervised_"
GRACE_S = 3.0  # after the timeout: SIGINT (stop at the next step boundary), then SIGKILL
STOP_GRACE_S = 5.0  # after Ctrl-C, SIGTERM or SIGHUP: the child stops at a step boundary, or is killed


def child_setup() -> None:
    """In the supervised child: temporary folders go where the parent removes them."""
    folder = os.environ.get(TMP_ENV)
    if folder:
        tempfile.tempdir = folder


def stderr_is_terminal() -> bool:
    return sys.stderr.isatty() or os.environ.get(TTY_ENV) == "1"


def _die_with_parent() -> None:
    """preexec_fn: the child gets SIGKILL if the parent dies (Linux), so nothing is orphaned."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (AttributeError, OSError):
        pass


def remove_stale_folders(root: Optional[str] = None) -> None:
    """Folders of supervisors that were killed outright (their PID is gone)."""
    root = root or tempfile.gettempdir()
    try:
        entries = os.listdir(root)
    except OSError:
        return
    for name in entries:
        if not name.startswith(FOLDER_PREFIX):
            continue
        try:
            pid = int(name[len(FOLDER_PREFIX):].split("_", 1)[0])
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


def supervise(argv: Sequence[str], timeout: Optional[float] = None) -> int:
    """Run ``asmc-cosim ARGV --in-process`` in a child process and watch it; return the exit code.

    The child's output is relayed line by line.  Ctrl-C is passed on (the
    child stops at the next step boundary).  Past ``timeout`` seconds the
    child gets SIGINT, then SIGKILL after a grace period.  A child killed by a
    signal or ending with an unexpected code is reported as a crash.
    """
    remove_stale_folders()
    folder = tempfile.mkdtemp(prefix=f"{FOLDER_PREFIX}{os.getpid()}_")
    try:
        beat = os.path.join(folder, "heartbeat")
        with open(beat, "wb") as f:
            f.truncate(SIZE)
        work = os.path.join(folder, "tmp")
        os.mkdir(work)
        env = {**os.environ, HEARTBEAT_ENV: beat, TMP_ENV: work, TTY_ENV: "1" if sys.stderr.isatty() else "0",
               "PYTHONUNBUFFERED": "1"}
        child = subprocess.Popen([sys.executable, "-m", "asmc_cosim.orchestrator.cli", *argv, "--in-process"], env=env,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                 start_new_session=True, preexec_fn=_die_with_parent)
        relays = [_relay(child.stdout, sys.stdout), _relay(child.stderr, sys.stderr)]
        timed_out, killed_after = False, ""
        received: list = []  # (signal name, time) of each stop signal passed on to the child
        previous = _forward_signals(child, received)
        try:
            started = time.monotonic()
            while True:
                try:
                    child.wait(timeout=0.2)
                    break
                except subprocess.TimeoutExpired:
                    if received and time.monotonic() - received[0][1] > STOP_GRACE_S:
                        # the child did not stop at a step boundary (a call that never returns): end it
                        killed_after = received[0][0]
                        _signal_group(child, signal.SIGKILL)
                        child.wait()
                        break
                    if timeout is not None and time.monotonic() - started > timeout and not timed_out:
                        timed_out = True
                        _signal_group(child, signal.SIGINT)
                        try:
                            child.wait(timeout=GRACE_S)
                        except subprocess.TimeoutExpired:
                            _signal_group(child, signal.SIGKILL)
                        child.wait()
                        break
        finally:
            _restore_signals(previous)
            _signal_group(child, signal.SIGKILL)  # anything the child started
            if child.poll() is None:
                child.wait()
            for relay in relays:
                relay.join(timeout=5)
        code = child.returncode
        with deferred():  # a report half written would describe no run
            return _outcome(beat, code, timed_out, timeout, killed_after, received)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def _outcome(beat: str, code: int, timed_out: bool, timeout: Optional[float], killed_after: str,
             received: list) -> int:
    """The exit code of a supervised run; a crash, timeout or kill is reported (:func:`_report`)."""
    if not killed_after and code < 0 and any(name == signal_name(-code) for name, _ in received):
        # ended by the default action of the very signal passed on (before its handlers were up): a stop
        return _report(read_heartbeat(beat), code, False, timeout, signal_name(-code), killed=False)
    if timed_out or killed_after or code not in (0, 1, 2):
        return _report(read_heartbeat(beat), code, timed_out, timeout, killed_after)
    return code




def _signal_group(child: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(child.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def _forward_signals(child: subprocess.Popen, received: list) -> dict:
    previous = {}
    if threading.current_thread() is not threading.main_thread():
        return previous

    def forward(signum, frame) -> None:  # passed on as it came: the child stops at a step boundary, says which
        received.append((signal_name(signum), time.monotonic()))
        _signal_group(child, signum)

    for sig in STOP_SIGNALS:
        previous[sig] = signal.signal(sig, forward)
    return previous


def _restore_signals(previous: dict) -> None:
    for sig, handler in previous.items():
        signal.signal(sig, handler)


def _describe_exit(code: int) -> str:
    if code < 0:
        try:
            return f"signal {signal.Signals(-code).name}"
        except ValueError:
            return f"signal {-code}"
    return f"exit code {code}"


def _report(state: dict, code: int, timed_out: bool, timeout: Optional[float], interrupted_by: str = "",
            killed: bool = True) -> int:
    """Name the FMU and call, finish the partial results on disk, write the metadata; return exit code 1.

    ``interrupted_by``: the stop signal after which the child did not end within the grace period and was
    killed, or (``killed`` False) that ended the child itself."""
    components = state.get("components") or []
    index, call = state.get("component", -1), CALLS.get(state.get("call", 0), "an FMI call")
    who = f"FMU {components[index]!r}" if 0 <= index < len(components) else "the co-simulation"
    steps, last = state.get("steps", 0), state.get("last_time")
    where = f"in {call} after {steps} completed steps" + (f" (last t = {last:.9g} s)" if steps else "")
    if interrupted_by and not killed:
        status, message = "interrupted", f"interrupted ({interrupted_by}) {where}"
    elif interrupted_by:
        status, message = "interrupted", (f"interrupted ({interrupted_by}); {who} did not return within "
                                          f"{STOP_GRACE_S:g} s and was killed, {where}")
    elif timed_out:
        status, message = "timed out", f"{who} timed out: the run exceeded --timeout {timeout:g} s, {where}"
    else:
        status, message = "crashed", f"{who} crashed the run ({_describe_exit(code)}) {where}"
    print(f"asmc-cosim: {message}", file=sys.stderr)
    results = state.get("results")
    if results and state.get("metadata") is not None:
        final = Path(results)
        finish_partial(final)  # only complete steps: a block the crash cut short is dropped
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
                 f"timeout after {timeout:g} s" if timed_out else _describe_exit(code))
        if base.get("status") == "completed":  # the run itself was complete on disk: only the work after it stopped
            meta = {**base, "outputs": f"{status} after the run completed: {message}", "exit": exit_}
        else:
            meta = {**base, "status": status, "message": message, "completed": False, "rows_recorded": rows,
                    "last_time": last_on_disk, "steps_completed": steps, "exit": exit_}
        write_json(meta_path, meta)
        print(f"asmc-cosim: {rows} completed steps kept in {final}", file=sys.stderr)
    return 1
