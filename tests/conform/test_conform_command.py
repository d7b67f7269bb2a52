"""`asmc-cosim conform FMU`: our FMUs pass every applicable check (FMI 2.0 and 3.0); C FMUs built to break
one rule each are reported as the failure they are; crashes and hangs are survived; the exit codes and the
JSON report (one entry per check, with the calls that were run)."""
import json
import shutil
from pathlib import Path

import pytest

from asmc_cosim.orchestrator.cli import main
from asmc_cosim.orchestrator.conform import exit_code, run_checks
from asmc_cosim.orchestrator.conform.checks import CHECKS

ALL_CHECKS = [c.id for c in CHECKS]
#: What our FMUs do not have: no constant, and they never ask to end a simulation (the reference also has
#: no inputs, so nothing to set, no dependency to check).
NOT_APPLICABLE = {
    "RobotPlant": {"set-constant", "constant-values", "early-termination"},
    "AsmcController": {"set-constant", "constant-values", "early-termination"},
    "ReferenceTrajectory": {"set-constant", "constant-values", "early-termination", "nan-input",
                            "out-of-range-input", "output-dependencies"},
}
#: FMI 2.0 value references are unique per type only: the wrong-type getter check is FMI 3.0's.
FMI2_ONLY_NOT_APPLICABLE = {"wrong-type-getter"}
#: What CConform (FMI 2.0, never ends early) does not have.
CCONFORM_NOT_APPLICABLE = {"early-termination", "wrong-type-getter"}


@pytest.fixture(scope="module")
def conform_fmus(tmp_path_factory):
    """CConform (tests/c_fmus/conform_fmu.c), correct and in each variant that breaks one rule."""
    from c_fmus.build import CONFORM_VARIANTS, build_conform_fmu
    folder = tmp_path_factory.mktemp("conform_fmus")
    return {variant: build_conform_fmu(variant, folder) for variant in CONFORM_VARIANTS}


def conform(tmp_path, fmu, *options, in_process=True):
    """Run the command; (exit code, the JSON report's checks by id).  The checks run in this process (their
    verdicts and calls are those of child processes: test_in_process_checks_are_the_child_processes_checks)
    unless ``in_process`` is False: the tests of crashes, hangs, forks and timeouts run a child per check."""
    report = tmp_path / "report.json"
    code = main(["conform", str(fmu), "--json", str(report), "--quiet", *options,
                 *(["--in-process"] if in_process else [])])
    return code, {c["id"]: c for c in json.loads(report.read_text())["checks"]}


def verdicts(checks: dict) -> dict:
    return {check_id: c["verdict"] for check_id, c in checks.items()}


# --- our FMUs ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(NOT_APPLICABLE))
def test_our_fmi2_fmus_pass_every_applicable_check_strictly(fmu_paths, tmp_path, name):
    code, checks = conform(tmp_path, fmu_paths[name], "--strict")
    expected = {c: "not applicable" if c in NOT_APPLICABLE[name] | FMI2_ONLY_NOT_APPLICABLE else "pass"
                for c in ALL_CHECKS}
    assert verdicts(checks) == expected, {c: checks[c]["observed"] for c in checks if checks[c]["verdict"] != expected[c]}
    assert code == 0


@pytest.mark.parametrize("name", sorted(NOT_APPLICABLE))
def test_our_fmi3_fmus_pass_every_applicable_check_strictly(fmi3_fmu_paths, name):
    reports = run_checks(fmi3_fmu_paths[name], in_process=True)
    got = {r.id: r.verdict for r in reports}
    assert got == {c: "not applicable" if c in NOT_APPLICABLE[name] else "pass" for c in ALL_CHECKS}, \
        {r.id: r.observed for r in reports if r.verdict not in ("pass", "not applicable")}
    assert exit_code(reports, strict=True) == 0


