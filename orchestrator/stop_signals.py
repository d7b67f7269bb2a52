"""Ctrl-C, SIGTERM and SIGHUP: how a command and a run stop when asked.

Outside a run (loading, writing metrics, drawing figures, between the variants
of ``compare``) a stop signal raises :class:`KeyboardInterrupt` at once, and the
command ends as "interrupted", exit 1.  Inside a run the first one only asks the
step loop to stop at the next step boundary, so every file holds whole steps
(:class:`StopAtStepBoundary`); a second one interrupts at once.  Both name the
signal that was received.  Work that must not stop half-way (instantiating
and freeing FMU instances, finishing the files of a crashed run) runs in
:func:`deferred`: a stop signal takes effect when it ends.

The handlers are installed whatever disposition the process inherited: a
background job of a shell starts with SIGINT ignored, and a run that ignored
``kill -INT`` only while drawing figures, or was reported as a crash when the
default handler ended it, would describe the same request three ways.
"""
from __future__ import annotations

import contextlib
import signal
import threading
from typing import Iterator

#: The signals that ask a command to stop, and how a message names each.
STOP_SIGNALS = {signal.SIGINT: "Ctrl-C", signal.SIGTERM: "SIGTERM", signal.SIGHUP: "SIGHUP"}

_last_received = ""


def signal_name(signum: int) -> str:
    return STOP_SIGNALS.get(signum, f"signal {signum}")


def last_received() -> str:
    """The name of the last stop signal this process received ("" if none)."""
    return _last_received


def _note(signum: int) -> str:
    global _last_received
    _last_received = signal_name(signum)
    return _last_received


def _interrupt(signum, frame) -> None:
    _note(signum)
    raise KeyboardInterrupt


def interrupt_on_stop_signals() -> None:
    """For a whole command (main thread only): every stop signal raises KeyboardInterrupt."""
    if threading.current_thread() is threading.main_thread():
        for signum in STOP_SIGNALS:
            signal.signal(signum, _interrupt)


class StopAtStepBoundary:
    """During a run, the first stop signal sets ``flag`` (the loop stops at the next step boundary;
    ``received`` names it); a second one interrupts at once.  :meth:`restore` puts back the handlers."""

    def __init__(self) -> None:
        self.flag = False
        self.received = ""
        self._previous: dict = {}
        if threading.current_thread() is threading.main_thread():
            for signum in STOP_SIGNALS:
                self._previous[signum] = signal.signal(signum, self._handler)

    def _handler(self, signum, frame) -> None:
        if self.flag:
            _note(signum)
            raise KeyboardInterrupt
        self.flag = True
        self.received = _note(signum)

    def restore(self) -> None:
        for signum, previous in self._previous.items():
            signal.signal(signum, previous)
        self._previous = {}


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """Stop signals received in the block take effect when it ends, as if they came then.

    An instance half freed (terminated, its callbacks released, fmi2FreeInstance not yet called) or
    half instantiated would be left to corrupt the process later; so would a crash report half written."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []
    previous = {signum: signal.signal(signum, lambda signum, frame: pending.append(signum)) for signum in STOP_SIGNALS}
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler if handler is not None else signal.SIG_DFL)
        for signum in dict.fromkeys(pending):
            signal.raise_signal(signum)  # to the handler in force now (a run's, the command's, the caller's)
