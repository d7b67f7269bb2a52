"""Result sinks (observers): they receive blocks of completed steps as the run goes.

Every observer gets ``start(columns, metadata)``, then ``rows(block)`` with a
2-D float array whose first column is time and whose other columns follow
``columns``, and finally ``finish(metadata)``, even when the run fails (the
rows received so far are every completed step).
"""
from __future__ import annotations

import contextlib
import csv
import json
import math
import io
import os
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np

from .errors import WriteFailed
from .fmi import KINDS


#: The kinds a block carries as bits, not as floats: 64-bit integers, which a double cannot hold exactly
#: above 2**53.  ``metadata["column_types"]`` names each column that is not a Real.
BIT_KINDS = {name: kind.dtype for name, kind in KINDS.items() if kind.dtype is not None and not kind.exact_in_float64}


def bit_columns(columns: Sequence[str], metadata: dict) -> dict[int, type]:
    """Block column (time is 0) -> integer type, for each column of ``columns`` held as bits (:data:`BIT_KINDS`)."""
    types = metadata.get("column_types") or {}
    return {i + 1: BIT_KINDS[types[name]] for i, name in enumerate(columns) if types.get(name) in BIT_KINDS}


def block_columns(block: np.ndarray, bits: dict[int, type]) -> list[np.ndarray]:
    """Each column of ``block`` as its values: floats, and the exact integers of the columns held as bits."""
    return [block[:, i].copy().view(bits[i]) if i in bits else block[:, i] for i in range(block.shape[1])]


class Observer:
    """A result sink.  Every column of a block is a float, except a 64-bit integer column (``metadata
    ["column_types"]`` says Int64, UInt64 or "Enumeration (Int64)"), which holds its integer's bits:
    :func:`block_columns` gives the values."""

    def start(self, columns: Sequence[str], metadata: dict) -> None:
        """Called once before the first row; ``columns`` excludes time."""

    def rows(self, block: np.ndarray) -> None:
        """A block of completed steps: column 0 is time [s]."""

    def finish(self, metadata: dict) -> None:
        """Called once at the end of the run, completed or not."""


class Observers:
    """The run's observers as one: each block goes to every one, and ``rows_written`` and ``last_time``
    count only the blocks every one of them took (what the files hold).  An ``OSError`` of any becomes
    :class:`WriteFailed` naming its file."""

    def __init__(self, observers: Sequence[Observer]) -> None:
        self.observers = list(observers)
        self.rows_written, self.last_time = 0, None

    def _each(self, method: str, *args) -> None:
        for observer in self.observers:
            try:
                getattr(observer, method)(*args)
            except OSError as err:
                raise WriteFailed(getattr(observer, "path", err.filename), err) from None

    def start(self, columns: Sequence[str], metadata: dict) -> None:
        self._each("start", columns, metadata)

    def rows(self, block: np.ndarray) -> None:
        self._each("rows", block)
        self.rows_written += len(block)
        self.last_time = float(block[-1, 0])

    def finish(self, metadata: dict) -> None:
        """Every observer's finish, even after one failed; the first failure is raised at the end."""
        failed = None
        for observer in self.observers:
            try:
                observer.finish(metadata)
            except OSError as err:
                failed = failed or WriteFailed(getattr(observer, "path", err.filename), err)
        if failed is not None:
            raise failed


class MetadataObserver(Observer):
    """Writes the run's ``metadata.json`` as the run finishes, after the results file (observers finish in
    order): the files and their description are whole together, before a stop signal may act again."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)

    def finish(self, metadata) -> None:
        write_json(self.path, metadata)


class MemoryObserver(Observer):
    """Keeps everything in memory; :meth:`arrays` gives time and one array per column."""

    def __init__(self) -> None:
        self.columns: list[str] = []
        self._blocks: list[np.ndarray] = []
        self._bits: dict[int, type] = {}

    def start(self, columns, metadata) -> None:
        self.columns = list(columns)
        self._blocks = []
        self._bits = bit_columns(columns, metadata)

    def rows(self, block) -> None:
        self._blocks.append(block.copy())

    def arrays(self) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Time and each column: floats, 64-bit integer columns as int64 or uint64 (exact)."""
        data = np.vstack(self._blocks) if self._blocks else np.empty((0, len(self.columns) + 1))
        values = block_columns(data, self._bits)
        return data[:, 0].copy(), {name: values[i + 1].copy() for i, name in enumerate(self.columns)}


