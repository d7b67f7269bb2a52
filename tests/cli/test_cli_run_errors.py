"""Master-side reliability cases 14-17, 20, 21, 25, 27-29 through the CLI: exit code, message, results on disk."""
import json
import tempfile
import zipfile

import numpy as np
import pytest
import tiers

from asmc_cosim.orchestrator.cli import EXIT_BAD_INPUT, EXIT_OK, EXIT_SIMULATION_FAILED, main
from asmc_cosim.orchestrator.observers import read_csv
from c_fmus.scenarios import lag_scenario


@pytest.fixture
def private_tmp(tmp_path, monkeypatch):
    """Extraction folders go here, so that the tests can see that none is left behind."""
    folder = tmp_path / "tmp"
    folder.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(folder))
    return folder


def cli(capsys, *args):
    """The command in this process (run with --in-process): what it says, not how it is supervised."""
    return tuple(tiers.cli(*args))


# --- case 14: unknown names, before anything is instantiated -----------------------------------
@pytest.mark.parametrize("edit, message", [
    (('"integ.y -> lag.u"', '"integ.y -> lagg.u"'), "unknown component 'lagg'"),
    (('"integ.y -> lag.u"', '"integ.yy -> lag.u"'), "'integ' (CIntegrator.fmu) has no variable 'yy'"),
    (("T = 0.5", "Tau = 0.5"), "parameter 'Tau': 'lag' (CLag.fmu) has no variable"),
    (('record = ["lag.y", "integ.y"]', 'record = ["lag.z"]'), "recorded variable 'lag.z'"),
])
def test_unknown_name_fails_before_instantiation_naming_item_component_file_and_line(
        c_fmus, write_scenario, private_tmp, capsys, edit, message):
    path = write_scenario(lag_scenario(c_fmus).replace(*edit))
    code, out, err = cli(capsys, "run", path)
    assert code == EXIT_BAD_INPUT
    assert message in err and f"{path}:" in err
    line = int(err.split(f"{path}:")[1].split(":")[0])
    assert edit[1].split()[0].strip('"[') in path.read_text().splitlines()[line - 1]
    assert list(private_tmp.iterdir()) == []  # nothing was extracted or instantiated


# --- case 15: incompatible connections ------------------------------------------------------------
@pytest.mark.parametrize("connections, message", [
    ('["integ.y -> lag.y"]', "the target lag.y is a output, not an input"),
    ('["lag.u -> integ.u"]', "the source lag.u is a input, not an output"),
    ('["integ.y -> lag.u", "integ.y -> lag.u"]', "input lag.u is fed twice: by integ.y -> lag.u and by integ.y -> lag.u"),
    ('["integ.n_out -> lag.u"]', "type mismatch, integ.n_out is Integer and lag.u is Real"),
])
def test_incompatible_connection_is_rejected_with_both_endpoints(c_fmus, write_scenario, capsys, connections, message):
    text = lag_scenario(c_fmus).replace('connections = ["integ.y -> lag.u"]', f"connections = {connections}")
    code, out, err = cli(capsys, "run", write_scenario(text))
    assert code == EXIT_BAD_INPUT and message in err


def test_unit_mismatch_is_rejected(c_fmus, write_scenario, capsys):
    text = f'''
connections = ["robot.x -> lag.T"]
[experiment]
stop = 1.0
step = 0.1
[components.robot]
fmu = "{c_fmus['CUnicycle']}"
[components.lag]
fmu = "{c_fmus['CLag']}"
'''
    code, out, err = cli(capsys, "run", write_scenario(text))
    assert code == EXIT_BAD_INPUT and "lag.T is a parameter, not an input" in err
    text = text.replace("robot.x -> lag.T", "robot.x -> other.tau_l").replace(
        "[components.lag]", f'[components.other]\nfmu = "{c_fmus["CUnicycle"]}"\n[components.lag]')
    code, out, err = cli(capsys, "run", write_scenario(text))
    assert code == EXIT_BAD_INPUT and "unit mismatch, robot.x is in 'm' and other.tau_l in 'N.m'" in err


