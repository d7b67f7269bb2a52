"""``asmc-cosim``: one command-line entry point with subcommands, one module per group of commands.

Each group module (run_compare, sweep, conform, interop, fmu_tools, direct) registers its own sub-parsers
and is imported only when one of its commands runs (:data:`COMMANDS`): the others are listed by name and
help alone.

Exit codes: 0 success, 1 simulation failure (or validation problems found),
2 bad input (scenario, FMU file, arguments).
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path
from typing import Optional, Sequence

from ..errors import WRITE_ERRNOS, InputError
from ..stop_signals import INTERRUPTS
from .common import EXIT_BAD_INPUT, EXIT_OK, EXIT_SIMULATION_FAILED

__all__ = ["main", "entry", "build_parser", "EXIT_OK", "EXIT_SIMULATION_FAILED", "EXIT_BAD_INPUT",
           "SUPERVISED_COMMANDS"]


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


#: Every command: the module of its group (imported only when the command runs) and its one-line help.
COMMANDS = {
    "run": ("run_compare", "co-simulate one variant of a scenario"),
    "compare": ("run_compare", "co-simulate every variant; one overlay figure and one metrics table"),
    "export-ssp": ("interop", "write a scenario (one variant) as an SSP 1.0 package"),
    "crosscheck": ("interop", "run a scenario here and in third-party masters (Ecos and libcosim through its SSP "
                   "and through their APIs, and an fmucontainer FMU run by fmpy), and compare"),
    "export-crosscheck": ("interop", "write FMI Cross-Check folders (FMU, _in.csv, _ref.csv, _ref.opt) for the "
                          "three FMUs, then verify them with this master and fmpy"),
    "verify-crosscheck": ("interop", "rerun FMI Cross-Check folders and compare with their references in the "
                          "cross-check tolerance band"),
    "sweep": ("sweep", "Monte-Carlo or grid sweep of a scenario on Dask (local cluster by default)"),
    "validate": ("fmu_tools", "check FMUs (fmpy validate plus the master's own checks)"),
    "info": ("fmu_tools", "list an FMU's variables, units and causalities"),
    "build": ("fmu_tools", "build the RobotPlant, AsmcController and ReferenceTrajectory FMUs"),
    "conform": ("conform", "run the FMI co-simulation conformance checks on an FMU (state machine, misuse, "
                "determinism, FMU state, dependencies), each in a child process"),
    "direct": ("direct", "the paper's experiment through the direct (non-FMI) simulator"),
}


def build_parser(command: Optional[str] = None) -> argparse.ArgumentParser:
    """The parser; with ``command``, only that command's group is imported and given its arguments (the
    others are listed by name and help), else every group is (``--help``, an unknown command)."""
    parser = argparse.ArgumentParser(prog="asmc-cosim", description="FMI co-simulation of wheeled-robot tracking "
                                     "control (ASMC-WNN vs SMC). Exit codes: 0 ok, 1 simulation failure, 2 bad input.")
    parser.add_argument("--version", action=_VersionAction, nargs=0,
                        help="print the version, and those of fmpy, pythonfmu, numpy and Python, and exit")
    sub = parser.add_subparsers(dest="command", required=True)
    groups = {COMMANDS[command][0]} if command in COMMANDS else {group for group, _ in COMMANDS.values()}
    parsers = {}

    def add(name: str) -> argparse.ArgumentParser:
        parsers[name] = sub.add_parser(name, help=COMMANDS[name][1])
        return parsers[name]

    for name, (group, _) in COMMANDS.items():  # in the table's order: the order --help lists them in
        if name in parsers:
            continue
        if group in groups:
            importlib.import_module(f"{__name__}.{group}").register(add)
        else:
            add(name)
    return parser


def _named_command(argv: Sequence[str]) -> Optional[str]:
    """The command argv names: its first argument that is not an option (the top level's take no value)."""
    return next((a for a in argv if not a.startswith("-")), None)


def entry() -> None:
    """The program (console script and ``python -m``): :func:`main`, then exit with its code.  Once the
    command is done a stop signal is ignored: interrupting the exit would skip the FMU exit guards among
    the atexit callbacks (measured: "Fatal Python error ... finalizing", 1 run in 60 with SIGTERM)."""
    code = main(standalone=True)
    from ..heartbeat import HEARTBEAT_ENV
    if os.environ.get(HEARTBEAT_ENV):  # a supervised child: its supervisor learns that the command finished
        from ..heartbeat import heartbeat
        heartbeat().finish(code)
    sys.exit(code)


def main(argv: Sequence[str] | None = None, standalone: bool = False) -> int:
    """The command line; the exit code (0 done, 1 failed or interrupted, 2 bad input).  ``standalone``:
    this process ends when it returns (:func:`entry`), so stop signals are ignored from then on; else
    (a caller's process) the caller's stop-signal handlers are put back."""
    from ..stop_signals import current_stop_handlers, restore_stop_handlers
    callers = None if standalone else current_stop_handlers()
    try:
        return _command(argv)
    finally:
        if callers is not None:
            restore_stop_handlers(callers)
        while standalone:
            try:
                from ..stop_signals import ignore_stop_signals
                ignore_stop_signals()
                break
            except INTERRUPTS:
                continue  # a signal while they were being ignored: the command has its exit code already


def _command(argv: Sequence[str] | None) -> int:
    from ..stop_signals import interrupt_on_stop_signals, last_received, unblock_stop_signals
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

    from ..errors import SimulationFailed, WriteFailed
    from ..stop_signals import last_received
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(_named_command(argv))
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse exits 2 on bad usage, 0 on --help
        return int(exc.code or 0)
    try:
        if _supervised(args):
            # A run's child checks its input itself (its exit 2 passes through the supervisor), so the parent
            # never loads fmpy and numpy: they were half of the CLI's start-up.
            from .common import check_inputs
            scenario = check_inputs(args) if args.command == "compare" else None  # bad input: exit 2, no child
            if args.command == "compare" and args.out:
                from ..parallel_compare import compare_in_parallel, jobs_for
                if jobs_for(args, len(args.variant or scenario.variants)) > 1:  # each variant a supervised run
                    code, metrics, failed = compare_in_parallel(args, scenario)
                    from .run_compare import print_comparison, say_failed_variants
                    if not args.quiet:
                        print_comparison(scenario, metrics, args.out, failed, not args.no_plots)
                    say_failed_variants(failed)
                    return code
            from ..supervisor import supervise
            return supervise(argv, getattr(args, "timeout", None))
        if args.command in SUPERVISED_COMMANDS and args.in_process:
            from ..heartbeat import HEARTBEAT_ENV
            from ..supervisor import child_setup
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
        from ..supervisor import rows_kept
        # the last line says what metadata.json says, as the exit code does
        print(f"asmc-cosim: run {err.result.status}, {rows_kept(meta.get('rows_recorded', 0))}"
              + (f" in {folder}/" if folder else ""), file=sys.stderr)
        return EXIT_SIMULATION_FAILED
    except INTERRUPTS:  # outside a run (a run stops at a step boundary and raises SimulationFailed)
        # a folder only once this process locked it: before that it may hold an earlier run's files.  Not
        # imported here: an interrupt during the first import of numpy would make that import fail
        folders = sys.modules.get(f"{__package__.rpartition('.')[0]}.results_folder")  # the orchestrator's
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
