"""Run the conformance checks on one FMU, each in a child process with a timeout, and report them.

A misbehaving FMU may crash or hang the process that loads it: each check runs in its own child
(``child.py``), in a folder of its own holding a fresh extraction of the FMU, and is killed (with its
process group) when it runs past the timeout.  The report keeps, per check, every FMI call made with
its status and logged messages, so a failure can be reproduced (``--check ID`` reruns one).
"""
from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
import zipfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Optional, Sequence

from ..errors import InputError
from ..fmu import FmuUnusableError, open_fmu
from ..supervisor import describe_exit, remove_stale_folders, set_death_signal
from .checks import CHECKS, CHECKS_BY_ID, FAIL, FMU, NOT_APPLICABLE, PASS, WARN, inputs_of, read_input_csv

CRASHED, TIMED_OUT, NOT_RUN, CHECKER_ERROR = "crashed", "timed out", "not run", "checker error"
#: The three classes of finding (and none, for a pass), one per check (:func:`finding`).
NON_CONFORMANCE, ROBUSTNESS, NOT_CHECKED, NO_FINDING = "non-conformance", "robustness", "not checked", "none"
#: The checks that need only the archive, not the FMU's binary.
ARCHIVE_ONLY = {"xml", "archive"}
#: Per check [s]: a conformant FMU's normal sequence gets a minute; a misuse it need not detect (a NaN step
#: its loop never leaves) gets 10 s, after which it is a robustness finding, not a wait.
DEFAULT_TIMEOUT_S = 60.0
MISUSE_TIMEOUT_S = 10.0
#: The step of the stepping checks when the DefaultExperiment gives none: a hundredth of its horizon, at most
#: this [s] (Roberts' horizon is 1e8 s; its internal steps of 1e-6 s would make 1e6 s steps run for hours).
MAX_DEFAULT_STEP_S = 1e-3
DEFAULT_STEPS = 10
#: More steps add nothing to what the checks can see, and every call is kept in the report.
MAX_STEPS = 10_000
#: Each run's folder: ``asmc_conform_<pid>_...`` (a later run removes those of a killed one).
FOLDER_PREFIX = "asmc_conform_"
#: The table shortens what the FMU did to this many characters (the JSON report keeps all of it).
OBSERVED_CHARS = 240


def finding(verdict: str, obligation: str) -> str:
    """The class of a check's outcome: none (a pass); not checked (the check could not run on this FMU: never
    charged to it); non-conformance (the FMU broke a rule the standard puts on the FMU); robustness (it did
    not detect a misuse the standard forbids to the importer, or did something the standard leaves open,
    or warned where an Error was asked)."""
    if verdict == PASS:
        return NO_FINDING
    if verdict in (NOT_APPLICABLE, NOT_RUN, CHECKER_ERROR):
        return NOT_CHECKED
    return NON_CONFORMANCE if obligation == FMU and verdict != WARN else ROBUSTNESS


@dataclass
class CheckReport:
    """One check's result: what it requires and the rule it tests, what the FMU did, the verdict, its class
    (:func:`finding`), and the calls that were made."""
    id: str
    group: str
    requirement: str
    verdict: str
    observed: str
    seconds: float
    calls: list[dict] = field(default_factory=list)
    stderr: str = ""
    rule: str = ""
    obligation: str = ""  # the check's, unless the finding breaks a rule of another kind (Outcome.obligation)
    finding: str = ""

    def __post_init__(self) -> None:
        check = CHECKS_BY_ID.get(self.id)
        if check is not None and not self.rule:
            self.rule = check.rule
            self.obligation = self.obligation or check.obligation
        self.finding = finding(self.verdict, self.obligation)


@dataclass
class Plan:
    """How the stepping checks step: from ``start_time`` [s], ``steps`` steps of ``step_size`` [s]."""
    start_time: float
    step_size: float
    steps: int
    inputs: Optional[str]


def stepping_plan(model_description, step_size: Optional[float], steps: int, inputs: Optional[str]) -> Plan:
    """The DefaultExperiment's start time and step size; without a stepSize, the FMU's fixedInternalStepSize
    (FMI 3.0), else a hundredth of the DefaultExperiment's horizon but at most :data:`MAX_DEFAULT_STEP_S`,
    else that: the stepping checks test behaviour, not accuracy, and stay short."""
    experiment = model_description.defaultExperiment
    start = float(experiment.startTime) if experiment and experiment.startTime is not None else 0.0
    internal = getattr(model_description.coSimulation, "fixedInternalStepSize", None)
    if step_size is None:
        if experiment and experiment.stepSize is not None:
            step_size = float(experiment.stepSize)
        elif internal:
            step_size = float(internal)
        elif experiment and experiment.stopTime is not None and float(experiment.stopTime) > start:
            step_size = min((float(experiment.stopTime) - start) / 100, MAX_DEFAULT_STEP_S)
        else:
            step_size = MAX_DEFAULT_STEP_S
    if not (math.isfinite(step_size) and step_size > 0):
        raise InputError(f"the step size must be finite and > 0, not {step_size!r}")
    return Plan(start, step_size, steps, inputs)