def test_a_plain_pythonfmu_build_answers_ok_to_forbidden_calls_which_strict_mode_fails(plain_fmu_paths, tmp_path):
    """Without our loader, pythonfmu returns OK for a call our model refuses (it logs the refusal at Error):
    a warning, which only --strict turns into a failure."""
    only = [option for c in ("setup-twice", "set-output", "unknown-reference", "lifecycle") for option in ("--check", c)]
    code, checks = conform(tmp_path, plain_fmu_paths["RobotPlant"], *only)
    assert code == 0
    assert verdicts(checks) == {"lifecycle": "pass", "setup-twice": "warning", "set-output": "warning",
                                "unknown-reference": "warning"}
    assert "though it logged the refusal at Error status" in checks["setup-twice"]["observed"]
    assert "already called" in checks["setup-twice"]["observed"]
    strict_code, _ = conform(tmp_path, plain_fmu_paths["RobotPlant"], "--strict", *only)
    assert strict_code == 1


# --- C FMUs that break one rule each ------------------------------------------------------------------
def test_a_correct_c_fmu_passes_every_check(conform_fmus, tmp_path):
    code, checks = conform(tmp_path, conform_fmus[""], "--strict")
    assert verdicts(checks) == {c: "not applicable" if c in CCONFORM_NOT_APPLICABLE else "pass" for c in ALL_CHECKS}
    assert code == 0


@pytest.mark.parametrize("variant", ["", "step-before-init"])
def test_in_process_checks_are_the_child_processes_checks(conform_fmus, tmp_path, variant):
    """--in-process (the tests' fast way) gives every check the verdict, the observation and the calls that
    a child process per check gives."""
    def comparable(checks):
        return {c: {k: v for k, v in check.items() if k != "seconds"} for c, check in checks.items()}
    in_child = conform(tmp_path, conform_fmus[variant], in_process=False)
    here = conform(tmp_path, conform_fmus[variant], in_process=True)
    assert here[0] == in_child[0] and comparable(here[1]) == comparable(in_child[1])


def test_in_process_is_refused_for_an_fmu_that_may_be_instantiated_once_per_process(conform_fmus, tmp_path,
                                                                                    capsys):
    import zipfile
    once = tmp_path / "Once.fmu"
    with zipfile.ZipFile(conform_fmus[""]) as source, zipfile.ZipFile(once, "w") as target:
        for item in source.infolist():
            data = source.read(item)
            if item.filename == "modelDescription.xml":
                data = data.replace(b"<CoSimulation", b"<CoSimulation canBeInstantiatedOnlyOncePerProcess=\"true\"")
            target.writestr(item, data)
    assert main(["conform", str(once), "--in-process"]) == 2
    assert "canBeInstantiatedOnlyOncePerProcess" in capsys.readouterr().err


@pytest.mark.parametrize("variant, check_id, verdict, finding, said", [
    ("step-before-init", "step-before-init", "fail", "robustness", "OK, and nothing logged: the call was accepted"),
    ("reset-keeps-state", "reset-determinism", "fail", "non-conformance",
     "after reset, the same inputs give other outputs: y after step 1"),
    ("hidden-feedthrough", "output-dependencies", "fail", "non-conformance",
     "declared independent, but y changed with u (0.5 -> 1.0)"),
    ("crash-second", "two-instances", "crashed", "non-conformance",
     "the process died (signal SIGSEGV) in instance2: fmi2Instantiate"),
])
def test_each_broken_rule_is_the_one_finding_reported(conform_fmus, tmp_path, variant, check_id, verdict, finding,
                                                      said):
    """A rule of the FMU's broken: a non-conformance, exit 1.  A misuse it does not detect (doStep accepted
    before initialisation: the importer's obligation, FMI 3.0 §2.2.4): a robustness finding, exit 0, and
    exit 1 under --strict."""
    code, checks = conform(tmp_path, conform_fmus[variant], in_process=variant != "crash-second")
    assert code == (1 if finding == "non-conformance" else 0)
    assert checks[check_id]["verdict"] == verdict and said in checks[check_id]["observed"]
    assert checks[check_id]["finding"] == finding and checks[check_id]["rule"].startswith("FMI 2.0.4 §")
    others = {c: v for c, v in verdicts(checks).items() if c != check_id and c not in CCONFORM_NOT_APPLICABLE}
    assert set(others.values()) == {"pass"}, others  # the runner carried on, and nothing else is blamed
    if finding == "robustness":
        strict, _ = conform(tmp_path, conform_fmus[variant], "--strict", "--check", check_id)
        assert strict == 1


