"""``conform``: the FMI co-simulation conformance checks of an FMU, each in a child process."""
from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from ..errors import InputError
from .common import EXIT_OK, positive_float


def register(add) -> None:
    """conform: the conformance checks of an FMU."""
    conform = add("conform")
    conform.add_argument("fmu", nargs="?", help="the FMU to check (FMI 2.0 or 3.0 co-simulation)")
    conform.add_argument("--list", action="store_true",
                         help="list the checks: each one's id, whose obligation it tests and the rule it cites")
    conform.add_argument("--json", metavar="REPORT", help="write the report, with every check's calls, as JSON")
    conform.add_argument("--strict", action="store_true",
                         help="fail (exit 1) on robustness findings too: a misuse the FMU did not detect, or "
                              "something the standard leaves open that an importer may trip on")
    conform.add_argument("--inputs", metavar="CSV", help="inputs for the stepping checks: a 'time' column and one "
                         "column per input, each row held until the next (default: the inputs' start values)")
    conform.add_argument("--timeout", type=positive_float, metavar="SECONDS",
                         help="time allowed to each check's process (default 60 for the checks of the FMU's own "
                              "obligations, 10 for the misuse checks)")
    conform.add_argument("--steps", type=int, default=10, help="steps of the stepping checks (default 10)")
    conform.add_argument("--step", type=positive_float, metavar="SECONDS",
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


def _cmd_conform(args: argparse.Namespace) -> int:
    from ..conform import exit_code, format_table, report_json, run_checks
    from ..observers import write_json
    if args.list:
        from ..conform.checks import CHECKS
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
    from ..conform.runner import summary
    from ..conform.runner import NON_CONFORMANCE
    broken = any(r.finding == NON_CONFORMANCE for r in reports)
    verdict = "does NOT conform" if broken else "conforms" + (" (strict: no robustness finding either)"
                                                              if args.strict and code == EXIT_OK else "")
    if args.strict and code != EXIT_OK and not broken:
        verdict = "conforms, but fails --strict on its robustness findings"
    print(f"\n{args.fmu}: {verdict}: {summary(reports)}" + (f"; report in {args.json}" if args.json else ""))
    return code