class CsvObserver(Observer):
    """Streaming CSV in the FMI cross-check layout: ``"time"`` first, quoted variable names, 17 digits.

    While the run goes, rows go to ``<path>.part``, each block of steps in one
    ``os.write`` of whole lines.  A process killed during a write can leave a
    cut last line (Linux stops a write at a page boundary when the writer gets
    SIGKILL); :func:`read_csv` ignores such a line and
    :func:`drop_cut_line` removes it, so only complete steps are ever read.  When the run ends (completed, failed or
    interrupted) the file is renamed to ``path``; a killed run leaves the
    ``.part`` file, readable with :func:`read_csv`.
    """

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        self.partial_path = self.path.with_name(self.path.name + ".part")
        self._fd = None
        self._size = 0  # bytes of whole lines in the file

    def start(self, columns, metadata) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fd = os.open(self.partial_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._size = 0
        header = io.StringIO()
        csv.writer(header, quoting=csv.QUOTE_ALL, lineterminator="\n").writerow(["time", *columns])
        self._write(header.getvalue().encode())
        self._bits = bit_columns(columns, metadata)

    def rows(self, block) -> None:
        text = io.StringIO()
        if self._bits:  # 64-bit integers written exactly, as integers
            values = block_columns(block, self._bits)
            fmt = ",".join("%d" if i in self._bits else "%.17g" for i in range(len(values)))
            np.savetxt(text, np.rec.fromarrays(values), fmt=fmt)
        else:
            np.savetxt(text, block, fmt="%.17g", delimiter=",")
        self._write(text.getvalue().encode())

    def _write(self, data: bytes) -> None:
        """One write of whole lines (repeated only if the kernel writes less); a write that fails (disk
        full) is taken back to the last whole block, so the file holds whole steps only."""
        try:
            while data:
                data = data[os.write(self._fd, data):]
        except OSError:
            os.ftruncate(self._fd, self._size)
            os.lseek(self._fd, self._size, os.SEEK_SET)
            raise
        self._size = os.lseek(self._fd, 0, os.SEEK_CUR)

    def finish(self, metadata) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
            os.replace(self.partial_path, self.path)


class TextObserver(CsvObserver):
    """The recorded String and Binary outputs in a CSV of their own (``texts.csv`` beside the results file,
    whatever its format), one row per recorded row: every field quoted, the time as in results.csv, a String as
    it is (UTF-8), a Binary as hex digits.  The run fills :attr:`values` (one list of
    texts per row of the block it hands to :meth:`rows`)."""

    def __init__(self, path: Path | str, columns: Sequence[str]) -> None:
        super().__init__(path)
        self.text_columns = list(columns)
        self.values: list[Optional[list[str]]] = []

    def start(self, columns, metadata) -> None:
        super().start(self.text_columns, {})

    def rows(self, block) -> None:
        text = io.StringIO()
        writer = csv.writer(text, quoting=csv.QUOTE_ALL, lineterminator="\n")
        for i, t in enumerate(block[:, 0]):
            writer.writerow(["%.17g" % t, *self.values[i]])  # the time as results.csv writes it
        self._write(text.getvalue().encode())


def read_texts(path: Path | str) -> tuple[np.ndarray, dict[str, list[str]]]:
    """A texts.csv (:class:`TextObserver`): the time column and each text column as a list."""
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        rows = [line for line in reader if len(line) == len(header)]
    return (np.array([float(line[0]) for line in rows]),
            {name: [line[i] for line in rows] for i, name in enumerate(header) if i})


def require_pyarrow() -> None:
    """Exit 2 (MissingDependency) with the install command when the parquet extra is missing."""
    from .extras import require
    require("Parquet output (--parquet)", ["pyarrow"], "parquet")


class ParquetObserver(Observer):
    """Parquet for long runs (needs pyarrow: ``pip install 'asmc-cosim[parquet]'``); one row group per block.

    A Parquet file is readable only once its footer is written, so while the run goes the blocks go to
    ``<path>.part`` as an Arrow IPC stream (readable up to its last complete block, whatever cut it).
    When the run ends the stream becomes ``path``; after a crash :func:`finish_partial` makes ``path``
    from the blocks the stream holds.  An unreadable file never has the final name.
    """

    def __init__(self, path: Path | str) -> None:
        require_pyarrow()
        self.path = Path(path)
        self.partial_path = self.path.with_name(self.path.name + ".part")
        self._sink = self._writer = None
        self._size, self._broken = 0, False  # bytes of whole blocks in the stream; a write failed

    def start(self, columns, metadata) -> None:
        import pyarrow as pa
        self._names = ["time", *columns]
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._bits = bit_columns(columns, metadata)
        types = [pa.from_numpy_dtype(self._bits[i]) if i in self._bits else pa.float64() for i in range(len(self._names))]
        self._sink = pa.OSFile(str(self.partial_path), "wb")
        self._writer = pa.ipc.new_stream(self._sink, pa.schema(list(zip(self._names, types))))
        self._sink.flush()
        self._size, self._broken = self._sink.tell(), False

    def rows(self, block) -> None:
        import pyarrow as pa
        try:
            self._writer.write_batch(pa.record_batch(block_columns(block, self._bits), names=self._names))
            self._sink.flush()  # each block reaches the file as it comes (a crash loses at most the one in progress)
        except OSError:  # disk full: the stream is taken back to its last whole block
            self._broken = True
            os.truncate(self.partial_path, self._size)
            raise
        self._size = self._sink.tell()

    def finish(self, metadata) -> None:
        """Close the stream and make ``path`` from it; if that fails (disk full) the stream stays as
        ``.part``, readable, and the error is raised."""
        if self._writer is None:
            return
        try:
            if not self._broken:
                self._writer.close()
        finally:
            try:
                self._sink.close()
            except OSError:
                pass
            self._writer = self._sink = None
        if self._broken:
            os.truncate(self.partial_path, self._size)
        parquet_from_stream(self.partial_path, self.path)
        self.partial_path.unlink()


def parquet_from_stream(stream: Path, path: Path) -> int:
    """Write the complete blocks of an Arrow IPC stream (``results.parquet.part``) as the Parquet file
    ``path``, one row group per block, atomically; return the rows written.  A block cut short ends it."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    rows = 0
    with pa.OSFile(str(stream), "rb") as source, replacing(Path(path)) as partial:
        reader = pa.ipc.open_stream(source)
        with pq.ParquetWriter(str(partial), reader.schema) as writer:
            while True:
                try:
                    batch = reader.read_next_batch()
                except StopIteration:
                    break
                except (pa.ArrowInvalid, OSError):
                    break  # the block a kill cut short: not a complete step
                writer.write_table(pa.Table.from_batches([batch]))
                rows += batch.num_rows
    return rows


def read_results(path: Path | str) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Time and the columns of ``results.csv`` or ``results.parquet``."""
    path = Path(path)
    if path.suffix != ".parquet":
        return read_csv(path)
    import pyarrow.parquet as pq
    table = pq.read_table(path)
    return table["time"].to_numpy(), {n: table[n].to_numpy() for n in table.column_names if n != "time"}


def finish_partial(path: Path | str) -> None:
    """After a crash or kill, make the final results file from its ``.part`` (CSV: drop a line a kill
    cut short, then rename; Parquet: the complete blocks of the stream); nothing when there is none."""
    path = Path(path)
    partial = path.with_name(path.name + ".part")
    if not partial.exists():
        return
    if path.suffix == ".parquet":
        try:
            parquet_from_stream(partial, path)
        except Exception:
            return  # not even the stream's header was written: only the .part stays
        partial.unlink()
    else:
        drop_cut_line(partial)
        os.replace(partial, path)


def read_csv(path: Path | str) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Read a results CSV written by :class:`CsvObserver` (or its ``.part`` file): time and a dict of columns.

    A last line without its newline (a write cut by a kill) is not a complete step and is ignored."""
    with open(path, newline="") as f:
        header = next(csv.reader(f))
        body = f.read()
    body = body[:body.rfind("\n") + 1]
    data = np.loadtxt(io.StringIO(body), delimiter=",", ndmin=2) if body.strip() else np.empty((0, len(header)))
    return data[:, 0], {name: data[:, i] for i, name in enumerate(header) if i > 0}


def drop_cut_line(path: Path | str) -> int:
    """Truncate a results file after its last newline (a write cut by a kill); return the bytes removed."""
    with open(path, "r+b") as f:
        size = f.seek(0, os.SEEK_END)
        tail = min(size, 1 << 20)  # a cut is at most one block of rows long
        f.seek(size - tail)
        data = f.read(tail)
        keep = size - tail + data.rfind(b"\n") + 1 if b"\n" in data else size
        if keep < size:
            f.truncate(keep)
        return size - keep


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None  # JSON has no NaN: a metric that does not exist (e.g. never settled) is null
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def write_json(path: Path, data: Any) -> None:
    """Write ``data`` as JSON, atomically: a reader (or an interrupted writer) never leaves half a file."""
    path = Path(path)
    text = json.dumps(_json_safe(data), indent=2, sort_keys=False) + "\n"
    with replacing(path) as partial:
        partial.write_text(text)


def folder_problem(folder: Path | str) -> Optional[str]:
    """Why ``folder`` cannot be created or written ("X is a file", "X is read-only"), or None; nothing is
    created.  Checked before a run starts, so a bad --out is refused at once."""
    folder = Path(folder).absolute()
    existing = folder
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        return f"{existing} is a file, not a folder"
    try:
        read_only = bool(os.statvfs(existing).f_flag & os.ST_RDONLY)
    except OSError:
        read_only = False
    if read_only or not os.access(existing, os.W_OK | os.X_OK):
        return f"{existing} is read-only" + (" (a read-only file system)" if read_only else "")
    return None


def remove_partial_writes(folder: Path, pid: int) -> None:
    """Remove the temporary files of :func:`replacing` that process ``pid`` left in ``folder`` (it was killed
    in the middle of a write)."""
    for partial in Path(folder).glob(f".*.{pid}.tmp"):
        partial.unlink(missing_ok=True)


@contextlib.contextmanager
def replacing(path: Path):
    """Yield a temporary name beside ``path``; on success it replaces ``path``, on any exception it is removed."""
    partial = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        yield partial
        os.replace(partial, path)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
