"""``asmc-cosim``: one command-line entry point with subcommands.

Exit codes: 0 success, 1 simulation failure (or validation problems found),
2 bad input (scenario, FMU file, arguments).
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
from pathlib import Path
from typing import Optional, Sequence

from .errors import WRITE_ERRNOS, InputError
from .stop_signals import INTERRUPTS, last_received

EXIT_OK, EXIT_SIMULATION_FAILED, EXIT_BAD_INPUT = 0, 1, 2

#: Metrics shown in tables (all are written to metrics.json).
TABLE_METRICS = ("rms_position_error_steady_m", "final_position_error_m", "rms_heading_error_steady_rad",
                 "peak_torque_Nm", "torque_variation_rate_steady_Nm_per_s")



class _Lines:
    """Progress for a log: a line at most every PROGRESS_INTERVAL_S seconds (and the last one)."""

    def __init__(self) -> None:
        import time

        from .supervisor import PROGRESS_INTERVAL_S
        self._interval = PROGRESS_INTERVAL_S
        self._clock, self._next = time.monotonic, time.monotonic() + PROGRESS_INTERVAL_S

    def due(self, last: bool) -> bool:
        if last or self._clock() >= self._next:
            self._next = self._clock() + self._interval
            return True
        return False


class _Progress:
    """A one-line progress bar on stderr on a terminal; elsewhere a progress line every few seconds
    (none with --quiet)."""

    def __init__(self, label: str, quiet: bool) -> None:
        from .supervisor import stderr_is_terminal
        self.label, self.enabled = label, not quiet
        self.lines = None if stderr_is_terminal() else _Lines()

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


def _print_table(rows: dict[str, dict], first: str = "variant") -> None:
    width = max([16, len(first) + 1, *(len(label) + 1 for label in rows)])
    header = f"{first:<{width}}" + "".join(f" {m:>24}" for m in TABLE_METRICS)
    print(header)
    print("-" * len(header))
    for label, metrics in rows.items():
        if metrics is None:
            print(f"{label:<{width}} (no [analysis.tracking] in the scenario)")
            continue
        if isinstance(metrics, _Failed):
            first_line = metrics.splitlines()[0] if metrics else ""
            print(f"{label:<{width}} did not complete: {first_line[:100]}{'...' if len(first_line) > 100 else ''}")
            continue
        cells = "".join(f" {metrics[m]:>24.4g}" if metrics[m] is not None else f" {'n/a':>24}" for m in TABLE_METRICS)
        print(f"{label:<{width}}{cells}")


def _steady_window_note(scenario, metrics: dict) -> None:
    """Say so when the steady window is not the scenario's (a --stop before its steady_start)."""
    wanted = (scenario.analysis.get("tracking") or {}).get("steady_start")
    start = metrics.get("steady_window_start_s") if metrics else None
    if wanted is not None and start is not None and start != wanted:
        print(f"note: the metrics' steady window is [{start:g}, {metrics['steady_window_end_s']:g}] s, the second "
              f"half of this run: the scenario's steady_start = {wanted:g} s is not inside it", file=sys.stderr)


def _time_limit(args: argparse.Namespace):
    """--timeout in the supervised child: the supervisor's deadline, so a slow run stops at a step boundary
    as "timed out" (the supervisor kills only a call that does not return)."""
    from .execution import TimeLimit
    from .supervisor import DEADLINE_ENV
    deadline = os.environ.get(DEADLINE_ENV)
    return TimeLimit(float(deadline), args.timeout, "--timeout") if args.timeout and deadline else None


def _note_unrecordable(scenario, quiet: bool) -> None:
    """Once per command: the outputs no results file can hold, and the rows an output interval leaves out."""
    from .scenario import unrecordable_outputs
    left_out = unrecordable_outputs(scenario)
    if left_out and not quiet:
        print(f"asmc-cosim: not recorded, of a type that cannot be: {', '.join(left_out[:10])}"
              + (f" and {len(left_out) - 10} more" if len(left_out) > 10 else ""), file=sys.stderr)
    exp = scenario.experiment
    if exp.output_every > 1 and not quiet:
        print(f"asmc-cosim: note: the results hold every {_ordinal(exp.output_every)} communication point (output_interval "
              f"{exp.output_interval:g} s) and the last; the metrics are computed from those rows", file=sys.stderr)


def _ordinal(n: int) -> str:
    """2nd, 3rd, 10th, 11th, 21st."""
    suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix}"


