"""``export-ssp``, ``crosscheck``, ``export-crosscheck``, ``verify-crosscheck``: our scenarios and FMUs in
other masters and in the FMI Cross-Check layout."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import InputError
from .common import EXIT_OK, EXIT_SIMULATION_FAILED, load_scenario_of, positive_float


def register(add) -> None:
    """Add this group's sub-parsers: ``add(name)`` makes one (its help from the command table)."""
    _add_interop(add)
    _add_crosscheck_folders(add)


def _add_interop(add) -> None:
    """export-ssp and crosscheck: our scenarios in other masters."""
    from ..extras import MASTERS
    ssp = add("export-ssp")
    ssp.add_argument("scenario", help="scenario file (TOML)")
    ssp.add_argument("-o", "--output", required=True, help="the .ssp file to write")
    ssp.add_argument("--variant", help="variant to export (default: the base scenario)")
    ssp.add_argument("--step", type=positive_float, help="communication step [s] (overrides the scenario's)")
    ssp.set_defaults(func=_cmd_export_ssp)

    cross = add("crosscheck")
    cross.add_argument("scenario", help="scenario file (TOML) or .ssp")
    cross.add_argument("--variant", help="variant to check (default: the base scenario)")
    cross.add_argument("--masters", default=",".join(MASTERS),
                       help=f"comma-separated (default: {','.join(MASTERS)})")
    cross.add_argument("--tolerance", type=positive_float, default=1e-9,
                       help="largest difference relative to max(|x|, 1) (default 1e-9)")
    cross.add_argument("--stop", type=positive_float, help="shorter stop time [s]")
    cross.add_argument("--step", type=positive_float, help="communication step [s]")
    cross.set_defaults(func=_cmd_crosscheck)


def _add_crosscheck_folders(add) -> None:
    """export-crosscheck and verify-crosscheck: FMI Cross-Check folders."""
    xc = add("export-crosscheck")
    xc.add_argument("--out", required=True, help="root folder (fmus/2.0/cs/<platform>/asmc-cosim/<version>/...)")
    xc.add_argument("--stop", type=positive_float, default=10.0, help="StopTime [s] (default 10)")
    xc.add_argument("--step", type=positive_float, default=0.01, help="StepSize [s], whole ms (default 0.01)")
    xc.set_defaults(func=_cmd_export_crosscheck)

    xv = add("verify-crosscheck")
    xv.add_argument("folder", nargs="+", help="cross-check folders, or roots searched for them")
    xv.add_argument("--master", action="append", choices=["asmc-cosim", "fmpy"],
                    help="master to rerun with (repeatable; default both)")
    xv.set_defaults(func=_cmd_verify_crosscheck)


def _cmd_export_ssp(args: argparse.Namespace) -> int:
    from ..ssp import export_ssp
    scenario = load_scenario_of(args)
    print(f"written {export_ssp(scenario, args.output, variant=args.variant)}")
    return EXIT_OK


def _cmd_crosscheck(args: argparse.Namespace) -> int:
    from ..crosscheck import crosscheck, report
    from ..extras import MASTER_MODULES
    from ..extras import require
    masters = [m.strip() for m in args.masters.split(",") if m.strip()]
    for master in masters:
        if master in MASTER_MODULES:
            require(f"crosscheck with master {master!r}", [MASTER_MODULES[master]], "interop")
    scenario = load_scenario_of(args)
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


def _cmd_export_crosscheck(args: argparse.Namespace) -> int:
    from .. import xcfiles
    from ..extras import require
    require("export-crosscheck (fmpy's cross-check validation)", ["scipy"], "interop")
    folders = xcfiles.export(Path(args.out), stop=args.stop, step=args.step)
    for folder in folders:
        print(f"written {folder}/")
    return _verify_folders(folders, ["asmc-cosim", "fmpy"])


def _cmd_verify_crosscheck(args: argparse.Namespace) -> int:
    from ..extras import require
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

    from .. import xcfiles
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
