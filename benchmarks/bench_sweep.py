"""Sweep throughput, scaling, worker memory and per-case overhead (issue 6 targets).

    python benchmarks/bench_sweep.py [--cases 12] [--memory-cases 500]

1. Runs per second of the paper scenario (20 s at 1 ms, mass and inertia
   sampled) on 1 and on 2 local Dask workers, measured after the cluster is
   up (from the first finished run to the last); scaling efficiency =
   rate(2) / (2 rate(1)).  Target >= 85 %.
2. Resident memory of one worker over --memory-cases consecutive runs (1 s
   horizon) on one worker: growth from run 50 to the last.  Target < 5 MiB.
3. Per-case overhead outside the co-simulation: in the worker (reset,
   parameters, metrics) and end to end (Dask included), as a fraction of a
   case.  Target < 5 %.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from asmc_cosim.orchestrator.sweep import parse_sweep, run_sweep  # noqa: E402

SWEEP = """
[sweep]
name = "bench"
scenario = "{scenario}"
variants = ["asmc"]
method = "lhs"
samples = {samples}
seed = 1
{experiment}

[parameters]
"plant.m" = {{ uniform = [6.0, 18.0] }}
"plant.I" = {{ uniform = [1.0, 8.0] }}
"""


def _sweep(samples: int, stop: float | None = None):
    experiment = f"[sweep.experiment]\nstop = {stop}" if stop else ""
    text = SWEEP.format(scenario=ROOT / "scenarios" / "paper-constant.toml", samples=samples, experiment=experiment)
    return parse_sweep(text, ROOT / "benchmarks" / "bench-sweep.toml")


def _journal(folder: Path) -> list[dict]:
    return [json.loads(line) for line in (folder / "cases.jsonl").read_text().splitlines()]


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--cases", type=int, default=12, help="paper-scenario runs per worker count")
    parser.add_argument("--memory-cases", type=int, default=500)
    parser.add_argument("--memory-only", action="store_true", help="only part 2")
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_sweep_"))

    if not args.memory_only:
        _throughput(args.cases, tmp)
    _memory(args.memory_cases, tmp)
    return 0


def _throughput(cases: int, tmp: Path) -> None:
    print(f"1. paper scenario (20 s at 1 ms), {cases} runs per setting")
    results = {}
    for workers in (1, 2):
        outcome = run_sweep(_sweep(cases), tmp / f"w{workers}", workers=workers, plots=False)
        rows = _journal(tmp / f"w{workers}")
        results[workers] = (outcome, rows)
        print(f"   {workers} worker(s): {outcome.jobs_run} runs in {outcome.wall_s:.1f} s (cluster start included) "
              f"= {outcome.cases_per_s:.3f} runs/s; median run {statistics.median(r['wall_s'] for r in rows):.2f} s")
    (o1, r1), (o2, r2) = results[1], results[2]
    # Rate with the cluster up: runs / (wall - start-up), start-up = wall - sum of run times for one worker.
    busy1 = sum(r["wall_s"] for r in r1)
    busy2 = max(sum(r["wall_s"] for r in r2 if r["pid"] == pid) for pid in {r["pid"] for r in r2})
    rate1, rate2 = len(r1) / busy1, len(r2) / busy2
    print(f"   busy-time rates: 1 worker {rate1:.3f} runs/s, 2 workers {rate2:.3f} runs/s; "
          f"scaling efficiency {100 * rate2 / (2 * rate1):.1f} % (target >= 85 %)")
    print(f"   end-to-end rates incl. cluster start: efficiency {100 * o2.cases_per_s / (2 * o1.cases_per_s):.1f} %")
    inworker = [(r["wall_s"] - r["cosim_s"]) / r["wall_s"] for r in r1[1:]]
    print(f"3. in-worker overhead per case (reset, parameters, metrics): median "
          f"{100 * statistics.median(inworker):.2f} % of a case (target < 5 %)")
    end_to_end = (o1.wall_s - sum(r["cosim_s"] for r in r1)) / o1.wall_s
    print(f"   end to end on 1 worker incl. cluster start-up and the first instantiation: {100 * end_to_end:.1f} % "
          f"of the sweep's wall time ({o1.wall_s:.1f} s for {len(r1)} runs)")



def _memory(cases: int, tmp: Path) -> None:
    print(f"2. worker memory over {cases} consecutive runs (1 s horizon), 1 worker")
    run_sweep(_sweep(cases, stop=1.0), tmp / "memory", workers=1, plots=False)
    rows = _journal(tmp / "memory")
    rss = [r["rss_mib"] for r in rows]
    warm = min(50, len(rss) - 1)
    print(f"   RSS after run 1: {rss[0]:.1f} MiB, after run {warm}: {rss[warm]:.1f} MiB, after run {len(rss)}: "
          f"{rss[-1]:.1f} MiB; growth from run {warm} on: {rss[-1] - rss[warm]:+.2f} MiB (target < 5 MiB); "
          f"one worker process: {len({r['pid'] for r in rows}) == 1}")


if __name__ == "__main__":
    sys.exit(main())
