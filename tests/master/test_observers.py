"""Result sinks: every observer holds exactly the blocks it was given, bit for bit, in every format,
and a CSV being written always ends with a whole step."""
import json
import math

import numpy as np
from tiers import require_extra

from asmc_cosim.orchestrator.observers import (CsvObserver, MemoryObserver, ParquetObserver, read_csv,
                                              remove_partial_writes, replacing, write_json)

COLUMNS = ["plant.x", "controller.tau_l", "ref.k"]


def _blocks():
    rng = np.random.default_rng(7)
    time = np.arange(7) * 0.1
    data = np.column_stack([time, rng.standard_normal((7, 2)) * 1e3, np.arange(7)])
    data[3, 1] = 1.0 / 3.0  # needs all 17 digits
    return data, [data[:3], data[3:4], data[4:]]


def _feed(observer, blocks):
    observer.start(COLUMNS, {"scenario": "unit"})
    for block in blocks:
        observer.rows(block)
    observer.finish({"status": "completed"})


def test_memory_observer_concatenates_blocks_and_copies_them():
    data, blocks = _blocks()
    sink = MemoryObserver()
    _feed(sink, blocks)
    data = data.copy()
    blocks[0][:] = -1.0  # the executor reuses its buffer: the observer must have copied
    time, signals = sink.arrays()
    assert np.array_equal(time, data[:, 0]) and list(signals) == COLUMNS
    assert all(np.array_equal(signals[c], data[:, i + 1]) for i, c in enumerate(COLUMNS))


def test_csv_observer_round_trips_bit_for_bit_in_the_cross_check_layout(tmp_path):
    data, blocks = _blocks()
    path = tmp_path / "results.csv"
    _feed(CsvObserver(path), blocks)
    assert path.read_text().splitlines()[0] == '"time","plant.x","controller.tau_l","ref.k"'
    time, signals = read_csv(path)
    assert np.array_equal(time, data[:, 0])
    assert all(np.array_equal(signals[c], data[:, i + 1]) for i, c in enumerate(COLUMNS))
    assert not (tmp_path / "results.csv.part").exists()


def test_csv_observer_writes_whole_steps_to_the_part_file_while_running(tmp_path):
    data, blocks = _blocks()
    sink = CsvObserver(tmp_path / "results.csv")
    sink.start(COLUMNS, {})
    sink.rows(blocks[0])
    partial = tmp_path / "results.csv.part"
    assert partial.read_text().endswith("\n") and not (tmp_path / "results.csv").exists()
    time, _ = read_csv(partial)
    assert np.array_equal(time, data[:3, 0])
    sink.finish({})
    assert (tmp_path / "results.csv").exists() and not partial.exists()


def test_an_empty_run_gives_a_header_only_csv(tmp_path):
    sink = CsvObserver(tmp_path / "r.csv")
    sink.start(COLUMNS, {})
    sink.finish({"status": "failed"})
    time, signals = read_csv(tmp_path / "r.csv")
    assert len(time) == 0 and list(signals) == COLUMNS


def test_parquet_observer_holds_every_block_as_a_row_group(tmp_path):
    pq = require_extra("pyarrow.parquet")
    data, blocks = _blocks()
    path = tmp_path / "results.parquet"
    _feed(ParquetObserver(path), blocks)
    table = pq.read_table(path)
    assert table.column_names == ["time", *COLUMNS] and pq.ParquetFile(path).num_row_groups == 3
    assert np.array_equal(np.column_stack([table[c].to_numpy() for c in table.column_names]), data)


def test_a_parquet_stream_cut_by_a_kill_gives_the_complete_blocks_and_never_the_final_name(tmp_path):
    pq = require_extra("pyarrow.parquet")
    """While a run goes, Parquet rows go to an Arrow stream (.part); a kill mid-block loses that block only."""
    from asmc_cosim.orchestrator.observers import finish_partial
    data, blocks = _blocks()
    path = tmp_path / "results.parquet"
    sink = ParquetObserver(path)
    sink.start(COLUMNS, {})
    for block in blocks:
        sink.rows(block)
    assert not path.exists()  # no footer yet: nothing under the final name
    whole = sink.partial_path.read_bytes()
    sink.partial_path.write_bytes(whole[:-20])  # the last block cut short, as by SIGKILL
    finish_partial(path)
    table = pq.read_table(path)
    assert not sink.partial_path.exists() and table.num_rows == 4  # blocks of 3 and 1 rows: the cut one is gone
    assert np.array_equal(np.column_stack([table[c].to_numpy() for c in table.column_names]), data[:4])


def test_write_json_turns_non_finite_numbers_into_null(tmp_path):
    write_json(tmp_path / "m.json", {"rms": 0.5, "settling": math.nan, "nested": [math.inf, 1.0]})
    assert json.loads((tmp_path / "m.json").read_text()) == {"rms": 0.5, "settling": None, "nested": [None, 1.0]}


def test_a_line_cut_by_a_kill_is_never_read_as_a_step_and_can_be_dropped(tmp_path):
    """Linux stops a write at a page boundary when the writer is killed: the file may end mid-line."""
    from asmc_cosim.orchestrator.observers import drop_cut_line
    data, blocks = _blocks()
    path = tmp_path / "results.csv.part"
    _feed(CsvObserver(tmp_path / "results.csv"), blocks)
    (tmp_path / "results.csv").rename(path)
    whole = path.read_text()
    path.write_text(whole + "0.7000000000000000") # a step cut after its first characters
    time, _ = read_csv(path)
    assert np.array_equal(time, data[:, 0])
    assert drop_cut_line(path) == len("0.7000000000000000") and path.read_text() == whole
    assert drop_cut_line(path) == 0


def test_the_partial_writes_of_a_killed_process_are_removed_and_no_others(tmp_path):
    """A child killed while it drew a figure leaves replacing()'s temporary file; its supervisor removes
    that child's, never another live writer's (seen once: .figure.png.<pid>.tmp after a compare's SIGTERM)."""
    with replacing(tmp_path / "figure.png") as partial:
        partial.write_bytes(b"half a figure")
        killed_pid = int(partial.name.split(".")[-2])
        other = tmp_path / f".metrics.json.{killed_pid + 1}.tmp"
        other.write_text("{")
        remove_partial_writes(tmp_path, killed_pid)
        assert not partial.exists() and other.exists()
        partial.write_bytes(b"the whole figure")  # a write that goes on still ends under the final name
    assert (tmp_path / "figure.png").read_bytes() == b"the whole figure"
