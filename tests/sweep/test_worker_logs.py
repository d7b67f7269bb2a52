"""A closing local worker's shutdown races stay off the sweep's stderr; its other logs stay on."""
import logging
from types import SimpleNamespace

import pytest
from distributed.comm.core import CommClosedError
from distributed.core import Status

from asmc_cosim.orchestrator.sweep.engine import CLUSTER_SETTINGS
from asmc_cosim.orchestrator.sweep.worker_logs import WORKER_LOGGERS, ClosingCommFilter


def _record(error: BaseException | None, message: str = "Failed to communicate with scheduler during heartbeat."):
    exc_info = (type(error), error, None) if error is not None else None
    return logging.LogRecord("distributed.worker", logging.ERROR, __file__, 1, message, (), exc_info)


@pytest.mark.parametrize("status", [Status.closing, Status.closing_gracefully, Status.closed, Status.failed])
def test_a_comm_error_logged_while_the_worker_closes_is_dropped(status):
    """The flake of 2026-12-24: a heartbeat in flight when the closing worker's pool closed."""
    closing = ClosingCommFilter(SimpleNamespace(status=status))
    assert not closing.filter(_record(CommClosedError("ConnectionPool closing.")))
    assert not closing.filter(_record(ConnectionResetError("reset by peer")))


def test_a_running_worker_keeps_its_comm_errors_and_a_closing_one_its_other_errors():
    running = ClosingCommFilter(SimpleNamespace(status=Status.running))
    assert running.filter(_record(CommClosedError("ConnectionPool closing.")))
    closing = ClosingCommFilter(SimpleNamespace(status=Status.closing))
    assert closing.filter(_record(RuntimeError("a plugin's teardown failed"), "Plugin teardown failed"))
    assert closing.filter(_record(None, "no exception attached"))


def test_the_sweeps_local_workers_start_with_the_filter_installed(tmp_path):
    """The engine's own cluster settings, on a real local cluster with a worker process."""
    import dask
    from distributed import Client, LocalCluster

    def installed(dask_worker):
        return {name: [type(f).__name__ for f in logging.getLogger(name).filters
                       if getattr(f, "worker", None) is dask_worker] for name in WORKER_LOGGERS}

    with dask.config.set(CLUSTER_SETTINGS):
        with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0",
                          local_directory=str(tmp_path)) as cluster, Client(cluster) as client:
            (per_logger,) = client.run(installed).values()
    assert per_logger == {name: ["ClosingCommFilter"] for name in WORKER_LOGGERS}
