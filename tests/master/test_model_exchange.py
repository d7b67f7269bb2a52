"""Model Exchange FMUs as components (issue 38 item 2): the master integrates them (orchestrator/fmi/model_exchange.py).

Independent evidence: fmpy's own Model Exchange simulation of the same Reference FMU with the same solver and
settings; the reference outputs inside each FMU (made with the FMUs' fixed-step Euler, which the master's
``euler`` with the same step reproduces); Dahlquist's analytic solution and Euler's first order; Stair's time
events at their exact times on a grid that does not hold them; an input changed mid-run (StateSpace) against
the analytic solution of the linear system."""
import csv
import io
import json
import math
import zipfile

import numpy as np
import pytest
import tiers

from asmc_cosim.orchestrator.execution import SimulationFailed, run
from asmc_cosim.orchestrator.scenario import ScenarioError
from asmc_cosim.orchestrator.scenario_files import parse_scenario


def reference_fmu(version: str, model: str):
    return tiers.reference_fmu(f"fmi{version[0]}/{model}")


def me_scenario(fmu, stop: float, step: float, record, solver: str = '"cvode"', extra: str = "",
                parameters: str = "") -> str:
    recorded = ", ".join(f'"m.{v}"' for v in record)
    return (f'record = [{recorded}]\n{extra}\n[experiment]\nstop = {stop!r}\nstep = {step!r}\n\n'
            f'[components.m]\nfmu = "{fmu}"\ninterface = "model-exchange"\nsolver = {solver}\n'
            + (f"parameters = {{ {parameters} }}\n" if parameters else ""))


CASES = [(v, model, outputs, stop, step) for v in ("2.0", "3.0") for model, outputs, stop, step in (
    ("BouncingBall", ("h", "v"), 3.0, 0.01), ("VanDerPol", ("x0", "x1"), 20.0, 0.01), ("Dahlquist", ("x",), 10.0, 0.1))]


@pytest.mark.parametrize("method", ["cvode", "euler"])
@pytest.mark.parametrize("version, model, outputs, stop, step", CASES,
                         ids=[f"fmi{c[0][0]}-{c[1]}" for c in CASES])
def test_a_model_exchange_reference_fmu_equals_fmpy_integrating_it_with_the_same_solver(version, model, outputs,
                                                                                        stop, step, method):
    """Same solver (fmpy's CVode or Euler), same settings (relative tolerance 1e-5, maximum step (stop -
    start) / 50; Euler's step the communication step), same event handling: equal to rounding (the master's
    points are t_k + h, fmpy's t0 + (k + 1) h: they differ in the last bit)."""
    from fmpy import simulate_fmu
    fmu = reference_fmu(version, model)
    result = run(parse_scenario(me_scenario(fmu, stop, step, outputs, f'"{method}"')))
    assert result.status == "completed", result.message
    theirs = simulate_fmu(str(fmu), fmi_type="ModelExchange", solver={"cvode": "CVode", "euler": "Euler"}[method],
                          stop_time=stop, output_interval=step, step_size=step, record_events=False,
                          output=list(outputs))
    assert len(result["time"]) == len(theirs)
    assert np.allclose(result["time"], theirs["time"], rtol=0, atol=1e-12)
    for name in outputs:
        ours = result[f"m.{name}"]
        assert np.max(np.abs(ours - theirs[name])) < 1e-12 * max(1.0, np.max(np.abs(theirs[name]))), name
    # and it moved: the states are not their start values
    assert np.ptp(result[f"m.{outputs[0]}"]) > 0.1


def reference_output(version: str, model: str) -> dict[str, np.ndarray]:
    """The reference output the FMU's authors ship in it (extra/org.fmi-standard.fmi-ls-ref/<model>_out.csv)."""
    with zipfile.ZipFile(reference_fmu(version, model)) as archive:
        text = archive.read(f"extra/org.fmi-standard.fmi-ls-ref/{model}_out.csv").decode()
    rows = list(csv.reader(io.StringIO(text)))
    columns = list(zip(*[[float(x) for x in row] for row in rows[1:]]))
    return {name: np.array(values) for name, values in zip(rows[0], columns)}


