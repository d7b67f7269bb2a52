"""Write docs/conform.md's table of `asmc-cosim conform` verdicts on the Modelica Association's Reference FMUs.

Run on demand: ``python docs/conform_table.py [FOLDER]`` (default ``../shared/reference-fmus``, beside the
checkout) runs ``asmc-cosim conform`` with its default options on every FMU of ``FOLDER/fmi2`` and
``FOLDER/fmi3`` and replaces the table between docs/conform.md's two ``conform-reference-table`` markers.
``tests/conform/test_conform_reference_fmus.py`` runs each FMU again and checks its row.
"""
from __future__ import annotations

import re
import sys
from pathlib import Path

from asmc_cosim.orchestrator.conform import run_checks
from asmc_cosim.orchestrator.conform.runner import exit_code, table_row
from asmc_cosim.orchestrator.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- conform-reference-table: begin -->", "<!-- conform-reference-table: end -->"
HEADER = ("| Reference FMU | exit | non-conformance | robustness findings | not checked |\n"
          "|---|---|---|---|---|")


def row(fmu: Path, folder: Path) -> str:
    """The table's row for one FMU: conform with its default options (exit 2 for one it cannot check)."""
    label = fmu.relative_to(folder).as_posix()
    try:
        reports = run_checks(fmu)
    except InputError as refused:
        why = str(refused).split(": ", 1)[-1]
        return f"| `{label}` | 2 | not checked: {why} | | |"
    return table_row(label, exit_code(reports), reports)


def main(argv: list[str]) -> int:
    folder = Path(argv[0]) if argv else ROOT.parent / "shared" / "reference-fmus"
    fmus = sorted(folder.glob("fmi[23]/*.fmu"))
    if not fmus:
        print(f"no FMU in {folder}/fmi2 or {folder}/fmi3", file=sys.stderr)
        return 2
    rows = []
    for fmu in fmus:
        rows.append(row(fmu, folder))
        print(rows[-1], flush=True)
    readme = ROOT / "docs" / "conform.md"
    text = readme.read_text()
    table = "\n".join([BEGIN, HEADER, *rows, END])
    if BEGIN not in text:
        print(f"{readme} has no {BEGIN} marker", file=sys.stderr)
        return 2
    readme.write_text(re.sub(re.escape(BEGIN) + ".*?" + re.escape(END), lambda _: table, text, flags=re.S))
    print(f"wrote {len(rows)} rows to {readme}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