def _cmd_run(args: argparse.Namespace) -> int:
    from .api import plots_asked, run_scenario
    scenario = _check_inputs(args)  # a supervised run's parent checks nothing: every bad input is found here
    _note_unrecordable(scenario, args.quiet)
    result = run_scenario(scenario, variant=args.variant, overrides=args.set, out=args.out,
                          parquet=args.parquet, plots=plots_asked(args), strict=args.strict,
                          progress=_Progress(args.variant or "run", args.quiet), time_limit=_time_limit(args),
                          realtime=args.realtime)
    if args.profile:  # asked for, so printed even with --quiet
        _print_profile(result.metadata["profile"])
    if not args.quiet:
        simulated = (result.metadata.get("last_time") or result.scenario.experiment.start) - \
            result.scenario.experiment.start
        print(f"{result.metadata['message']} in {result.metadata['wall_time_s']:.2f} s ({simulated:g} s simulated)")
        if "realtime" in result.metadata:
            from .realtime import describe
            print(describe(result.metadata["realtime"]))
        for warning in result.warnings[:5]:
            print(f"warning: {warning}", file=sys.stderr)
        more = result.metadata.get("warning_count", 0) - 5
        if more > 0:
            print(f"warning: ... and {more} more (listed in metadata.json)", file=sys.stderr)
        if result.metrics is not None:
            _print_table({args.variant or result.scenario.name: result.metrics})
            _steady_window_note(result.scenario, result.metrics)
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
    from .api import compare_scenario, plots_asked
    scenario = _check_inputs(args)
    _note_unrecordable(scenario, args.quiet)
    from .errors import VariantsFailed
    try:
        results, failed = compare_scenario(scenario, out=args.out, variants=args.variant, overrides=args.set,
                                           plots=plots_asked(args),
                                           progress_factory=lambda name: _Progress(name, args.quiet),
                                           time_limit=_time_limit(args)), {}
    except VariantsFailed as incomplete:
        results, failed = incomplete.results, incomplete.failed
    if not args.quiet:
        print_comparison(scenario, {name: r.metrics for name, r in results.items()}, args.out, failed, not args.no_plots)
    _say_failed_variants(failed)
    return EXIT_SIMULATION_FAILED if failed else EXIT_OK


def print_comparison(scenario, metrics: dict, out, failed: Optional[dict] = None, plots: bool = True) -> None:
    """The end of a compare: the metrics table of the completed variants, a row for each failed one, a
    note on the steady window, where the files are."""
    _print_table({**metrics, **{name: _Failed(why) for name, why in (failed or {}).items()}})
    first = next((m for m in metrics.values() if m is not None), None)
    if scenario is not None and first is not None:
        _steady_window_note(scenario, first)
    if out:
        shown = "comparison.png of the completed variants, " if failed else "comparison.png, "
        print(f"results in {out}/ ({shown if plots else ''}metrics.json, one folder per variant)")


class _Failed(str):
    """A table row for a variant that did not complete: its reason."""


def _say_failed_variants(failed: dict) -> None:
    """One line on stderr per variant that did not complete, with its reason (the exit code is 1)."""
    for name, why in failed.items():
        print(f"asmc-cosim: compare: variant {name!r} did not complete: {why}", file=sys.stderr)


def _check_inputs(args: argparse.Namespace):
    """Everything that makes bad input (exit 2), without instantiating: scenario, variants, --set values,
    then the --out folder; returns the scenario (with --stop and --step applied)."""
    from .scenario import configure
    from .scenario_files import override_pairs
    if getattr(args, "parquet", False):  # before the scenario is loaded (and its FMUs perhaps built)
        from .observers import require_pyarrow
        require_pyarrow()
    if args.command == "compare" and args.jobs and not args.out:
        raise InputError("--jobs needs --out: variants run in parallel as runs of their own, each writing its "
                         "folder (without --out they run one after the other)")
    scenario = _load(args)
    variants = args.variant if isinstance(args.variant, list) else [args.variant]
    twice = sorted({v for v in variants if v is not None and variants.count(v) > 1})
    if twice:  # ran once and refused the second time, as two runs into one folder
        raise InputError(f"--variant {', '.join(twice)} is named more than once")
    pairs = override_pairs(args.set)
    for variant in variants or [None]:
        configure(scenario, variant, pairs)
    if getattr(args, "out", None):
        from .results_folder import check_available
        check_available(args.out)  # another run writing there: exit 2 now, before a child starts
    return scenario


def _load(args: argparse.Namespace):
    """The scenario (TOML or .ssp) with the command's --stop and --step applied."""
    from .scenario import configure
    from .scenario_files import load_scenario
    scenario = load_scenario(args.scenario, step=args.step)
    return configure(scenario, stop=getattr(args, "stop", None), step=args.step,
                     output_interval=getattr(args, "output_interval", None))


def _cmd_export_ssp(args: argparse.Namespace) -> int:
    from .ssp import export_ssp
    scenario = _load(args)
    print(f"written {export_ssp(scenario, args.output, variant=args.variant)}")
    return EXIT_OK


