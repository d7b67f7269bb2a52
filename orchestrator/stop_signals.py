"""Ctrl-C, SIGTERM and SIGHUP: how a command and a run stop when asked.

Outside a run (loading, writing metrics, drawing figures, between the variants
of ``compare``) a stop signal raises :class:`StopRequested` at once, and the
command ends as "interrupted", exit 1.  Inside a run the first one only asks the
step loop to stop at the next step boundary, so every file holds whole steps
(:class:`StopAtStepBoundary`); a second one interrupts at once.  Both name the
signal that was received.  Work that must not stop half-way (instantiating
and freeing FMU instances, finishing the files of a crashed run) runs in
:func:`deferred`: a stop signal takes effect when it ends.  So does an import
(up to :data:`MAX_IMPORT_WAIT_S`): one cut half-way breaks its module, or, a C
extension's, the process.

The handlers are installed whatever disposition the process inherited: a
background job of a shell starts with SIGINT ignored, and a run that ignored
``kill -INT`` only while drawing figures, or was reported as a crash when the
default handler ended it, would describe the same request three ways.
"""
from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import time
from typing import Iterator

#: The signals that ask a command to stop, and how a message names each.
STOP_SIGNALS = {signal.SIGINT: "Ctrl-C", signal.SIGTERM: "SIGTERM", signal.SIGHUP: "SIGHUP"}

_last_received = ""
_last_signum = 0


class StopRequested(BaseException):
    """What a stop signal raises.  Not a KeyboardInterrupt on purpose: CPython takes a KeyboardInterrupt
    raised inside ``eval()`` or ``exec()`` of a string (a namedtuple or dataclass being made during a lazy
    import) as never handled, and ends the process by SIGINT after it exited cleanly (measured: exit -2
    after the "interrupted" message, 1 run in 20)."""


#: What an ``except`` for a stop takes: ours, and a KeyboardInterrupt from Python's own handler (an API
#: caller's process, or a signal before our handlers were up).
INTERRUPTS = (StopRequested, KeyboardInterrupt)


def signal_name(signum: int) -> str:
    return STOP_SIGNALS.get(signum, f"signal {signum}")


def last_received() -> str:
    """The name of the last stop signal this process received ("" if none)."""
    return _last_received


def _note(signum: int) -> str:
    global _last_received, _last_signum
    _last_received, _last_signum = signal_name(signum), signum
    return _last_received


#: The longest a stop waits for an import to finish [s]: an import that hangs is interrupted all the same.
MAX_IMPORT_WAIT_S = 5.0
_waiting_since = None  # when a stop began to wait for an import (None: none waits)


def _interrupt(signum, frame) -> None:
    global _waiting_since
    _note(signum)
    now = time.monotonic()
    if _importing(frame) and (_waiting_since is None or now - _waiting_since < MAX_IMPORT_WAIT_S):
        _waiting_since = _waiting_since or now
        # An import cut half-way breaks the module for the rest of the process, and a C extension's
        # initialisation cut so fails ("ImportError: initialization failed": matplotlib's ft2font, seen
        # when a compare was stopped as a variant began its figures) or ends the process ("Fatal Python
        # error: PyThreadState_Get"): the stop is taken once the import is done.
        if _resend_later(signum):
            return
    _waiting_since = None
    raise StopRequested


def _importing(frame) -> bool:
    """Whether ``frame`` or a caller of it runs the import system."""
    while frame is not None:
        if frame.f_code.co_filename.startswith("<frozen importlib"):
            return True
        frame = frame.f_back
    return False


def _resend_later(signum: int) -> bool:
    """Send ``signum`` to this process again, from a thread, :data:`RESEND_DELAY_S` from now: by then the
    code that could not be stopped has, most likely, returned, and the handler in force raises in the
    command's own code (or defers again).  False where no thread can be started (interpreter shutdown)."""
    pid = os.getpid()

    def resend() -> None:
        time.sleep(RESEND_DELAY_S)
        os.kill(pid, signum)
    try:
        threading.Thread(target=resend, name="stop-signal-resend", daemon=True).start()
        return True
    except RuntimeError:
        return False


class _RaiseAgainOutside:
    """A :class:`StopRequested` raised where Python cannot pass an exception on (a weakref callback, a
    ``__del__``, a garbage-collector callback, e.g. the import system's module-lock callback) is only
    printed as "Exception ignored in ..." and the command goes on as if no signal had come (seen in CI:
    SIGTERM during a ``compare``).  This unraisable hook takes such a stop instead and sends the signal
    again, from a thread, :data:`RESEND_DELAY_S` later: by then the callback has returned, and the handler
    in force raises in the command's own code.  Nothing else is touched: not a profiler or tracer in use,
    not the finalizers that run after this one in the same collection."""

    def __init__(self, previous_hook) -> None:
        self.previous_hook = previous_hook

    def __call__(self, unraisable) -> None:
        if not isinstance(unraisable.exc_value, StopRequested) or not _last_signum:
            self.previous_hook(unraisable)
            return
        if not _resend_later(_last_signum):  # no new thread at interpreter shutdown: say so at least
            self.previous_hook(unraisable)


