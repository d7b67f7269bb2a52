"""``sweep``: Monte-Carlo and grid studies of a scenario on Dask."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..stop_signals import INTERRUPTS, last_received
from .common import EXIT_OK, EXIT_SIMULATION_FAILED, Lines, non_negative_int, positive_float, positive_int


def register(add) -> None:
    """sweep: Monte-Carlo and grid studies on Dask."""
    sweep = add("sweep")
    sweep.add_argument("sweepfile", help="sweep file (TOML)")
    sweep.add_argument("--workers", type=non_negative_int, help="local Dask process workers (default: one per CPU; "
                       "0: run serially in this process)")
    sweep.add_argument("--scheduler", help="address of an existing Dask scheduler, e.g. tcp://10.0.0.5:8786")
    sweep.add_argument("--scheduler-timeout", type=positive_float, default=10.0, metavar="SECONDS",
                       help="how long to wait for --scheduler to answer (default 10)")
    sweep.add_argument("--limit", type=positive_int, metavar="N",
                       help="run only the first N cases (each with every variant), for a quick look; "
                       "--resume later runs the rest")
    sweep.add_argument("--out", help="results folder (default results/sweeps/<name>)")
    sweep.add_argument("--resume", action="store_true", help="continue a sweep in --out: run only missing cases")
    sweep.add_argument("--no-plots", action="store_true", help="skip the report figures")
    sweep.add_argument("--svg", action="store_true", help="write each report figure as SVG too (default: PNG only)")
    sweep.add_argument("--quiet", action="store_true", help="no progress line, no table")
    sweep.add_argument("--in-process", action="store_true",
                       help="with --workers 0: run the cases in this process instead of a supervised child "
                            "(debuggers); an FMU that ends the process then ends the sweep unreported")
    sweep.set_defaults(func=_cmd_sweep)


class _SweepProgress:
    """cases done / total, failed, throughput and ETA on one line of stderr on a terminal; elsewhere a line
    every few seconds (none with --quiet)."""

    def __init__(self, quiet: bool) -> None:
        from ..supervisor import stderr_is_terminal
        self.enabled = not quiet
        self.lines = None if stderr_is_terminal() else Lines()

    def __call__(self, finished: int, failed: int, total: int, rate: float) -> None:
        if not self.enabled:
            return
        eta = (total - finished) / rate if rate > 0 else float("nan")
        if self.lines is not None:
            if self.lines.due(finished == total):
                print(f"progress: sweep {finished}/{total} runs, {failed} failed, {rate:.2f} runs/s, ETA {eta:.0f} s",
                      file=sys.stderr, flush=True)
            return
        sys.stderr.write(f"\rsweep {finished:>6}/{total} runs  failed {failed:<5} {rate:6.2f} runs/s  ETA {eta:6.0f} s")
        if finished == total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def _cmd_sweep(args: argparse.Namespace) -> int:
    from ..api import plots_asked
    from ..sweep import load_sweep, run_sweep
    from ..sweep.report import variant_statistics
    sweep = load_sweep(args.sweepfile)
    out = Path(args.out or Path("results") / "sweeps" / sweep.name)
    try:
        outcome = run_sweep(sweep, out, workers=args.workers, scheduler=args.scheduler, resume=args.resume,
                            limit=args.limit, scheduler_timeout_s=args.scheduler_timeout,
                            progress=_SweepProgress(args.quiet), plots=plots_asked(args))
    except INTERRUPTS:
        print(f"asmc-cosim: sweep interrupted ({last_received() or 'Ctrl-C'}); the cases done are in {out}/ "
              "(rerun with --resume)", file=sys.stderr)
        return EXIT_SIMULATION_FAILED
    if not args.quiet:
        print(f"{outcome.jobs_run} runs in {outcome.wall_s:.1f} s ({outcome.cases_per_s:.2f} runs/s)"
              + (f", {outcome.jobs_skipped} already done" if outcome.jobs_skipped else "")
              + f"; {outcome.failed} failed of {len(outcome.rows)}")
        stats = variant_statistics(outcome.rows, sweep.variants, sweep.converged_metric)
        print(f"{'variant':<14} {'runs':>6} {'failed':>7} {'converged':>10} {'median':>12} {'p90':>12} {'worst':>12}"
              f"   ({sweep.converged_metric})")
        for variant, s in stats.items():
            print(f"{variant or 'base':<14} {s['cases']:>6} {s['failed']:>7} {100 * s['converged_fraction']:>9.1f}% "
                  f"{s['median']:>12.4g} {s['p90']:>12.4g} {s['max']:>12.4g}")
        files = ", ".join(p.name for p in outcome.summary_files)
        print(f"results in {out}/ ({files}{', report/' if not args.no_plots else ''})"
              + ("" if len(outcome.summary_files) > 1 else "; summary.parquet needs pyarrow"))
    return EXIT_OK
