"""The compiled step loop (orchestrator/step_loop.c) against the Python loop it replaces: the same rows bit
for bit, the same statuses, errors, warnings and partial results, on our FMUs and on C FMUs built here."""
import sys
from pathlib import Path

import numpy as np
import pytest

from asmc_cosim.orchestrator import step_loop
from asmc_cosim.orchestrator.execution import SimulationFailed, run
from asmc_cosim.orchestrator.scenario import configure
from asmc_cosim.orchestrator.scenario_files import load_scenario, parse_scenario

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "cli"))
from test_cli_run_errors import lag_scenario  # noqa: E402
from test_master_generic import chain  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def compiled_library():
    found = step_loop.library()
    assert found is not None, f"the step loop did not compile here: {step_loop.describe()}"  # CI has gcc
    return found


def outcome(scenario, loop, **kwargs):
    """(status, message, warnings, time, signals, step loop) of a run made with ``loop`` (None: Python)."""
    with step_loop.overridden(loop):
        try:
            result = run(scenario, **kwargs)
        except SimulationFailed as failed:
            result = failed.result
    return (result.status, result.message, result.warnings, result.time, result.signals,
            result.metadata["profile"]["step_loop"])


def assert_same(scenario, **kwargs):
    """Runs ``scenario`` with each loop; asserts everything but the loop's name is identical; returns it."""
    compiled = outcome(scenario, compiled_library(), **kwargs)
    python = outcome(scenario, None, **kwargs)
    assert compiled[-1].startswith("compiled ") and python[-1] == "python (overridden)"
    assert compiled[:3] == python[:3]
    assert compiled[3].tobytes() == python[3].tobytes()
    assert list(compiled[4]) == list(python[4])
    for name in compiled[4]:
        assert compiled[4][name].tobytes() == python[4][name].tobytes(), name
    return compiled


def test_the_paper_scenario_through_our_fmus_gives_the_same_rows_bit_for_bit():
    scenario = configure(load_scenario(ROOT / "scenarios" / "paper-constant.toml"), stop=0.5)
    status, _, _, time, signals, loop = assert_same(scenario, variant="asmc")
    assert status == "completed" and len(time) == 501 and len(signals) == 27
    assert loop.endswith(", keeping the GIL (every FMU runs Python)")  # our FMUs take it back at every call


def test_the_gil_is_released_during_the_calls_when_an_fmu_is_not_a_python_one(c_fmus):
    """A C FMU's call may be long: the process's other threads (a Dask worker's) must run meanwhile."""
    assert not outcome(chain(c_fmus, stop=0.02), compiled_library())[-1].endswith("Python)")


@pytest.mark.parametrize("algorithm, extrapolation", [("gauss-seidel", "none"), ("jacobi", "none"),
                                                       ("jacobi", "linear")])
def test_both_algorithms_and_extrapolation_give_the_same_rows(c_fmus, algorithm, extrapolation):
    assert assert_same(chain(c_fmus, algorithm=algorithm, stop=0.3, extrapolation=extrapolation))[0] == "completed"


def test_integer_connections_and_recorded_integers_are_the_same(c_fmus):
    text = f'''
connections = ["a.n_out -> b.n_in", "a.y -> b.u"]
record = ["a.n_out", "b.n_out", "b.y"]
[experiment]
stop = 0.05
step = 0.01
[components.a]
fmu = "{c_fmus['CGain']}"
parameters = {{ n_in = 5, u = 1.5 }}
[components.b]
fmu = "{c_fmus['CGain']}"
'''
    _, _, _, _, signals, _ = assert_same(parse_scenario(text))
    assert np.all(signals["b.n_out"] == 20) and np.all(signals["b.y"] == 6.0)


@pytest.mark.parametrize("status", [1, 2, 3, 4])  # Warning (the loop goes on), Discard, Error, Fatal
def test_a_status_other_than_ok_is_handled_the_same(c_fmus, status):
    scenario = parse_scenario(lag_scenario(c_fmus, f"fail_time = 0.05\nfail_status = {status}", stop=0.1))
    result = assert_same(scenario)
    if status == 1:
        assert result[0] == "completed" and "fmi2DoStep returned Warning at t = 0.05 s" in result[2][0]
    else:
        assert result[0] == "failed" and "fmi2DoStep returned" in result[1] and len(result[3]) == 6


def test_a_warning_under_strict_fails_the_same(c_fmus):
    scenario = parse_scenario(lag_scenario(c_fmus, "fail_time = 0.05\nfail_status = 1", stop=0.1))
    assert assert_same(scenario, strict=True)[0] == "failed"


def test_a_non_finite_value_stops_both_at_the_same_step_naming_it(c_fmus):
    scenario = parse_scenario(lag_scenario(c_fmus, "nan_time = 0.03", stop=0.1))
    status, message, _, time, _, _ = assert_same(scenario)
    assert status == "failed" and "output 'y' is not finite (nan) at t = 0.03" in message and time[-1] == 0.02


