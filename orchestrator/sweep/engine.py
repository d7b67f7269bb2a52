"""Run a sweep: serially in this process, on a local Dask cluster (the default) or on an existing one.

Dask is the distributed engine (we do not schedule anything ourselves): one
task per (case, variant), submitted at once; results are journaled as they
arrive.  A case whose worker process dies (an FMU crashed it, or the case
outlived ``case_timeout`` and the worker ended itself) is recorded as
"crashed" or "timed out" and the sweep goes on.
"""
from __future__ import annotations

import json
import logging
import math
import os
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

from ..analysis.plots import Plots, figure_formats
from ..analysis.tracking import TRACKING_SIGNALS
from ..heartbeat import heartbeat
from ..observers import WriteFailed, write_json
from ..provenance import versions
from ..results_folder import ResultsFolder
from ..stop_signals import INTERRUPTS, deferred
from .report import write_report
from .results import Journal, summary_columns, summary_rows, write_series, write_summary
from .spec import Sweep, SweepError
from .worker import HANG_GRACE_S, TIMEOUT_EVENT, CaseJob, SweepPayload, close_sessions, run_case, run_payload_case

META = "sweep.json"
ProgressCallback = Callable[[int, int, int, float], None]  # (finished, failed, total, cases per second)


@dataclass
class SweepOutcome:
    """What a sweep did; ``rows`` is the summary (every case done so far, including earlier runs)."""
    folder: Path
    status: str                  # "completed", "interrupted" or "failed" (a file could not be written)
    jobs_total: int
    jobs_run: int                # in this invocation
    jobs_skipped: int            # already in the journal (--resume)
    failed: int                  # among all rows
    wall_s: float
    rows: list[dict] = field(default_factory=list)
    summary_files: list[Path] = field(default_factory=list)

    @property
    def cases_per_s(self) -> float:
        return self.jobs_run / self.wall_s if self.wall_s > 0 else 0.0


# One task per worker thread at a time (no queued task shares a dying worker), and no retry of a task
# whose worker died: a crashing case must not take other workers down with it.  Shorter in-memory logs on
# the local workers: the defaults keep filling for thousands of tasks and read as memory growth.  The
# preload keeps a closing local worker's shutdown races off the sweep's stderr (worker_logs.py).
CLUSTER_SETTINGS = {"distributed.scheduler.allowed-failures": 0, "distributed.scheduler.worker-saturation": 1.0,
                    "distributed.admin.low-level-log-length": 100, "distributed.admin.log-length": 1000,
                    "distributed.worker.preload": [f"{__package__}.worker_logs"]}


def case_jobs(sweep: Sweep) -> list[CaseJob]:
    """Every (case, variant) job of the sweep, in case order."""
    targets = sweep.targets
    series = tuple(sweep.timeseries_signals or _tracking_signals(sweep))
    jobs = []
    for case in sweep.cases():
        for variant in sweep.variants:
            jobs.append(CaseJob(case=case.index, variant=variant, overrides={t: case.values[t] for t in targets},
                                metrics=tuple(sweep.metrics), converged_metric=sweep.converged_metric,
                                converged_below=sweep.converged_below,
                                series=series if case.index in sweep.timeseries_cases else (),
                                timeout=sweep.case_timeout))
    return jobs


def _tracking_signals(sweep: Sweep) -> list[str]:
    tracking = sweep.scenario.analysis["tracking"]
    return [tracking[s] for s in TRACKING_SIGNALS]


def case_scenario(sweep: Sweep):
    """The scenario as the workers run it: recording only what the metrics and time series need."""
    keep = set(_tracking_signals(sweep)) | set(sweep.timeseries_signals)
    return sweep.scenario.with_record([r for r in sweep.scenario.record if f"{r[0]}.{r[1]}" in keep])


def run_sweep(sweep: Sweep, out: Path | str, workers: Optional[int] = None, scheduler: Optional[str] = None,
              resume: bool = False, progress: Optional[ProgressCallback] = None, plots: Plots = True,
              limit: Optional[int] = None, scheduler_timeout_s: float = 10.0) -> SweepOutcome:
    """Run every job of ``sweep`` not yet in ``out``'s journal; write the summary (and report) at the end.

    ``workers=0`` runs serially in this process (debugging, and the reference
    the distributed runs are tested against); ``workers=N`` starts a local
    Dask cluster of N single-threaded process workers (default: the number
    of CPUs); ``scheduler="tcp://host:8786"`` uses an existing cluster (refused after
    ``scheduler_timeout_s`` seconds without an answer).  ``limit``: only the first ``limit`` cases (each
    with every variant), for a quick look; ``resume`` later runs the rest.
    Ctrl-C stops after saving the summary of the cases done.  A sweep holds its folder's lock while it runs:
    a second one into the same folder is refused (:class:`~..results_folder.ResultsFolderError`, exit 2).
    """
    folder = Path(out)
    lock = ResultsFolder(folder, quiet=True)  # one sweep at a time into a folder, as one run into a run folder
    lock.acquire()
    try:
        return _run_sweep(sweep, folder, workers, scheduler, resume, progress, plots, limit, scheduler_timeout_s)
    finally:
        lock.release()