def test_algebraic_loop_is_rejected_naming_the_connections(c_fmus, write_scenario, capsys):
    text = f'''
connections = ["a.y -> b.u", "b.y -> a.u"]
[experiment]
stop = 1.0
step = 0.1
[components.a]
fmu = "{c_fmus['CGain']}"
[components.b]
fmu = "{c_fmus['CGain']}"
'''
    code, out, err = cli(capsys, "run", write_scenario(text))
    assert code == EXIT_BAD_INPUT and "algebraic loop" in err and "a.y -> b.u" in err and "b.y -> a.u" in err
    assert err.count("a.y -> b.u") == 1 + ("(and back to a.y -> b.u)" in err), err  # each link once, the way back said


# --- case 16: malformed scenarios and experiments ----------------------------------------------------
@pytest.mark.parametrize("edit, message", [
    (("stop = 1.0", "stop = [1.0"), "malformed TOML"),
    (("step = 0.01", "step = 0.0"), "step must be > 0"),
    (("step = 0.01", "step = -0.01"), "step must be > 0"),
    (("stop = 1.0", "stop = 0.0"), "must be greater than start"),
    (("step = 0.01", "step = 0.3"), "not a whole number of steps"),
    (("step = 0.01", 'step = "fast"'), "step must be a finite number"),
    (("[experiment]", "[experimentt]"), "unknown top-level key 'experimentt'"),
    (('algorithm = "gauss-seidel"', 'algorithm = "newton"'), "algorithm must be one of"),
])
def test_malformed_scenario_or_experiment_is_rejected_precisely(c_fmus, write_scenario, capsys, edit, message):
    text = lag_scenario(c_fmus).replace("[experiment]", '[experiment]\nalgorithm = "gauss-seidel"')
    code, out, err = cli(capsys, "run", write_scenario(text.replace(*edit)))
    assert code == EXIT_BAD_INPUT and message in err, err


def test_missing_scenario_file(capsys, tmp_path):
    code, out, err = cli(capsys, "run", tmp_path / "nope.toml")
    assert code == EXIT_BAD_INPUT and "scenario file not found" in err


# --- case 17: FMU files that are not FMUs -----------------------------------------------------------
def _bad_fmus(tmp_path, c_fmus):
    not_zip = tmp_path / "notzip.fmu"
    not_zip.write_text("hello")
    corrupt = tmp_path / "corrupt.fmu"
    data = bytearray(c_fmus["CLag"].read_bytes())
    middle = len(data) // 2
    data[middle:middle + 64] = bytes(64)
    corrupt.write_bytes(bytes(data))
    empty_zip = tmp_path / "empty.fmu"
    with zipfile.ZipFile(empty_zip, "w") as z:
        z.writestr("readme.txt", "no model here")
    return {"missing": (tmp_path / "missing.fmu", "FMU not found"), "not a zip": (not_zip, "not a zip archive"),
            "corrupt": (corrupt, "corrupt FMU archive"), "no modelDescription": (empty_zip, "no modelDescription.xml")}


@pytest.mark.parametrize("case", ["missing", "not a zip", "corrupt", "no modelDescription"])
def test_bad_fmu_file_exits_2_with_path_and_reason(c_fmus, write_scenario, tmp_path, capsys, case):
    path, reason = _bad_fmus(tmp_path, c_fmus)[case]
    text = lag_scenario(c_fmus).replace(str(c_fmus["CLag"]), str(path))
    code, out, err = cli(capsys, "run", write_scenario(text))
    assert code == EXIT_BAD_INPUT and reason in err and str(path) in err and "component 'lag'" in err
    code, out, err = cli(capsys, "validate", path)
    assert code == EXIT_BAD_INPUT and reason in err


