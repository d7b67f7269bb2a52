"""``compare`` with the variants in parallel: each variant is a supervised ``run`` of its own.

On a machine with more than one core, ``compare --out DIR`` runs its variants
as ``asmc-cosim run SCENARIO --variant NAME --out DIR/NAME``, as many at once
as ``--jobs`` allows, each in a supervised child process of its own (a crash
costs its variant only, and is reported with the FMU and call as for ``run``).
Each variant's files are exactly those ``run`` writes, so the results are
bit-identical to a serial compare (a test).  The compare's own files
(``metrics.json`` keyed by variant and ``comparison.png/.svg``) are then
made from the variants' files.
"""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from .api import compare_names, write_comparison
from .observers import read_results
from .results_folder import ResultsFolder
from .supervisor import EXIT_NOT_RUN, supervise_all


def jobs_for(args: argparse.Namespace, variants: int) -> int:
    """How many variants run at once: --jobs, else one per core (at most one per variant)."""
    return max(1, min(args.jobs or os.cpu_count() or 1, variants))


def variant_command(args: argparse.Namespace, variant: str, folder: Path) -> list[str]:
    """The ``run`` command of one variant, with the compare's scenario, --set, --stop, --step and --no-plots."""
    argv = ["run", args.scenario, "--variant", variant, "--out", str(folder), "--quiet"]
    for item in args.set:
        argv += ["--set", item]
    for option in ("stop", "step", "timeout"):
        if getattr(args, option) is not None:
            argv += [f"--{option}", repr(getattr(args, option))]
    if args.no_plots:
        argv.append("--no-plots")
    return argv


def compare_in_parallel(args: argparse.Namespace, scenario) -> tuple[int, dict, dict]:
    """Run the compare described by ``args`` (with ``--out``) variant by variant in parallel; return the exit
    code, the metrics of each completed variant and why each other did not complete."""
    names = compare_names(scenario, args.variant)
    out = Path(args.out)
    with ResultsFolder(out, keep=names):
        commands = [variant_command(args, name, out / name) for name in names]
        codes = supervise_all(commands, args.timeout, parallel=jobs_for(args, len(names)))
        failed = {name: _why(out / name, code) for name, code in zip(names, codes) if code != 0}
        runs = {}
        for name in names:
            if name in failed:
                continue
            time, signals = read_results(out / name / "results.csv")
            metrics_path = out / name / "metrics.json"
            metrics = json.loads(metrics_path.read_text()) if metrics_path.exists() else None
            runs[name] = (time, signals, metrics)
        write_comparison(scenario, runs, out, not args.no_plots, failed)
    code = max(codes) if failed else 0
    return code, {name: metrics for name, (_, _, metrics) in runs.items()}, failed


def _why(folder: Path, code: int) -> str:
    """Why a variant's run did not complete: its metadata's message, else its exit code (it never started,
    or died before writing one)."""
    try:
        return json.loads((folder / "metadata.json").read_text())["message"]
    except (OSError, ValueError, KeyError, TypeError):
        return "not started" if code == EXIT_NOT_RUN else f"exit {code}, no metadata written"
