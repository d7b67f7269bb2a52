"""Benchmark the control core's hot paths against the issue's targets.

Run on demand (not a test): ``python benchmarks/bench_control_core.py``.
Prints the median of several repeats of each figure; the machine is shared
and noisy, so medians, not minima or single runs, are quoted.
"""
from __future__ import annotations

import argparse
import statistics
import time
import timeit

from asmc_cosim.fmus.model import simulate
from asmc_cosim.fmus.model.paper import STEP, T_STOP, paper_controller, paper_plant, paper_reference


def per_call_us(func, number: int, repeat: int) -> float:
    """Median over ``repeat`` batches of the time per call [us]."""
    return statistics.median(timeit.repeat(func, number=number, repeat=repeat)) / number * 1e6


def controller_step(variant: str):
    """compute + advance at a representative mid-run state (t = 10 s of the paper run)."""
    controller = paper_controller(variant)
    reference = paper_reference()
    run = simulate(paper_plant("sinusoidal"), controller, reference, 10.0, STEP)
    state = tuple(run[name][-1] for name in ("x", "y", "theta", "v", "w"))
    ref = reference.evaluate(10.0)

    def step():
        controller.advance(controller.compute(*state, *ref), STEP)
    return step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--runs", type=int, default=5, help="paper-experiment runs per variant")
    args = parser.parse_args()

    plant = paper_plant("sinusoidal")
    rows = [
        ("plant RK4 step (sinusoidal disturbance)", per_call_us(lambda: plant.step(1.0, STEP, 3.0, 4.0), 20000, args.repeat), 15.0, "us"),
        ("SMC controller step (compute + advance)", per_call_us(controller_step("smc"), 20000, args.repeat), 20.0, "us"),
        ("ASMC step, 16 nodes (compute + advance)", per_call_us(controller_step("asmc"), 10000, args.repeat), 60.0, "us"),
    ]
    for variant in ("smc", "asmc"):
        times = []
        for _ in range(args.runs):
            start = time.perf_counter()
            simulate(paper_plant("sinusoidal"), paper_controller(variant), paper_reference(), T_STOP, STEP)
            times.append(time.perf_counter() - start)
        rows.append((f"paper experiment 20 s @ 1 ms, direct, {variant}", statistics.median(times), 2.0, "s"))

    print(f"{'figure':<48} {'median':>10} {'target':>10}  verdict")
    for name, value, target, unit in rows:
        print(f"{name:<48} {value:>8.2f}{unit:>2} {target:>8.1f}{unit:>2}  {'meets' if value <= target else 'MISSES'}")


if __name__ == "__main__":
    main()
