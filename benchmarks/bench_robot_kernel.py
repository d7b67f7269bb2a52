"""The compiled robot kernel (plant RK4 step, sliding surface) against the Python code.

    python benchmarks/bench_robot_kernel.py [--repeat 5] [--no-cosimulation]

Prints (1) whether the paper's experiment (20 s at 1 ms, direct simulator, both disturbances, ASMC and
SMC) stays bit-identical (it must: ``fmus/model/robot_kernel.c``); (2) the plant step, the sliding surface
and the controller's compute per call, and the direct simulator's run, Python against the kernel, medians
of interleaved batches; (3) the paper scenario co-simulated through the FMUs, each run a fresh process
with ``ASMC_COSIM_ROBOT_KERNEL=python`` or ``auto``, interleaved: how much slower an FMU built without a
compiler is (what ``asmc-cosim build`` says then).
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
import timeit
from pathlib import Path

import numpy as np

from asmc_cosim.fmus.model import robot_kernel, simulate
from asmc_cosim.fmus.model.paper import STEP, T_STOP, paper_controller, paper_plant, paper_reference
from asmc_cosim.fmus.model.surface import SurfaceParams, sliding_surface

ROOT = Path(__file__).resolve().parent.parent
INPUTS = (0.5, 0.3, 0.1, 0.2, 0.1, 0.6, 0.35, 0.15, 0.25, 0.12, 0.01, 0.02)


def _us(function, number: int = 3000, repeat: int = 5) -> float:
    return min(timeit.repeat(function, number=number, repeat=repeat)) / number * 1e6


def _calls(kernel) -> dict[str, float]:
    with robot_kernel.overridden(kernel):
        plant, controller = paper_plant("constant"), paper_controller("asmc")
        surface = robot_kernel.surface_function(kernel, SurfaceParams(), sliding_surface)
    return {"plant step (1 ms, one RK4 sub-step) [us]": _us(lambda: plant.step(1.0, 1e-3, 1.0, 1.2)),
            "sliding surface [us]": _us(lambda: surface(*INPUTS)),
            "controller compute (surface, WNN pass, law) [us]": _us(lambda: controller.compute(*INPUTS))}


def _direct(kernel) -> float:
    with robot_kernel.overridden(kernel):
        plant, controller = paper_plant("constant"), paper_controller("asmc")
    start = time.perf_counter()
    simulate(plant, controller, paper_reference(), T_STOP, STEP)
    return time.perf_counter() - start


_COSIMULATE = ("import time; from asmc_cosim.orchestrator.execution import run; "
               "from asmc_cosim.orchestrator.scenario_files import load_scenario; "
               f"s = load_scenario({str(ROOT / 'scenarios' / 'paper-constant.toml')!r}); run(s, variant='asmc'); "
               "t = time.perf_counter(); run(s, variant='asmc'); print(time.perf_counter() - t)")


def _cosimulation(choice: str) -> float:
    done = subprocess.run([sys.executable, "-c", _COSIMULATE], capture_output=True, text=True, check=True,
                          env={**os.environ, robot_kernel.ENV: choice})
    return float(done.stdout.split()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--no-cosimulation", action="store_true", help="skip (3)")
    args = parser.parse_args()
    kernel = robot_kernel.default()
    if kernel is None:
        sys.exit(f"no compiled kernel to measure: {robot_kernel.describe()}")
    print(f"kernel: {kernel.path}")
    same, signals = 0, 0
    for disturbance in ("constant", "sinusoidal"):
        for variant in ("asmc", "smc"):
            runs = []
            for used in (None, kernel):
                with robot_kernel.overridden(used):
                    runs.append(simulate(paper_plant(disturbance), paper_controller(variant), paper_reference(),
                                         T_STOP, STEP))
            same += sum(np.array_equal(runs[0][s], runs[1][s]) for s in runs[0].signals)
            signals += len(runs[0].signals)
    print(f"(1) paper experiment, both disturbances, asmc and smc: {same} of {signals} signals bit-identical; "
          f"{'meets' if same == signals else 'MISSES'} bit-identity")
    sides = (("python", None), ("kernel", kernel))
    calls = {name: [] for name, _ in sides}
    direct = {name: [] for name, _ in sides}
    for k in range(args.repeat):
        for name, used in sides if k % 2 == 0 else sides[::-1]:
            calls[name].append(_calls(used))
            direct[name].append(_direct(used))
    print(f"(2) {'per call, medians of ' + str(args.repeat) + ' interleaved batches':<52} {'python':>9} {'kernel':>9}"
          f" {'ratio':>7}")
    rows = [(label, [statistics.median(batch[label] for batch in calls[name]) for name, _ in sides])
            for label in calls["python"][0]]
    rows.append(("direct simulator, paper scenario 20 s [s]",
                 [statistics.median(direct[name]) for name, _ in sides]))
    for label, (python, compiled) in rows:
        print(f"    {label:<48} {python:>9.3f} {compiled:>9.3f} {compiled / python:>7.2f}")
    if args.no_cosimulation:
        return
    runs = {"python": [], "auto": []}
    for k in range(args.repeat):
        for choice in ("python", "auto") if k % 2 == 0 else ("auto", "python"):
            runs[choice].append(_cosimulation(choice))
    python, compiled = statistics.median(runs["python"]), statistics.median(runs["auto"])
    ratios = statistics.median(a / b for a, b in zip(runs["python"], runs["auto"]))
    print(f"(3) paper scenario co-simulated, three FMUs, 20 s: robot model in Python {python:.3f} s, compiled "
          f"{compiled:.3f} s; Python / compiled (per pair) {ratios:.2f}")


if __name__ == "__main__":
    main()