def _run_sweep(sweep: Sweep, folder: Path, workers: Optional[int], scheduler: Optional[str], resume: bool,
               progress: Optional[ProgressCallback], plots: Plots, limit: Optional[int],
               scheduler_timeout_s: float) -> SweepOutcome:
    journal = Journal(folder)
    fingerprint = sweep.fingerprint()
    meta_path = folder / META
    previous = _previous_rows(journal, folder, meta_path, fingerprint, resume)
    all_jobs = case_jobs(sweep)
    jobs = [job for job in all_jobs if job.case < limit] if limit is not None else all_jobs
    done = {(r["case"], r["variant"]) for r in previous}
    todo = [j for j in jobs if (j.case, j.variant) not in done]
    meta = {"name": sweep.name, "sweep_file": str(sweep.path or ""), "scenario": sweep.scenario.name,
            "scenario_file": str(sweep.scenario.path or ""), "fingerprint": fingerprint, "method": sweep.method,
            "samples": sweep.samples, "seed": sweep.seed, "variants": sweep.variants, "jobs_total": len(jobs),
            "engine": "serial" if workers == 0 and not scheduler else ("dask " + (scheduler or "local")),
            "workers": workers, "limit": limit, "jobs_in_sweep": len(all_jobs), "status": "running"}
    _write_meta(meta_path, meta)
    tally = _Tally(sweep, folder, journal, progress, len(done), len(jobs))
    status = "failed"
    try:
        if todo:
            scenario = case_scenario(sweep)
            if workers == 0 and not scheduler:
                _run_serial(todo, scenario, tally.take, folder, tally.values, sweep)
            else:
                _run_dask(todo, scenario, tally.take, workers, scheduler, scheduler_timeout_s)
        status = "completed"
    except INTERRUPTS:  # Ctrl-C, SIGTERM, SIGHUP
        status = "interrupted"
        raise
    except WriteFailed as err:  # the disk is full: the sweep stops, the journal holds whole lines
        meta["message"] = str(err)
        raise
    except Exception as err:
        meta["message"] = f"{type(err).__name__}: {err}"
        raise
    finally:
        with deferred():  # however the sweep ended (Ctrl-C, SIGTERM, a full disk): sweep.json never stays "running"
            status, wall, all_rows, failed, files = _close(sweep, folder, journal, meta, meta_path, status, tally)
        if figure_formats(plots) and all_rows and status != "failed":
            partial = (f"the sweep was {status} after {len(all_rows)} of its {len(all_jobs)} runs"
                       if status != "completed" else
                       f"--limit {limit}: {len(all_rows)} of the sweep's {len(all_jobs)} runs"
                       if len(all_rows) < len(all_jobs) else "")
            write_report(sweep, all_rows, folder, partial, figure_formats(plots))
    return SweepOutcome(folder, status, len(jobs), tally.finished, len(done), failed, wall, all_rows, files)


def _previous_rows(journal: Journal, folder: Path, meta_path: Path, fingerprint: str, resume: bool) -> list:
    """The rows an earlier run of this sweep left in ``folder``: refused without --resume, or when the sweep
    (file, scenario or FMUs) changed since."""
    previous = journal.read()
    if previous and not resume:
        raise SweepError(f"{folder} already holds results of a sweep ({len(previous)} cases); "
                         "pass --resume to continue it, or choose another --out")
    if resume and meta_path.is_file():
        old = json.loads(meta_path.read_text())
        if old.get("fingerprint") != fingerprint:
            raise SweepError(f"{folder}: --resume with a different sweep (the sweep file, scenario or FMUs "
                             "changed since it started); choose another --out")
    return previous