def _cmd_crosscheck(args: argparse.Namespace) -> int:
    from .crosscheck import crosscheck, report
    from .extras import MASTER_MODULES
    from .extras import require
    masters = [m.strip() for m in args.masters.split(",") if m.strip()]
    for master in masters:
        if master in MASTER_MODULES:
            require(f"crosscheck with master {master!r}", [MASTER_MODULES[master]], "interop")
    scenario = _load(args)
    results, compared, skipped = crosscheck(scenario, variant=args.variant, masters=masters,
                                            tolerance=args.tolerance,
                                            progress=lambda master: print(f"progress: crosscheck running {master}",
                                                                          file=sys.stderr, flush=True))
    print(report(results, compared, skipped, args.tolerance))
    passed = sum(r.passed for r in results[1:])
    verdict = "PASS" if passed == len(results) - 1 else "FAIL"
    print(f"crosscheck: {verdict}: {passed} of {len(results) - 1} masters agree with asmc-cosim within "
          f"{args.tolerance:g}")
    return EXIT_OK if verdict == "PASS" else EXIT_SIMULATION_FAILED


class _SweepProgress:
    """cases done / total, failed, throughput and ETA on one line of stderr on a terminal; elsewhere a line
    every few seconds (none with --quiet)."""

    def __init__(self, quiet: bool) -> None:
        from .supervisor import stderr_is_terminal
        self.enabled = not quiet
        self.lines = None if stderr_is_terminal() else _Lines()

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
    from .api import plots_asked
    from .sweep import load_sweep, run_sweep
    from .sweep.report import variant_statistics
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


def _cmd_export_crosscheck(args: argparse.Namespace) -> int:
    from . import xcfiles
    from .extras import require
    require("export-crosscheck (fmpy's cross-check validation)", ["scipy"], "interop")
    folders = xcfiles.export(Path(args.out), stop=args.stop, step=args.step)
    for folder in folders:
        print(f"written {folder}/")
    return _verify_folders(folders, ["asmc-cosim", "fmpy"])


def _cmd_verify_crosscheck(args: argparse.Namespace) -> int:
    from .extras import require
    require("verify-crosscheck (fmpy's cross-check validation)", ["scipy"], "interop")
    folders = []
    for root in map(Path, args.folder):
        found = sorted(p.parent for p in root.rglob("*_ref.opt"))
        if not found:
            raise InputError(f"{root}: no cross-check folder (no *_ref.opt file) found")
        folders += found
    return _verify_folders(folders, args.master or ["asmc-cosim", "fmpy"])


def _verify_folders(folders: list, masters: list[str]) -> int:
    from fmpy.cross_check.validate_vendor_repo import validate_test_fmu

    from . import xcfiles
    status = EXIT_OK
    print(f"{'model':<22} {'layout':<8} " + " ".join(f"{m:<12}" for m in masters))
    for folder in folders:
        problems = validate_test_fmu(str(folder))
        cells = []
        for master in masters:
            problem = xcfiles.verify(folder, master)
            cells.append("passed" if problem is None else "FAILED")
            if problem is not None:
                print(f"{folder.name}: {master}: {problem}", file=sys.stderr)
        if problems or "FAILED" in cells:
            status = EXIT_SIMULATION_FAILED
        for problem in problems:
            print(f"{folder.name}: {problem}", file=sys.stderr)
        print(f"{folder.name:<22} {'ok' if not problems else 'PROBLEMS':<8} " + " ".join(f"{c:<12}" for c in cells))
    return status


def _cmd_validate(args: argparse.Namespace) -> int:
    from fmpy.validation import validate_fmu

    from .fmu import BINARY_KINDS, FmuUnusableError, open_fmu
    status = EXIT_OK
    for path in args.fmu:
        try:
            archive = open_fmu(path)  # not an FMU at all (missing, not a zip, ...): FmuLoadError, exit 2
        except FmuUnusableError as err:  # an FMU the master cannot load here: a problem found, as fmpy's are
            status = EXIT_SIMULATION_FAILED
            print(f"{path}: 1 problem(s)\n  {str(err).removeprefix(f'{path}: ')}")
            continue
        problems = validate_fmu(str(path))
        if problems:
            status = EXIT_SIMULATION_FAILED
            print(f"{path}: {len(problems)} problem(s)")
            for problem in problems:
                print(f"  {problem}")
        else:
            print(f"{path}: valid")
        print(f"  binary: {BINARY_KINDS[archive.kind]}")
    return status


