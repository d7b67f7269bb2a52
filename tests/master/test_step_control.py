"""A variable communication step with error control and rollback (issue 38 item 3, orchestrator/step_control.py):
equal to the fixed step when the tolerance is loose, cheaper than the fixed step at equal error on a fast
transient, refused where it cannot roll back, and stopped naming the time where the minimum step is not enough."""
import json
import zipfile

import numpy as np
import pytest
import tiers

from asmc_cosim.orchestrator.execution import run
from asmc_cosim.orchestrator.scenario import ScenarioError
from asmc_cosim.orchestrator.scenario_files import parse_scenario
from c_fmus.scenarios import lag_scenario


def decay(c_fmus, step: float, control: str = "", stop: float = 5.0, extra: str = "") -> str:
    """y' = -10 y, y(0) = 1, as the C integrator fed by the C gain (k = -10) of its own output: the master's
    held input makes it explicit Euler on the communication grid; exactly, y = e^-10t."""
    return (f'connections = ["integ.y -> gain.u", "gain.y -> integ.u"]\nrecord = ["integ.y"]\n'
            f'[experiment]\nstop = {stop}\nstep = {step!r}\n{control}\n'
            f'[components.integ]\nfmu = "{c_fmus["CIntegrator"]}"\nparameters = {{ y0 = 1.0 }}\n'
            f'[components.gain]\nfmu = "{c_fmus["CGain"]}"\nparameters = {{ k = -10.0 }}\n{extra}')


def test_a_loose_tolerance_with_the_maximum_at_the_step_equals_the_fixed_step_run(c_fmus):
    """Every attempt is accepted at the step, and the single step of H is the one kept: the run is the fixed
    step's, to rounding (the controlled run's times are sums of steps, the fixed run's t0 + k h)."""
    fixed = run(parse_scenario(lag_scenario(c_fmus)))
    text = lag_scenario(c_fmus).replace("step = 0.01\n", "step = 0.01\nstep_control = { tolerance = 0.5, min = 0.001, "
                                                          "max = 0.01 }\n")
    controlled = run(parse_scenario(text))
    assert controlled.status == "completed", controlled.message
    assert controlled.metadata["step_control"]["accepted"] == 100 and controlled.metadata["step_control"]["refused"] == 0
    assert np.allclose(controlled["time"], fixed["time"], rtol=0, atol=1e-12)
    for name in ("lag.y", "integ.y"):
        assert np.allclose(controlled[name], fixed[name], rtol=0, atol=1e-12), name


def test_on_a_fast_transient_the_controlled_step_beats_the_fixed_step_at_equal_error(c_fmus):
    """y' = -10 y over 5 s: the error is made in the first half second.  The fixed step that reaches the
    controlled run's error takes 20,000 steps; the controlled run's attempts (three doSteps each) take under a
    quarter of that, small steps early and 0.1 s ones once y has decayed."""
    controlled = run(parse_scenario(decay(c_fmus, 1e-3, "step_control = { tolerance = 1e-6, min = 1e-7, max = 0.1 }")))
    assert controlled.status == "completed", controlled.message
    error_controlled = np.max(np.abs(controlled["integ.y"] - np.exp(-10 * controlled["time"])))
    fixed = run(parse_scenario(decay(c_fmus, 2.5e-4)))
    error_fixed = np.max(np.abs(fixed["integ.y"] - np.exp(-10 * fixed["time"])))
    counts = controlled.metadata["step_control"]
    do_steps = 3 * (counts["accepted"] + counts["refused"])
    assert error_controlled <= error_fixed, (error_controlled, error_fixed)
    assert do_steps < (len(fixed["time"]) - 1) / 4, (do_steps, len(fixed["time"]))
    assert counts["smallest_step"] < 1e-3 < counts["largest_step"] == pytest.approx(0.1)
    steps = np.diff(controlled["time"])
    assert steps[-2] > 10 * steps[0]  # large where the solution is flat (the last step may be cut to the stop)
    assert controlled["time"][-1] == 5.0