#: How long after a stop was swallowed by a callback its signal is sent again [s].
RESEND_DELAY_S = 0.02


def interrupt_on_stop_signals() -> None:
    """For a whole command (main thread only): every stop signal raises :class:`StopRequested`, also one
    received inside a callback that cannot raise (:class:`_RaiseAgainOutside`); none has been received
    yet (:func:`last_received`)."""
    global _last_received
    _last_received = ""
    if threading.current_thread() is threading.main_thread():
        if not isinstance(sys.unraisablehook, _RaiseAgainOutside):
            sys.unraisablehook = _RaiseAgainOutside(sys.unraisablehook)
        for signum in STOP_SIGNALS:
            signal.signal(signum, _interrupt)


def current_stop_handlers() -> tuple:
    """The stop signals' handlers and the unraisable hook, as :func:`interrupt_on_stop_signals` finds
    them: for :func:`restore_stop_handlers`."""
    return {signum: signal.getsignal(signum) for signum in STOP_SIGNALS}, sys.unraisablehook


def restore_stop_handlers(saved: tuple) -> None:
    """Put back what :func:`current_stop_handlers` returned (a command run inside a caller's process
    leaves it the caller's handlers)."""
    handlers, hook = saved
    if threading.current_thread() is threading.main_thread():
        for signum, handler in handlers.items():
            if handler is not None:  # None: a handler installed from C, which Python cannot put back
                signal.signal(signum, handler)
    sys.unraisablehook = hook


def ignore_stop_signals() -> None:
    """When the program is about to exit: nothing left to stop, and its exit must not be interrupted."""
    if threading.current_thread() is threading.main_thread():
        signal.pthread_sigmask(signal.SIG_BLOCK, list(STOP_SIGNALS))  # at once, for all three
        for signum in STOP_SIGNALS:
            signal.signal(signum, signal.SIG_IGN)


def block_stop_signals() -> None:
    """In a child about to start (preexec_fn): stop signals wait until its handlers are up
    (:func:`unblock_stop_signals`), so one passed on while Python starts is not a traceback."""
    signal.pthread_sigmask(signal.SIG_BLOCK, list(STOP_SIGNALS))


def unblock_stop_signals() -> None:
    """After :func:`interrupt_on_stop_signals`: a stop signal that came while blocked is handled now."""
    signal.pthread_sigmask(signal.SIG_UNBLOCK, list(STOP_SIGNALS))


class StopAtStepBoundary:
    """During a run, the first stop signal sets ``flag`` (the loop stops at the next step boundary;
    ``received`` names it); a second one interrupts at once.  Once the run stops, it finishes its files
    (:meth:`finish`): from then on a signal is only noted, and :meth:`restore` puts back the handlers."""

    def __init__(self) -> None:
        self.flag = False
        self.received = ""
        #: A second signal raised StopRequested.  Python FMUs run in this interpreter, so it may have been
        #: raised inside one of their calls and come back as that FMU's fmi2Fatal instead.
        self.raised = False
        #: The run is stopping or finishing its files: every signal is only noted (raising would cut them).
        self.finishing = False
        #: A signal noted while the files were finished, after the run took its status: see :meth:`restore`.
        self.late = False
        self._status_taken = False
        self._previous: dict = {}
        if threading.current_thread() is threading.main_thread():
            for signum in STOP_SIGNALS:
                self._previous[signum] = signal.signal(signum, self._handler)

    def _handler(self, signum, frame) -> None:
        if self.flag and not self.finishing:
            _note(signum)
            self.raised = True
            self.finishing = True  # the run stops now and finishes its files: a third signal cannot cut them
            raise StopRequested
        if not self.flag:
            self.received = _note(signum)
        self.flag = True
        self.late = self.late or self._status_taken

    def finish(self) -> None:
        """The loop stops, then the run writes its last rows, closes its files and writes its metadata: from
        here on a stop signal only sets ``flag`` (a StopRequested raised there left ``results.csv.part``
        and no metadata)."""
        self.finishing = True

    def status_taken(self) -> None:
        """The run's status is set (what the metadata will say): a signal from now on is ``late``."""
        self._status_taken = True

    def restore(self) -> None:
        """Put back the handlers.  Blocked meanwhile, a signal that comes while they are swapped is neither
        lost nor half handled: it reaches the handler put back, once they are all back."""
        if not self._previous:
            return
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, list(STOP_SIGNALS))
        try:
            for signum, previous in self._previous.items():
                signal.signal(signum, previous)
            self._previous = {}
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """Stop signals received in the block take effect when it ends, as if they came then.

    An instance half freed (terminated, its callbacks released, fmi2FreeInstance not yet called) or
    half instantiated would be left to corrupt the process later; so would a crash report half written."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []
    # Blocked while the handlers are swapped: a signal in between would leave some swapped and never restored
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, list(STOP_SIGNALS))
    try:
        previous = {signum: signal.signal(signum, lambda signum, frame: pending.append(signum))
                    for signum in STOP_SIGNALS}
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler if handler is not None else signal.SIG_DFL)
        for signum in dict.fromkeys(pending):
            signal.raise_signal(signum)  # to the handler in force now (a run's, the command's, the caller's)
