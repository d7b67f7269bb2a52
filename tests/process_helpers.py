"""Processes and temporary folders a CLI test must not leave behind."""
import time
from pathlib import Path


def tagged_processes(tag: str) -> list[int]:
    """PIDs of live processes whose environment carries ``tag`` (the CLI, its child, anything they started)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            if tag.encode() in (entry / "environ").read_bytes():
                status = (entry / "status").read_text()
                if "State:\tZ" not in status:
                    found.append(int(entry.name))
        except OSError:
            continue
    return found


def assert_nothing_left(scratch: Path, tag: str) -> None:
    """No process tagged ``tag`` alive (after 10 s for a killed child to be reaped) and ``scratch`` empty."""
    deadline = time.monotonic() + 10
    while tagged_processes(tag) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert tagged_processes(tag) == [], "a process was left behind"
    assert sorted(p.name for p in scratch.iterdir()) == [], "a temporary folder was left behind"
