"""``direct``: the paper's experiment through the direct (non-FMI) simulator."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..analysis.tables import print_table
from ..errors import InputError
from .common import EXIT_OK, EXIT_SIMULATION_FAILED, positive_float


#: The controller variants of ``direct``: the keys of fmus.model.paper.VARIANTS (named here so that the
#: parser needs no numpy; a test keeps the two equal).
DIRECT_VARIANTS = ("smc", "smc-robust", "asmc", "asmc-literal", "asmc-improved", "asmc-projection")


def register(add) -> None:
    """direct: the paper's experiment without FMI."""
    direct = add("direct")
    direct.add_argument("--disturbance", choices=["none", "constant", "sinusoidal", "both"], default="both",
                        help="the wheel torque disturbances (default both: the paper's constant (0.5, 2) N m, then its "
                        "sinusoidal (2 cos 2t, 2 sin 2t) N m)")
    direct.add_argument("--variant", action="append", choices=DIRECT_VARIANTS,
                        help="controller variant (repeatable; default: all)")
    direct.add_argument("--stop", type=positive_float, default=20.0, help="stop time [s] (default 20)")
    direct.add_argument("--step", type=positive_float, default=1e-3, help="sampling step [s] (default 0.001)")
    direct.add_argument("--out", help="folder for metrics.json")
    direct.set_defaults(func=_cmd_direct)


def _cmd_direct(args: argparse.Namespace) -> int:
    """The paper's experiment through the direct (non-FMI) simulator, all variants."""
    from asmc_cosim.fmus.model import SimulationDiverged, result_metrics, simulate, step_count
    from asmc_cosim.fmus.model.paper import paper_controller, paper_plant, paper_reference
    try:
        step_count(0.0, args.stop, args.step)
    except ValueError as err:  # the model's own check, as bad input (exit 2) before any run
        raise InputError(f"--stop {args.stop!r}, --step {args.step!r}: {err}") from None
    disturbances = ["constant", "sinusoidal"] if args.disturbance == "both" else [args.disturbance]
    table, status = {}, EXIT_OK
    for dist in disturbances:
        for variant in args.variant or DIRECT_VARIANTS:
            try:
                result = simulate(paper_plant(dist), paper_controller(variant), paper_reference(), args.stop, args.step)
            except SimulationDiverged as err:
                print(f"{dist}/{variant}: {err}", file=sys.stderr)
                status = EXIT_SIMULATION_FAILED
                continue
            table.setdefault(dist, {})[variant] = result_metrics(result)
    print_table({f"{d}/{v}": m for d, vs in table.items() for v, m in vs.items()}, first="disturbance/variant")
    if any(paper_controller(variant).network is not None for variant in args.variant or DIRECT_VARIANTS):
        from asmc_cosim.fmus.model import wnn_kernel
        print(f"WNN step: {wnn_kernel.describe()}")
    from asmc_cosim.fmus.model import robot_kernel
    print(f"Plant step and sliding surface: {robot_kernel.describe()}")
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        from ..observers import write_json
        write_json(out / "metrics.json", table)
        print(f"metrics written to {out / 'metrics.json'}")
    return status