#: The Reference FMUs' own fixed Euler step (config.h's FIXED_SOLVER_STEP), with which their reference
#: outputs were made, and the communication step of those outputs.
FIXED_STEPS = {"BouncingBall": (1e-3, 0.01, 3.0), "Dahlquist": (0.1, 0.1, 10.0), "VanDerPol": (1e-2, 0.01, 20.0)}


@pytest.mark.parametrize("version", ["2.0", "3.0"])
@pytest.mark.parametrize("model", sorted(FIXED_STEPS))
def test_euler_with_the_fmus_own_step_reproduces_the_reference_output_inside_the_fmu(version, model):
    solver_step, step, stop = FIXED_STEPS[model]
    reference = reference_output(version, model)
    outputs = [name for name in reference if name != "time"]
    result = run(parse_scenario(me_scenario(reference_fmu(version, model), stop, step, outputs,
                                            f'{{ method = "euler", step = {solver_step!r} }}')))
    assert result.status == "completed", result.message
    time = reference["time"]
    assert np.allclose(result["time"], time, rtol=0, atol=1e-9)
    for name in outputs:
        assert np.allclose(result[f"m.{name}"], reference[name], rtol=1e-9, atol=1e-9), name


def test_dahlquist_against_its_analytic_solution_cvode_to_its_tolerance_and_euler_to_first_order():
    fmu = reference_fmu("3.0", "Dahlquist")  # x' = -k x, x(0) = 1, k = 1
    exact = lambda t: np.exp(-t)  # noqa: E731
    tight = run(parse_scenario(me_scenario(fmu, 5.0, 0.1, ["x"], '{ method = "cvode", relative_tolerance = 1e-9 }')))
    assert np.max(np.abs(tight["m.x"] - exact(tight["time"]))) < 1e-7
    errors = []
    for solver_step in (0.01, 0.005, 0.0025):
        euler = run(parse_scenario(me_scenario(fmu, 1.0, 0.1, ["x"], f'{{ method = "euler", step = {solver_step} }}')))
        errors.append(abs(euler["m.x"][-1] - math.exp(-1.0)))
    # first order: halving the step halves the error (the leading term: t e^-t h / 2 = 1.84e-3 at h = 0.01)
    assert errors[0] == pytest.approx(0.5 * math.exp(-1.0) * 0.01, rel=0.02)
    assert errors[0] / errors[1] == pytest.approx(2.0, rel=0.02) and errors[1] / errors[2] == pytest.approx(2.0, rel=0.02)


@pytest.mark.parametrize("version", ["2.0", "3.0"])
@pytest.mark.parametrize("method", ["cvode", "euler"])
def test_stairs_time_events_fall_at_their_times_inside_steps_and_its_end_of_simulation_ends_the_run(version, method):
    """Stair counts 1, 2, ... at every whole second and asks to end the simulation at 9 s.  On a 0.3 s grid
    every event falls inside a step: the master integrates to it, updates the counter there, and goes on."""
    result = run(parse_scenario(me_scenario(reference_fmu(version, "Stair"), 12.0, 0.3, ["counter"], f'"{method}"')))
    assert result.status == "terminated" and "at t = 9 s" in result.message, result.message
    time, counter = result["time"], result["m.counter"]
    assert time[-1] == pytest.approx(9.0, abs=1e-12)
    assert list(counter) == [1 + math.floor(t + 1e-9) for t in time]