class _Running:
    """One check's child process and its folder."""

    def __init__(self, check, fmu: Path, plan: Plan, root: Path) -> None:
        self.check = check
        self.folder, check_plan = _check_folder(check, fmu, plan, root)
        plan_file = self.folder / "plan.json"
        plan_file.write_text(json.dumps(check_plan))
        self.stderr = open(self.folder / "stderr.txt", "wb")
        self.started = time.monotonic()
        self.process = subprocess.Popen(
            [sys.executable, "-m", "asmc_cosim.orchestrator.conform.child", str(plan_file)],
            stdin=subprocess.DEVNULL, stdout=self.stderr, stderr=self.stderr, cwd=self.folder,
            start_new_session=True, preexec_fn=set_death_signal)
        self.timed_out = False

    def kill(self) -> None:
        """SIGKILL the child's whole process group: what the FMU forked goes with it."""
        try:
            os.killpg(self.process.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        self.process.wait()

    def report(self, timeout: float) -> CheckReport:
        self.stderr.close()
        seconds = time.monotonic() - self.started
        calls_file, result_file = self.folder / "calls.jsonl", self.folder / "result.json"
        lines = _json_lines(calls_file)
        calls = [line for line in lines if "call" in line]
        in_progress = lines[-1]["begin"] if lines and "begin" in lines[-1] else None
        stderr = (self.folder / "stderr.txt").read_text(errors="replace")[-2000:]
        code = self.process.returncode
        last = f"after {calls[-1]['call']}" if calls else "before any FMI call returned"
        if in_progress:
            last = f"in {in_progress}, {last}"
            calls.append({"call": in_progress, "status": "did not return", "logged": []})
        result = json.loads(result_file.read_text()) if result_file.exists() else None
        obligation = ""
        if self.timed_out:
            verdict, observed = TIMED_OUT, f"no answer within {timeout:g} s: {last}"
        elif result is not None and code == 0:
            verdict, observed, obligation = result["verdict"], result["observed"], result.get("obligation") or ""
        elif result is not None:
            verdict, observed = CRASHED, (f"the process died at exit ({describe_exit(code)}) after the check "
                                          f"completed ({result['verdict']}: {result['observed']})")
        else:
            verdict, observed = CRASHED, f"the process died ({describe_exit(code)}) {last}"
        return CheckReport(self.check.id, self.check.group, self.check.requirement, verdict, observed,
                           round(seconds, 3), calls, stderr if verdict in (CRASHED, CHECKER_ERROR) else "",
                           obligation=obligation)


def _check_folder(check, fmu: Path, plan: Plan, root: Path) -> tuple[Path, dict]:
    """A folder of the check's own under ``root`` holding a fresh extraction of the FMU; the check's plan."""
    folder = Path(tempfile.mkdtemp(prefix=f"{check.id}_", dir=root))
    unzip_dir = folder / "fmu"
    with zipfile.ZipFile(fmu) as archive:
        archive.extractall(unzip_dir)  # entries already checked by open_fmu
    return folder, {"check": check.id, "fmu": str(fmu), "unzip_dir": str(unzip_dir), "folder": str(folder),
                    **asdict(plan)}


def _run_in_process(check, fmu: Path, plan: Plan, root: Path) -> CheckReport:
    """One check in this process: the same verdicts as in a child, with no timeout and no protection from an
    FMU that crashes, hangs or forks (``run_checks(in_process=True)``)."""
    import contextlib
    import io
    from .child import run_check
    folder, check_plan = _check_folder(check, fmu, plan, root)
    started, stderr, calls = time.monotonic(), io.StringIO(), []
    try:
        with contextlib.redirect_stderr(stderr):  # the checker's traceback, as a child's stderr file holds it
            verdict, observed, obligation = run_check(check_plan, calls)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return CheckReport(check.id, check.group, check.requirement, verdict, observed,
                       round(time.monotonic() - started, 3), [call.as_dict() for call in calls],
                       stderr.getvalue()[-2000:] if verdict == CHECKER_ERROR else "", obligation=obligation or "")


def _json_lines(path: Path) -> list[dict]:
    """The call log's records; a last line cut short by a kill is left out."""
    records = []
    if path.exists():
        for line in path.read_text(errors="replace").splitlines():
            try:
                records.append(json.loads(line))
            except ValueError:
                break
    return records


def check_timeout(check, timeout: Optional[float] = None) -> float:
    """The time limit [s] of ``check``: ``timeout`` when given, else :data:`DEFAULT_TIMEOUT_S` for a check of
    the FMU's own obligations and :data:`MISUSE_TIMEOUT_S` for one of a misuse."""
    if timeout is not None:
        return timeout
    return DEFAULT_TIMEOUT_S if check.obligation == FMU else MISUSE_TIMEOUT_S


def run_checks(fmu: Path | str, *, inputs: Optional[Path | str] = None, timeout: Optional[float] = None,
               jobs: Optional[int] = None, steps: int = DEFAULT_STEPS, step_size: Optional[float] = None,
               only: Sequence[str] = (), progress=None, in_process: bool = False) -> "Reports":
    """Every check (or those named in ``only``) on ``fmu``; raise InputError for a file that is not an FMU,
    an unknown check or a bad inputs file.  ``timeout`` [s] per check (default :func:`check_timeout`'s),
    ``jobs`` children at once (default:
    the CPU count, at most 4); ``progress(report)`` is called as each check ends.  ``in_process``: every
    check in this process, one after another, with the same verdicts and calls but no timeout: an FMU that
    crashes or hangs takes the caller with it (for debuggers, and for FMUs known not to)."""
    fmu = Path(fmu).resolve()
    unknown = [c for c in only if c not in CHECKS_BY_ID]
    if unknown:
        raise InputError(f"unknown check {', '.join(unknown)} (checks: {', '.join(CHECKS_BY_ID)})")
    if not 3 <= steps <= MAX_STEPS:
        raise InputError(f"--steps must be from 3 to {MAX_STEPS}, not {steps}")
    if jobs is not None and jobs < 1:
        raise InputError(f"--jobs must be at least 1, not {jobs}")
    unusable = None
    try:
        archive = open_fmu(fmu)  # not an FMU at all: FmuLoadError, an InputError (exit 2)
        md = archive.model_description
    except FmuUnusableError as err:  # an FMU whose binary cannot run here: the archive check says why
        unusable = str(err)
        from fmpy import read_model_description
        md = read_model_description(str(fmu), validate=False)
    inputs_path = str(Path(inputs).resolve()) if inputs else None
    if inputs_path:
        try:
            read_input_csv(Path(inputs_path), inputs_of(md))
        except (OSError, ValueError) as err:
            raise InputError(str(err)) from None
    if in_process and getattr(md.coSimulation, "canBeInstantiatedOnlyOncePerProcess", False):
        raise InputError("the FMU declares canBeInstantiatedOnlyOncePerProcess: its checks need a process "
                         "each (drop --in-process)")
    plan = stepping_plan(md, step_size, steps, inputs_path)
    selected = [c for c in CHECKS if not only or c.id in only]
    reports: dict[str, CheckReport] = {}
    queue = []
    for check in selected:
        if unusable and check.id not in ARCHIVE_ONLY:
            reports[check.id] = CheckReport(check.id, check.group, check.requirement, NOT_RUN,
                                            f"the FMU cannot be loaded here: {unusable}", 0.0)
        else:
            queue.append(check)
    jobs = jobs or max(1, min(4, os.cpu_count() or 1))
    remove_stale_folders(prefix=FOLDER_PREFIX)
    root = Path(tempfile.mkdtemp(prefix=f"{FOLDER_PREFIX}{os.getpid()}_"))
    running: list[_Running] = []
    try:
        while in_process and queue:
            check = queue.pop(0)
            reports[check.id] = report = _run_in_process(check, fmu, plan, root)
            if progress:
                progress(report)
        while queue or running:
            while queue and len(running) < jobs:
                running.append(_Running(queue.pop(0), fmu, plan, root))
            time.sleep(0.02)
            for child in list(running):
                if child.process.poll() is None and time.monotonic() - child.started > check_timeout(child.check,
                                                                                                   timeout):
                    child.timed_out = True
                    child.kill()
                if child.process.poll() is not None:
                    running.remove(child)
                    child.kill()  # what the FMU forked and left behind
                    reports[child.check.id] = report = child.report(check_timeout(child.check, timeout))
                    shutil.rmtree(child.folder, ignore_errors=True)  # one extraction at a time per job
                    if progress:
                        progress(report)
    finally:
        for child in running:  # interrupted: no child outlives the command
            child.kill()
        shutil.rmtree(root, ignore_errors=True)
    return Reports([reports[c.id] for c in selected], plan)


class Reports(list):
    """The reports of one run, in the checks' order, with the stepping plan they used."""

    def __init__(self, reports: list[CheckReport], plan: Plan) -> None:
        super().__init__(reports)
        self.plan = plan


def exit_code(reports: list[CheckReport], strict: bool = False) -> int:
    """0 when no check found a non-conformance (nor, ``strict``, a robustness finding), else 1."""
    failing = {NON_CONFORMANCE} | ({ROBUSTNESS} if strict else set())
    return 1 if any(r.finding in failing for r in reports) else 0


def summary(reports: list[CheckReport]) -> str:
    """The count of each class of finding, then of each verdict."""
    classes: dict[str, int] = {}
    counts: dict[str, int] = {}
    for report in reports:
        classes[report.finding] = classes.get(report.finding, 0) + 1
        counts[report.verdict] = counts.get(report.verdict, 0) + 1
    found = [f"{classes.get(NON_CONFORMANCE, 0)} non-conformance", f"{classes.get(ROBUSTNESS, 0)} robustness",
             f"{classes.get(NOT_CHECKED, 0)} not checked"]
    order = [PASS, WARN, FAIL, CRASHED, TIMED_OUT, NOT_APPLICABLE, NOT_RUN, CHECKER_ERROR]
    return ", ".join(found) + " (" + ", ".join(f"{counts[v]} {v}" for v in order if v in counts) + ")"


def format_table(reports: list[CheckReport], width: int = 120) -> str:
    """Check, what the standard requires, what the FMU did, the finding: wrapped into columns, each row with
    the rule it tests (and whose obligation) beneath."""
    columns = [("check", 20), ("requires", max(24, (width - 36) * 2 // 5)), ("the FMU did", 0), ("finding", 15)]
    columns[2] = ("the FMU did", max(24, width - sum(w for _, w in columns) - 3))
    lines = ["  ".join(name.ljust(w) for name, w in columns).rstrip(),
             "  ".join("-" * w for _, w in columns)]
    for r in reports:
        observed = r.observed if len(r.observed) <= OBSERVED_CHARS else r.observed[:OBSERVED_CHARS - 3] + "..."
        shown = r.finding if r.finding != NO_FINDING else PASS
        if r.verdict not in (PASS, FAIL, NOT_APPLICABLE) and r.finding != NOT_CHECKED:
            shown += f" ({r.verdict})"  # crashed, timed out, a warning: said beside the class
        cells = [textwrap.wrap(text, w) or [""] for text, (_, w) in
                 zip((r.id, r.requirement, observed, shown), columns)]
        for i in range(max(len(c) for c in cells)):
            lines.append("  ".join((c[i] if i < len(c) else "").ljust(w)
                                   for c, (_, w) in zip(cells, columns)).rstrip())
        indent = " " * (columns[0][1] + 2)  # the rule under the row, across the other columns
        lines += textwrap.wrap(f"rule ({r.obligation}): {r.rule}", width, initial_indent=indent,
                               subsequent_indent=indent + "  ")
    return "\n".join(lines)


def report_json(fmu: Path | str, reports: list[CheckReport], strict: bool, timeout: Optional[float],
                options: Sequence[str] = (), plan: Optional[Plan] = None) -> dict:
    """The JSON report: the plan, and one entry per check with the calls that were run and the command that
    reruns it (``options``: the command line's other options, e.g. ``--inputs``, ``--steps``)."""
    import shlex
    path = Path(fmu).resolve()
    try:
        archive = open_fmu(path)
        meta = {"fmi_version": archive.fmi_version, "model_identifier": archive.model_identifier,
                "sha256": archive.sha256}
    except Exception:
        meta = {}
    command = ["asmc-cosim", "conform", str(path), *options]
    return {"fmu": str(path), **meta, "strict": strict,
            "timeout_s": timeout if timeout is not None else {"fmu": DEFAULT_TIMEOUT_S, "misuse": MISUSE_TIMEOUT_S},
            "findings": {cls: sum(r.finding == cls for r in reports)
                         for cls in (NON_CONFORMANCE, ROBUSTNESS, NOT_CHECKED)},
            "plan": asdict(plan) if plan else None, "summary": summary(reports),
            "exit_code": exit_code(reports, strict),
            "checks": [{**asdict(r), "reproduce": shlex.join([*command, "--check", r.id])} for r in reports]}


def table_row(label: str, code: int, reports: Sequence[CheckReport]) -> str:
    """One row of the README's table of verdicts (docs/conform_table.py writes it, a test per Reference FMU
    checks it): the FMU, the exit code, the non-conformances, the robustness findings and the checks not
    checked, each with the ids of its checks (the verdict beside a crash or time-out)."""
    def ids(cls: str) -> str:
        found = [r.id + (f" ({r.verdict})" if r.verdict in (CRASHED, TIMED_OUT, WARN) else "")
                 for r in reports if r.finding == cls]
        return f"{len(found)}" + (f": {', '.join(found)}" if found and cls != NOT_CHECKED else "")
    return f"| `{label}` | {code} | {ids(NON_CONFORMANCE)} | {ids(ROBUSTNESS)} | {ids(NOT_CHECKED)} |"