class _Tally:
    """Each run's row as it arrives: into the journal (its time series beside it), counted, and progress."""

    def __init__(self, sweep: Sweep, folder: Path, journal: Journal, progress: Optional[ProgressCallback],
                 already_done: int, jobs: int) -> None:
        self.folder, self.journal, self.progress = folder, journal, progress
        self.already_done, self.jobs = already_done, jobs
        self.values = {case.index: case.values for case in sweep.cases()}
        self.failed_now, self.finished = 0, 0
        self.started = time.perf_counter()

    def take(self, row: dict) -> None:
        row = {"case": row["case"], "variant": row["variant"], **self.values[row["case"]], **row}
        series = row.pop("series", None)
        if series is not None:
            write_series(self.folder, row["case"], row["variant"], series)
        self.journal.append(row)
        self.finished += 1
        self.failed_now += row["status"] != "completed"
        if self.progress is not None:
            elapsed = time.perf_counter() - self.started
            self.progress(self.finished + self.already_done, self.failed_now, self.jobs,
                          self.finished / elapsed if elapsed > 0 else 0.0)


def _close(sweep: Sweep, folder: Path, journal: Journal, meta: dict, meta_path: Path, status: str,
           tally: _Tally) -> tuple:
    """The journal closed, the summary written and sweep.json's final word; (status, wall time, every row,
    the failed count, the summary files)."""
    journal.close()
    wall = time.perf_counter() - tally.started
    all_rows = summary_rows(journal.read(), sweep.variants)
    try:
        files = write_summary(folder, all_rows, summary_columns(sweep.columns, sweep.metrics))
    except OSError as err:
        files, status = [], "failed"
        meta["message"] = meta.get("message") or f"cannot write the summary in {folder}: {err.strerror}"
    failed = sum(r["status"] != "completed" for r in all_rows)
    meta.update(status=status, jobs_done=len(all_rows), jobs_failed=failed, jobs_run=tally.finished,
                wall_s=wall, jobs_per_s=tally.finished / wall if wall > 0 else 0.0)
    try:
        _write_meta(meta_path, meta)
    except OSError as err:
        print(f"asmc-cosim: {meta_path} could not be written ({err.strerror}): it may still say "
              f"\"running\"; the sweep ended {status} after {len(all_rows)} runs", file=sys.stderr)
    return status, wall, all_rows, failed, files


def _write_meta(path: Path, meta: dict) -> None:
    write_json(path, {**meta, "versions": versions()})  # atomic


def _run_serial(jobs: list[CaseJob], scenario, on_result: Callable[[dict], None], folder: Path,
                values: dict[int, dict], sweep: Sweep) -> None:
    beat = heartbeat()
    try:
        for job in jobs:
            # what a supervising parent journals if an FMU ends this process in the case (record_crash)
            beat.note(sweep={"folder": str(folder), "variants": sweep.variants,
                             "columns": summary_columns(sweep.columns, sweep.metrics),
                             "row": {**_crash_row(job, "crashed", ""), **values[job.case]}})
            on_result(run_case(job, scenario))
            beat.note(sweep=None)
    finally:
        close_sessions()


def record_crash(context: dict, status: str, message: str) -> None:
    """In the supervisor of a serial sweep whose process ended inside a case (:func:`_run_serial`'s note):
    the case journaled with ``status`` and ``message``, the summary written from the journal, and
    ``sweep.json`` saying the sweep ended ``status`` (never "running"); ``--resume`` runs the cases left."""
    folder = Path(context["folder"])
    journal = Journal(folder)
    row = context["row"]
    case = f"case {row['case']}" + (f" ({row['variant']})" if row["variant"] else "")
    journal.append({**row, "status": status, "message": f"{case}: {message}"})
    journal.close()
    rows = summary_rows(journal.read(), context["variants"])
    meta_path = folder / META
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    meta.pop("versions", None)
    meta.update(status=status, message=f"{case}: {message}; rerun with --resume to run the cases left",
                jobs_done=len(rows), jobs_failed=sum(r["status"] != "completed" for r in rows))
    write_summary(folder, rows, context["columns"])
    _write_meta(meta_path, meta)


def _crash_row(job: CaseJob, status: str, message: str) -> dict:
    row = {"case": job.case, "variant": job.variant, **{m: math.nan for m in job.metrics}}
    row.update(status=status, message=message, converged=False, wall_s=math.nan, pid=None)
    return row


