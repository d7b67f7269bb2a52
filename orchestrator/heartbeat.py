"""The child's heartbeat: where a run is, for a supervising parent (:mod:`orchestrator.supervisor`).

A small memory-mapped file holds the completed steps, the time of the last
completed step, and the component and FMI call in progress as one integer
(:func:`activity`), written by the step loop with single stores; the exit code
the command finished with (:meth:`Heartbeat.finish`: a child that ends without
it did not finish, whatever its exit status); and a JSON header with the run's
components, metadata and partial results file, written at the start of each run.
Without supervision it is plain memory.
"""
from __future__ import annotations

import json
import mmap
import os
import struct
from pathlib import Path
from typing import Optional, Sequence

HEARTBEAT_ENV = "ASMC_COSIM_HEARTBEAT"
SIZE = 1 << 16
HEADER_AT = 64
#: FMI call codes in the heartbeat.
CALLS = {0: "no FMI call", 1: "fmi2GetReal", 2: "fmi2SetReal", 3: "fmi2DoStep", 4: "initialisation", 5: "termination",
         6: "the work after the run (metrics, figures)", 7: "the teardown (fmi2Terminate where due, fmi2FreeInstance)"}
GET, SET, DO_STEP, INIT, TERMINATE, AFTER_RUN, FREE = 1, 2, 3, 4, 5, 6, 7

#: The statuses of a run that ended as it should: at its stop time, or where an FMU ended the simulation.
FINISHED = ("completed", "terminated")


def activity(component: int, call: int) -> int:
    """One integer for (component index, call code): the loops store it with a single write."""
    return (component + 1) * 8 + call


class Heartbeat:
    """The child's side: ``steps`` = [steps completed], ``where`` = [activity], with activity =
    :func:`activity` (component, call), ``time`` = [time of the last completed step], each a
    one-item memoryview (an item store costs half of a numpy array's; the step loop writes them at
    every call and step).  Without supervision it is plain memory."""

    def __init__(self, path: Optional[str] = None) -> None:
        self.path = path
        if path:
            fd = os.open(path, os.O_RDWR)
            try:
                self._map = mmap.mmap(fd, SIZE)
            finally:
                os.close(fd)
            buffer = self._map
        else:
            self._map = None
            buffer = bytearray(SIZE)
        whole = memoryview(buffer)
        self.steps = whole[0:8].cast("q")
        self.where = whole[8:16].cast("q")
        self.time = whole[16:24].cast("d")
        self._finished = whole[24:32].cast("q")  # the command's exit code + 1; 0 while it has not finished
        self._buffer = buffer
        self._header: dict = {}

    def note(self, **context) -> None:
        """What the command is doing beyond one run (a serial sweep: its folder and the case in progress),
        kept in the header through every later :meth:`begin`, for the supervisor's crash report."""
        self._header.update(context)
        self._write_header()

    def finish(self, exit_code: int) -> None:
        """The command is done and its process exits with ``exit_code`` now (supervisor.py checks both)."""
        self._finished[0] = exit_code + 1

    def begin(self, components: Sequence[str], metadata: dict, results: Optional[str]) -> None:
        """At the start of a run: its components, metadata and partial results file."""
        self._header.update(components=list(components), metadata=metadata, results=results)
        self._write_header()
        self.steps[0], self.where[0], self.time[0] = 0, activity(-1, INIT), float("nan")

    def _write_header(self) -> None:
        header = json.dumps(self._header, default=str).encode()
        if len(header) > SIZE - HEADER_AT - 8:  # a cut header is no JSON: the supervisor would read nothing
            header = json.dumps({k: v for k, v in self._header.items() if k != "metadata"}, default=str).encode()
            if len(header) > SIZE - HEADER_AT - 8:
                header = b"{}"
        self._buffer[HEADER_AT:HEADER_AT + 8] = (0).to_bytes(8, "little")  # a reader never sees half a header
        self._buffer[HEADER_AT + 8:HEADER_AT + 8 + len(header)] = header
        self._buffer[HEADER_AT:HEADER_AT + 8] = len(header).to_bytes(8, "little")


_CURRENT: list[Heartbeat] = []


def heartbeat() -> Heartbeat:
    """This process's heartbeat: the supervisor's file when supervised, plain memory otherwise."""
    if not _CURRENT:
        _CURRENT.append(Heartbeat(os.environ.get(HEARTBEAT_ENV)))
    return _CURRENT[0]


def read_heartbeat(path: Path) -> dict:
    data = Path(path).read_bytes()
    steps, where, last_time, finished = struct.unpack_from("=qqdq", data)  # native order, as the memoryviews
    length = int.from_bytes(data[HEADER_AT:HEADER_AT + 8], "little")
    header = json.loads(data[HEADER_AT + 8:HEADER_AT + 8 + length]) if length else {}
    return {"steps": steps, "component": where // 8 - 1, "call": where % 8,
            "last_time": last_time, "finished_with": finished - 1 if finished else None, **header}