# --- cases 20, 24, 25: an FMU fails mid-run ------------------------------------------------------------
@pytest.mark.parametrize("status, name", [(2, "Discard"), (3, "Error"), (4, "Fatal")])
def test_failing_fmu_stops_the_run_keeping_completed_steps(c_fmus, write_scenario, tmp_path, private_tmp, capsys,
                                                            status, name):
    marker = tmp_path / "terminated.txt"
    text = lag_scenario(c_fmus, f'fail_time = 0.5\nfail_status = {status}\nterminate_marker = "{marker}"')
    out_dir = tmp_path / "out"
    code, out, err = cli(capsys, "run", write_scenario(text), "--out", out_dir, "--quiet")
    assert code == EXIT_SIMULATION_FAILED
    assert f"FMU 'lag': fmi2DoStep returned {name} at t = 0.5 s" in err
    assert f"injected status {status}" in err
    time, columns = read_csv(out_dir / "results.csv")
    assert time[-1] == pytest.approx(0.5) and len(time) == 51  # every completed step, the last one complete
    assert np.all(np.isfinite(columns["lag.y"]))
    meta = json.loads((out_dir / "metadata.json").read_text())
    assert meta["status"] == "failed" and meta["completed"] is False and "fmi2DoStep returned" in meta["message"]
    assert meta["rows_recorded"] == 51 and meta["last_time"] == pytest.approx(0.5)
    # FMI: terminate after Discard is allowed; after Error it is not; after Fatal nothing is called.
    assert marker.exists() == (status == 2)
    assert list(private_tmp.iterdir()) == []  # every instance freed, every extraction folder removed


# --- case 21: warnings --------------------------------------------------------------------------------
def test_warning_is_reported_with_fmu_and_time_and_strict_makes_it_fatal(c_fmus, write_scenario, tmp_path, capsys):
    text = lag_scenario(c_fmus, "fail_time = 0.9\nfail_status = 1")
    path = write_scenario(text)
    code, out, err = cli(capsys, "run", path, "--out", tmp_path / "lenient")
    assert code == EXIT_OK
    assert "warning: FMU 'lag': fmi2DoStep returned Warning at t = 0.9 s" in err
    meta = json.loads((tmp_path / "lenient" / "metadata.json").read_text())
    assert meta["status"] == "completed" and meta["warnings"]
    code, out, err = cli(capsys, "run", path, "--strict", "--out", tmp_path / "strict")
    assert code == EXIT_SIMULATION_FAILED and "Warning" in err and "t = 0.9 s" in err
    assert read_csv(tmp_path / "strict" / "results.csv")[0][-1] == pytest.approx(0.9)


# --- case 22: non-finite values -----------------------------------------------------------------------
def test_non_finite_output_stops_the_run_naming_fmu_variable_and_time(c_fmus, write_scenario, tmp_path, capsys):
    text = lag_scenario(c_fmus, "nan_time = 0.3")
    out_dir = tmp_path / "out"
    code, out, err = cli(capsys, "run", write_scenario(text), "--out", out_dir)
    assert code == EXIT_SIMULATION_FAILED
    assert "'lag'" in err and "'y'" in err and "not finite" in err and "t = 0.3 s" in err
    time, columns = read_csv(out_dir / "results.csv")
    assert time[-1] == pytest.approx(0.29) and np.all(np.isfinite(columns["lag.y"]))


