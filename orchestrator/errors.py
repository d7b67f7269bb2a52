"""The one line between bad input and a defect.

:class:`InputError` is bad input from the user (a file, an option, a value):
the command exits 2 with a message naming it.  Every other exception is a
defect of this program (or of an FMU), never the user's input: exit 1,
"internal error", with the traceback.  :class:`SimulationFailed` and
:class:`WriteFailed` end a command with exit 1 and a message.  They live here,
in a module that imports nothing, so that the command line can catch them
without loading numpy.
"""
from __future__ import annotations

import errno

from typing import Any


class InputError(ValueError):
    """Bad input from the user: the message names the item and where it is (exit 2)."""


class SimulationFailed(RuntimeError):
    """The run stopped early; ``result`` (an :class:`~orchestrator.execution.RunResult`) holds every
    completed step and the metadata."""

    def __init__(self, message: str, result: Any) -> None:
        super().__init__(message)
        self.result = result


class VariantsFailed(RuntimeError):
    """A compare in which some variants did not complete (exit 1): the others ran all the same.
    ``results``: the completed ones (:class:`~orchestrator.execution.RunResult` by variant); ``failed``:
    why each other one did not (its message, or "not started: ...")."""

    def __init__(self, results: dict, failed: dict) -> None:
        super().__init__(f"compare: {len(failed)} of {len(results) + len(failed)} variants did not complete: "
                         + "; ".join(f"{name}: {why}" for name, why in failed.items()))
        self.results = results
        self.failed = failed


#: Errors of a file system that cannot take more (not defects): exit 1 with one line naming the file.
WRITE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EFBIG}


class WriteFailed(Exception):
    """An observer could not write its file (disk full, quota, read-only): the run stops there."""

    def __init__(self, path: Any, error: OSError) -> None:
        super().__init__(f"cannot write {path}: {error.strerror or error}")
        self.path, self.error = path, error
