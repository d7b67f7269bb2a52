"""Dask worker preload: a local worker closing quietly.

A worker being closed (the sweep was interrupted, or it finished) closes
its connection pool while a heartbeat to the scheduler may still be in
flight; Dask then logs that heartbeat's ``CommClosedError`` at ERROR level
from the worker process, straight onto the sweep's stderr, after which
our own one-line message no longer reads as the last word.  Communication
errors logged while the worker is already closing are shutdown, not
failures; everything else the worker logs is kept.
"""
from __future__ import annotations

import logging

# Dask's loggers in a worker process whose communication failures a closing worker reports
WORKER_LOGGERS = ("distributed.worker", "distributed.core", "distributed.comm")


class ClosingCommFilter(logging.Filter):
    """Drops records that carry an ``OSError`` (Dask's ``CommClosedError`` is one) logged while ``worker`` closes."""

    def __init__(self, worker) -> None:
        super().__init__()
        self.worker = worker

    def filter(self, record: logging.LogRecord) -> bool:
        error = record.exc_info[1] if record.exc_info else None
        return not (isinstance(error, OSError) and _closing(self.worker))


def _closing(worker) -> bool:
    from distributed.core import Status
    return worker.status in (Status.closing, Status.closing_gracefully, Status.closed, Status.failed)


def dask_setup(worker) -> None:
    """Dask's preload hook: called in each worker process as the worker starts."""
    for name in WORKER_LOGGERS:
        logging.getLogger(name).addFilter(ClosingCommFilter(worker))
