"""What linear input extrapolation buys a Jacobi master (issue 15 item 7).

Run on demand: ``python benchmarks/bench_extrapolation.py [--stop 5]``.

For h = 4, 2, 1, 0.5 ms, with extrapolation "none" (inputs held) and "linear" (each input fed its
value extrapolated to the middle of the step from the last two values read):
- the C integrator chain (integrator -> gain -> lag; tests/c_fmus) against its continuous answer;
- the paper scenario (asmc, constant disturbance, the first ``--stop`` seconds) against Gauss-Seidel at
  the same step: the largest position difference [m].
Each error is printed with its observed order log2(e(2h) / e(h)).
"""
from __future__ import annotations

import argparse
import math
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from asmc_cosim.orchestrator.execution import run
from asmc_cosim.orchestrator.scenario import Experiment, configure
from asmc_cosim.orchestrator.scenario_files import load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
STEPS = (0.004, 0.002, 0.001, 0.0005)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stop", type=float, default=5.0, help="simulated seconds of the paper scenario")
    args = parser.parse_args()
    from c_fmus.build import MODELS, build_c_fmu
    from master.test_master_generic import chain
    with tempfile.TemporaryDirectory() as tmp:
        fmus = {name: build_c_fmu(name, Path(tmp)) for name in MODELS}
        chain_errors = {}
        for mode in ("none", "linear"):
            for h in STEPS:
                text = chain(fmus, algorithm="jacobi", step=h).replace(
                    'algorithm = "jacobi"', f'algorithm = "jacobi"\nextrapolation = "{mode}"')
                res = run(parse_scenario(text))
                exact = 6 * (res.time - 0.5) + 4.0 * np.exp(-res.time / 0.5)
                chain_errors.setdefault(mode, []).append(float(np.abs(res["lag.y"] - exact).max()))
    _table("C chain, Jacobi vs the continuous answer: max |lag.y error|", chain_errors)

    paper = load_scenario(ROOT / "scenarios" / "paper-constant.toml")
    paper_errors = {}
    for h in STEPS:
        base = configure(paper, "asmc", {}, stop=args.stop, step=h)
        reference = run(base)
        for mode in ("none", "linear"):
            e = base.experiment
            res = run(replace(base, experiment=Experiment.make(e.start, e.stop, e.step, "jacobi", "benchmark", mode)))
            gap = np.hypot(res["plant.x"] - reference["plant.x"], res["plant.y"] - reference["plant.y"]).max()
            paper_errors.setdefault(mode, []).append(float(gap))
    _table(f"paper scenario (asmc, first {args.stop:g} s), Jacobi vs Gauss-Seidel: max position gap [m]",
           paper_errors)


def _table(title: str, errors: dict[str, list[float]]) -> None:
    print(title)
    print(f"{'h [ms]':>8} {'held':>12} {'order':>6} {'linear':>12} {'order':>6} {'linear/held':>12}")
    for i, h in enumerate(STEPS):
        row = f"{h * 1e3:>8g}"
        for mode in ("none", "linear"):
            e = errors[mode]
            order = f"{math.log2(e[i - 1] / e[i]):.2f}" if i and e[i] > 0 else ""
            row += f" {e[i]:>12.4e} {order:>6}"
        print(row + f" {errors['linear'][i] / errors['none'][i]:>12.3f}")
    print()


if __name__ == "__main__":
    main()