#: Issue 33 item 3, the catalogue: CConform with one lie in its modelDescription, or one rule broken in its
#: binary (tests/c_fmus/build.py: CONFORM_LIES, conform_fmu.c: VIOLATE_...), and the one check that must
#: catch it, with the class of the finding.
CATALOGUE = [
    ("lie-start", "start-values", "non-conformance", "k is 1.0, the XML says start=2"),
    ("lie-constant", "constant-values", "non-conformance", "c = 3.0 after initialisation, the XML says 4"),
    ("lie-unknown-variable", "declared-variables", "non-conformance", "ghost (vr 99, Real): Error"),
    ("lie-dependencies", "output-dependencies", "non-conformance", "declared independent, but z changed with u2"),
    ("lie-serialize", "serialized-state", "non-conformance", "serializeFMUstate returned Error"),
    ("lie-schema", "xml", "non-conformance", "attribute 'vendorAttribute'"),
    ("lie-model-identifier", "archive", "non-conformance", "binaries/linux64/COther.so is missing"),
    ("reset-keeps-state", "reset-determinism", "non-conformance", "after reset, the same inputs give other outputs"),
    ("hidden-feedthrough", "output-dependencies", "non-conformance", "declared independent, but y changed with u"),
    ("end-time", "early-termination", "non-conformance", "the last successful time is 100.3"),
    ("past-stop", "past-stop-time", "non-conformance", "OK, and nothing logged: the call was accepted"),
    ("shared-state", "two-instances", "non-conformance", "two instances alive at once, same inputs, differ"),
    ("constant-drifts", "constant-values", "non-conformance", "c = 13.0 after 10 steps, the XML says 3"),
    ("step-before-init", "step-before-init", "robustness", "OK, and nothing logged: the call was accepted"),
    ("terminate-twice", "terminate-twice", "robustness", "OK, and nothing logged: the call was accepted"),
    ("set-output", "set-output", "robustness", "y: OK, and nothing logged: the call was accepted; value unchanged"),
    ("unknown-vr", "unknown-reference", "robustness", "set vr 1005: OK, and nothing logged"),
]


@pytest.mark.parametrize("variant, check_id, finding, said", CATALOGUE, ids=[c[0] for c in CATALOGUE])
def test_each_lie_or_broken_rule_of_the_catalogue_is_caught_by_its_check_and_no_other(conform_fmus, tmp_path,
                                                                                     variant, check_id, finding, said):
    code, checks = conform(tmp_path, conform_fmus[variant])
    assert checks[check_id]["finding"] == finding and said in checks[check_id]["observed"], checks[check_id]
    assert code == (1 if finding == "non-conformance" else 0)
    blamed = {c: (v["verdict"], v["observed"]) for c, v in checks.items()
              if c != check_id and v["finding"] not in ("none", "not checked")}
    assert not blamed, blamed  # nothing unrelated is charged to the FMU
    if finding == "robustness":  # an undetected misuse fails the command under --strict only
        strict, _ = conform(tmp_path, conform_fmus[variant], "--strict", "--check", check_id)
        assert strict == 1
    if variant == "lie-model-identifier":  # no binary to run: every check that needs it says why
        assert {v["verdict"] for c, v in checks.items() if c not in ("xml", "archive")} == {"not run"}


def test_the_catalogue_has_at_least_fifteen_entries_each_built_differently():
    from c_fmus.build import CONFORM_LIES, CONFORM_VARIANTS
    assert len(CATALOGUE) >= 15 and len({c[0] for c in CATALOGUE}) == len(CATALOGUE)
    for variant, *_ in CATALOGUE:
        assert CONFORM_VARIANTS[variant] or CONFORM_LIES[variant]  # a C switch, or a lie in the XML


