"""``compare`` with the variants in parallel: each variant is a supervised ``run`` of its own.

On a machine with more than one core, ``compare --out DIR`` runs its variants
as ``asmc-cosim run SCENARIO --variant NAME --out DIR/NAME``, as many at once
as ``--jobs`` allows, each in a supervised child process of its own (a crash
costs its variant only, and is reported with the FMU and call as for ``run``).
Each variant's files are exactly those ``run`` writes, so the results are
bit-identical to a serial compare (a test).  The compare's own files
(``metrics.json`` keyed by variant and ``comparison.png``) are then
made from the variants' files.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import sys
import time
from pathlib import Path

from .analysis.figure_process import IN_PROCESS_ENV, FigureProcess, worth_a_process
from .analysis.plots import figure_formats
from .api import compare_names, plots_asked, write_comparison
from .heartbeat import read_heartbeat
from .observers import read_results
from .results_folder import ResultsFolder
from .supervisor import EXIT_NOT_RUN, supervise_all


#: Variants run at once by default, per core.  The compare waits for its slowest variant: three equal
#: variants on two cores take two runs' time in pairs, one and a half with the cores shared by all three.
JOBS_PER_CORE = 2


def jobs_for(args: argparse.Namespace, variants: int) -> int:
    """How many variants run at once: --jobs, else all of them, at most JOBS_PER_CORE per core (at least 1)."""
    return max(1, min(args.jobs or JOBS_PER_CORE * (os.cpu_count() or 1), variants))


def variant_command(args: argparse.Namespace, variant: str, folder: Path) -> list[str]:
    """The ``run`` command of one variant, with the compare's scenario, --set, --stop, --step and --no-plots or --svg."""
    argv = ["run", args.scenario, "--variant", variant, "--out", str(folder), "--quiet"]
    for item in args.set:
        argv += ["--set", item]
    for option in ("stop", "step", "timeout", "output_interval"):
        if getattr(args, option, None) is not None:
            argv += [f"--{option.replace('_', '-')}", repr(getattr(args, option))]
    if args.no_plots:
        argv.append("--no-plots")
    elif args.svg:
        argv.append("--svg")
    return argv


def compare_in_parallel(args: argparse.Namespace, scenario) -> tuple[int, dict, dict]:
    """Run the compare described by ``args`` (with ``--out``) variant by variant in parallel; return the exit
    code, the metrics of each completed variant and why each other did not complete."""
    names = compare_names(scenario, args.variant)
    out = Path(args.out)
    plots = plots_asked(args)
    # the comparison's matplotlib imported while the variants run; theirs in their own processes: every
    # core is busy with a variant, a figure process of their own would draw no sooner
    drawer = FigureProcess() if figure_formats(plots) and worth_a_process() else None
    with ResultsFolder(out, keep=names), contextlib.ExitStack() as stack:
        if drawer is not None:
            stack.callback(drawer.close)
        commands = [variant_command(args, name, out / name) for name in names]
        progress = VariantProgress(names, scenario.experiment.steps + 1, args.quiet)
        try:
            codes = supervise_all(commands, args.timeout, parallel=jobs_for(args, len(names)), watch=progress,
                                  env={IN_PROCESS_ENV: "1"})
        finally:
            progress.end()
        failed = {name: _why(out / name, code) for name, code in zip(names, codes) if code != 0}
        runs = {}
        for name in names:
            if name in failed:
                continue
            time, signals = read_results(out / name / "results.csv")
            metrics_path = out / name / "metrics.json"
            metrics = json.loads(metrics_path.read_text()) if metrics_path.exists() else None
            runs[name] = (time, signals, metrics)
        write_comparison(scenario, runs, out, plots, failed, args.set, drawer)
    code = max(codes) if failed else 0
    return code, {name: metrics for name, (_, _, metrics) in runs.items()}, failed


def _why(folder: Path, code: int) -> str:
    """Why a variant's run did not complete: its metadata's message, else its exit code (it never started,
    or died before writing one)."""
    try:
        return json.loads((folder / "metadata.json").read_text())["message"]
    except (OSError, ValueError, KeyError, TypeError):
        return "not started" if code == EXIT_NOT_RUN else f"exit {code}, no metadata written"


class VariantProgress:
    """What a parallel compare shows while its variants run: each variant's state and simulated time, read
    from its child's heartbeat.  On a terminal one line redrawn twice a second; elsewhere (a log, CI) a
    ``progress:`` line every few seconds and when a variant ends; nothing with --quiet."""

    def __init__(self, names: list[str], rows: int, quiet: bool) -> None:
        from .supervisor import PROGRESS_INTERVAL_S, stderr_is_terminal
        self.names, self.rows, self.enabled = names, max(rows, 1), not quiet
        self.terminal = stderr_is_terminal()
        self.interval = 0.5 if self.terminal else PROGRESS_INTERVAL_S
        self.next_at, self.ended, self.drawn = 0.0, 0, False

    def __call__(self, running: dict, codes: list) -> None:
        ended = sum(code is not None for code in codes)
        now = time.monotonic()
        if not self.enabled or (now < self.next_at and ended == self.ended):
            return
        self.next_at, self.ended = now + self.interval, ended
        line = ", ".join(self._state(i, name, running, codes) for i, name in enumerate(self.names))
        if self.terminal:
            width = shutil.get_terminal_size((120, 20)).columns - 1
            sys.stderr.write("\r" + line[:width].ljust(width))
            self.drawn = True
        else:
            print(f"progress: {line}", file=sys.stderr)
        sys.stderr.flush()

    def _state(self, index: int, name: str, running: dict, codes: list) -> str:
        if codes[index] is not None:
            return f"{name} {'done' if codes[index] == 0 else 'failed'}"
        child = running.get(index)
        if child is None:
            return f"{name} waiting"
        try:
            beat = read_heartbeat(Path(child.beat))
        except (OSError, ValueError):
            return f"{name} starting"
        if not beat["steps"]:
            return f"{name} starting"
        return f"{name} {100 * beat['steps'] / self.rows:.0f}% (t = {beat['last_time']:.4g} s)"

    def end(self) -> None:
        if self.drawn:
            sys.stderr.write("\n")
            sys.stderr.flush()