def test_a_step_refused_at_the_minimum_stops_the_run_exit_1_naming_the_time_and_output(c_fmus, tmp_path):
    path = tmp_path / "decay.toml"
    path.write_text(decay(c_fmus, 1e-3, "step_control = { tolerance = 1e-9, min = 1e-3, max = 0.1 }"))
    done = tiers.cli("run", path, "--no-plots", "--out", tmp_path / "out")
    assert done.returncode == 1, done.stderr
    assert "step control: the error estimate 2.5e-05 exceeds the tolerance 1e-09 at the minimum step 0.001 s " \
           "from t = 0 s (largest at integ.y)" in done.stderr, done.stderr
    rows = (tmp_path / "out" / "results.csv").read_text().splitlines()
    assert len(rows) == 2  # the row at t = 0 is kept
    meta = json.loads((tmp_path / "out" / "metadata.json").read_text())
    assert meta["step_control"]["accepted"] == 0 and meta["step_control"]["refused"] == 1


def test_the_metadata_records_the_steps_taken_and_the_results_hold_the_points_reached(c_fmus, tmp_path):
    path = tmp_path / "decay.toml"
    path.write_text(decay(c_fmus, 1e-3, 'step_control = { tolerance = 1e-5, min = 1e-6, max = 0.1, '
                                        'outputs = ["integ.y"] }', stop=1.0))
    done = tiers.cli("run", path, "--no-plots", "--out", tmp_path / "out")
    assert done.returncode == 0, done.stderr
    meta = json.loads((tmp_path / "out" / "metadata.json").read_text())
    counts = meta["step_control"]
    assert counts["outputs"] == ["integ.y"] and counts["tolerance"] == 1e-5
    times = [float(line.split(",")[0]) for line in (tmp_path / "out" / "results.csv").read_text().splitlines()[1:]]
    assert len(times) == counts["accepted"] + 1 and times[-1] == 1.0
    assert min(np.diff(times)) == pytest.approx(counts["smallest_step"]) and \
        max(np.diff(times)) == pytest.approx(counts["largest_step"])
    assert "of a controlled size" in meta["message"]


