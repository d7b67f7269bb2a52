"""A results folder describes exactly one run.

While a run writes into a folder it holds an exclusive lock on the folder
(``fcntl.flock`` on ``.asmc-cosim.lock``, released by the kernel if the
process dies), so a second run into the same folder is refused, naming the
holder.  Before writing, the files an earlier run of ours left there (by
name: :data:`RUN_FILES`) are removed, and the user is told which; files we do
not write are never touched.
"""
from __future__ import annotations

import fcntl
import json
import os
import sys
from pathlib import Path
from typing import Iterable, Optional

from .errors import InputError
from .observers import folder_problem

#: What a run of ours writes into its folder, and what a compare writes at its top (variant folders below).
RUN_FILES = ("results.csv", "results.csv.part", "results.parquet", "results.parquet.part", "texts.csv",
             "texts.csv.part", "metadata.json", "metrics.json", "figure.png", "figure.svg", "comparison.png",
             "comparison.svg")
LOCK_NAME = ".asmc-cosim.lock"


class ResultsFolderError(InputError):
    """The folder cannot hold this run (busy with another run, or not a folder we can write)."""


#: The folders this process has locked (and so may have written into): an interrupted command names its
#: --out folder as holding its files only when it is one of them.
LOCKED_BY_THIS_PROCESS: set[Path] = set()


class ResultsFolder:
    """``with ResultsFolder(path):`` the folder, locked, and cleared of an earlier run's or compare's files
    (variant folders included, except those named in ``keep``)."""

    def __init__(self, path: Path | str, keep: Iterable[str] = (), quiet: bool = False) -> None:
        self.path = Path(path)
        self.keep = tuple(keep)
        self.quiet = quiet
        self._fd: Optional[int] = None

    def __enter__(self) -> "ResultsFolder":
        self.acquire()
        earlier = self.earlier_variants()  # read before clear() removes the earlier compare's metrics.json
        self.clear()
        self.clear_subfolders([name for name in earlier if name not in self.keep])
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    def acquire(self) -> None:
        """Create the folder and take its lock; ResultsFolderError if another run holds it, or if it holds
        files of ours by name that no run of ours wrote (they are the user's: refused, never removed)."""
        if self.path.exists() and not self.path.is_dir():
            raise ResultsFolderError(f"--out {self.path}: exists and is not a folder")
        foreign = [name for name in RUN_FILES if (self.path / name).exists()] if not is_ours(self.path) else []
        if foreign:
            raise ResultsFolderError(f"--out {self.path}: holds {', '.join(foreign)} not written by asmc-cosim; "
                                     "choose another folder (nothing was changed)")
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as err:
            raise ResultsFolderError(f"--out {self.path}: cannot write there ({err.strerror})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "another process"
            os.close(fd)
            raise ResultsFolderError(f"--out {self.path}: another run is writing there ({holder}); wait for it or "
                                     "choose another folder") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()}\n".encode(), 0)
        self._fd = fd
        LOCKED_BY_THIS_PROCESS.add(self.path.resolve())

    def clear(self) -> list[str]:
        """Remove the files an earlier run left (only ours, by name); say which on stderr."""
        removed = []
        for name in RUN_FILES:
            target = self.path / name
            if target.is_file() or target.is_symlink():
                target.unlink()
                removed.append(name)
            for partial in self.path.glob(f".{name}.*.tmp"):  # a write cut by a kill (observers.replacing)
                partial.unlink()
                removed.append(partial.name)
        if removed and not self.quiet:
            print(f"asmc-cosim: cleared an earlier run's files in {self.path}/: {', '.join(removed)}", file=sys.stderr)
        return removed

    def earlier_variants(self) -> list[str]:
        """The variant folders an earlier compare into this folder wrote: the keys of its metrics.json
        (a compare's holds one table per variant; a run's holds numbers)."""
        try:
            metrics = json.loads((self.path / "metrics.json").read_text())
        except (OSError, ValueError, UnicodeDecodeError):
            return []
        if not isinstance(metrics, dict) or not all(v is None or isinstance(v, dict) for v in metrics.values()):
            return []
        return [name for name in metrics if isinstance(name, str) and "/" not in name and name not in ("", ".", "..")
                and (self.path / name).is_dir()]

    def clear_subfolders(self, names: Iterable[str]) -> list[str]:
        """The variant folders ``names`` of an earlier compare, when a run of ours wrote them; nothing else:
        other folders below --out (the user's, or other runs') are never touched."""
        gone = []
        for sub in sorted(self.path / name for name in names):
            if not is_ours(sub):
                continue  # not a run folder of ours: never touched
            with ResultsFolder(sub, quiet=True) as old:
                removed = old.clear()
            try:
                (sub / LOCK_NAME).unlink()
                sub.rmdir()
            except OSError:
                pass  # other files are the user's: the folder stays
            gone.append(f"{sub.name}/ ({', '.join(removed)})")
        if gone and not self.quiet:
            print(f"asmc-cosim: cleared an earlier compare's variant folders in {self.path}/: {'; '.join(gone)}",
                  file=sys.stderr)
        return gone

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor releases the lock
            self._fd = None


def is_ours(folder: Path) -> bool:
    """A folder a run of ours wrote: it has our lock file, or a metadata.json naming asmc-cosim's version."""
    if (folder / LOCK_NAME).is_file():
        return True
    try:
        meta = json.loads((folder / "metadata.json").read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return False
    return isinstance(meta, dict) and isinstance(meta.get("versions"), dict) and "asmc-cosim" in meta["versions"]


def check_available(path: Path | str) -> None:
    """Refuse now (exit 2) a folder another run is writing; nothing is created or changed."""
    folder = Path(path)
    lock = folder / LOCK_NAME
    problem = folder_problem(folder)
    if problem:
        raise ResultsFolderError(f"--out {folder}: cannot write there: {problem}")
    if not lock.exists():
        return
    fd = os.open(lock, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "another process"
        raise ResultsFolderError(f"--out {folder}: another run is writing there ({holder}); wait for it or "
                                 "choose another folder") from None
    finally:
        os.close(fd)