def test_a_published_nan_fails_the_stepping_checks_as_a_robustness_finding(conform_fmus, tmp_path):
    """The standard does not forbid a NaN output: the checks that see one say so, as robustness."""
    code, checks = conform(tmp_path, conform_fmus["nan-output"], "--check", "lifecycle", "--check", "reset-determinism")
    assert code == 0
    for check in checks.values():
        assert check["verdict"] == "fail" and check["finding"] == "robustness"
        assert "published y = nan at t = 0.4 s with status OK" in check["observed"]
    strict, _ = conform(tmp_path, conform_fmus["nan-output"], "--check", "lifecycle", "--strict")
    assert strict == 1


def test_a_hang_is_timed_out_naming_the_call_and_the_runner_goes_on(conform_fmus, tmp_path):
    code, checks = conform(tmp_path, conform_fmus["hang"], "--timeout", "10", "--check", "lifecycle",
                           "--check", "step-before-init", in_process=False)
    assert code == 1
    assert checks["lifecycle"]["verdict"] == "timed out"
    hung = "instance1: fmi2DoStep(currentCommunicationPoint=0.30000000000000004, communicationStepSize=0.1, " \
           "noSetFMUStatePriorToCurrentPoint=False)"
    assert checks["lifecycle"]["observed"] == (f"no answer within 10 s: in {hung}, after instance1: "
                                               f"fmi2SetReal(vr=1 (u2), nvr=1, value=[0.5])")
    assert checks["step-before-init"]["verdict"] == "pass"
    assert checks["lifecycle"]["calls"][-1] == {"call": hung, "status": "did not return", "logged": []}
    assert checks["lifecycle"]["calls"][-2]["status"] == "OK"


def test_an_fmu_that_ends_the_simulation_early_conforms(conform_fmus, tmp_path):
    """Asking to end the simulation is allowed: the stepping checks stop there, and the state checks, which
    save the state after the end, do not apply."""
    code, checks = conform(tmp_path, conform_fmus["end-early"], "--strict")
    assert code == 0
    assert "4 steps" not in checks["lifecycle"]["observed"]
    assert "3 steps (the FMU asked to end the simulation at t = 0.30000000000000004 s)" in checks["lifecycle"]["observed"]
    assert {c for c, v in verdicts(checks).items() if v != "pass"} == {"fmu-state", "serialized-state",
                                                                      "wrong-type-getter"}


@pytest.mark.parametrize("variant, verdict, said", [
    ("end-early", "pass", "asked to end the simulation in the step from t = 0.30000000000000004 s"),
    ("end-time", "fail", "the last successful time is 100.3 (query OK), not in [0.30000000000000004, 0.4]"),
])
def test_early_termination_must_report_a_time_within_the_step(conform_fmus, tmp_path, variant, verdict, said):
    code, checks = conform(tmp_path, conform_fmus[variant], "--check", "early-termination")
    assert checks["early-termination"]["verdict"] == verdict and said in checks["early-termination"]["observed"]
    assert code == (0 if verdict == "pass" else 1)