def no_state(fmu, folder):
    """A copy of ``fmu`` whose modelDescription no longer declares canGetAndSetFMUstate."""
    out = folder / f"NoState{fmu.name}"
    with zipfile.ZipFile(fmu) as zin, zipfile.ZipFile(out, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == "modelDescription.xml":
                data = data.replace(b'canGetAndSetFMUstate="true"', b"")
            zout.writestr(item, data)
    return out


@pytest.mark.parametrize("control, extra, expected", [
    ("step_control = { tolerance = 1e-4, min = 0.01, max = 0.1 }", "", "needs min <= step <= max"),
    ("step_control = { tolerance = 1.5, min = 1e-4, max = 0.1 }", "", "tolerance must be below 1"),
    ("step_control = { tolerance = 1e-4, min = 1e-4 }", "", "must be a table { tolerance = ..., min = ..., max = ... }"),
    ("step_control = { tolerance = 1e-4, min = 1e-4, max = 0.1, foo = 1 }", "", "step_control: unknown key 'foo'"),
    ('step_control = { tolerance = 1e-4, min = 1e-4, max = 0.1, outputs = ["gain.k"] }', "",
     "step_control output 'gain.k' is not a Real output that feeds a connection"),
    ("step_control = { tolerance = 1e-4, min = 1e-4, max = 0.1 }\noutput_interval = 0.01", "",
     "output_interval needs the fixed step"),
    ("step_control = { tolerance = 1e-4, min = 1e-4, max = 0.1 }",
     '[components.free]\nfmu = "CGAIN"\n[[events]]\ntime = 0.5\nset = { "free.u" = -5.0 }\n',
     "[[events]] need the fixed step"),
])
def test_bad_step_control_settings_are_refused_naming_the_file_and_line(c_fmus, tmp_path, control, extra, expected):
    path = tmp_path / "decay.toml"
    path.write_text(decay(c_fmus, 1e-3, control, extra=extra.replace("CGAIN", str(c_fmus["CGain"]))))
    done = tiers.cli("run", path, "--no-plots", "--out", tmp_path / "out")
    assert done.returncode == 2 and expected in done.stderr and f"{path}:" in done.stderr, done.stderr


def test_an_fmu_that_cannot_save_its_state_or_a_model_exchange_one_is_refused_and_realtime_too(c_fmus, tmp_path):
    stateless = no_state(c_fmus["CGain"], tmp_path)
    text = decay(c_fmus, 1e-3, "step_control = { tolerance = 1e-4, min = 1e-4, max = 0.1 }")
    with pytest.raises(ScenarioError, match=r"component 'gain' \(NoStateCGain.fmu\) cannot save its state"):
        parse_scenario(text.replace(str(c_fmus["CGain"]), str(stateless)))
    dahlquist = tiers.reference_fmu("fmi2/Dahlquist")
    with pytest.raises(ScenarioError, match="component 'm' is a Model Exchange FMU"):
        parse_scenario(f'[experiment]\nstop = 1.0\nstep = 0.1\nstep_control = {{ tolerance = 1e-4, min = 1e-3, '
                       f'max = 0.1 }}\n[components.m]\nfmu = "{dahlquist}"\ninterface = "model-exchange"\n')
    path = tmp_path / "decay.toml"
    path.write_text(text)
    done = tiers.cli("run", path, "--no-plots", "--realtime", "--out", tmp_path / "out")
    assert done.returncode == 2 and "--realtime paces a fixed communication step" in done.stderr, done.stderr


def test_a_third_party_fmu_alone_has_no_coupling_error_so_its_steps_grow_and_equal_the_fixed_steps_values():
    """The Reference BouncingBall (FMI 3.0) alone, under step control: it saves and restores its state
    through fmi3GetFMUState / fmi3SetFMUState; its own fixed 1 ms Euler inside each doStep makes one step of
    H and two of H / 2 the same, so every attempt is accepted and the step doubles to the maximum (0.01,
    0.02, 0.04, 0.08, then 0.1 s), and at every point taken h and v equal the fixed 10 ms run's there."""
    fmu = tiers.reference_fmu("fmi3/BouncingBall")
    base = f'record = ["ball.h", "ball.v"]\n[experiment]\nstop = 3.0\nstep = 0.01\n%s\n[components.ball]\nfmu = "{fmu}"\n'
    fixed = run(parse_scenario(base % ""))
    controlled = run(parse_scenario(base % "step_control = { tolerance = 1e-6, min = 1e-3, max = 0.1 }"))
    assert controlled.status == "completed", controlled.message
    counts = controlled.metadata["step_control"]
    assert counts["refused"] == 0 and counts["accepted"] == 33
    assert np.allclose(np.diff(controlled["time"])[:5], [0.01, 0.02, 0.04, 0.08, 0.1], atol=1e-12)
    at = np.rint(controlled["time"] / 0.01).astype(int)
    for name in ("ball.h", "ball.v"):
        assert np.allclose(controlled[name], fixed[name][at], rtol=0, atol=1e-9), name


def test_the_first_step_need_not_divide_the_horizon_and_the_last_step_ends_on_the_stop(c_fmus):
    result = run(parse_scenario(decay(c_fmus, 0.1, "step_control = { tolerance = 1e-4, min = 1e-5, max = 0.1 }",
                                      stop=1.05)))
    assert result.status == "completed", result.message
    assert result["time"][-1] == 1.05


def test_ssp_export_and_crosscheck_refuse_step_control_and_loop_solver_which_ssp_cannot_hold(c_fmus, tmp_path):
    path = tmp_path / "decay.toml"
    path.write_text(decay(c_fmus, 1e-3, "step_control = { tolerance = 1e-4, min = 1e-5, max = 0.1 }"))
    done = tiers.cli("export-ssp", path, "--out", tmp_path / "decay.ssp")
    assert done.returncode == 2 and "step_control is this master's own setting" in done.stderr, done.stderr
    assert not (tmp_path / "decay.ssp").exists()
    path.write_text(decay(c_fmus, 1e-3, 'loop_solver = "newton"'))
    done = tiers.cli("export-ssp", path, "--out", tmp_path / "decay.ssp")
    assert done.returncode == 2 and "loop_solver is this master's own setting" in done.stderr, done.stderr
