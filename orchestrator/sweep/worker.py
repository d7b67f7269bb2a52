"""What runs on a sweep worker: one case on reused FMU instances.

Each worker process keeps one :class:`~orchestrator.execution.CoSimulation`
per scenario (its FMUs extracted and instantiated once) and resets it
between cases; a failed case discards it and the next case instantiates
afresh.  FMU files travel with the job (as bytes, once per worker), so a
worker on another machine needs only this package installed, not the files.
"""
from __future__ import annotations

import atexit
import ctypes
import gc
import os
import shutil
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import numpy as np

from ..analysis.metrics import tracking_metrics_of
from ..execution import CoSimulation, SimulationFailed, TimeLimit, component_key
from ..fmu import FmuArchive, FmuError, FmuLoadError, open_fmu
from ..observers import replacing
from ..scenario import Scenario, ScenarioError, configure
from ..stop_signals import StopRequested
from .spec import case_settings

TIMEOUT_EVENT = "asmc-cosim-case-timeout"  # Dask event topic a timed-out worker reports on before it exits
TIMEOUT_EXIT_CODE = 70


@dataclass(frozen=True)
class CaseJob:
    """One (case, variant) to run.  ``overrides`` maps "component.variable" to its value."""
    case: int
    variant: Optional[str]
    overrides: dict
    metrics: tuple[str, ...]
    converged_metric: str
    converged_below: float
    series: tuple[str, ...] = ()    # signals to return in full (empty: none)
    timeout: Optional[float] = None  # seconds; the worker process ends itself past it

    @property
    def key(self) -> str:
        return f"{self.case}/{self.variant or '-'}"


_SESSIONS: dict[tuple, CoSimulation] = {}
_LOCAL: dict[str, FmuArchive] = {}      # sha256 -> the FMU file as found (or written) on this worker
_FOLDER: list[str] = []


def _work_folder() -> str:
    """The Dask worker's own scratch folder (Dask removes it), else one temporary folder per process."""
    if not _FOLDER:
        try:
            from distributed import get_worker
            _FOLDER.append(get_worker().local_directory)
        except (ImportError, ValueError):
            _FOLDER.append(tempfile.mkdtemp(prefix="asmc_sweep_worker_"))
            atexit.register(shutil.rmtree, _FOLDER[0], True)
    return _FOLDER[0]


def _local_scenario(scenario: Scenario, blobs: Optional[dict[str, bytes]]) -> Scenario:
    """The scenario with FMU paths valid on this machine: the original file if it is here, else the shipped bytes."""
    components = {}
    for name, component in scenario.components.items():
        archive = component.archive
        local = _LOCAL.get((archive.sha256, archive.interface))
        if local is None:
            path = Path(archive.path)
            local = open_fmu(path, archive.interface) if path.is_file() else None
            if local is None or local.sha256 != archive.sha256:
                if not blobs or archive.sha256 not in blobs:
                    raise FmuLoadError(f"FMU of component {name!r} not found on this worker: {path}")
                path = Path(_work_folder()) / f"{archive.sha256}.fmu"
                if not path.is_file():
                    with replacing(path) as partial:  # a worker killed mid-write leaves no truncated FMU
                        partial.write_bytes(blobs[archive.sha256])
                local = open_fmu(path, archive.interface)
            _LOCAL[(archive.sha256, archive.interface)] = local
        components[name] = local
    return scenario.with_archives(components)


def _session(scenario: Scenario) -> CoSimulation:
    key = component_key(scenario)
    session = _SESSIONS.get(key)
    if session is None or not session.usable:
        session = _SESSIONS[key] = CoSimulation(scenario, folder_root=_work_folder())
    return session


#: Held by the case running in this process, from its first instance to its row: the worker's teardown
#: (another thread, Dask's event loop) frees instances only while no case uses or is making them.
_CASE_LOCK = threading.Lock()
#: How long a teardown waits for the running case [s]; past it the instances are left to the process's
#: exit (freeing an instance under a running call is the crash this lock exists to prevent), and the case
#: frees them when it returns, if the process still lives.
TEARDOWN_WAIT_S = 10.0
_CLOSE_AFTER_CASE = [False]


