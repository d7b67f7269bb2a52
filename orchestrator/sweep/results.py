"""Sweep results on disk: the case journal (append-only), the summary table, time series.

``cases.jsonl`` gets one JSON line per finished (case, variant), flushed as it
arrives, so a crash or Ctrl-C loses only the cases still running and
``--resume`` knows what is done (a torn last line is ignored).  The summary
(``summary.csv`` and ``summary.parquet``) is written from the journal, one row
per (case, variant) in case order: parameters, metrics, convergence, status
and message; timings stay in the journal, so the summary of one sweep is the
same whatever ran it.
"""
from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path
from typing import Any, Iterable, Optional

import numpy as np

from ..observers import WriteFailed, replacing

JOURNAL = "cases.jsonl"
SUMMARY_CSV = "summary.csv"
SUMMARY_PARQUET = "summary.parquet"


class Journal:
    """Append-only record of finished cases."""

    def __init__(self, folder: Path) -> None:
        self.path = Path(folder) / JOURNAL
        self._file = None

    def read(self) -> list[dict]:
        """Every complete line (the last one may be torn by a kill: skipped)."""
        if not self.path.is_file():
            return []
        rows = []
        with open(self.path) as f:
            for line in f:
                if not line.endswith("\n"):
                    break
                try:
                    rows.append(json.loads(line))
                except json.JSONDecodeError:
                    break
        return rows

    def append(self, row: dict) -> None:
        """One whole line per row, in one write; a write that fails (disk full) is taken back, so the
        journal holds whole lines only, and :class:`WriteFailed` names it."""
        if self._file is None:
            self._truncate_torn_tail()
            self._file = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        data = (json.dumps(row, allow_nan=True) + "\n").encode()
        size = os.lseek(self._file, 0, os.SEEK_END)
        try:
            while data:
                data = data[os.write(self._file, data):]
        except OSError as err:
            os.ftruncate(self._file, size)
            raise WriteFailed(self.path, err) from None

    def _truncate_torn_tail(self) -> None:
        """Drop a partial last line left by a kill, so appended lines stay whole."""
        if not self.path.is_file():
            return
        data = self.path.read_bytes()
        keep = data.rfind(b"\n") + 1
        if keep != len(data):
            with open(self.path, "r+b") as f:
                f.truncate(keep)

    def close(self) -> None:
        if self._file is not None:
            os.close(self._file)
            self._file = None


def summary_columns(parameter_columns: list[str], metrics: list[str]) -> list[str]:
    return ["case", "variant", *parameter_columns, *metrics, "converged", "status", "message"]


def summary_rows(journal_rows: Iterable[dict], variants: list[Optional[str]]) -> list[dict]:
    """One row per (case, variant), the last journal entry winning, in case then variant order."""
    order = {v: i for i, v in enumerate(variants)}
    latest = {(r["case"], r["variant"]): r for r in journal_rows}
    return [latest[k] for k in sorted(latest, key=lambda k: (k[0], order.get(k[1], len(order))))]


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ("nan" if math.isnan(value) else repr(value))
    return str(value)


def write_summary(folder: Path, rows: list[dict], columns: list[str]) -> list[Path]:
    """summary.csv (exact floats) and summary.parquet (needs pyarrow); both written via a temporary file."""
    folder = Path(folder)
    paths = []
    with replacing(folder / SUMMARY_CSV) as tmp, open(tmp, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(columns)
        for row in rows:
            writer.writerow([_cell(row.get(c)) for c in columns])
    paths.append(folder / SUMMARY_CSV)
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return paths
    table = pa.table({c: _column(rows, c) for c in columns})
    with replacing(folder / SUMMARY_PARQUET) as tmp:
        pq.write_table(table, tmp)
    paths.append(folder / SUMMARY_PARQUET)
    return paths


def _column(rows: list[dict], name: str) -> list:
    values = [r.get(name) for r in rows]
    kinds = {type(v) for v in values if v is not None}
    if kinds <= {int, float} and float in kinds:
        return [float(v) if v is not None else math.nan for v in values]
    if len(kinds) > 1:
        return [None if v is None else str(v) for v in values]
    return values


def read_summary(path: Path) -> tuple[list[str], list[dict]]:
    """summary.csv back as (columns, rows) with numbers, booleans and empty cells restored."""
    with open(path, newline="") as f:
        reader = csv.reader(f)
        columns = next(reader)
        rows = [{c: _parse(c, v) for c, v in zip(columns, line)} for line in reader]
    return columns, rows


def _parse(column: str, text: str) -> Any:
    if column in ("status", "message", "variant"):
        return text or (None if column == "variant" else "")
    if text in ("true", "false"):
        return text == "true"
    if text == "":
        return None
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def write_series(folder: Path, case: int, variant: Optional[str], series: dict[str, np.ndarray]) -> Path:
    """One case's time series as CSV (time first), in ``timeseries/``."""
    out = Path(folder) / "timeseries"
    out.mkdir(exist_ok=True)
    path = out / f"case-{case:06d}-{variant or 'base'}.csv"
    names = list(series)
    data = np.column_stack([np.asarray(series[n], dtype=float) for n in names])
    try:
        with replacing(path) as tmp:
            np.savetxt(tmp, data, delimiter=",", header=",".join(names), comments="", fmt="%.17g")
    except OSError as err:
        raise WriteFailed(path, err) from None
    return path