# --- cases 24, 26: a finished run: metadata, exact time grid -------------------------------------------
def test_finished_run_writes_results_metadata_and_an_exact_time_grid(c_fmus, write_scenario, tmp_path, capsys):
    text = lag_scenario(c_fmus, stop=100.1, step=0.001).replace("[experiment]", "[experiment]\nstart = 0.1")
    out_dir = tmp_path / "out"
    code, out, err = cli(capsys, "run", write_scenario(text), "--out", out_dir, "--quiet")
    assert code == EXIT_OK
    time, columns = read_csv(out_dir / "results.csv")
    assert len(time) == 100_001 and time[-1] == 100.1  # the stop time exactly
    assert np.array_equal(time[:-1], 0.1 + np.arange(100_000) * 0.001)  # t_k = t0 + k h, no accumulated drift
    header = (out_dir / "results.csv").read_text().splitlines()[0]
    assert header == '"time","lag.y","integ.y"'
    meta = json.loads((out_dir / "metadata.json").read_text())
    assert meta["status"] == "completed" and meta["steps"] == 100_000
    assert meta["parameters"]["lag"]["T"] == 0.5
    assert len(meta["fmus"]["lag"]["sha256"]) == 64 and meta["versions"]["fmpy"] == "0.3.32"


def test_a_pythonfmu_fmu_without_resources_is_refused_before_instantiation(fmu_paths, write_scenario, tmp_path,
                                                                          private_tmp, capsys):
    stripped = tmp_path / "NoResources.fmu"
    with zipfile.ZipFile(fmu_paths["ReferenceTrajectory"]) as src, zipfile.ZipFile(stripped, "w") as dst:
        for item in src.infolist():
            if not item.filename.startswith("resources/"):
                dst.writestr(item, src.read(item))
    text = f'''
[experiment]
stop = 1.0
step = 0.1
[components.ref]
fmu = "{stripped}"
'''
    code, out, err = cli(capsys, "run", write_scenario(text))
    assert code == EXIT_BAD_INPUT and "needs its resources folder" in err and str(stripped) in err
    assert list(private_tmp.iterdir()) == []