def test_an_input_changed_mid_run_restarts_the_solver_and_follows_the_linear_systems_solution():
    """FMI 3.0 StateSpace, x' = A x + B u, y = C x + D u with A = -I, B = C = D = I, x(0) = 0: u = (1, 2, 3)
    until a timed event sets (2, 2, 2) at 1 s.  Exactly: x_i = u_i (1 - e^-t), then 2 - (2 - x_i(1)) e^-(t - 1)."""
    fmu = reference_fmu("3.0", "StateSpace")
    text = me_scenario(fmu, 3.0, 0.05, ["y"], '{ method = "cvode", relative_tolerance = 1e-9 }',
                       extra='[[events]]\ntime = 1.0\nset = { "m.u" = [2.0, 2.0, 2.0] }\n',
                       parameters="A = [-1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0]")
    result = run(parse_scenario(text))
    assert result.status == "completed", result.message
    t = result["time"]
    for i, u0 in enumerate((1.0, 2.0, 3.0)):
        x1 = u0 * (1 - math.exp(-1.0))
        x = np.where(t < 1.0 - 1e-9, u0 * (1 - np.exp(-t)), 2.0 - (2.0 - x1) * np.exp(-(t - 1.0)))
        u = np.where(t < 1.0 - 1e-9, u0, 2.0)
        assert np.max(np.abs(result[f"m.y[{i + 1}]"] - (x + u))) < 1e-6, i


def test_the_cli_runs_a_model_exchange_component_and_the_metadata_names_its_interface_and_solver(tmp_path):
    scenario = tmp_path / "ball.toml"
    scenario.write_text(me_scenario(reference_fmu("2.0", "BouncingBall"), 1.0, 0.01, ["h"],
                                    '{ method = "cvode", relative_tolerance = 1e-6 }'))
    done = tiers.cli("run", scenario, "--out", tmp_path / "out", "--no-plots")
    assert done.returncode == 0, done.stderr
    meta = json.loads((tmp_path / "out" / "metadata.json").read_text())
    assert meta["fmus"]["m"]["interface"] == "model-exchange"
    # the settings as used: the maximum step's default resolved, (stop - start) / 50
    assert meta["fmus"]["m"]["solver"] == {"method": "cvode", "relative_tolerance": 1e-6, "max_step": 0.02}
    assert "Model Exchange" in meta["profile"]["step_loop"]


@pytest.mark.parametrize("component, expected", [
    ('interface = "model-exchange"\nsolver = "rk4"', "solver method 'rk4' is not one of cvode, euler"),
    ('interface = "model-exchange"\nsolver = { method = "cvode", relative_tolerance = 0.0 }',
     "solver relative_tolerance must be a finite number > 0"),
    ('interface = "model-exchange"\nsolver = { method = "euler", max_step = 0.1 }', "max_step is a cvode setting"),
    ('interface = "model-exchange"\nsolver = { method = "euler", relative_tolerance = 1e-6 }',
     "relative_tolerance is a cvode setting"),
    ('interface = "model-exchange"\nsolver = { method = "cvode", atol = 1e-3 }', "unknown solver key 'atol'"),
    ('interface = "model-exchange"\nsolver = 3', "solver must be \"cvode\", \"euler\" or a table"),
    ('solver = "cvode"', "a solver is for a Model Exchange FMU"),
    ('interface = "me"', "interface 'me' is not one of co-simulation, model-exchange"),
])
def test_a_bad_interface_or_solver_is_refused_naming_the_file_and_line(tmp_path, component, expected):
    path = tmp_path / "bad.toml"
    path.write_text(f'[experiment]\nstop = 1.0\nstep = 0.1\n\n[components.m]\n'
                    f'fmu = "{reference_fmu("2.0", "Dahlquist")}"\n{component}\n')
    done = tiers.cli("run", path, "--no-plots", "--out", tmp_path / "out")
    assert done.returncode == 2 and expected in done.stderr, done.stderr
    assert f"{path}:" in done.stderr, done.stderr


def test_a_co_simulation_only_fmu_asked_for_model_exchange_is_refused_saying_what_it_has(c_fmus):
    with pytest.raises(ScenarioError, match="no Model Exchange interface .it has co-simulation"):
        parse_scenario(f'[experiment]\nstop = 1.0\nstep = 0.1\n[components.g]\nfmu = "{c_fmus["CGain"]}"\n'
                       'interface = "model-exchange"\n')