def _cmd_conform(args: argparse.Namespace) -> int:
    from .conform import exit_code, format_table, report_json, run_checks
    from .observers import write_json
    if args.list:
        from .conform.checks import CHECKS
        for check in CHECKS:
            print(f"{check.id:<21} {check.group:<18} {check.obligation:<9} {check.requirement}\n"
                  f"{'':<21} rule: {check.rule}")
        return EXIT_OK
    if not args.fmu:
        raise InputError("conform needs the FMU to check (or --list)")
    done = [0]

    def progress(report) -> None:
        done[0] += 1
        if not args.quiet:
            print(f"conform: {done[0]:>2} {report.verdict:<14} {report.id} ({report.seconds:.1f} s)"
                  + (f": {report.finding}" if report.finding != "none" else ""), file=sys.stderr)

    if args.json:  # before the checks run: a report that cannot be written must not cost the run
        report = Path(args.json)
        if report.is_dir():
            raise InputError(f"cannot write the report to {report}: it is a folder")
        try:
            import tempfile
            tempfile.TemporaryFile(dir=report.parent).close()  # the write at the end goes through such a file
        except OSError as err:
            raise InputError(f"cannot write the report to {report}: {err.strerror or err}") from None
    reports = run_checks(args.fmu, inputs=args.inputs, timeout=args.timeout, jobs=args.jobs, steps=args.steps,
                         step_size=args.step, only=args.check or (), progress=progress,
                         in_process=args.in_process)
    code = exit_code(reports, args.strict)
    if args.json:
        options = [*(["--inputs", str(Path(args.inputs).resolve())] if args.inputs else []),
                   *(["--steps", str(args.steps)] if args.steps != 10 else []),
                   *(["--step", repr(args.step)] if args.step else []),
                   *(["--timeout", f"{args.timeout:g}"] if args.timeout is not None else [])]
        write_json(report, report_json(args.fmu, reports, args.strict, args.timeout, options, reports.plan))
    width = shutil.get_terminal_size((120, 24)).columns if sys.stdout.isatty() else 120
    print(format_table(reports, max(100, width)))
    from .conform.runner import summary
    from .conform.runner import NON_CONFORMANCE
    broken = any(r.finding == NON_CONFORMANCE for r in reports)
    verdict = "does NOT conform" if broken else "conforms" + (" (strict: no robustness finding either)"
                                                              if args.strict and code == EXIT_OK else "")
    if args.strict and code != EXIT_OK and not broken:
        verdict = "conforms, but fails --strict on its robustness findings"
    print(f"\n{args.fmu}: {verdict}: {summary(reports)}" + (f"; report in {args.json}" if args.json else ""))
    return code


def _cmd_info(args: argparse.Namespace) -> int:
    from .fmu import BINARY_KINDS, open_fmu
    archive = open_fmu(args.fmu)
    md = archive.model_description
    print(f"{md.modelName} (FMI {md.fmiVersion}, co-simulation, model identifier {archive.model_identifier})")
    if md.description:
        print(md.description)
    print(f"generated by {md.generationTool}; GUID {md.guid}; sha256 {archive.sha256}")
    print(f"binary: {BINARY_KINDS[archive.kind]}")
    rows = [("name", "causality", "variability", "type", "unit", "start", "description")]
    shapes = {name: getattr(v, "shape", ()) for name, v in archive.variables.items()}

    def type_of(v) -> str:  # an array with its extents, "Float64[3x3]" ("?" where one cannot be read)
        shape = shapes.get(v.name, ())
        return v.type if not shape and shape is not None else f"{v.type}[{'x'.join(map(str, shape or ('?',)))}]"
    rows += [(v.name, v.causality, v.variability, type_of(v), v.unit or "", "" if v.start is None else str(v.start),
              v.description or "") for v in md.modelVariables]
    widths = [max(len(row[i]) for row in rows) for i in range(6)]  # every column as wide as its longest entry
    for row in rows:
        cells = [cell.rjust(w) if i == 5 else cell.ljust(w) for i, (cell, w) in enumerate(zip(row, widths))]
        print((" ".join(cells) + "  " + row[6]).rstrip())
    return EXIT_OK


def _cmd_build(args: argparse.Namespace) -> int:
    from asmc_cosim.fmus.build import FMUS, build_all
    from .fmu import BINARY_KINDS, open_fmu
    unknown = [name for name in args.names or () if name not in FMUS]
    if unknown:
        raise InputError(f"unknown FMU {', '.join(unknown)}; choose from {', '.join(FMUS)}")
    for name, path in build_all(Path(args.out), args.names or FMUS, args.fmi, loader=not args.no_loader).items():
        print(f"{name}: {path} ({BINARY_KINDS[open_fmu(path).kind].split(':')[0]})")
    return EXIT_OK