def test_ctrl_c_keeps_partial_results_and_metadata_and_frees_everything(c_fmus, write_scenario, tmp_path):
    """Case 25's Ctrl-C path, in a real child process that receives SIGINT mid-run."""
    import os
    import signal
    import subprocess
    import sys
    import time
    text = lag_scenario(c_fmus, stop=2000.0, step=0.001)  # two million steps: still running when signalled
    out_dir, scratch = tmp_path / "out", tmp_path / "scratch"
    scratch.mkdir()
    env = {**os.environ, "TMPDIR": str(scratch)}
    proc = subprocess.Popen([sys.executable, "-m", "asmc_cosim.orchestrator.cli", "run", str(write_scenario(text)), "--out",
                             str(out_dir), "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    part = out_dir / "results.csv.part"
    deadline = time.monotonic() + 120
    while not (part.is_file() and part.stat().st_size > 0) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)  # signal only once the run is stepping, however slow the start on a loaded machine
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == EXIT_SIMULATION_FAILED, err
    assert "interrupted (Ctrl-C)" in err
    meta = json.loads((out_dir / "metadata.json").read_text())
    assert meta["status"] == "interrupted" and meta["completed"] is False and meta["rows_recorded"] > 0
    time_, columns = read_csv(out_dir / "results.csv")
    assert len(time_) == meta["rows_recorded"] and np.all(np.isfinite(columns["lag.y"]))
    assert list(scratch.iterdir()) == []


# --- cases 18, 19: hostile archives and modelDescriptions ---------------------------------------------
def _hostile(tmp_path, c_fmus, case):
    path = tmp_path / f"{case}.fmu"
    with zipfile.ZipFile(c_fmus["CLag"]) as src, zipfile.ZipFile(path, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if case in ("xxe", "xxe-utf16") and item.filename == "modelDescription.xml":
                data = data.replace(b'<?xml version="1.0" encoding="UTF-8"?>\n',
                                    b'<?xml version="1.0" encoding="UTF-8"?>\n<!DOCTYPE m [<!ENTITY x SYSTEM '
                                    b'"file:///etc/passwd">]>\n').replace(b'description="input"', b'description="&x;"')
                if case == "xxe-utf16":  # the same document in UTF-16: no byte of it reads "<!DOCTYPE"
                    data = data.decode().replace('encoding="UTF-8"', 'encoding="UTF-16"').encode("utf-16")
                    assert b"<!DOCTYPE" not in data
            dst.writestr(item, data)
        if case == "dotdot":
            dst.writestr("../../escaped.txt", "outside")
        elif case == "absolute":
            dst.writestr("/tmp/absolute.txt", "outside")
        elif case == "link":
            link = zipfile.ZipInfo("resources/link")
            link.external_attr = (0o120777 << 16)
            dst.writestr(link, "/etc/passwd")
    return path


@pytest.mark.parametrize("case, message", [
    ("dotdot", "refused archive entry '../../escaped.txt'"),
    ("absolute", "refused archive entry '/tmp/absolute.txt'"),
    ("link", "refused archive entry 'resources/link': a symbolic link"),
    ("xxe", "declares a DOCTYPE or entities"),
    ("xxe-utf16", "declares a DOCTYPE or entities"),
])
def test_hostile_fmu_is_refused_naming_the_entry_and_nothing_is_written(c_fmus, write_scenario, tmp_path,
                                                                        private_tmp, capsys, case, message):
    path = _hostile(tmp_path, c_fmus, case)
    text = lag_scenario(c_fmus).replace(str(c_fmus["CLag"]), str(path))
    code, out, err = cli(capsys, "run", write_scenario(text))
    assert code == EXIT_BAD_INPUT and message in err
    assert "root:" not in err  # no file content leaks into a message
    assert list(private_tmp.iterdir()) == [] and not (tmp_path.parent / "escaped.txt").exists()


def test_decompression_bomb_is_refused(c_fmus, write_scenario, tmp_path, capsys, monkeypatch):
    import asmc_cosim.orchestrator.fmu as layer
    monkeypatch.setattr(layer, "MAX_UNCOMPRESSED_BYTES", 10_000)  # the real limit is 2 GiB; the rule is the same
    text = lag_scenario(c_fmus)
    # --in-process: the limit is patched in this process (a supervised run's child checks its input itself)
    code, out, err = cli(capsys, "run", write_scenario(text), "--in-process")
    assert code == EXIT_BAD_INPUT and "more than 10000 bytes uncompressed" in err


def _wait_until_no_process_mentions(text: str, timeout: float = 30.0) -> None:
    """Until no live process has ``text`` in its command line: a file it writes is then final.  (A reader
    racing a live writer can see half of a write() in progress, which is not what this test is about.)"""
    import os
    import time
    deadline = time.monotonic() + timeout
    while True:
        alive = []
        for pid in filter(str.isdigit, os.listdir("/proc")):
            try:
                cmdline = open(f"/proc/{pid}/cmdline", "rb").read().decode(errors="replace")
                state = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0]
            except OSError:
                continue
            if text in cmdline and state != "Z":
                alive.append(pid)
        if not alive:
            return
        assert time.monotonic() < deadline, f"processes still alive: {alive}"
        time.sleep(0.05)


def test_sigkill_leaves_a_readable_partial_file_ending_in_a_complete_step(c_fmus, write_scenario, tmp_path):
    import signal
    import subprocess
    import sys
    import time
    text = lag_scenario(c_fmus, stop=2000.0, step=0.001)
    out_dir = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "asmc_cosim.orchestrator.cli", "run", str(write_scenario(text)), "--out",
                             str(out_dir), "--quiet"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    partial = out_dir / "results.csv.part"
    deadline = time.monotonic() + 120  # generous: a loaded machine starts slowly
    while not (partial.exists() and partial.stat().st_size > 200_000):
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    _wait_until_no_process_mentions(str(out_dir))  # the child dies by PR_SET_PDEATHSIG, a moment later
    assert not (out_dir / "results.csv").exists() and not (out_dir / "metadata.json").exists()
    text = partial.read_text()
    complete = text[:text.rindex("\n") + 1]  # a write cut by the kill may leave a partial last line
    assert len(text) - len(complete) < 64 * 1024  # at most part of one block of rows
    lines = complete.splitlines()
    assert lines[0] == '"time","lag.y","integ.y"' and all(len(line.split(",")) == 3 for line in lines[1:])
    time_, columns = read_csv(partial)  # reads the complete steps only
    assert len(time_) == len(lines) - 1 > 256 and np.array_equal(time_, np.arange(len(time_)) * 0.001)
    from asmc_cosim.orchestrator.observers import drop_cut_line
    drop_cut_line(partial)
    assert partial.read_text() == complete


@pytest.mark.slow
def test_soak_of_100k_steps_has_no_memory_growth_or_time_drift():
    """The shortened soak (the full 10^6-step figure: benchmarks/soak.py)."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    from soak import soak
    figures = soak(100_000)
    assert figures["last_time_is_stop"] and figures["stop"] == 100.0
    assert figures["rss_growth_after_warmup_MiB"] < 5.0, figures


def test_an_interrupt_before_the_folder_is_locked_claims_no_files_there(c_fmus, write_scenario, tmp_path, capsys,
                                                                         monkeypatch):
    """Ctrl-C while the scenario loads: the --out folder is not named as holding files (it may not exist, or
    hold an earlier run's); once the run has locked it, it is."""
    import asmc_cosim.orchestrator.cli.common as cli_module
    import asmc_cosim.orchestrator.results_folder as folders
    monkeypatch.setattr(folders, "LOCKED_BY_THIS_PROCESS", set())
    scenario = write_scenario(lag_scenario(c_fmus))

    def interrupted(args):
        raise KeyboardInterrupt
    monkeypatch.setattr(cli_module, "load_scenario_of", interrupted)
    code, _, err = cli(capsys, "run", scenario, "--out", tmp_path / "out", "--in-process")
    assert code == EXIT_SIMULATION_FAILED and err.strip() == "asmc-cosim: interrupted (Ctrl-C)", err
    assert not (tmp_path / "out").exists()

    held = folders.ResultsFolder(tmp_path / "out")

    def interrupted_after_the_lock(args):
        held.acquire()
        raise KeyboardInterrupt
    monkeypatch.setattr(cli_module, "load_scenario_of", interrupted_after_the_lock)
    try:
        code, _, err = cli(capsys, "run", scenario, "--out", tmp_path / "out", "--in-process")
    finally:
        held.release()
    assert code == EXIT_SIMULATION_FAILED and f"the files written so far are in {tmp_path / 'out'}/" in err, err


def test_a_bad_scenario_is_named_before_a_bad_out_folder(tmp_path, capsys):
    """The scenario is checked first, in the supervised child as in the parent of old."""
    (tmp_path / "afile").write_text("")
    code, _, err = cli(capsys, "run", tmp_path / "nope.toml", "--out", tmp_path / "afile")
    assert code == EXIT_BAD_INPUT and "nope.toml" in err and "afile" not in err, err


def test_an_interrupt_while_the_metrics_are_computed_leaves_the_run_described(c_fmus, write_scenario, tmp_path,
                                                                              capsys, monkeypatch):
    """The run's metadata.json is written before its metrics are computed: a Ctrl-C there left results.csv
    with no description at all."""
    import asmc_cosim.orchestrator.api as api

    def interrupted(*args):
        raise KeyboardInterrupt
    monkeypatch.setattr(api, "tracking_metrics_of", interrupted)
    out = tmp_path / "out"
    code, _, err = cli(capsys, "run", write_scenario(lag_scenario(c_fmus)), "--out", out, "--in-process")
    assert code == EXIT_SIMULATION_FAILED and "interrupted (Ctrl-C)" in err, err
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["status"] == "interrupted" and meta["run_status"] == "completed" and meta["completed"]  # issue 34
    assert "interrupted (Ctrl-C) after the run completed" in meta["outputs"]
    time_, _ = read_csv(out / "results.csv")
    assert len(time_) == meta["rows_recorded"] == 101
