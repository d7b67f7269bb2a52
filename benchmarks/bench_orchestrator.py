"""Wall time of the paper scenario through the orchestrator vs the direct simulator, and the master's overhead.

Run on demand: ``python benchmarks/bench_orchestrator.py [--repeat N] [--no-end-to-end]``.  Runs are
interleaved (co-simulation, direct, floor, co-simulation, ...) and medians quoted, because the machine is
shared.  Issue 16's targets: co-simulation at most 1.5x the direct simulator (not reachable while the
direct simulator takes less than twice the floor below: the row after it says how far the floor allows
the ratio to fall); the 20 s paper scenario at
least 15x faster than real time; the FMI layer's overhead per step (co-simulation minus direct, per step)
at most 1.25x its floor, the same step's FMI calls (as many, with as many values) made on NullSlave, a
pythonfmu FMU that does nothing (benchmarks/null_slave.py); the ASMC controller step (16 nodes) at most
30 us.  The master's own cost per step is measured with trivial C FMUs (a gain fed by an integrator),
whose model work is negligible.

End to end (what a user waits for, issue 14), each command a fresh process as
typed: ``asmc-cosim run`` with figures against the bare direct simulator of the
same variant (in this process; target <= 2.0), and against the same ``run --no-plots`` (issue 35: the
figure within 1.0 s); ``asmc-cosim compare`` of the three paper variants against the slowest variant's
``run`` (target <= 1.5, and issue 35's: at most 1.5x it plus 1 s); the CLI's start-up,
a one-step run as typed, which supervises a child process (target < 0.5 s), and the same run
``--in-process``.
"""
from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from asmc_cosim.fmus.model import simulate
from asmc_cosim.fmus.model.paper import paper_controller, paper_plant, paper_reference
from asmc_cosim.orchestrator.execution import run
from asmc_cosim.orchestrator.scenario_files import load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "benchmarks"))

STEPS = 20000  # the paper scenario: 20 s at 1 ms


def main() -> None:
    from bench_control_core import controller_step, per_call_us
    from bench_fmi_overhead import NullCalls, build_null_slave, paper_call_mix

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--no-end-to-end", action="store_true", help="skip the commands' wall times (issue 14)")
    args = parser.parse_args()

    scenario = load_scenario(ROOT / "scenarios" / "paper-constant.toml")
    mix = paper_call_mix()
    cosim, direct, floor = [], [], []
    asmc_step = controller_step("asmc")
    with tempfile.TemporaryDirectory() as tmp:
        null_step = NullCalls(build_null_slave(Path(tmp))).step(mix)
        for _ in range(args.repeat):
            start = time.perf_counter()
            step_loop = run(scenario, variant="asmc").metadata["profile"]["step_loop"]
            cosim.append(time.perf_counter() - start)
            start = time.perf_counter()
            simulate(paper_plant("constant"), paper_controller("asmc"), paper_reference(), 20.0, 1e-3)
            direct.append(time.perf_counter() - start)
            floor.append(per_call_us(null_step, 2000, 3))
    c, d = statistics.median(cosim), statistics.median(direct)
    ratios = [a / b for a, b in zip(cosim, direct)]
    overheads = [(a - b) / STEPS * 1e6 for a, b in zip(cosim, direct)]
    floor_us = statistics.median(floor)
    asmc_us = per_call_us(asmc_step, 5000, 7)
    from asmc_cosim.fmus.model import wnn_kernel
    with wnn_kernel.overridden(None):  # the numpy code, as a yardstick of this machine's speed in this run
        numpy_step = controller_step("asmc")
    numpy_us = per_call_us(numpy_step, 5000, 7)

    from c_fmus.build import build_c_fmu
    with tempfile.TemporaryDirectory() as tmp:
        integ, gain = build_c_fmu("CIntegrator", Path(tmp)), build_c_fmu("CGain", Path(tmp))
        trivial = parse_scenario(f'''
connections = ["integ.y -> gain.u"]
record = ["gain.y"]
[experiment]
stop = 20.0
step = 0.001
[components.integ]
fmu = "{integ}"
parameters = {{ u = 1.0 }}
[components.gain]
fmu = "{gain}"
''')
        per_step = []
        for _ in range(args.repeat):
            start = time.perf_counter()
            run(trivial)
            per_step.append((time.perf_counter() - start) / 20000 * 1e6)

    end_to_end = [] if args.no_end_to_end else _end_to_end(args.repeat)

    from asmc_cosim.fmus.model import robot_kernel
    print(f"WNN step in both the controller FMU and the direct simulator: {wnn_kernel.describe()}")
    print(f"plant step and sliding surface, likewise: {robot_kernel.describe()}")
    print(f"the master's step loop: {step_loop}")
    print(f"{'figure':<62} {'median':>10} {'target':>10}  verdict")
    rows = [("paper scenario 20 s @ 1 ms, three FMUs, Gauss-Seidel [s]", c, None),
            ("direct simulator, same scenario [s]", d, None),
            ("co-simulation / direct (per interleaved pair)", statistics.median(ratios), 1.5),
            ("  the least the floor allows, (direct + floor) / direct", statistics.median(
                (b + f * 1e-6 * STEPS) / b for b, f in zip(direct, floor)), None),
            ("real-time factor of the co-simulation (20 s / wall time)", 20.0 / c, -15.0),
            ("FMI-layer overhead per step, co-simulation - direct [us]", statistics.median(overheads), None),
            (f"  floor: the step's {len(mix)} calls on NullSlave [us]", floor_us, None),
            ("FMI-layer overhead / floor", statistics.median(overheads) / floor_us, 1.25),
            ("ASMC controller step, 16 nodes (compute + advance) [us]", asmc_us, 30.0),
            ("  the same step in the numpy code [us]", numpy_us, None),
            ("master cost per step, 2 trivial C FMUs [us]", statistics.median(per_step), None),
            *end_to_end]
    for name, value, target in rows:
        if target is None:
            print(f"{name:<62} {value:>10.3f}")
        elif target > 0:
            print(f"{name:<62} {value:>10.3f} {'<= ' + str(target):>10}  {'meets' if value <= target else 'MISSES'}")
        else:
            print(f"{name:<62} {value:>10.2f} {'>= ' + str(-target):>10}  {'meets' if value >= -target else 'MISSES'}")