def test_a_model_exchange_only_fmu_is_refused_with_how_to_run_it(tmp_path):
    """An FMU without co-simulation (the Reference BouncingBall with its CoSimulation element removed) is
    refused as a co-simulation component, saying how to run it; with interface = "model-exchange" it runs."""
    source = reference_fmu("2.0", "BouncingBall")
    only_me = tmp_path / "BouncingBallME.fmu"
    with zipfile.ZipFile(source) as zin, zipfile.ZipFile(only_me, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == "modelDescription.xml":
                text = data.decode()
                start = text.index("<CoSimulation")
                end = (text.index("</CoSimulation>") + len("</CoSimulation>") if "</CoSimulation>" in text
                       else text.index("/>", start) + 2)
                data = (text[:start] + text[end:]).encode()
            zout.writestr(item, data)
    with pytest.raises(ScenarioError, match='only Model Exchange: give its component interface = "model-exchange"'):
        parse_scenario(f'[experiment]\nstop = 1.0\nstep = 0.1\n[components.m]\nfmu = "{only_me}"\n')
    result = run(parse_scenario(me_scenario(only_me, 1.0, 0.01, ["h"])))
    assert result.status == "completed" and result["m.h"][-1] < 1.0
    done = tiers.cli("info", only_me)  # info describes it too
    assert done.returncode == 0 and "(FMI 2.0, model-exchange, model identifier BouncingBall)" in done.stdout, \
        done.stdout + done.stderr


def test_the_python_api_builds_a_model_exchange_component_with_its_integrator():
    from asmc_cosim.orchestrator.builder import ScenarioBuilder
    from asmc_cosim.orchestrator.fmi.model_exchange import IntegratorSettings
    builder = ScenarioBuilder("dahlquist")
    builder.set_experiment(0.0, 1.0, 0.1)
    builder.add_component("m", reference_fmu("2.0", "Dahlquist"), interface="model-exchange",
                          integrator=IntegratorSettings("euler", step=0.1))
    builder.record("m", "x")
    result = run(builder.build())
    assert result["m.x"] == pytest.approx([0.9 ** k for k in range(11)], rel=1e-12)  # Euler: x_k = (1 - h)^k
    with pytest.raises(ScenarioError, match="solver step must be a finite number > 0"):
        ScenarioBuilder("bad").add_component("m", reference_fmu("2.0", "Dahlquist"), interface="model-exchange",
                                             integrator=IntegratorSettings("euler", step=-1.0))


def test_model_exchange_and_co_simulation_components_together_and_runs_again_after_a_reset():
    """A co-simulation Feedthrough feeding a Model Exchange one (FMI 2.0): the value passes through at each
    point; the same CoSimulation runs the scenario twice (fmi2Reset, a new solver) with equal results."""
    from asmc_cosim.orchestrator.execution import CoSimulation
    fmu = reference_fmu("2.0", "Feedthrough")
    text = (f'connections = ["cs.Float64_continuous_output -> me.Float64_continuous_input"]\n'
            f'record = ["me.Float64_continuous_output", "cs.Float64_continuous_output"]\n'
            f'[experiment]\nstop = 1.0\nstep = 0.1\n[components.cs]\nfmu = "{fmu}"\n'
            f'parameters = {{ Float64_continuous_input = 2.5 }}\n'
            f'[components.me]\nfmu = "{fmu}"\ninterface = "model-exchange"\n')
    scenario = parse_scenario(text)
    with CoSimulation(scenario) as simulation:
        first = simulation.run(scenario)
        second = simulation.run(scenario)
    for result in (first, second):
        assert result.status == "completed", result.message
        assert np.all(result["me.Float64_continuous_output"] == 2.5)
    assert np.array_equal(first["me.Float64_continuous_output"], second["me.Float64_continuous_output"])


def test_a_solver_that_fails_stops_the_run_exit_1_naming_the_component_the_solver_and_why(tmp_path):
    """CVode limited to 1 us steps cannot cross a 0.1 s communication step in its 500 internal steps: the run
    fails at t = 0 (exit 1), naming the component, the integration step and CVode's reason; the row at t = 0
    is kept."""
    scenario = tmp_path / "ball.toml"
    scenario.write_text(me_scenario(reference_fmu("2.0", "BouncingBall"), 1.0, 0.1, ["h"],
                                    '{ method = "cvode", max_step = 1e-6 }'))
    done = tiers.cli("run", scenario, "--out", tmp_path / "out", "--no-plots")
    assert done.returncode == 1, done.stderr
    assert "FMU 'm': the master's cvode integration step returned Error at t = 0 s: CVode failed" in done.stderr
    assert "mxstep steps taken before reaching tout" in done.stderr, done.stderr
    rows = (tmp_path / "out" / "results.csv").read_text().splitlines()
    assert len(rows) == 2 and rows[1].startswith("0")


def test_far_from_time_zero_every_step_is_integrated():
    """At t = 1e6 s a relative time comparison (math.isclose's 1e-9) would take a 1 ms step as done before it
    began: the steps' ends are compared within 1e-9 of the step.  Dahlquist does not depend on time, so its
    Euler recursion from 1e6 s is the one from 0."""
    fmu = reference_fmu("2.0", "Dahlquist")
    text = me_scenario(fmu, 1.0, 1e-3, ["x"], '"euler"')
    far = run(parse_scenario(text.replace("stop = 1.0", "start = 1e6\nstop = 1000001.0")))
    near = run(parse_scenario(text))
    assert far.status == "completed", far.message
    # the steps themselves (t_k+1 - t_k at 1e6 s) vary by the rounding of times that large, 1e-7 of a step
    assert np.allclose(far["m.x"], near["m.x"], rtol=1e-6), (far["m.x"][-1], near["m.x"][-1])
    assert far["m.x"][-1] == pytest.approx((1 - 1e-3) ** 1000, rel=1e-6)
    cvode = run(parse_scenario(me_scenario(fmu, 1.0, 0.01, ["x"]).replace("stop = 1.0", "start = 1e9\nstop = 1000000001.0")))
    assert cvode["m.x"][-1] == pytest.approx(math.exp(-1.0), rel=1e-3)


@pytest.mark.parametrize("version", ["2.0", "3.0"])
def test_discrete_inputs_and_a_timed_event_on_a_tunable_parameter_are_set_in_event_mode(c_fmus, version):
    """FMI lets a Model Exchange FMU take discrete inputs and tunable parameters only in event mode: the
    master enters it before such a set.  Feedthrough (Model Exchange) fed an Integer from a C FMU passes it on;
    a timed event on BouncingBall's tunable e changes the bounces from then on."""
    if version == "2.0":
        text = (f'connections = ["g.n_out -> ft.Int32_input"]\nrecord = ["ft.Int32_output"]\n'
                f'[experiment]\nstop = 1.0\nstep = 0.25\n[components.g]\nfmu = "{c_fmus["CGain"]}"\n'
                'parameters = { n_in = 3 }\n'
                f'[components.ft]\nfmu = "{reference_fmu(version, "Feedthrough")}"\ninterface = "model-exchange"\n')
        result = run(parse_scenario(text))
        assert result.status == "completed", result.message
        assert list(result["ft.Int32_output"]) == [6] * 5
    ball = me_scenario(reference_fmu(version, "BouncingBall"), 3.0, 0.01, ["h"])
    plain = run(parse_scenario(ball))
    changed = run(parse_scenario(ball.replace("[experiment]", '[[events]]\ntime = 1.0\nset = { "m.e" = 0.9 }\n'
                                                                   '[experiment]')))
    assert changed.status == "completed", changed.message
    before = plain["time"] <= 1.0
    assert np.array_equal(changed["m.h"][before], plain["m.h"][before])
    assert np.max(np.abs(changed["m.h"] - plain["m.h"])) > 0.05


def test_an_euler_step_too_small_for_the_communication_step_stops_the_run_naming_it():
    with pytest.raises(SimulationFailed, match=r"euler step 1e-300 s makes 1e\+298 sub-steps"):
        run(parse_scenario(me_scenario(reference_fmu("2.0", "Dahlquist"), 1.0, 0.01, ["x"],
                                       '{ method = "euler", step = 1e-300 }')))