# --- the report --------------------------------------------------------------------------------------
def test_the_json_report_holds_each_check_with_its_calls_and_how_to_rerun_it(conform_fmus, tmp_path):
    fmu = conform_fmus["step-before-init"]
    code, checks = conform(tmp_path, fmu, "--strict")
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["exit_code"] == code == 1 and report["fmi_version"] == "2.0" and report["strict"]
    assert report["findings"] == {"non-conformance": 0, "robustness": 1, "not checked": 2}
    assert [c["id"] for c in report["checks"]] == ALL_CHECKS
    for check in report["checks"]:  # each entry: its class, the rule it tests and whose, the calls made
        assert check["finding"] in ("none", "robustness", "not checked") and "FMI" in check["rule"]
        assert check["obligation"] in ("fmu", "importer", "undefined") and isinstance(check["calls"], list)
    assert checks["step-before-init"]["obligation"] == "importer"
    calls = checks["step-before-init"]["calls"]
    assert [c["call"] for c in calls] == [
        "instance1: fmi2Instantiate(instanceName='instance1', fmuGUID='{c0f0c0f0-0000-4000-8000-00000000c0f0}', "
        "fmuResourceLocation=<the extracted FMU's resources>, visible=False, loggingOn=True)",
        "instance1: fmi2DoStep(currentCommunicationPoint=0.0, communicationStepSize=0.1, "
        "noSetFMUStatePriorToCurrentPoint=False)",
        "instance1: fmi2FreeInstance()"]
    assert report["plan"] == {"start_time": 0.0, "step_size": 0.1, "steps": 10, "inputs": None}
    assert [c["status"] for c in calls] == ["OK", "OK", "OK"]
    refused = checks["step-after-terminate"]["calls"][-2]
    assert refused["status"] == "Error" and refused["logged"] == [
        {"status": "Error", "message": "fmi2DoStep refused in state Terminated: allowed only in StepComplete"}]
    rerun = checks["step-before-init"]["reproduce"]
    assert rerun == f"asmc-cosim conform {fmu} --check step-before-init"
    again, rerun_checks = conform(tmp_path, fmu, *rerun.split()[3:])
    assert again == 0 and rerun_checks["step-before-init"]["calls"] == calls


def test_the_rerun_command_keeps_the_options_and_quotes_the_path(conform_fmus, tmp_path):
    import shlex
    fmu = tmp_path / "my model.fmu"
    shutil.copy(conform_fmus[""], fmu)
    inputs = tmp_path / "inputs.csv"
    inputs.write_text("time,u\n0,2\n")
    code, checks = conform(tmp_path, fmu, "--check", "lifecycle", "--steps", "4", "--inputs", str(inputs))
    rerun = checks["lifecycle"]["reproduce"]
    assert shlex.split(rerun) == ["asmc-cosim", "conform", str(fmu), "--inputs", str(inputs), "--steps", "4",
                                  "--check", "lifecycle"]
    again, rerun_checks = conform(tmp_path, fmu, *shlex.split(rerun)[3:])
    assert (code, again) == (0, 0) and rerun_checks["lifecycle"]["calls"] == checks["lifecycle"]["calls"]


def test_inputs_from_a_csv_are_held_from_each_row(conform_fmus, tmp_path):
    inputs = tmp_path / "inputs.csv"
    inputs.write_text("time,u\n0,1\n0.5,-2\n")
    code, checks = conform(tmp_path, conform_fmus[""], "--inputs", str(inputs), "--check", "lifecycle")
    assert code == 0
    set_u = [c["call"] for c in checks["lifecycle"]["calls"] if "(u)" in c["call"]]
    assert set_u[:2] == ["instance1: fmi2SetReal(vr=0 (u), nvr=1, value=[1.0])"] * 2
    assert set_u[-1] == "instance1: fmi2SetReal(vr=0 (u), nvr=1, value=[-2.0])" and len(set_u) == 11  # init + 10
    assert sum("value=[-2.0]" in c for c in set_u) == 5  # t = 0.5 ... 0.9


# --- bad input: exit 2, nothing run -----------------------------------------------------------------------
@pytest.mark.parametrize("content, said", [(None, "FMU not found"), ("not a zip", "not an FMU (not a zip archive)")])
def test_a_file_that_is_not_an_fmu_exits_2(tmp_path, capsys, content, said):
    path = tmp_path / "model.fmu"
    if content is not None:
        path.write_text(content)
    assert main(["conform", str(path)]) == 2
    assert said in capsys.readouterr().err


@pytest.mark.parametrize("csv_bytes, said", [
    (b"t,u\n0,1\n", "line 1: the first column must be 'time'"),
    (b"time,speed\n0,1\n", "line 1: speed is not an input of the FMU (inputs: u, u2)"),
    (b"time,u,u\n0,1,2\n", "line 1: column u appears twice"),
    (b"time,u\n0,1\n0.1,fast\n", "line 3, column u: 'fast' is not a Real value"),
    (b"time,u\n0,nan\n", "line 2, column u: nan is not finite"),
    (b"time,u\n0,50\n", "line 2, column u: 50 is above the input's declared max 10"),
    (b"time,u\nnan,1\n", "line 2: time 'nan' is not a finite number"),
    (b"time,u\n0,\xff\n", "not a UTF-8 text file"),
])
def test_a_bad_inputs_file_exits_2_naming_line_and_column(conform_fmus, tmp_path, capsys, csv_bytes, said):
    inputs = tmp_path / "inputs.csv"
    inputs.write_bytes(csv_bytes)
    assert main(["conform", str(conform_fmus[""]), "--inputs", str(inputs)]) == 2
    assert said in capsys.readouterr().err