#: A stock Python caches bytecode; a sandbox that sets PYTHONDONTWRITEBYTECODE would compile every
#: module of a command afresh each time, which no user's install does.
USER_ENV = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}


#: CPU time [s] (user and system, of all its processes) of each command _wall timed, by its argv's last word.
CPU_TIMES: dict[str, list[float]] = {}


def _wall(argv: list[str]) -> float:
    """Wall time [s] of one command in a fresh process, as a user types it; its CPU time into CPU_TIMES."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=USER_ENV)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime
    CPU_TIMES.setdefault(argv[-1], []).append(cpu)
    return wall


def _end_to_end(repeat: int) -> list[tuple]:
    """(name, median, target) rows of the commands' wall times, interleaved run by run."""
    cli = [sys.executable, "-m", "asmc_cosim.orchestrator.cli"]
    paper = str(ROOT / "scenarios" / "paper-constant.toml")
    variants = ("smc", "asmc", "asmc-literal")
    times: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp_name = tmp
        for _ in range(repeat):
            for v in variants:
                times.setdefault(f"run {v}", []).append(_wall([*cli, "run", paper, "--variant", v, "--quiet", "--out",
                                                               f"{tmp}/run-{v}"]))
                if v == "asmc":  # the same run without its figure: what drawing it costs (issue 35 item 5)
                    times.setdefault("run asmc no plots", []).append(_wall(
                        [*cli, "run", paper, "--variant", v, "--quiet", "--no-plots", "--out", f"{tmp}/bare-{v}"]))
                start = time.perf_counter()  # the bare direct simulator, in this process
                simulate(paper_plant("constant"), paper_controller(v), paper_reference(), 20.0, 1e-3)
                times.setdefault(f"direct {v}", []).append(time.perf_counter() - start)
            # the three paper variants the runs above measured (the scenario also has asmc-improved)
            chosen = [arg for v in variants for arg in ("--variant", v)]
            times.setdefault("compare", []).append(_wall([*cli, "compare", paper, *chosen, "--quiet", "--out",
                                                          f"{tmp}/cmp"]))
            one_step = [*cli, "run", paper, "--stop", "0.001", "--no-plots", "--quiet"]
            times.setdefault("start-up", []).append(_wall(one_step))  # as typed: a supervised child
            times.setdefault("start-up in-process", []).append(_wall([*one_step, "--in-process"]))
            times.setdefault("imports", []).append(_wall([sys.executable, "-c", "import numpy, fmpy"]))
    med = {k: statistics.median(v) for k, v in times.items()}
    slowest = max(variants, key=lambda v: med[f"run {v}"])
    figure_cost = statistics.median(a - b for a, b in zip(times["run asmc"], times["run asmc no plots"]))
    return [("asmc-cosim run asmc with figures [s]", med["run asmc"], None),
            ("  the same --no-plots [s]", med["run asmc no plots"], None),
            ("  the figure's cost, with - without (per interleaved pair) [s]", figure_cost, 1.0),
            ("bare direct simulator of asmc [s]", med["direct asmc"], None),
            ("run with figures / direct simulator (asmc)", med["run asmc"] / med["direct asmc"], 2.0),
            ("asmc-cosim compare, three variants [s]", med["compare"], None),
            (f"compare / slowest single run ({slowest})", med["compare"] / med[f"run {slowest}"], 1.5),
            ("compare - (1.5 x slowest run) [s]", med["compare"] - 1.5 * med[f"run {slowest}"], 1.0),
            # a run's figure is drawn on the second core while it simulates: its CPU time, not its wall time,
            # is what three runs sharing two cores cost
            ("  floor: the three runs' CPU time over 2 cores / slowest run",
             sum(statistics.median(CPU_TIMES[f"{tmp_name}/run-{v}"]) for v in variants) / 2
             / med[f"run {slowest}"], None),
            ("  the compare's own CPU time over 2 cores / slowest run",
             statistics.median(CPU_TIMES[f"{tmp_name}/cmp"]) / 2 / med[f"run {slowest}"], None),
            ("CLI start-up, a one-step run as typed (supervised) [s]", med["start-up"], 0.5),
            ("  the same --in-process (one process, no supervisor) [s]", med["start-up in-process"], None),
            ("  floor: python -c 'import numpy, fmpy' [s]", med["imports"], None)]


if __name__ == "__main__":
    main()
