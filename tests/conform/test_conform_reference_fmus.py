"""Issue 33: `asmc-cosim conform` judged by the standard's own Reference FMUs (../shared/reference-fmus/,
FMUs nobody here wrote).  With default options each co-simulation one conforms (exit 0: no
non-conformance); what it does not detect is a robustness finding citing its rule; FMI 3.0 Clocks (no
co-simulation interface) is exit 2.  No crash of the runner, no process or folder left, and each FMU's row
of docs/conform.md's table is what this run gives (docs/conform_table.py writes the table)."""
import json
import os
import subprocess
import tempfile
from pathlib import Path

import pytest
from tiers import reference_fmu

from asmc_cosim.orchestrator.cli import main
from asmc_cosim.orchestrator.conform.runner import (FOLDER_PREFIX, NON_CONFORMANCE, ROBUSTNESS, CheckReport,
                                                    table_row)

ROOT = Path(__file__).resolve().parents[2]
CO_SIMULATION = [f"fmi2/{m}" for m in ("BouncingBall", "Dahlquist", "Feedthrough", "Resource", "Stair", "VanDerPol")] \
    + [f"fmi3/{m}" for m in ("BouncingBall", "Dahlquist", "Feedthrough", "Resource", "Roberts", "Stair",
                             "StateSpace", "VanDerPol")]
#: The default tier checks two (one per version); --full every one.
DEFAULT_TIER = {"fmi2/Stair", "fmi3/Feedthrough"}


def readme_row(label: str) -> str:
    rows = [line for line in (ROOT / "docs" / "conform.md").read_text().splitlines() if line.startswith(f"| `{label}.fmu` |")]
    assert len(rows) == 1, f"docs/conform.md has {len(rows)} rows for {label}.fmu (run python docs/conform_table.py)"
    return rows[0]


def _children() -> list[str]:
    return subprocess.run(["pgrep", "-P", str(os.getpid())], capture_output=True, text=True).stdout.split()


@pytest.mark.parametrize("label", [pytest.param(label, marks=() if label in DEFAULT_TIER else pytest.mark.slow)
                                   for label in CO_SIMULATION])
def test_each_co_simulation_reference_fmu_conforms_with_default_options(tmp_path, label):
    fmu = reference_fmu(label)
    report_path = tmp_path / "report.json"
    code = main(["conform", str(fmu), "--json", str(report_path), "--quiet"])
    report = json.loads(report_path.read_text())
    checks = report["checks"]
    assert code == 0 and report["findings"]["non-conformance"] == 0, \
        {c["id"]: c["observed"] for c in checks if c["finding"] == NON_CONFORMANCE}
    assert not [c for c in checks if c["verdict"] == "checker error"]  # no crash of the runner
    for check in checks:
        assert check["rule"].startswith(("FMI 2.0.4", "FMI 3.0", "neither FMI 2.0.4")), check["id"]
        if check["finding"] == ROBUSTNESS:
            assert check["obligation"] in ("importer", "undefined") or check["verdict"] == "warning", check
    reports = [CheckReport(c["id"], c["group"], c["requirement"], c["verdict"], c["observed"], c["seconds"],
                           obligation=c["obligation"]) for c in checks]
    assert table_row(f"{label}.fmu", code, reports) == readme_row(label)
    assert not _children()
    assert not list(Path(tempfile.gettempdir()).glob(f"{FOLDER_PREFIX}{os.getpid()}_*"))


def test_a_reference_fmu_without_co_simulation_is_exit_2_naming_what_it_has(capsys):
    fmu = reference_fmu("fmi3/Clocks")
    assert main(["conform", str(fmu), "--quiet"]) == 2
    assert "no co-simulation interface (only ScheduledExecution" in capsys.readouterr().err
    assert readme_row("fmi3/Clocks").startswith("| `fmi3/Clocks.fmu` | 2 |")


def test_every_check_in_the_list_names_its_rule_and_whose_obligation(capsys):
    from asmc_cosim.orchestrator.conform.checks import CHECKS
    assert main(["conform", "--list"]) == 0
    listed = capsys.readouterr().out
    for check in CHECKS:
        assert f"{check.id:<21} {check.group:<18} {check.obligation:<9}" in listed
        assert f"rule: {check.rule}" in listed
