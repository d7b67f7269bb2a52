"""Wall time of the paper scenario in this master vs Ecos, libcosim and an fmucontainer FMU, same FMUs.

Run on demand: ``python benchmarks/bench_masters.py``.  Every master runs the
same exported SSP (20 s at 1 ms, three FMUs); runs are interleaved and
medians quoted.  Our master records every step of 25 signals into memory;
the others step without recording (``step(20000)``), which favours them.
The container (one FMU holding the system, run by fmpy's simulate_fmu,
recording one signal) is reported for information.  Targets: ours / Ecos
<= 1.0, ours / libcosim < 1.
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from asmc_cosim.orchestrator.execution import run
from asmc_cosim.orchestrator.scenario_files import load_scenario
from asmc_cosim.orchestrator.ssp import PARAMETER_SET, export_ssp, load_ssp

ROOT = Path(__file__).resolve().parent.parent


def ecos(package: Path) -> float:
    from ecospy import EcosSimulation
    start = time.perf_counter()
    sim = EcosSimulation(ssp_path=str(package), step_size=1e-3)
    sim.init(parameter_set=PARAMETER_SET)
    sim.step(20000)
    sim.terminate()
    sim.free()
    return time.perf_counter() - start


def libcosim(package: Path) -> float:
    from libcosimpy.CosimExecution import CosimExecution
    start = time.perf_counter()
    execution = CosimExecution.from_ssp_file(str(package), step_size=1_000_000)
    execution.step(20000)
    del execution
    return time.perf_counter() - start


def container(fmu: Path) -> float:
    from fmpy import simulate_fmu
    start = time.perf_counter()
    simulate_fmu(str(fmu), stop_time=20.0, step_size=1e-3, output_interval=1e-3, output=["plant__x"],
                 fmi_type="CoSimulation")
    return time.perf_counter() - start


def ours(package: Path, cache: Path, algorithm: str) -> float:
    scenario = load_ssp(package, cache=cache).with_experiment(algorithm=algorithm)
    start = time.perf_counter()
    run(scenario)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        package = export_ssp(load_scenario(ROOT / "scenarios" / "paper-constant.toml"), Path(tmp) / "paper.ssp",
                             variant="asmc")
        cache = Path(tmp) / "cache"
        from asmc_cosim.orchestrator.crosscheck import container_fmu
        scenario = load_scenario(ROOT / "scenarios" / "paper-constant.toml").with_variant("asmc")
        fmu = container_fmu(scenario, Path(tmp) / "container", [("plant", "x")])
        times = {"asmc-cosim gauss-seidel": [], "asmc-cosim jacobi": [], "ecospy": [], "libcosimpy": [],
                 "fmucontainer (fmpy)": []}
        for _ in range(args.repeat):
            times["asmc-cosim gauss-seidel"].append(ours(package, cache, "gauss-seidel"))
            times["asmc-cosim jacobi"].append(ours(package, cache, "jacobi"))
            times["ecospy"].append(ecos(package))
            times["libcosimpy"].append(libcosim(package))
            times["fmucontainer (fmpy)"].append(container(fmu))
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"{'master (20 s paper scenario, 1 ms, 3 FMUs)':<46} {'median [s]':>11}")
    for name, value in med.items():
        print(f"{name:<46} {value:>11.3f}")
    jac = med["asmc-cosim jacobi"]
    for other, target in (("ecospy", "<= 1.0"), ("libcosimpy", "< 1.0"), ("fmucontainer (fmpy)", "none")):
        ratio = jac / med[other]
        ok = ratio <= 1.0 if other != "libcosimpy" else ratio < 1.0
        verdict = "(for information)" if target == "none" else f"target {target}: {'meets' if ok else 'MISSES'}"
        print(f"ratio asmc-cosim (jacobi) / {other:<20} {ratio:>7.3f}   {verdict}")


if __name__ == "__main__":
    main()