def close_sessions(wait_s: Optional[float] = None) -> bool:
    """Free every instance this process holds (worker teardown); True if it did.

    It first waits for the case running in another thread, if any (up to ``wait_s`` seconds, default: as
    long as it takes); after that it leaves the freeing to that case."""
    if not _CASE_LOCK.acquire(timeout=-1 if wait_s is None else wait_s):
        _CLOSE_AFTER_CASE[0] = True
        return False
    try:
        _close_all()
    finally:
        _CASE_LOCK.release()
    return True


def _close_all() -> None:
    for session in _SESSIONS.values():
        session.close()
    _SESSIONS.clear()
    _CLOSE_AFTER_CASE[0] = False


#: After its case_timeout a case stops at the next step boundary; a call that has not returned this
#: much later is taken as hung, and the watchdog ends the worker process.
HANG_GRACE_S = 5.0


class _Watchdog:
    """Ends the worker process if a case's call hangs past its timeout (plus :data:`HANG_GRACE_S`): a hung
    FMU cannot be interrupted otherwise.  A case that is merely slow stops at a step boundary first
    (the run's deadline) and is reported "timed out" without it.

    It ends the process only while its own case runs: :meth:`cancel` and the expiry take one lock, so a
    case that returned in the meantime goes on, and a case the watchdog is ending never returns (the
    next case on this worker cannot be the one that dies).  Before exiting it reports the case on a
    Dask event topic, so the client can tell a timeout from a crash.
    """

    def __init__(self, job: CaseJob) -> None:
        self._timer = None
        self._lock = threading.Lock()
        self._running = True
        self._job, self._worker = job, None
        if job.timeout:
            try:
                from distributed import get_worker
                self._worker = get_worker()  # only from the task's own thread
            except (ImportError, ValueError):
                return  # a serial (debugging) sweep in the user's process: never end that process
            self._arm()

    def _arm(self) -> None:
        self._timer = threading.Timer(self._job.timeout + HANG_GRACE_S, self._expire, args=(self._job, self._worker))
        self._timer.daemon = True
        self._timer.start()

    def restart(self) -> None:
        """The full allowance again from now: the case proper starts (after the worker's start-up)."""
        with self._lock:
            if self._timer is not None and self._running:
                self._timer.cancel()
                self._arm()

    def _expire(self, job: CaseJob, worker) -> None:
        with self._lock:  # held until the process ends: the case's thread blocks in cancel()
            if not self._running:
                return
            try:
                worker.loop.add_callback(worker.log_event, TIMEOUT_EVENT,
                                         {"case": job.case, "variant": job.variant, "timeout": job.timeout})
                time.sleep(1.0)  # let the event reach the scheduler
            finally:
                os._exit(TIMEOUT_EXIT_CODE)

    def cancel(self) -> None:
        with self._lock:
            self._running = False
        if self._timer is not None:
            self._timer.cancel()


def run_case(job: CaseJob, scenario: Scenario, blobs: Optional[dict[str, bytes]] = None) -> dict[str, Any]:
    """Run one case; never raises for a failing simulation: the row says what happened.

    Returns ``{"case", "variant", "status", "message", "converged", <metrics>,
    "wall_s", "startup_s", "cosim_s", "rss_mib", "pid"}`` (the last five only go to the journal; ``startup_s``
    is the part of ``wall_s`` spent making this worker's instances, not charged to ``case_timeout``) plus ``"series"`` (time and the selected signals as
    arrays) when the job asks for it.  ``status`` is "completed", "failed"
    (an FMU refused or errored), "diverged" (a non-finite value) or "timed out" (longer than the job's
    timeout: the run stops at the next step boundary; a hung call ends the worker, see :class:`_Watchdog`).
    """
    with _CASE_LOCK:
        try:
            return _run_case(job, scenario, blobs)
        finally:
            if _CLOSE_AFTER_CASE[0]:  # the worker's teardown came while this case ran
                _close_all()


