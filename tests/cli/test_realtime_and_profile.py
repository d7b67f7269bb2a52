"""run --realtime [FACTOR] paces to the wall clock without changing a value; every run's metadata says where
its wall time went (--profile prints it).  Issue 15 items 5 and 6.

Timing is asserted only where it is guaranteed, never as a speed: a paced run cannot finish before its
last deadline (so the achieved factor is at most the one asked for); a step of the FaultInjector in
mode 9 sleeps 50 ms, so with 1 ms per step at factor 1 each such step is late by at least 49 ms, and
that FMU's doStep time is at least 50 ms per such step.
"""
import json
import subprocess
import sys

import pytest

SLOW_STEPS = 10  # mode 9 from t = 0.01 s to the stop at 0.02 s, 1 ms steps


def asmc_cosim(*args):
    return subprocess.run([sys.executable, "-m", "asmc_cosim.orchestrator.cli", *map(str, args)],
                          capture_output=True, text=True, stdin=subprocess.DEVNULL, timeout=300)


@pytest.fixture(scope="module")
def slow_run(tmp_path_factory, fault_fmu):
    """A paced, profiled run whose last 10 steps each sleep 50 ms in the FaultInjector's doStep."""
    from conftest import FAULTY_SCENARIO
    folder = tmp_path_factory.mktemp("slow")
    path = folder / "faulty.toml"
    path.write_text(FAULTY_SCENARIO.replace("FAULT_FMU", str(fault_fmu)).replace("STOP", "0.02")
                    .replace("FAULT_TIME", "0.01"))
    proc = asmc_cosim("run", path, "--set", "fault.mode=9", "--realtime", "1", "--profile", "--no-plots",
                      "--out", folder / "out")
    return proc, json.loads((folder / "out" / "metadata.json").read_text())


def test_a_paced_run_gives_bit_identical_results(tmp_path):
    paper = "scenarios/paper-constant.toml"
    for name, extra in (("plain", []), ("paced", ["--realtime", "20"])):
        proc = asmc_cosim("run", paper, "--stop", "0.2", "--no-plots", "--quiet", "--out", tmp_path / name, *extra)
        assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "plain" / "results.csv").read_bytes() == (tmp_path / "paced" / "results.csv").read_bytes()
    paced = json.loads((tmp_path / "paced" / "metadata.json").read_text())["realtime"]
    assert paced["factor"] == 20.0 and paced["steps_paced"] == 200
    assert paced["achieved_factor"] <= 20.0  # never ahead of the wall clock: absolute deadlines


def test_late_steps_are_counted_with_their_lateness_and_reported_at_the_end(slow_run):
    proc, meta = slow_run
    assert proc.returncode == 0, proc.stderr
    paced = meta["realtime"]
    assert paced["steps_paced"] == 20
    assert SLOW_STEPS <= paced["overruns"] <= 20
    assert paced["worst_lateness_s"] >= 0.049
    assert paced["achieved_factor"] <= 1.0
    assert f"real time x1: achieved x{paced['achieved_factor']:.3f}; {paced['overruns']} of 20 steps late" \
        in proc.stdout


def test_the_profile_names_the_slow_fmu_and_adds_up_to_the_wall_time(slow_run):
    proc, meta = slow_run
    profile = meta["profile"]
    fmus = profile["fmus"]
    assert set(fmus) == {"plant", "controller", "reference", "fault"}
    assert fmus["fault"]["doStep_s"] >= SLOW_STEPS * 0.05
    assert max(fmus, key=lambda name: sum(fmus[name].values())) == "fault"
    in_fmus = sum(sum(calls.values()) for calls in fmus.values())
    assert profile["master_s"] >= 0.0 and profile["realtime_sleep_s"] >= 0.0
    assert in_fmus + profile["master_s"] + profile["realtime_sleep_s"] == pytest.approx(profile["wall_s"], abs=1e-9)
    assert profile["wall_s"] == meta["wall_time_s"]
    lines = proc.stdout.splitlines()
    header = next(i for i, line in enumerate(lines) if line.startswith("wall time"))
    assert [line.split()[0] for line in lines[header + 1:header + 7]] == \
        ["plant", "controller", "reference", "fault", "master", "sleeping"]


def test_realtime_takes_a_positive_factor(tmp_path):
    proc = asmc_cosim("run", "scenarios/paper-constant.toml", "--realtime", "0")
    assert proc.returncode == 2 and "--realtime: must be > 0, got 0" in proc.stderr


def test_profile_is_printed_even_with_quiet_and_names_the_step_loop(tmp_path):
    proc = asmc_cosim("run", "scenarios/paper-constant.toml", "--variant", "asmc", "--stop", "0.05", "--no-plots",
                      "--quiet", "--profile", "--out", tmp_path / "out")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0].split() == ["wall", "time", "doStep", "[s]", "get", "[s]", "set", "[s]", "total", "[s]", "share"]
    assert [line.split()[0] for line in lines[1:5]] == ["plant", "controller", "reference", "master"]
    assert lines[-1].startswith("Step loop: compiled ") and "rms_position_error" not in proc.stdout  # quiet otherwise
