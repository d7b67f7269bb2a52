"""Issue 13 item 11: a full disk during a run or a sweep, on a real full file system (a small tmpfs the
test mounts; CI runs as root).  Exit 1 with one line naming the file, whole steps only in the results,
and metadata saying what happened; nothing half written, no traceback."""
import json
import subprocess
import sys
from pathlib import Path

import pytest
from tiers import require_extra

from asmc_cosim.orchestrator.observers import read_csv

ROOT = Path(__file__).resolve().parents[2]
SIZE = "400k"  # a 20 s paper run writes about 9 MB of CSV: the disk fills at about 1 s


@pytest.fixture
def full_disk(mount_tmpfs):
    """A tmpfs of SIZE (root only; skipped with the reason otherwise)."""
    return mount_tmpfs(f"size={SIZE}")


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "asmc_cosim.orchestrator.cli", *map(str, args)], capture_output=True,
                          text=True, timeout=300)


def _no_partial_files(folder: Path) -> list[str]:
    return [p.name for p in folder.rglob("*") if p.name.endswith(".tmp")]


def test_a_full_disk_stops_a_run_with_whole_steps_and_metadata(full_disk):
    out = full_disk / "out"
    done = _cli("run", ROOT / "scenarios" / "paper-constant.toml", "--out", out, "--quiet")
    assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr
    assert f"cannot write {out / 'results.csv'}: No space left on device" in done.stderr
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["status"] == "failed" and "No space left on device" in meta["message"]
    data = (out / "results.csv").read_bytes()
    assert data.endswith(b"\n")  # whole lines only: the write the disk cut was taken back
    time_, _ = read_csv(out / "results.csv")
    assert meta["rows_recorded"] == len(time_) > 0 and meta["last_time"] == time_[-1]
    assert not (out / "results.csv.part").exists() and _no_partial_files(out) == []


def test_a_full_disk_with_parquet_keeps_the_complete_blocks_readable(full_disk):
    pa, pq = require_extra("pyarrow"), require_extra("pyarrow.parquet")
    out = full_disk / "out"
    done = _cli("run", ROOT / "scenarios" / "paper-constant.toml", "--out", out, "--quiet", "--parquet")
    assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr
    assert "No space left on device" in done.stderr
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["status"] == "failed"
    if (out / "results.parquet").exists():
        rows = pq.read_table(out / "results.parquet").num_rows
    else:  # no room for the Parquet copy: the stream stays, readable, and the metadata says where
        assert f"the steps written are in {out / 'results.parquet.part'}" in meta["message"]
        with pa.OSFile(str(out / "results.parquet.part")) as source:
            rows = pa.ipc.open_stream(source).read_all().num_rows
    assert rows == meta["rows_recorded"] > 0
    assert _no_partial_files(out) == []


def test_a_full_disk_stops_a_sweep_and_sweep_json_says_failed(full_disk, tmp_path):
    sweep = tmp_path / "full.toml"
    sweep.write_text(f"""
[sweep]
name = "full"
scenario = "{ROOT / 'scenarios' / 'paper-constant.toml'}"
variants = ["smc", "asmc"]
method = "lhs"
samples = 40
seed = 11

[sweep.experiment]
stop = 0.3

[sweep.timeseries]
cases = {list(range(40))}

[parameters]
"plant.m" = {{ uniform = [6.0, 18.0] }}
""")
    out = full_disk / "sweep"
    done = _cli("sweep", sweep, "--out", out, "--workers", "0", "--quiet")
    assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr
    assert "No space left on device" in done.stderr and str(out) in done.stderr
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["status"] == "failed" and "No space left on device" in meta["message"]
    journal = (out / "cases.jsonl").read_text()
    assert journal.endswith("\n") and len(journal.splitlines()) == meta["jobs_done"] > 0
    assert _no_partial_files(out) == []


def test_a_disk_that_fills_after_the_run_makes_the_metadata_say_failed_naming_the_file(mount_tmpfs, c_fmus):
    """Issue 34 item 4: the run completes and is described, then the figures fill the disk: exit 1, one line
    naming the file, and metadata.json saying failed (run_status: completed), never completed beside exit 1."""
    disk = mount_tmpfs("size=48k")
    tracking = "\n".join(f'{k} = "lag.y"' for k in ("x", "y", "theta", "x_r", "y_r", "theta_r", "tau_l", "tau_r"))
    scenario = disk.parent / "lag.toml"
    scenario.write_text(f'[experiment]\nstop = 1.0\nstep = 0.01\n[components.lag]\nfmu = "{c_fmus["CLag"]}"\n'
                        f'[analysis.tracking]\n{tracking}\nsteady_start = 0.5\n')
    out = disk / "out"
    done = _cli("run", scenario, "--out", out, "--quiet")
    assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr
    assert f"cannot write {out}/figure" in done.stderr and "No space left on device" in done.stderr, done.stderr
    assert "cannot write None" not in done.stderr
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["status"] == "failed" and meta["run_status"] == "completed" and meta["completed"], meta
    assert "No space left on device" in meta["outputs"] and _no_partial_files(out) == []
    time_, _ = read_csv(out / "results.csv")
    assert len(time_) == meta["rows_recorded"] == 101