def _run_case(job: CaseJob, scenario: Scenario, blobs: Optional[dict[str, bytes]]) -> dict[str, Any]:
    started = time.perf_counter()
    limit, startup = None, 0.0
    row: dict[str, Any] = {"case": job.case, "variant": job.variant}
    watchdog = _Watchdog(job)
    try:
        local = _local_scenario(scenario, blobs)
        overrides, experiment = case_settings(job.overrides)
        case_scenario = configure(local, job.variant, overrides, origin=f"case {job.case}",
                                  experiment_origin=f"case {job.case} experiment", **experiment)
        session = _session(case_scenario)
        # the worker's start-up (the FMU file written and opened, the instances made) is not the case's:
        # its case_timeout starts after it (the watchdog, armed above, still ends a hung instantiation)
        if not session.slaves:
            session.instantiate()
            startup = time.perf_counter() - started
        watchdog.restart()
        limit = TimeLimit.starting_now(job.timeout, "case_timeout") if job.timeout else None
        try:
            result = session.run(case_scenario, time_limit=limit)
            status, message = result.status, "" if result.status == "completed" else result.message
        except SimulationFailed as failure:
            result = failure.result
            if result.status == "interrupted":
                raise StopRequested  # Ctrl-C in a serial sweep: not a result, nothing journaled
            status = ("timed out" if result.status == "timed out" else
                      "diverged" if "not finite" in str(failure) else "failed")
            message = str(failure)
    except (FmuError, FmuLoadError, ScenarioError) as err:
        result, status, message = None, "failed", str(err)
    finally:
        watchdog.cancel()
    if limit is not None and (status == "timed out" or (status == "completed" and limit.passed())):
        # one rule whatever the moment it passed: a case longer than case_timeout is "timed out", never completed
        message = f"case {job.case} ({job.variant or 'base'}) " + (message if status == "timed out" else
                                                         f"exceeded case_timeout {job.timeout:g} s")
        status = "timed out"
    metrics = {}
    if result is not None and status == "completed":
        metrics = tracking_metrics_of(result.time, result.signals, case_scenario.analysis.get("tracking")) or {}
    for name in job.metrics:
        row[name] = float(metrics.get(name, np.nan))
    value = row.get(job.converged_metric, np.nan)
    row.update(status=status, message=message, converged=bool(status == "completed" and value < job.converged_below))
    if job.series and result is not None and len(result.time):
        row["series"] = {"time": result.time, **{s: result.signals[s] for s in job.series}}
    _release_memory()
    row["wall_s"] = time.perf_counter() - started
    row["startup_s"] = startup
    row["cosim_s"] = result.metadata.get("wall_time_s", 0.0) if result is not None else 0.0
    row["rss_mib"] = _rss_mib()
    row["pid"] = os.getpid()
    return row


_CASES_RUN = [0]
RELEASE_EVERY = 10  # cases between full garbage collections (about 12 ms each in a Dask worker)


def _release_memory() -> None:
    """Every RELEASE_EVERY cases: collect the reference cycles an FMU reset leaves and return freed heap.

    Without it a worker's RSS creeps up (about 8 MiB over 450 short cases) by
    fragmentation alone; with it RSS is flat (benchmarks/bench_sweep.py).
    """
    _CASES_RUN[0] += 1
    if _CASES_RUN[0] % RELEASE_EVERY:
        return
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass  # not glibc


def _rss_mib() -> float:
    """Resident memory of this process [MiB] (Linux; NaN elsewhere)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return float("nan")


try:
    from distributed.diagnostics.plugin import WorkerPlugin
except ImportError:  # Dask is optional: serial sweeps need none of it
    WorkerPlugin = object

_PAYLOADS: dict[str, tuple] = {}  # sweep token -> (scenario, FMU bytes by sha256), installed by SweepPayload


class SweepPayload(WorkerPlugin):
    """The sweep's scenario and FMU files, installed on every worker, including ones that join or restart later.

    A worker plugin rather than scattered data: Dask keeps plugins on the
    scheduler and replays them on new workers, so the payload survives a
    worker killed by a crashing FMU.  Teardown frees the FMU instances.
    """

    def __init__(self, token: str, scenario: Scenario, blobs: dict[str, bytes]) -> None:
        self.token, self.scenario, self.blobs = token, scenario, blobs

    def setup(self, worker) -> None:
        _PAYLOADS[self.token] = (self.scenario, self.blobs)

    def teardown(self, worker) -> None:
        _PAYLOADS.pop(self.token, None)
        close_sessions()


def run_payload_case(job: CaseJob, token: str) -> dict[str, Any]:
    """:func:`run_case` with the scenario and FMU files of the installed :class:`SweepPayload`."""
    scenario, blobs = _PAYLOADS[token]
    return run_case(job, scenario, blobs)
