"""Figures drawn in a process of their own, started before the run it draws.

matplotlib's import takes about 0.4 s, a third of what a run's figure costs.  A run simulates on one
core; a :class:`FigureProcess` started as the run starts imports matplotlib on another one meanwhile,
then draws what it is sent.  The functions it runs are those of :mod:`.plots` named in
:data:`DRAWING`; their arguments go to it and their results (or the exception they raised, an
``OSError`` naming the file that could not be written, say) come back by pickle over its standard
input and output.  It ignores Ctrl-C (the command decides what an interrupt ends); the command ends it
when the run's figures are drawn or the run has failed, and it dies with the command however that ends
(the death signal), or at the end of its input.

Where drawing here would gain nothing it is not used: one core only; matplotlib already imported in
this process; or :data:`IN_PROCESS_ENV` set, which the parallel ``compare`` sets for its variants' runs,
whose cores are all busy with the other variants.  If the process dies, the figure is drawn here.
"""
from __future__ import annotations

import os
import pickle
import signal
import subprocess
import sys
from typing import Any, Optional

#: The drawing functions of :mod:`.plots` a figure process runs.
DRAWING = ("run_figures", "comparison_figure")
#: Set (to anything but "" or "0") in a command's environment: its figures are drawn in its own process.
IN_PROCESS_ENV = "ASMC_COSIM_FIGURES_IN_PROCESS"


def worth_a_process() -> bool:
    """Whether a figure process would draw sooner than this process (see the module's docstring)."""
    return ((os.cpu_count() or 1) > 1 and "matplotlib.pyplot" not in sys.modules
            and os.environ.get(IN_PROCESS_ENV, "") in ("", "0"))


def draw_here(name: str, *args: Any, **kwargs: Any) -> Any:
    """``plots.<name>(*args, **kwargs)`` in this process: where no figure process is worth it, or it died."""
    if name not in DRAWING:
        raise ValueError(f"{name!r} is not one of {', '.join(DRAWING)}")
    from . import plots
    return getattr(plots, name)(*args, **kwargs)


class FigureProcess:
    """A process that imports matplotlib from the moment it is made, then runs :data:`DRAWING` calls."""

    def __init__(self) -> None:
        from ..supervisor import set_death_signal
        self._child: Optional[subprocess.Popen] = subprocess.Popen(
            [sys.executable, "-m", __name__], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            preexec_fn=set_death_signal)  # and gone with the command, however it ends

    def call(self, name: str, *args: Any, **kwargs: Any) -> Any:
        """``plots.<name>(*args, **kwargs)`` run in the process; its exception is raised here.  If the
        process is gone (or dies in the call), the call is made in this process instead."""
        if name not in DRAWING:
            raise ValueError(f"{name!r} is not one of {', '.join(DRAWING)}")
        outcome = self._send(name, args, kwargs)
        if outcome is None:
            return draw_here(name, *args, **kwargs)
        kind, value = outcome
        if kind == "raised":
            raise value
        return value

    def _send(self, name: str, args: tuple, kwargs: dict) -> Optional[tuple[str, Any]]:
        if self._child is None:
            return None
        try:
            pickle.dump((name, args, kwargs), self._child.stdin, protocol=pickle.HIGHEST_PROTOCOL)
            self._child.stdin.flush()
            return pickle.load(self._child.stdout)
        except (OSError, EOFError, pickle.UnpicklingError):  # it died: the figure is drawn here
            self.close()
            return None

    def close(self) -> None:
        """End the process.  Between calls it has nothing left to do (each figure is written whole or not at
        all), so it is killed: a run that failed does not wait for an import it no longer needs."""
        child, self._child = self._child, None
        if child is None:
            return
        child.kill()
        child.wait()
        for stream in (child.stdin, child.stdout):
            try:
                stream.close()
            except OSError:
                pass

    def __enter__(self) -> "FigureProcess":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _serve() -> None:
    """The process's side: import matplotlib, then answer calls until end of input."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the command decides what an interrupt ends, and ends us
    requests, answers = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr  # whatever a drawing prints must not corrupt the answers
    from . import plots
    plots.pyplot()
    while True:
        try:
            name, args, kwargs = pickle.load(requests)
        except EOFError:
            return
        try:
            answer = ("returned", getattr(plots, name)(*args, **kwargs) if name in DRAWING else None)
        except Exception as err:  # sent back and raised there, as if the drawing had been made there
            answer = ("raised", err)
        try:
            data = pickle.dumps(answer, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as err:  # an exception that cannot be pickled: its text, at least
            data = pickle.dumps(("raised", RuntimeError(f"{type(answer[1]).__name__}: {answer[1]} ({err})")))
        try:
            answers.write(data)
            answers.flush()
        except BrokenPipeError:  # the command has gone
            return


if __name__ == "__main__":
    _serve()