def test_a_csv_saved_with_a_byte_order_mark_is_read(conform_fmus, tmp_path):
    inputs = tmp_path / "inputs.csv"
    inputs.write_bytes("time,u\n0,3\n".encode("utf-8-sig"))
    code, checks = conform(tmp_path, conform_fmus[""], "--inputs", str(inputs), "--check", "lifecycle")
    assert code == 0 and "value=[3.0]" in checks["lifecycle"]["calls"][3]["call"]


@pytest.mark.parametrize("options, said", [
    (["--check", "everything"], "unknown check everything (checks: xml, archive, lifecycle"),
    (["--jobs", "0"], "--jobs must be at least 1, not 0"),
    (["--steps", "2"], "--steps must be from 3 to 10000, not 2"),
    (["--steps", "10001"], "--steps must be from 3 to 10000, not 10001"),
    (["--json", "/proc/report.json"], "cannot write the report to /proc/report.json"),
])
def test_bad_options_exit_2_before_any_check_runs(conform_fmus, capsys, options, said):
    assert main(["conform", str(conform_fmus[""]), *options]) == 2
    captured = capsys.readouterr()
    assert said in captured.err and "check " not in captured.out


def test_an_fmu_without_a_binary_for_this_platform_fails_the_archive_check_and_runs_nothing_else(
        conform_fmus, tmp_path):
    import zipfile
    broken = tmp_path / "NoBinary.fmu"
    with zipfile.ZipFile(conform_fmus[""]) as source, zipfile.ZipFile(broken, "w") as target:
        for item in source.infolist():
            if not item.filename.startswith("binaries/"):
                target.writestr(item, source.read(item))
    code, checks = conform(tmp_path, broken)
    assert code == 1
    assert checks["archive"]["verdict"] == "fail" and "binaries/linux64/CConform.so" in checks["archive"]["observed"]
    assert {checks[c]["verdict"] for c in ALL_CHECKS if c not in ("xml", "archive")} == {"not run"}


@pytest.mark.parametrize("variant, timeout", [("hang", "3"), ("fork", "60")])
def test_no_process_or_folder_is_left_behind(conform_fmus, tmp_path, variant, timeout):
    """A hung check is killed; what an FMU forks is killed with its check's process group."""
    import glob
    import tempfile
    import os
    ours = f"{tempfile.gettempdir()}/asmc_conform_{os.getpid()}_*"  # not another test process's (pytest -n)
    code, checks = conform(tmp_path, conform_fmus[variant], "--timeout", timeout, "--check", "lifecycle",
                           "--check", "two-instances", in_process=False)
    assert code == (1 if variant == "hang" else 0), checks
    assert glob.glob(ours) == []
    assert not _conform_processes()


def test_the_folder_of_a_killed_run_is_removed_by_the_next(conform_fmus, tmp_path):
    import tempfile
    stale = Path(tempfile.gettempdir()) / f"asmc_conform_{2 ** 22 + 1}_left"  # above Linux's pid_max default
    stale.mkdir()
    conform(tmp_path, conform_fmus[""], "--check", "xml")
    assert not stale.exists()


def _conform_processes() -> list[int]:
    """Processes started by this test process's conform runs, whoever their parent is now (orphans included):
    their command line names a folder asmc_conform_<this pid>_ (from /proc)."""
    import os
    marker = f"asmc_conform_{os.getpid()}_".encode()
    found = []
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            if marker in cmdline.read_bytes():
                found.append(int(cmdline.parent.name))
        except OSError:
            continue  # the process ended meanwhile
    return found