#: The controller variants of ``direct``: the keys of fmus.model.paper.VARIANTS (named here so that the
#: parser needs no numpy; a test keeps the two equal).
DIRECT_VARIANTS = ("smc", "smc-robust", "asmc", "asmc-literal", "asmc-improved", "asmc-projection")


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
    _print_table({f"{d}/{v}": m for d, vs in table.items() for v, m in vs.items()}, first="disturbance/variant")
    if any(paper_controller(variant).network is not None for variant in args.variant or DIRECT_VARIANTS):
        from asmc_cosim.fmus.model import wnn_kernel
        print(f"WNN step: {wnn_kernel.describe()}")
    from asmc_cosim.fmus.model import robot_kernel
    print(f"Plant step and sliding surface: {robot_kernel.describe()}")
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        from .observers import write_json
        write_json(out / "metrics.json", table)
        print(f"metrics written to {out / 'metrics.json'}")
    return status


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def _whole_number_from(minimum: int, meaning: str = ""):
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


_positive_int = _whole_number_from(1)
_non_negative_int = _whole_number_from(0, " (0: serially in this process)")


class _VersionAction(argparse.Action):
    """--version: looked up only when asked (each lookup reads package metadata: start-up time)."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        from importlib.metadata import PackageNotFoundError, version
        import platform
        parts = []
        for name in ("fmpy", "pythonfmu", "numpy"):
            try:
                parts.append(f"{name} {version(name)}")
            except PackageNotFoundError:
                parts.append(f"{name} not installed")
        print(f"asmc-cosim {_version()} ({', '.join(parts)}, Python {platform.python_version()})")
        parser.exit()


def _version() -> str:
    """The installed distribution's version (the source tree's when it is not installed)."""
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("asmc-cosim")
    except PackageNotFoundError:
        return "(not installed)"


#: The commands that co-simulate in a supervised child unless given --in-process (a sweep only when it runs
#: serially: Dask's workers are processes of their own, whose deaths Dask reports).
SUPERVISED_COMMANDS = ("run", "compare", "sweep")


def _supervised(args: argparse.Namespace) -> bool:
    """True when this command co-simulates in a supervised child (:data:`SUPERVISED_COMMANDS`)."""
    if args.command not in SUPERVISED_COMMANDS or args.in_process:
        return False
    return args.command != "sweep" or (args.workers == 0 and not args.scheduler)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="asmc-cosim", description="FMI co-simulation of wheeled-robot tracking "
                                     "control (ASMC-WNN vs SMC). Exit codes: 0 ok, 1 simulation failure, 2 bad input.")
    parser.add_argument("--version", action=_VersionAction, nargs=0,
                        help="print the version, and those of fmpy, pythonfmu, numpy and Python, and exit")
    sub = parser.add_subparsers(dest="command", required=True)
    for add in (_add_run_and_compare, _add_interop, _add_sweep, _add_crosscheck_folders, _add_fmu_tools,
                _add_conform, _add_fmu_info_and_build, _add_direct):
        add(sub)
    return parser


def scenario_args(p: argparse.ArgumentParser, variant_help: dict) -> None:
    """The arguments of the commands that run a scenario: the file, experiment overrides, results and figures."""
    p.add_argument("scenario", help="scenario file (TOML) or SSP package (.ssp)")
    p.add_argument("--step", type=_positive_float, help="communication step [s] (overrides the scenario's; "
                   "needed for an .ssp written without our annotation)")
    p.add_argument("--stop", type=float, help="stop time [s] (overrides the scenario's)")
    p.add_argument("--output-interval", type=_positive_float, metavar="SECONDS",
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
    p.add_argument("--timeout", type=_positive_float, metavar="SECONDS",
                   help="stop the whole command after this wall time (a hung FMU is killed)")
    p.add_argument("--in-process", action="store_true",
                   help="co-simulate in this process instead of a supervised child (debuggers, profilers); "
                        "a crashing FMU then takes the command down")


def _add_run_and_compare(sub) -> None:
    """run and compare."""
    run = sub.add_parser("run", help="co-simulate one variant of a scenario")
    scenario_args(run, {"help": "variant to run (default: the base scenario)"})
    supervision_args(run)
    run.add_argument("--parquet", action="store_true", help="results.parquet instead of results.csv (needs pyarrow)")
    run.add_argument("--strict", action="store_true", help="treat an FMU Warning as a failure")
    run.add_argument("--realtime", type=_positive_float, nargs="?", const=1.0, metavar="FACTOR",
                     help="pace the run to the wall clock, FACTOR times real time (default 1; 2: twice as fast); "
                          "late steps and the achieved factor are reported")
    run.add_argument("--profile", action="store_true",
                     help="print where the wall time went: each FMU's doStep, get and set calls, and the master "
                          "(always in metadata.json)")
    run.set_defaults(func=_cmd_run)

    compare = sub.add_parser("compare", help="co-simulate every variant; one overlay figure and one metrics table")
    scenario_args(compare, {"action": "append", "help": "variant to include (repeatable; default: all)"})
    supervision_args(compare)
    compare.add_argument("--jobs", type=_positive_int, metavar="N",
                         help="variants run at once, each a supervised run of its own (default: all, at most two per "
                              "core; needs --out; 1: one after the other in one child process)")
    compare.set_defaults(func=_cmd_compare)


def _add_interop(sub) -> None:
    """export-ssp and crosscheck: our scenarios in other masters."""
    from .extras import MASTERS
    ssp = sub.add_parser("export-ssp", help="write a scenario (one variant) as an SSP 1.0 package")
    ssp.add_argument("scenario", help="scenario file (TOML)")
    ssp.add_argument("-o", "--output", required=True, help="the .ssp file to write")
    ssp.add_argument("--variant", help="variant to export (default: the base scenario)")
    ssp.add_argument("--step", type=_positive_float, help="communication step [s] (overrides the scenario's)")
    ssp.set_defaults(func=_cmd_export_ssp)

    cross = sub.add_parser("crosscheck", help="run a scenario here and in third-party masters (Ecos and libcosim "
                           "through its SSP and through their APIs, and an fmucontainer FMU run by fmpy), and compare")
    cross.add_argument("scenario", help="scenario file (TOML) or .ssp")
    cross.add_argument("--variant", help="variant to check (default: the base scenario)")
    cross.add_argument("--masters", default=",".join(MASTERS),
                       help=f"comma-separated (default: {','.join(MASTERS)})")
    cross.add_argument("--tolerance", type=_positive_float, default=1e-9,
                       help="largest difference relative to max(|x|, 1) (default 1e-9)")
    cross.add_argument("--stop", type=_positive_float, help="shorter stop time [s]")
    cross.add_argument("--step", type=_positive_float, help="communication step [s]")
    cross.set_defaults(func=_cmd_crosscheck)


def _add_sweep(sub) -> None:
    """sweep: Monte-Carlo and grid studies on Dask."""
    sweep = sub.add_parser("sweep", help="Monte-Carlo or grid sweep of a scenario on Dask (local cluster by default)")
    sweep.add_argument("sweepfile", help="sweep file (TOML)")
    sweep.add_argument("--workers", type=_non_negative_int, help="local Dask process workers (default: one per CPU; "
                       "0: run serially in this process)")
    sweep.add_argument("--scheduler", help="address of an existing Dask scheduler, e.g. tcp://10.0.0.5:8786")
    sweep.add_argument("--scheduler-timeout", type=_positive_float, default=10.0, metavar="SECONDS",
                       help="how long to wait for --scheduler to answer (default 10)")
    sweep.add_argument("--limit", type=_positive_int, metavar="N",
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


def _add_crosscheck_folders(sub) -> None:
    """export-crosscheck and verify-crosscheck: FMI Cross-Check folders."""
    xc = sub.add_parser("export-crosscheck", help="write FMI Cross-Check folders (FMU, _in.csv, _ref.csv, "
                        "_ref.opt) for the three FMUs, then verify them with this master and fmpy")
    xc.add_argument("--out", required=True, help="root folder (fmus/2.0/cs/<platform>/asmc-cosim/<version>/...)")
    xc.add_argument("--stop", type=_positive_float, default=10.0, help="StopTime [s] (default 10)")
    xc.add_argument("--step", type=_positive_float, default=0.01, help="StepSize [s], whole ms (default 0.01)")
    xc.set_defaults(func=_cmd_export_crosscheck)

    xv = sub.add_parser("verify-crosscheck", help="rerun FMI Cross-Check folders and compare with their "
                        "references in the cross-check tolerance band")
    xv.add_argument("folder", nargs="+", help="cross-check folders, or roots searched for them")
    xv.add_argument("--master", action="append", choices=["asmc-cosim", "fmpy"],
                    help="master to rerun with (repeatable; default both)")
    xv.set_defaults(func=_cmd_verify_crosscheck)


def _add_fmu_tools(sub) -> None:
    """validate."""
    validate = sub.add_parser("validate", help="check FMUs (fmpy validate plus the master's own checks)")
    validate.add_argument("fmu", nargs="+")
    validate.set_defaults(func=_cmd_validate)


def _add_conform(sub) -> None:
    """conform: the conformance checks of an FMU."""
    conform = sub.add_parser("conform", help="run the FMI co-simulation conformance checks on an FMU (state "
                             "machine, misuse, determinism, FMU state, dependencies), each in a child process")
    conform.add_argument("fmu", nargs="?", help="the FMU to check (FMI 2.0 or 3.0 co-simulation)")
    conform.add_argument("--list", action="store_true",
                         help="list the checks: each one's id, whose obligation it tests and the rule it cites")
    conform.add_argument("--json", metavar="REPORT", help="write the report, with every check's calls, as JSON")
    conform.add_argument("--strict", action="store_true",
                         help="fail (exit 1) on robustness findings too: a misuse the FMU did not detect, or "
                              "something the standard leaves open that an importer may trip on")
    conform.add_argument("--inputs", metavar="CSV", help="inputs for the stepping checks: a 'time' column and one "
                         "column per input, each row held until the next (default: the inputs' start values)")
    conform.add_argument("--timeout", type=_positive_float, metavar="SECONDS",
                         help="time allowed to each check's process (default 60 for the checks of the FMU's own "
                              "obligations, 10 for the misuse checks)")
    conform.add_argument("--steps", type=int, default=10, help="steps of the stepping checks (default 10)")
    conform.add_argument("--step", type=_positive_float, metavar="SECONDS",
                         help="step size [s] (default: the DefaultExperiment's stepSize, else the FMU's "
                              "fixedInternalStepSize, else 1/100 of the DefaultExperiment's horizon but at most "
                              "0.001)")
    conform.add_argument("--check", action="append", metavar="ID", help="run only this check (repeatable)")
    conform.add_argument("--jobs", type=int, help="checks run at once (default: the CPU count, at most 4)")
    conform.add_argument("--in-process", action="store_true",
                         help="run the checks one after another in this process (no --timeout; an FMU that "
                              "crashes, hangs or forks takes the command with it): for debuggers and FMUs you trust")
    conform.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    conform.set_defaults(func=_cmd_conform)


def _add_fmu_info_and_build(sub) -> None:
    """info and build."""
    info = sub.add_parser("info", help="list an FMU's variables, units and causalities")
    info.add_argument("fmu")
    info.set_defaults(func=_cmd_info)

    build = sub.add_parser("build", help="build the RobotPlant, AsmcController and ReferenceTrajectory FMUs")
    build.add_argument("--out", required=True, help="folder for the .fmu files")
    build.add_argument("names", nargs="*", help="FMUs to build (default: all three)")
    build.add_argument("--fmi", choices=["2.0", "3.0"], default="2.0",
                       help="FMI version: 2.0 (pythonfmu, default) or 3.0 (pythonfmu3), from the same code")
    build.add_argument("--no-loader", action="store_true",
                       help="build plain pythonfmu FMUs, without the C loader (they load only in Python hosts)")
    build.set_defaults(func=_cmd_build)


def _add_direct(sub) -> None:
    """direct: the paper's experiment without FMI."""
    direct = sub.add_parser("direct", help="the paper's experiment through the direct (non-FMI) simulator")
    direct.add_argument("--disturbance", choices=["none", "constant", "sinusoidal", "both"], default="both",
                        help="the wheel torque disturbances (default both: the paper's constant (0.5, 2) N m, then its "
                        "sinusoidal (2 cos 2t, 2 sin 2t) N m)")
    direct.add_argument("--variant", action="append", choices=DIRECT_VARIANTS,
                        help="controller variant (repeatable; default: all)")
    direct.add_argument("--stop", type=_positive_float, default=20.0, help="stop time [s] (default 20)")
    direct.add_argument("--step", type=_positive_float, default=1e-3, help="sampling step [s] (default 0.001)")
    direct.add_argument("--out", help="folder for metrics.json")
    direct.set_defaults(func=_cmd_direct)




