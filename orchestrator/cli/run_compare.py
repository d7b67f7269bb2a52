"""``run`` and ``compare``: co-simulate one variant, or every variant with one overlay figure and table."""
from __future__ import annotations

import argparse
import sys
from typing import Optional

from ..analysis.tables import FailedRow, print_table, steady_window_note
from .common import (EXIT_OK, EXIT_SIMULATION_FAILED, Progress, check_inputs, note_unrecordable, positive_float,
                     positive_int, scenario_args, supervision_args, time_limit)


def register(add) -> None:
    """run and compare."""
    run = add("run")
    scenario_args(run, {"help": "variant to run (default: the base scenario)"})
    supervision_args(run)
    run.add_argument("--parquet", action="store_true", help="results.parquet instead of results.csv (needs pyarrow)")
    run.add_argument("--strict", action="store_true", help="treat an FMU Warning as a failure")
    run.add_argument("--realtime", type=positive_float, nargs="?", const=1.0, metavar="FACTOR",
                     help="pace the run to the wall clock, FACTOR times real time (default 1; 2: twice as fast); "
                          "late steps and the achieved factor are reported")
    run.add_argument("--profile", action="store_true",
                     help="print where the wall time went: each FMU's doStep, get and set calls, and the master "
                          "(always in metadata.json)")
    run.set_defaults(func=_cmd_run)

    compare = add("compare")
    scenario_args(compare, {"action": "append", "help": "variant to include (repeatable; default: all)"})
    supervision_args(compare)
    compare.add_argument("--jobs", type=positive_int, metavar="N",
                         help="variants run at once, each a supervised run of its own (default: all, at most two per "
                              "core; needs --out; 1: one after the other in one child process)")
    compare.set_defaults(func=_cmd_compare)


def _cmd_run(args: argparse.Namespace) -> int:
    from ..api import plots_asked, run_scenario
    scenario = check_inputs(args)  # a supervised run's parent checks nothing: every bad input is found here
    note_unrecordable(scenario, args.quiet)
    result = run_scenario(scenario, variant=args.variant, overrides=args.set, out=args.out,
                          parquet=args.parquet, plots=plots_asked(args), strict=args.strict,
                          progress=Progress(args.variant or "run", args.quiet), time_limit=time_limit(args),
                          realtime=args.realtime)
    if args.profile:  # asked for, so printed even with --quiet
        _print_profile(result.metadata["profile"])
    if not args.quiet:
        simulated = (result.metadata.get("last_time") or result.scenario.experiment.start) - \
            result.scenario.experiment.start
        print(f"{result.metadata['message']} in {result.metadata['wall_time_s']:.2f} s ({simulated:g} s simulated)")
        if "realtime" in result.metadata:
            from ..realtime import describe
            print(describe(result.metadata["realtime"]))
        for warning in result.warnings[:5]:
            print(f"warning: {warning}", file=sys.stderr)
        more = result.metadata.get("warning_count", 0) - 5
        if more > 0:
            print(f"warning: ... and {more} more (listed in metadata.json)", file=sys.stderr)
        if result.metrics is not None:
            print_table({args.variant or result.scenario.name: result.metrics})
            steady_window_note(result.scenario, result.metrics)
        if args.out:
            print(f"results in {args.out}/")
    return EXIT_OK


def _print_profile(profile: dict) -> None:
    """Where the run's wall time went, one line per FMU and one for the master (--profile)."""
    wall = profile["wall_s"]
    rows = [(name, calls["doStep_s"], calls["get_s"], calls["set_s"]) for name, calls in profile["fmus"].items()]
    width = max([len("sleeping")] + [len(r[0]) for r in rows])
    print(f"{'wall time':<{width}} {'doStep [s]':>11} {'get [s]':>9} {'set [s]':>9} {'total [s]':>10} {'share':>7}")
    for name, do_step, get, set_ in rows:
        total = do_step + get + set_
        print(f"{name:<{width}} {do_step:>11.3f} {get:>9.3f} {set_:>9.3f} {total:>10.3f} {total / wall:>7.1%}")
    blank = " " * 31
    print(f"{'master':<{width}} {blank} {profile['master_s']:>10.3f} {profile['master_s'] / wall:>7.1%}")
    if "realtime_sleep_s" in profile:
        slept = profile["realtime_sleep_s"]
        print(f"{'sleeping':<{width}} {blank} {slept:>10.3f} {slept / wall:>7.1%}")
    print("An FMU whose outputs depend on its inputs computes them when they are read: its model's work is in get.")
    if "step_loop" in profile:
        print(f"Step loop: {profile['step_loop']}")


def _cmd_compare(args: argparse.Namespace) -> int:
    from ..api import compare_scenario, plots_asked
    scenario = check_inputs(args)
    note_unrecordable(scenario, args.quiet)
    from ..errors import VariantsFailed
    try:
        results, failed = compare_scenario(scenario, out=args.out, variants=args.variant, overrides=args.set,
                                           plots=plots_asked(args),
                                           progress_factory=lambda name: Progress(name, args.quiet),
                                           time_limit=time_limit(args)), {}
    except VariantsFailed as incomplete:
        results, failed = incomplete.results, incomplete.failed
    if not args.quiet:
        print_comparison(scenario, {name: r.metrics for name, r in results.items()}, args.out, failed, not args.no_plots)
    say_failed_variants(failed)
    return EXIT_SIMULATION_FAILED if failed else EXIT_OK


def print_comparison(scenario, metrics: dict, out, failed: Optional[dict] = None, plots: bool = True) -> None:
    """The end of a compare: the metrics table of the completed variants, a row for each failed one, a
    note on the steady window, where the files are."""
    print_table({**metrics, **{name: FailedRow(why) for name, why in (failed or {}).items()}})
    first = next((m for m in metrics.values() if m is not None), None)
    if scenario is not None and first is not None:
        steady_window_note(scenario, first)
    if out:
        shown = "comparison.png of the completed variants, " if failed else "comparison.png, "
        print(f"results in {out}/ ({shown if plots else ''}metrics.json, one folder per variant)")


def say_failed_variants(failed: dict) -> None:
    """One line on stderr per variant that did not complete, with its reason (the exit code is 1)."""
    for name, why in failed.items():
        print(f"asmc-cosim: compare: variant {name!r} did not complete: {why}", file=sys.stderr)
