"""What the commands share: exit codes, progress display, the arguments of the commands that run a
scenario, argument types, and the input checks that make exit 2."""
from __future__ import annotations

import argparse
import os
import sys

from ..errors import InputError

EXIT_OK, EXIT_SIMULATION_FAILED, EXIT_BAD_INPUT = 0, 1, 2


class Lines:
    """Progress for a log: a line at most every PROGRESS_INTERVAL_S seconds (and the last one)."""

    def __init__(self) -> None:
        import time

        from ..supervisor import PROGRESS_INTERVAL_S
        self._interval = PROGRESS_INTERVAL_S
        self._clock, self._next = time.monotonic, time.monotonic() + PROGRESS_INTERVAL_S

    def due(self, last: bool) -> bool:
        if last or self._clock() >= self._next:
            self._next = self._clock() + self._interval
            return True
        return False


class Progress:
    """A one-line progress bar on stderr on a terminal; elsewhere a progress line every few seconds
    (none with --quiet)."""

    def __init__(self, label: str, quiet: bool) -> None:
        from ..supervisor import stderr_is_terminal
        self.label, self.enabled = label, not quiet
        self.lines = None if stderr_is_terminal() else Lines()

    def __call__(self, k: int, n: int) -> None:
        if not self.enabled:
            return
        if self.lines is not None:
            if self.lines.due(k == n):
                print(f"progress: {self.label} {100 * k / max(n, 1):5.1f}% ({k} of {n} steps)", file=sys.stderr,
                      flush=True)
            return
        done = int(30 * k / max(n, 1))
        sys.stderr.write(f"\r{self.label:<14} [{'#' * done}{' ' * (30 - done)}] {100 * k / max(n, 1):5.1f}%")
        if k == n:
            sys.stderr.write("\n")
        sys.stderr.flush()


def time_limit(args: argparse.Namespace):
    """--timeout in the supervised child: the supervisor's deadline, so a slow run stops at a step boundary
    as "timed out" (the supervisor kills only a call that does not return)."""
    from ..execution import TimeLimit
    from ..supervisor import DEADLINE_ENV
    deadline = os.environ.get(DEADLINE_ENV)
    return TimeLimit(float(deadline), args.timeout, "--timeout") if args.timeout and deadline else None


def note_unrecordable(scenario, quiet: bool) -> None:
    """Once per command: the outputs no results file can hold, and the rows an output interval leaves out."""
    from ..scenario import unrecordable_outputs
    left_out = unrecordable_outputs(scenario)
    if left_out and not quiet:
        print(f"asmc-cosim: not recorded, of a type that cannot be: {', '.join(left_out[:10])}"
              + (f" and {len(left_out) - 10} more" if len(left_out) > 10 else ""), file=sys.stderr)
    exp = scenario.experiment
    if exp.output_every > 1 and not quiet:
        print(f"asmc-cosim: note: the results hold every {ordinal(exp.output_every)} communication point (output_interval "
              f"{exp.output_interval:g} s) and the last; the metrics are computed from those rows", file=sys.stderr)


def ordinal(n: int) -> str:
    """2nd, 3rd, 10th, 11th, 21st."""
    suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix}"


def check_inputs(args: argparse.Namespace):
    """Everything that makes bad input (exit 2), without instantiating: scenario, variants, --set values,
    then the --out folder; returns the scenario (with --stop and --step applied)."""
    from ..scenario import configure
    from ..scenario_files import override_pairs
    if getattr(args, "parquet", False):  # before the scenario is loaded (and its FMUs perhaps built)
        from ..observers import require_pyarrow
        require_pyarrow()
    if args.command == "compare" and args.jobs and not args.out:
        raise InputError("--jobs needs --out: variants run in parallel as runs of their own, each writing its "
                         "folder (without --out they run one after the other)")
    scenario = load_scenario_of(args)
    variants = args.variant if isinstance(args.variant, list) else [args.variant]
    twice = sorted({v for v in variants if v is not None and variants.count(v) > 1})
    if twice:  # ran once and refused the second time, as two runs into one folder
        raise InputError(f"--variant {', '.join(twice)} is named more than once")
    pairs = override_pairs(args.set)
    for variant in variants or [None]:
        configure(scenario, variant, pairs)
    if getattr(args, "out", None):
        from ..results_folder import check_available
        check_available(args.out)  # another run writing there: exit 2 now, before a child starts
    return scenario


def load_scenario_of(args: argparse.Namespace):
    """The scenario (TOML or .ssp) with the command's --stop and --step applied."""
    from ..scenario import configure
    from ..scenario_files import load_scenario
    scenario = load_scenario(args.scenario, step=args.step)
    return configure(scenario, stop=getattr(args, "stop", None), step=args.step,
                     output_interval=getattr(args, "output_interval", None))


def scenario_args(p: argparse.ArgumentParser, variant_help: dict) -> None:
    """The arguments of the commands that run a scenario: the file, experiment overrides, results and figures."""
    p.add_argument("scenario", help="scenario file (TOML) or SSP package (.ssp)")
    p.add_argument("--step", type=positive_float, help="communication step [s] (overrides the scenario's; "
                   "needed for an .ssp written without our annotation)")
    p.add_argument("--stop", type=float, help="stop time [s] (overrides the scenario's)")
    p.add_argument("--output-interval", type=positive_float, metavar="SECONDS",
                   help="record every communication point this far apart (a whole multiple of the step; "
                        "default: the scenario's output_interval, else every point)")
    p.add_argument("--set", action="append", default=[], metavar="COMP.VAR=VALUE",
                   help="override a parameter or start value (repeatable; the value is read as TOML)")
    p.add_argument("--out", help="folder for the results")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--svg", action="store_true", help="write each figure as SVG too (default: PNG only)")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no table")
    p.add_argument("--variant", **variant_help)


def supervision_args(p: argparse.ArgumentParser) -> None:
    """--timeout and --in-process: the commands run in a supervised child."""
    p.add_argument("--timeout", type=positive_float, metavar="SECONDS",
                   help="stop the whole command after this wall time (a hung FMU is killed)")
    p.add_argument("--in-process", action="store_true",
                   help="co-simulate in this process instead of a supervised child (debuggers, profilers); "
                        "a crashing FMU then takes the command down")


def positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def whole_number_from(minimum: int, meaning: str = ""):
    """An argparse type: a whole number >= ``minimum`` (``meaning`` says what the minimum does)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a whole number, got {text}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}{meaning}, got {text}")
        return value
    return parse


positive_int = whole_number_from(1)
non_negative_int = whole_number_from(0, " (0: serially in this process)")