def entry() -> None:
    """The program (console script and ``python -m``): :func:`main`, then exit with its code.  Once the
    command is done a stop signal is ignored: interrupting the exit would skip the FMU exit guards among
    the atexit callbacks (measured: "Fatal Python error ... finalizing", 1 run in 60 with SIGTERM)."""
    code = main(standalone=True)
    from .heartbeat import HEARTBEAT_ENV
    if os.environ.get(HEARTBEAT_ENV):  # a supervised child: its supervisor learns that the command finished
        from .heartbeat import heartbeat
        heartbeat().finish(code)
    sys.exit(code)


def main(argv: Sequence[str] | None = None, standalone: bool = False) -> int:
    """The command line; the exit code (0 done, 1 failed or interrupted, 2 bad input).  ``standalone``:
    this process ends when it returns (:func:`entry`), so stop signals are ignored from then on; else
    (a caller's process) the caller's stop-signal handlers are put back."""
    from .stop_signals import current_stop_handlers, restore_stop_handlers
    callers = None if standalone else current_stop_handlers()
    try:
        return _command(argv)
    finally:
        if callers is not None:
            restore_stop_handlers(callers)
        while standalone:
            try:
                from .stop_signals import ignore_stop_signals
                ignore_stop_signals()
                break
            except INTERRUPTS:
                continue  # a signal while they were being ignored: the command has its exit code already


