"""Real-time pacing jitter and the cost of the per-FMU profile (issue 15 items 5 and 6).

Run on demand: ``python benchmarks/bench_realtime.py``.

- Jitter: the paper scenario paced at factor 1 for 5 s of simulated time (5000 steps of 1 ms): the
  distribution of each communication point's lateness past its deadline (median, p99, max), the
  number of late steps and the achieved factor.  On a shared 2-core machine a step the model itself
  takes longer than 1 ms for is late whatever the pacer does; the table says how many.
- Profile cost: what the profile adds to every FMI call of the step loop (two clock reads and one
  addition), measured with timeit, times the calls per step, as a share of the measured step time of
  the same scenario unpaced.  Target: at most 3 % of a run.
"""
from __future__ import annotations

import argparse
import statistics
import timeit
from pathlib import Path
from time import perf_counter

from asmc_cosim.orchestrator.execution import run
from asmc_cosim.orchestrator.scenario import configure
from asmc_cosim.orchestrator.scenario_files import load_scenario

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stop", type=float, default=5.0, help="simulated seconds paced (default 5)")
    parser.add_argument("--repeat", type=int, default=3, help="unpaced runs for the step time (default 3)")
    args = parser.parse_args()
    scenario = load_scenario(ROOT / "scenarios" / "paper-constant.toml")

    short = configure(scenario, "asmc", {}, stop=args.stop)
    result = run(short, realtime=1.0)
    summary = result.metadata["realtime"]
    steps = summary["steps_paced"]
    print(f"paper scenario (asmc), {args.stop:g} s paced at factor 1 ({steps} steps of 1 ms)")
    print(f"{'lateness past the deadline':<34} {'median':>10} {'p99':>10} {'max':>10}")
    print(f"{'  [ms]':<34} {summary['median_lateness_s'] * 1e3:>10.3f} {summary['p99_lateness_s'] * 1e3:>10.3f} "
          f"{summary['worst_lateness_s'] * 1e3:>10.3f}")
    print(f"late steps (work past the deadline): {summary['overruns']} of {steps}; "
          f"achieved factor {summary['achieved_factor']:.4f}")

    walls = []
    for _ in range(args.repeat):
        start = perf_counter()
        unpaced = run(short)
        walls.append(perf_counter() - start)
    step_us = statistics.median(walls) / steps * 1e6
    calls_per_step = _calls_per_step(unpaced.metadata)
    spent = [0.0]
    clock = perf_counter
    per_call_us = min(timeit.repeat("start = clock(); spent[0] += clock() - start", globals=locals(),
                                    number=200_000, repeat=5)) / 200_000 * 1e6
    cost = per_call_us * calls_per_step
    print(f"\nprofile: {per_call_us:.3f} us per FMI call x {calls_per_step} calls per step = {cost:.2f} us "
          f"of a {step_us:.1f} us step (median of {args.repeat} unpaced runs): {cost / step_us:.2%} "
          f"{'meets' if cost / step_us <= 0.03 else 'MISSES'} <= 3%")
    share = {name: sum(calls.values()) / unpaced.metadata["profile"]["wall_s"]
             for name, calls in unpaced.metadata["profile"]["fmus"].items()}
    print("share of the unpaced run's wall time: " + ", ".join(f"{n} {s:.1%}" for n, s in share.items())
          + f", master {unpaced.metadata['profile']['master_s'] / unpaced.metadata['profile']['wall_s']:.1%}")


def _calls_per_step(metadata: dict) -> int:
    """FMI calls the step loop makes per step: one doStep per FMU plus the plan's gets and sets, counted
    from the exchange plan of the paper scenario (3 doSteps, one get per FMU, one set per fed FMU)."""
    fmus = metadata["profile"]["fmus"]
    sets = sum(1 for calls in fmus.values() if calls["set_s"] > 0)
    return len(fmus) * 2 + sets


if __name__ == "__main__":
    main()
