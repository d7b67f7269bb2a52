"""Issue 39 item 3: a foreign FMU that ends the process inside fmi2DoStep (exit(0), exit(1), exit(2), or
_Exit(0) with no exit handler) makes a crashed run, exit 1, whatever status the process ends with: the
supervisor trusts an exit status only when the command said it finished with it.  Through the whole CLI."""
import json

import pytest
import tiers

EXITS = {"exit(0)": (10, "exit code 0"), "exit(1)": (11, "exit code 1"), "exit(2)": (12, "exit code 2"),
         "_Exit(0)": (20, "exit code 0")}


def scenario(c_fmus, tmp_path, fail_status: int):
    """The C lag fed by the C integrator; the lag ends the process in its step from t = 0.5 s; two variants."""
    path = tmp_path / "ends.toml"
    path.write_text(f'''
connections = ["integ.y -> lag.u"]
record = ["lag.y", "integ.y"]
[experiment]
stop = 1.0
step = 0.01
[components.integ]
fmu = "{c_fmus['CIntegrator']}"
parameters = {{ u = 1.0 }}
[components.lag]
fmu = "{c_fmus['CLag']}"
parameters = {{ fail_time = 0.5, fail_status = {fail_status} }}
[variants.fast]
"lag.T" = 0.25
[variants.slow]
"lag.T" = 1.0
''')
    return path


def assert_crashed(folder, said):
    meta = json.loads((folder / "metadata.json").read_text())
    assert meta["status"] == "crashed" and meta["completed"] is False, meta
    assert said in meta["message"] and meta["steps_completed"] == 51  # t = 0 ... 0.5 s
    # the results hold the whole steps written before the end (a crash loses the block still in memory)
    assert meta["rows_recorded"] == len((folder / "results.csv").read_text().splitlines()) - 1


@pytest.mark.parametrize("how", list(EXITS))
def test_a_run_whose_fmu_ends_the_process_is_a_crash_whatever_its_exit_status(c_fmus, tmp_path, how):
    fail_status, status_said = EXITS[how]
    out = tmp_path / "out"
    done = tiers.cli("run", scenario(c_fmus, tmp_path, fail_status), "--out", out, "--quiet", "--no-plots",
                     supervised=True)
    said = (f"the process ended ({status_said}) before the command finished: FMU 'lag' ended it in fmi2DoStep "
            f"after 51 completed steps (last t = 0.5 s)")
    assert done.returncode == 1 and said in done.stderr and "Traceback" not in done.stderr, done.stderr
    assert_crashed(out, said)


@pytest.mark.parametrize("jobs", ["1", "2"])
@pytest.mark.parametrize("how", ["exit(0)", "exit(2)"])
def test_a_compare_whose_fmu_ends_the_process_reports_each_variant_crashed(c_fmus, tmp_path, how, jobs):
    fail_status, status_said = EXITS[how]
    out = tmp_path / "out"
    done = tiers.cli("compare", scenario(c_fmus, tmp_path, fail_status), "--out", out, "--quiet", "--no-plots",
                     "--jobs", jobs, supervised=True)
    assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr
    assert f"the process ended ({status_said}) before the command finished" in done.stderr
    if jobs == "2":  # every variant ran, each in a child of its own
        for variant in ("fast", "slow"):
            assert_crashed(out / variant, "before the command finished")
    else:  # one child runs the variants in turn: the crash of the first ends it
        assert_crashed(out / "fast", "before the command finished")