def _command(argv: Sequence[str] | None) -> int:
    from .stop_signals import interrupt_on_stop_signals, last_received, unblock_stop_signals
    interrupt_on_stop_signals()  # Ctrl-C, SIGTERM, SIGHUP: "interrupted", exit 1, at any moment of any command
    try:
        unblock_stop_signals()  # a supervised child starts with them blocked: one that came meanwhile raises here
        code = _main(argv)
    except INTERRUPTS:  # while the command set itself up, or already reporting
        print(f"asmc-cosim: interrupted ({last_received() or 'Ctrl-C'})", file=sys.stderr)
        return EXIT_SIMULATION_FAILED
    if code == EXIT_OK and last_received():
        # the exception a stop signal raised was swallowed where Python ignores exceptions (a weakref
        # callback, a finaliser): the command was still asked to stop, and says so
        print(f"asmc-cosim: interrupted ({last_received()}) as it ended; its files are complete",
              file=sys.stderr)
        return EXIT_SIMULATION_FAILED
    return code


def _main(argv: Sequence[str] | None) -> int:
    import faulthandler
    import io
    try:
        faulthandler.enable()  # a crash inside an FMU's native code prints the Python stack
    except (ValueError, AttributeError, io.UnsupportedOperation):
        pass  # stderr without a file descriptor (captured)

    from .errors import SimulationFailed, WriteFailed
    from .stop_signals import last_received
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse exits 2 on bad usage, 0 on --help
        return int(exc.code or 0)
    try:
        if _supervised(args):
            # A run's child checks its input itself (its exit 2 passes through the supervisor), so the parent
            # never loads fmpy and numpy: they were half of the CLI's start-up.
            scenario = _check_inputs(args) if args.command == "compare" else None  # bad input: exit 2, no child
            if args.command == "compare" and args.out:
                from .parallel_compare import compare_in_parallel, jobs_for
                if jobs_for(args, len(args.variant or scenario.variants)) > 1:  # each variant a supervised run
                    code, metrics, failed = compare_in_parallel(args, scenario)
                    if not args.quiet:
                        print_comparison(scenario, metrics, args.out, failed, not args.no_plots)
                    _say_failed_variants(failed)
                    return code
            from .supervisor import supervise
            return supervise(argv, getattr(args, "timeout", None))
        if args.command in SUPERVISED_COMMANDS and args.in_process:
            from .heartbeat import HEARTBEAT_ENV
            from .supervisor import child_setup
            if getattr(args, "timeout", None) and not os.environ.get(HEARTBEAT_ENV):
                raise InputError("--timeout needs the supervised mode: drop --in-process")
            child_setup()
        return args.func(args)
    except SimulationFailed as err:
        meta = err.result.metadata
        failed = "simulation failed: " if err.result.status == "failed" else ""  # not for interrupted, timed out
        print(f"asmc-cosim: {failed}{err}", file=sys.stderr)
        folder = getattr(args, "out", None)
        if folder and args.command == "compare" and err.result.variant:
            folder = os.path.join(folder, err.result.variant)
        from .supervisor import rows_kept
        # the last line says what metadata.json says, as the exit code does
        print(f"asmc-cosim: run {err.result.status}, {rows_kept(meta.get('rows_recorded', 0))}"
              + (f" in {folder}/" if folder else ""), file=sys.stderr)
        return EXIT_SIMULATION_FAILED
    except INTERRUPTS:  # outside a run (a run stops at a step boundary and raises SimulationFailed)
        # a folder only once this process locked it: before that it may hold an earlier run's files.  Not
        # imported here: an interrupt during the first import of numpy would make that import fail
        folders = sys.modules.get(f"{__package__}.results_folder")
        written = (getattr(args, "out", None) and folders is not None
                   and Path(args.out).resolve() in folders.LOCKED_BY_THIS_PROCESS)
        print(f"asmc-cosim: interrupted ({last_received() or 'Ctrl-C'})"
              + (f"; the files written so far are in {args.out}/" if written else ""), file=sys.stderr)
        return EXIT_SIMULATION_FAILED
    except InputError as err:
        print(f"asmc-cosim: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except WriteFailed as err:
        print(f"asmc-cosim: {err}", file=sys.stderr)
        return EXIT_SIMULATION_FAILED
    except BrokenPipeError:  # the reader of stdout went away (`| head`): stop quietly, as Unix tools do
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # Python's flush at exit must not fail
        return EXIT_SIMULATION_FAILED
    except Exception as err:  # a defect, never the user's input: say so, with the traceback
        if isinstance(err, OSError) and err.errno in WRITE_ERRNOS:  # not a defect: the disk is full (or read-only)
            print(f"asmc-cosim: cannot write {err.filename}: {err.strerror}", file=sys.stderr)
            return EXIT_SIMULATION_FAILED
        import traceback
        traceback.print_exc()
        print(f"asmc-cosim: internal error ({type(err).__name__}: {err}); this is a defect of asmc-cosim or of an "
              "FMU, not of your input: please report it with the traceback above", file=sys.stderr)
        return EXIT_SIMULATION_FAILED


if __name__ == "__main__":
    entry()
