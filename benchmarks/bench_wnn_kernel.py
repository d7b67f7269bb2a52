"""The compiled WNN kernel against the numpy code: whether the paper's experiment moves, and the ASMC step.

    python benchmarks/bench_wnn_kernel.py [--plant constant] [--variant asmc] [--repeat 7]

Both implementations of :mod:`asmc_cosim.fmus.model.wnn` run in this process (the kernel is the one the
installed package compiled into the user's cache, see ``fmus/model/wnn_kernel.py``).  Prints (1) the
largest difference over every recorded signal of the paper's experiment (20 s at 1 ms, direct simulator)
and how many signals stay bit-identical (all of them, by design: ``fmus/model/wnn_kernel.c``); (2) the
ASMC step (compute + advance, 16 nodes), numpy against the kernel, medians of interleaved batches,
against issue 16's target.
"""
from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_control_core import controller_step, per_call_us  # noqa: E402

from asmc_cosim.fmus.model import simulate, wnn_kernel  # noqa: E402
from asmc_cosim.fmus.model.paper import STEP, T_STOP, paper_controller, paper_plant, paper_reference  # noqa: E402

VARIANTS = ("asmc", "asmc-literal", "asmc-improved")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plant", default="constant", choices=("constant", "sinusoidal"))
    parser.add_argument("--variant", default="asmc", choices=VARIANTS)
    parser.add_argument("--repeat", type=int, default=7)
    args = parser.parse_args()
    kernel = wnn_kernel.default()
    if kernel is None:
        sys.exit(f"no compiled kernel to measure: {wnn_kernel.describe()}")
    sides = (("numpy", None), ("kernel", kernel))
    runs = {}
    for name, used in sides:
        with wnn_kernel.overridden(used):
            runs[name] = simulate(paper_plant(args.plant), paper_controller(args.variant), paper_reference(),
                                  T_STOP, STEP)
    reference, moved = runs["numpy"], runs["kernel"]
    worst, where, same = 0.0, "", 0
    for signal in reference.signals:
        a, b = np.asarray(reference[signal], float), np.asarray(moved[signal], float)
        same += np.array_equal(a, b)
        difference = float(np.max(np.abs(a - b)))
        if difference > worst:
            worst, where = difference, signal
    print(f"kernel: {kernel.path}")
    print(f"paper experiment, {args.variant}, {args.plant} disturbance, {T_STOP:g} s at {STEP:g} s, direct:")
    difference = f"{worst:.3e} (in {where}, whose largest value is {float(np.max(np.abs(reference[where]))):.4g})" \
        if where else "0"
    print(f"  largest difference kernel - numpy: {difference}; {same} of {len(reference.signals)} signals "
          f"bit-identical; {'meets' if worst == 0.0 else 'MISSES'} bit-identity")
    times = {"numpy": [], "kernel": []}
    for k in range(args.repeat):
        for name, used in sides if k % 2 == 0 else sides[::-1]:
            with wnn_kernel.overridden(used):
                step = controller_step(args.variant)
            times[name].append(per_call_us(step, 2000, 3))
    numpy_us, kernel_us = statistics.median(times["numpy"]), statistics.median(times["kernel"])
    print(f"  ASMC step, 16 nodes (compute + advance): numpy {numpy_us:.1f} us, kernel {kernel_us:.1f} us "
          f"({kernel_us / numpy_us:.2f}); target <= 30 us: {'meets' if kernel_us <= 30 else 'MISSES'}")


if __name__ == "__main__":
    main()
