"""``asmc-cosim``: one command-line entry point with subcommands.

Exit codes: 0 success, 1 simulation failure, 2 bad input.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

from fmus.model import SimulationDiverged, result_metrics, simulate
from fmus.model.paper import DISTURBANCES, STEP, T_STOP, VARIANTS, paper_controller, paper_plant, paper_reference

EXIT_OK, EXIT_SIMULATION_FAILED, EXIT_BAD_INPUT = 0, 1, 2

#: Metrics shown in the comparison table (all are written to metrics.json).
TABLE_METRICS = ("rms_position_error_steady_m", "final_position_error_m", "rms_heading_error_steady_rad",
                 "peak_torque_Nm", "torque_variation_rate_steady_Nm_per_s")


def _cmd_direct(args: argparse.Namespace) -> int:
    """The paper's experiment through the direct (non-FMI) simulator, all variants."""
    disturbances = ["constant", "sinusoidal"] if args.disturbance == "both" else [args.disturbance]
    table: dict[str, dict[str, dict[str, float]]] = {}
    status = EXIT_OK
    for dist in disturbances:
        for variant in args.variant or list(VARIANTS):
            try:
                result = simulate(paper_plant(dist), paper_controller(variant), paper_reference(),
                                  args.stop, args.step)
            except SimulationDiverged as err:
                print(f"{dist}/{variant}: {err}", file=sys.stderr)
                status = EXIT_SIMULATION_FAILED
                continue
            table.setdefault(dist, {})[variant] = result_metrics(result)
    _print_table(table)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "metrics.json").write_text(json.dumps(table, indent=2, allow_nan=True))
        print(f"metrics written to {out / 'metrics.json'}")
    return status


def _cmd_build(args: argparse.Namespace) -> int:
    """Build the FMUs into a folder."""
    from fmus.build import FMUS, build_all
    for name, path in build_all(Path(args.out), args.names or FMUS).items():
        print(f"{name}: {path}")
    return EXIT_OK


def _print_table(table: dict) -> None:
    header = f"{'disturbance':<12} {'variant':<13}" + "".join(f" {m:>24}" for m in TABLE_METRICS)
    print(header)
    print("-" * len(header))
    for dist, variants in table.items():
        for variant, metrics in variants.items():
            print(f"{dist:<12} {variant:<13}" + "".join(f" {metrics[m]:>24.4g}" for m in TABLE_METRICS))


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="asmc-cosim", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    direct = sub.add_parser("direct", help="run the paper's experiment through the direct (non-FMI) simulator")
    direct.add_argument("--disturbance", choices=[*DISTURBANCES, "both"], default="both")
    direct.add_argument("--variant", action="append", choices=list(VARIANTS),
                        help="controller variant (repeatable; default: all)")
    direct.add_argument("--stop", type=_positive_float, default=T_STOP, help="stop time [s] (default 20)")
    direct.add_argument("--step", type=_positive_float, default=STEP, help="sampling step [s] (default 0.001)")
    direct.add_argument("--out", help="folder for metrics.json")
    direct.set_defaults(func=_cmd_direct)
    build = sub.add_parser("build", help="build the RobotPlant, AsmcController and ReferenceTrajectory FMUs")
    build.add_argument("--out", required=True, help="folder for the .fmu files")
    build.add_argument("names", nargs="*", help="FMUs to build (default: all three)")
    build.set_defaults(func=_cmd_build)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse exits 2 on bad usage, 0 on --help
        return int(exc.code or 0)
    try:
        return args.func(args)
    except ValueError as err:
        print(f"asmc-cosim: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