@pytest.mark.parametrize("stop_at", [0.055, 0.05])
def test_an_fmu_that_ends_the_simulation_ends_both_at_the_same_row(tmp_path, stop_at):
    from c_fmus.build import build_c_fmu
    stair = build_c_fmu("CStair", tmp_path)
    scenario = parse_scenario(f'[experiment]\nstop = 0.1\nstep = 0.01\n[components.stair]\nfmu = "{stair}"\n'
                              f'parameters = {{ stop_at = {stop_at} }}\n')
    status, _, _, time, signals, _ = assert_same(scenario)
    assert status == "terminated" and time[-1] == stop_at and len(signals) > 3


def test_the_heartbeat_and_the_profile_are_kept_by_the_compiled_loop(c_fmus):
    from asmc_cosim.orchestrator.heartbeat import DO_STEP, activity, heartbeat
    seen = {}
    for loop in (compiled_library(), None):
        beat = heartbeat()
        stores = seen.setdefault(loop, [])
        with step_loop.overridden(loop):  # after a step, the last call stored is the last component's doStep
            result = run(chain(c_fmus, stop=0.2), progress=lambda k, n: stores.append(beat.where[0]))
        profile = result.metadata["profile"]
        for name in ("integ", "gain", "lag"):
            calls = profile["fmus"][name]
            assert calls["doStep_s"] > 0 and calls["get_s"] > 0, name  # every call's time is counted
        assert profile["fmus"]["lag"]["set_s"] > 0 and profile["fmus"]["integ"]["set_s"] == 0
    from asmc_cosim.orchestrator.heartbeat import SET
    # the last report follows the last exchange, whose last call sets the lag's input
    assert seen[compiled_library()] == seen[None] == [activity(2, DO_STEP)] * 20 + [activity(2, SET)]


def test_the_environment_variable_chooses_the_python_loop_and_names_a_value_it_does_not_know(monkeypatch, capsys):
    for value, why, warned in (("python", "python (ASMC_COSIM_STEP_LOOP=python)", False),
                               ("off", "python (ASMC_COSIM_STEP_LOOP='off', taken as 'python'", True)):
        monkeypatch.setenv(step_loop.ENV, value)
        monkeypatch.setattr(step_loop.CODE, "_found", None)
        assert step_loop.library() is None and step_loop.describe().startswith(why)
        err = capsys.readouterr().err  # a mistyped value is said at once, on stderr
        assert ("warning: ASMC_COSIM_STEP_LOOP='off', taken as 'python'" in err) is warned, err
    monkeypatch.setenv(step_loop.ENV, "auto")
    monkeypatch.setattr(step_loop.CODE, "_found", None)
    assert step_loop.library() is not None


def test_a_library_of_another_version_is_refused_naming_both(tmp_path):
    source = step_loop.SOURCE.read_text().replace("#define STEP_LOOP_VERSION 1", "#define STEP_LOOP_VERSION 99")
    (tmp_path / "step_loop.c").write_text(source)
    from asmc_cosim.fmus import native
    library = native.compile_library(tmp_path / "step_loop.c", "step loop")
    named = tmp_path / native.hashed_name("step_loop", library)
    named.write_bytes(library)
    with pytest.raises(step_loop.StepLoopUnavailable, match="is version 99 .* needs version 1"):
        step_loop.StepLoopLibrary(named)
    # as every library (fmus/native.py): one whose bytes are not those its name says is not loaded
    (tmp_path / "step_loop.so").write_bytes(library)
    with pytest.raises(step_loop.StepLoopUnavailable, match="is not named by the hash of its bytes"):
        step_loop.StepLoopLibrary(tmp_path / "step_loop.so")


def _describe_in_a_fresh_process(tmp_path, **env):
    import os
    import subprocess
    code = "from asmc_cosim.orchestrator import step_loop; print(step_loop.describe())"
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                          env={**os.environ, "ASMC_COSIM_CACHE": str(tmp_path / "cache"), **env}).stdout.strip()


def test_without_a_compiler_the_python_loop_runs_and_the_reason_is_named(tmp_path):
    assert _describe_in_a_fresh_process(tmp_path, CC=str(tmp_path / "no-such-cc")) == \
        f"python ($CC ({tmp_path / 'no-such-cc'}) names no program, and $CC overrides cc and gcc)"


def test_a_library_cut_short_in_the_cache_is_compiled_again_before_it_is_loaded(tmp_path):
    first = _describe_in_a_fresh_process(tmp_path)
    library = Path(first.removeprefix("compiled "))
    assert first.startswith("compiled ") and library.parent == tmp_path / "cache" / ".kernels"
    whole = library.read_bytes()
    library.write_bytes(whole[:len(whole) // 2])  # loading this would kill the process (SIGBUS)
    again = _describe_in_a_fresh_process(tmp_path)
    assert again.startswith("compiled ") and Path(again.removeprefix("compiled ")).read_bytes() == whole
