"""Soak: a long co-simulation of plant, controller and reference without memory growth or time drift.

Run on demand: ``python benchmarks/soak.py [--steps 1000000]``.  Uses the
figure-eight scenario (its reference stays away from the polar singularity);
an observer samples the resident memory at every block of steps.  Prints the
wall time, steps per second, memory growth after the first tenth of the run,
and whether the last recorded time equals the stop time exactly.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

from asmc_cosim.orchestrator.execution import run
from asmc_cosim.orchestrator.observers import Observer
from asmc_cosim.orchestrator.scenario_files import load_scenario

ROOT = Path(__file__).resolve().parent.parent


def resident_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096


class MemorySampler(Observer):
    def __init__(self) -> None:
        self.samples: list[tuple[float, int]] = []
        self.last_time = None

    def rows(self, block) -> None:
        self.samples.append((float(block[-1, 0]), resident_bytes()))
        self.last_time = float(block[-1, 0])


def soak(steps: int, step: float = 1e-3) -> dict:
    scenario = load_scenario(ROOT / "scenarios" / "figure-eight.toml").with_experiment(stop=steps * step, step=step)
    scenario = scenario.with_record([("plant", "x"), ("controller", "tau_l")])
    sampler = MemorySampler()
    start = time.perf_counter()
    run(scenario, observers=[sampler], keep_in_memory=False)
    wall = time.perf_counter() - start
    warm = [rss for t, rss in sampler.samples if t >= 0.1 * steps * step]
    return {"steps": steps, "wall_time_s": wall, "steps_per_s": steps / wall,
            "rss_growth_after_warmup_MiB": (max(warm) - warm[0]) / 2 ** 20,
            "last_time_is_stop": sampler.last_time == scenario.experiment.stop, "stop": scenario.experiment.stop}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1_000_000)
    args = parser.parse_args()
    for key, value in soak(args.steps).items():
        print(f"{key:<32} {value}")


if __name__ == "__main__":
    main()
