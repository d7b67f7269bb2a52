"""Issue 34 item 4: for every way a run ends that the suite provokes elsewhere (each status an FMU returns,
a NaN, an FMU ending the process in a step, a crash in fmi2Terminate or fmi2FreeInstance, a time limit), the
exit code, the last line printed and the ``status`` in metadata.json say the same thing; supervised (as
typed) and in one process alike."""
import json

import pytest
import tiers
from c_fmus.scenarios import lag_scenario

#: how the lag misbehaves from t = 0.5 s -> the status the run must end with
ENDINGS = {"a Warning": ("fail_status = 1", "completed"), "Discard": ("fail_status = 2", "failed"),
           "Error": ("fail_status = 3", "failed"), "Fatal": ("fail_status = 4", "failed"),
           "a NaN output": ("nan_time = 0.5", "failed"),
           "exit(0) in doStep": ("fail_status = 10", "crashed"), "_Exit(0) in doStep": ("fail_status = 20", "crashed"),
           "a segfault in fmi2Terminate": ("fail_status = 30", "crashed"),
           "abort() in fmi2FreeInstance": ("fail_status = 31", "crashed")}
PROCESS_ENDINGS = ("exit(0) in doStep", "_Exit(0) in doStep", "a segfault in fmi2Terminate",
                   "abort() in fmi2FreeInstance")


def scenario(c_fmus, tmp_path, fault: str):
    path = tmp_path / "ends.toml"
    fail_time = 99 if fault.startswith("nan") else 0.5
    path.write_text(lag_scenario(c_fmus, f"fail_time = {fail_time}\n{fault}"))
    return path


def assert_agree(done, folder, expected: str) -> None:
    meta = json.loads((folder / "metadata.json").read_text())
    lines = done.stderr.strip().splitlines()
    assert meta["status"] == expected, (meta["status"], done.stderr)
    if expected == "completed":
        assert done.returncode == 0 and not any(line.startswith("asmc-cosim: run ") for line in lines), done.stderr
    else:
        assert done.returncode == 1 and lines[-1].startswith(f"asmc-cosim: run {expected}, "), done.stderr
        assert "recorded row" in lines[-1] and str(folder) in lines[-1], lines[-1]
    assert "Traceback" not in done.stderr, done.stderr


@pytest.mark.parametrize("ending", list(ENDINGS))
def test_a_supervised_run_ends_with_one_word_for_its_exit_code_last_line_and_metadata(c_fmus, tmp_path, ending):
    fault, expected = ENDINGS[ending]
    out = tmp_path / "out"
    done = tiers.cli("run", scenario(c_fmus, tmp_path, fault), "--out", out, "--quiet", supervised=True)
    assert_agree(done, out, expected)


@pytest.mark.parametrize("ending", [e for e in ENDINGS if e not in PROCESS_ENDINGS])
def test_an_in_process_run_ends_with_one_word_too(c_fmus, tmp_path, ending):
    fault, expected = ENDINGS[ending]
    out = tmp_path / "out"
    done = tiers.cli("run", scenario(c_fmus, tmp_path, fault), "--out", out, "--quiet", "--in-process")
    assert_agree(done, out, expected)


def test_a_run_past_its_timeout_says_timed_out_in_all_three(c_fmus, tmp_path):
    path = scenario(c_fmus, tmp_path, "fail_status = 1")
    path.write_text(path.read_text().replace("stop = 1.0", "stop = 100.0"))
    out = tmp_path / "out"
    done = tiers.cli("run", path, "--out", out, "--quiet", "--timeout", "1", "--realtime", "10", supervised=True)
    assert_agree(done, out, "timed out")