def _run_dask(jobs: list[CaseJob], scenario, on_result: Callable[[dict], None], workers: Optional[int],
              scheduler: Optional[str], scheduler_timeout_s: float = 10.0) -> None:
    # the local cluster's scratch space (Dask's lock files, the workers' folders) in a folder of our own,
    # removed however the sweep ends (a signal while the cluster starts too): nothing stays in $TMPDIR
    scratch = None if scheduler else tempfile.mkdtemp(prefix="asmc-cosim-dask-")
    try:
        _run_on_cluster(jobs, scenario, on_result, workers, scheduler, scheduler_timeout_s, scratch)
    finally:
        if scratch is not None:
            with deferred():
                shutil.rmtree(scratch, ignore_errors=True)


def _run_on_cluster(jobs: list[CaseJob], scenario, on_result: Callable[[dict], None], workers: Optional[int],
                    scheduler: Optional[str], scheduler_timeout_s: float, scratch: Optional[str]) -> None:
    try:
        import dask
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise SweepError("a distributed sweep needs Dask: pip install 'asmc-cosim[sweep]' "
                         "(or --workers 0 to run serially)") from None
    client = cluster = None
    token = f"{os.getpid()}-{time.time_ns()}"
    plugin = f"asmc-cosim-sweep-{token}"
    try:
        with dask.config.set(CLUSTER_SETTINGS):
            client, cluster = _connect(Client, LocalCluster, workers, scheduler, scheduler_timeout_s, scratch)
        blobs = {c.archive.sha256: Path(c.archive.path).read_bytes() for c in scenario.components.values()}
        client.register_plugin(SweepPayload(token, scenario, blobs), name=plugin)
        futures = {}
        for job in jobs:
            future = client.submit(run_payload_case, job, token, pure=False,
                                   key=f"asmc-case-{job.case}-{job.variant or 'base'}-{token}")
            futures[future.key] = (future, job)
        for future in as_completed([f for f, _ in futures.values()]):
            job = futures[future.key][1]
            if future.status == "finished":
                on_result(future.result())
            else:
                on_result(_crash_row(job, *_classify(client, job, future.exception())))
            future.release()
    finally:
        if isinstance(sys.exc_info()[1], INTERRUPTS):  # Ctrl-C: the tasks being cancelled are not errors to print
            for name in ("distributed", "tornado", "asyncio"):
                logging.getLogger(name).setLevel(logging.CRITICAL)
        try:
            if scheduler and client is not None:
                client.unregister_worker_plugin(plugin)  # frees the instances on a cluster that lives on
        except Exception:
            pass
        try:
            if client is not None:
                client.close()
        finally:
            if cluster is not None:
                cluster.close()


def _connect(Client, LocalCluster, workers: Optional[int], scheduler: Optional[str], scheduler_timeout_s: float,
             scratch: Optional[str]) -> tuple:
    """(client, local cluster or None).  A local cluster whose start is cut (a stop signal) is closed here:
    left to Dask's exit hook, it would rebuild its lock files after the scratch folder is gone."""
    if scheduler:
        try:
            return Client(scheduler, timeout=f"{scheduler_timeout_s}s"), None
        except (OSError, TimeoutError) as err:
            raise SweepError(f"--scheduler {scheduler}: no Dask scheduler answered within "
                             f"{scheduler_timeout_s:g} s ({type(err).__name__}); check the address, or raise "
                             "--scheduler-timeout") from None
    import dask
    from distributed.deploy.spec import SpecCluster
    before = set(SpecCluster._instances)  # Dask's own registry of live clusters (its exit hook closes them)
    cluster = None
    try:
        with dask.config.set({"temporary-directory": scratch}):
            cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                                   processes=True, dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR,
                                   local_directory=scratch)
        return Client(cluster), cluster
    except BaseException:
        for name in ("distributed", "tornado", "asyncio"):  # its workers' start being cut is not an error to print
            logging.getLogger(name).setLevel(logging.CRITICAL)
        with deferred():
            for started in set(SpecCluster._instances) - before:
                started.close(timeout=10)
        raise


def _classify(client, job: CaseJob, error: BaseException) -> tuple[str, str]:
    """A task that ended without a row: its worker died (crash or our timeout) or run_case itself failed."""
    name = type(error).__name__
    if name == "KilledWorker":
        for _, event in client.get_events(TIMEOUT_EVENT):
            if event.get("case") == job.case and event.get("variant") == job.variant:
                return "timed out", (f"case {job.case} ({job.variant or 'base'}) exceeded case_timeout {event['timeout']:g} s "
                                     f"in a call that did not return within {HANG_GRACE_S:g} s more; its worker "
                                     "process was ended")
        return "crashed", (f"the worker process died while running case {job.case} ({job.variant or 'base'}): an FMU "
                           "crashed it (segfault or hard exit)")
    return "failed", f"{name}: {error}"
