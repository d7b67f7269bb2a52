"""Algebraic loops (issue 38 item 1): [experiment] loop_solver solves feedthrough loops at every communication
point (orchestrator/loops.py), against the analytic fixed points of C test FMUs (CSum: y = k1 u1 + k2 u2 + c +
k3 u1^3, direct feedthrough of both inputs)."""
import json
import math
from pathlib import Path

import numpy as np
import pytest
import tiers

from asmc_cosim.orchestrator.algorithms import algebraic_loops
from asmc_cosim.orchestrator.execution import SimulationFailed, run
from asmc_cosim.orchestrator.scenario import ScenarioError
from asmc_cosim.orchestrator.scenario_files import parse_scenario

ROOT = Path(__file__).resolve().parents[2]


def two_sums(c_fmus, a: str, b: str, experiment: str = 'loop_solver = "fixed-point"', extra: str = "",
             stop: float = 0.5) -> str:
    """a.y -> b.u1 and b.y -> a.u1: a loop through two CSum FMUs with the parameters ``a`` and ``b``."""
    return (f'connections = ["a.y -> b.u1", "b.y -> a.u1"{extra}]\nrecord = ["a.y", "b.y"]\n'
            f'[experiment]\nstop = {stop}\nstep = 0.1\n{experiment}\n'
            f'[components.a]\nfmu = "{c_fmus["CSum"]}"\nparameters = {{ {a} }}\n'
            f'[components.b]\nfmu = "{c_fmus["CSum"]}"\nparameters = {{ {b} }}\n')


def test_a_linear_loop_converges_to_its_analytic_fixed_point_at_every_point(c_fmus):
    """a.y = 0.5 b.y + 1, b.y = 0.5 a.y + 2: a.y = 8/3, b.y = 10/3 (a contraction of gain 0.25)."""
    result = run(parse_scenario(two_sums(c_fmus, "k1 = 0.5, c = 1.0", "k1 = 0.5, c = 2.0")))
    assert result.status == "completed", result.message
    assert np.allclose(result["a.y"], 8 / 3, rtol=0, atol=1e-9) and np.allclose(result["b.y"], 10 / 3, atol=1e-9)
    loops = result.metadata["algebraic_loops"]
    assert loops[0]["connections"] == ["a.y -> b.u1", "b.y -> a.u1"]
    # Gauss-Seidel sweeps: each carries the values once around the loop, the error shrinks by the loop's gain
    # 0.25 per sweep (18 sweeps from 0 to 1e-10); warm starts: a later point needs one sweep to confirm
    assert loops[0]["most_iterations_at_a_point"] == 18 and loops[0]["iterations"] == 18 + 5


def test_a_loop_whose_gain_exceeds_one_diverges_under_fixed_point_and_stops_naming_it_and_newton_solves_it(c_fmus):
    """a.y = 2 b.y + 1, b.y = 2 a.y + 2: the unique solution a.y = -5/3, b.y = -4/3; substitution multiplies
    the error by 4 per iteration, Newton (exact on a linear loop) solves it in one step."""
    a, b = "k1 = 2.0, c = 1.0", "k1 = 2.0, c = 2.0"
    with pytest.raises(SimulationFailed) as failed:
        run(parse_scenario(two_sums(c_fmus, a, b, 'loop_solver = "fixed-point"\nloop_max_iterations = 30')))
    message = str(failed.value)
    assert "algebraic loop a.y -> b.u1 ; b.y -> a.u1 not solved at t = 0 s" in message, message
    assert "30 fixed-point iterations did not converge" in message and "largest residual" in message, message
    newton = run(parse_scenario(two_sums(c_fmus, a, b, 'loop_solver = "newton"')))
    assert newton.status == "completed", newton.message
    assert np.allclose(newton["a.y"], -5 / 3, atol=1e-9) and np.allclose(newton["b.y"], -4 / 3, atol=1e-9)
    assert newton.metadata["loop_solver"] == {"method": "newton", "tolerance": 1e-10, "max_iterations": 50}


@pytest.mark.parametrize("experiment", ['loop_solver = "newton"',
                                        'loop_solver = "fixed-point"\nloop_relaxation = 0.25'])
def test_a_nonlinear_self_loop_finds_its_unique_root(c_fmus, experiment):
    """One FMU fed by itself: u = 2 - u^3, whose only real root is u = 1 (u^3 + u - 2 has derivative > 0).
    Substitution diverges (|g'(1)| = 3); relaxed by 1/4 it converges (1 - 4 w = 0 at the root), as Newton does."""
    text = (f'connections = ["s.y -> s.u1"]\nrecord = ["s.y"]\n[experiment]\nstop = 0.3\nstep = 0.1\n{experiment}\n'
            f'[components.s]\nfmu = "{c_fmus["CSum"]}"\nparameters = {{ k1 = 0.0, k3 = -1.0, c = 2.0 }}\n')
    result = run(parse_scenario(text))
    assert result.status == "completed", result.message
    assert np.allclose(result["s.y"], 1.0, rtol=0, atol=1e-9)
    with pytest.raises(SimulationFailed, match="did not converge|no longer finite"):
        run(parse_scenario(text.replace(experiment, 'loop_solver = "fixed-point"')))


def test_a_loop_inside_a_chain_is_solved_between_what_feeds_it_and_what_it_feeds(c_fmus):
    """src (CGain, k u, its u = 3) -> a.u2; the loop a <-> b; b.y -> out (CGain, k = 2).  a.y = 0.5 b.y + u2
    = 0.5 b.y + 6, b.y = 0.5 a.y: a.y = 8, b.y = 4, out.y = 8 at every point, the first included."""
    text = (f'connections = ["src.y -> a.u2", "a.y -> b.u1", "b.y -> a.u1", "b.y -> out.u"]\n'
            f'record = ["a.y", "b.y", "out.y"]\n[experiment]\nstop = 0.3\nstep = 0.1\nloop_solver = "newton"\n'
            f'[components.src]\nfmu = "{c_fmus["CGain"]}"\nparameters = {{ u = 3.0 }}\n'
            f'[components.a]\nfmu = "{c_fmus["CSum"]}"\nparameters = {{ k1 = 0.5, k2 = 1.0 }}\n'
            f'[components.b]\nfmu = "{c_fmus["CSum"]}"\nparameters = {{ k1 = 0.5 }}\n'
            f'[components.out]\nfmu = "{c_fmus["CGain"]}"\n')
    scenario = parse_scenario(text)
    assert [[str(c) for c in loop] for loop in algebraic_loops(scenario)] == [["a.y -> b.u1", "b.y -> a.u1"]]
    result = run(scenario)
    assert result.status == "completed", result.message
    for name, value in (("a.y", 8.0), ("b.y", 4.0), ("out.y", 8.0)):
        assert np.allclose(result[name], value, atol=1e-9), name


def test_a_loop_with_a_state_follows_the_exact_solution_of_its_differential_algebraic_system(c_fmus):
    """The C integrator (y' = u) fed by a loop: s.y = -0.5 s.y + integ.y  ->  s.y = integ.y / 1.5, and
    integ.u = s.y, so integ.y' = integ.y / 1.5 with integ.y(0) = 1; the master holds u over each step:
    explicit Euler, integ.y_k = (1 + h / 1.5)^k, and s.y_k = integ.y_k / 1.5."""
    text = (f'connections = ["s.y -> s.u1", "integ.y -> s.u2", "s.y -> integ.u"]\nrecord = ["s.y", "integ.y"]\n'
            f'[experiment]\nstop = 1.0\nstep = 0.1\nloop_solver = "newton"\n'
            f'[components.s]\nfmu = "{c_fmus["CSum"]}"\nparameters = {{ k1 = -0.5, k2 = 1.0 }}\n'
            f'[components.integ]\nfmu = "{c_fmus["CIntegrator"]}"\nparameters = {{ y0 = 1.0 }}\n')
    result = run(parse_scenario(text))
    assert result.status == "completed", result.message
    expected = (1 + 0.1 / 1.5) ** np.arange(11)
    assert np.allclose(result["integ.y"], expected, rtol=1e-9)
    assert np.allclose(result["s.y"], expected / 1.5, rtol=1e-9)


def test_without_a_loop_solver_a_loop_is_refused_saying_how_to_solve_it(c_fmus):
    with pytest.raises(ScenarioError, match="algebraic loop of direct-feedthrough outputs.*set \\[experiment\\] "
                                            "loop_solver"):
        parse_scenario(two_sums(c_fmus, "k1 = 0.5", "k1 = 0.5", experiment=""))


@pytest.mark.parametrize("experiment, expected", [
    ('loop_solver = "gauss"', "loop_solver must be one of fixed-point, newton"),
    ('loop_solver = "newton"\nloop_relaxation = 0.5', "loop_relaxation is a fixed-point setting"),
    ('loop_solver = "fixed-point"\nloop_relaxation = 1.5', "loop_relaxation must be a number in (0, 1]"),
    ('loop_solver = "fixed-point"\nloop_tolerance = 0', "loop_tolerance must be a number in (0, 1)"),
    ('loop_solver = "fixed-point"\nloop_max_iterations = 0', "loop_max_iterations must be a whole number"),
    ('loop_solver = "fixed-point"\nloop_max_iterations = 2.5', "loop_max_iterations must be a whole number"),
    ('loop_tolerance = 1e-6', "loop_tolerance needs loop_solver"),
    ('algorithm = "jacobi"\nloop_solver = "newton"', 'needs algorithm = "gauss-seidel"'),
])
def test_bad_loop_settings_are_refused_naming_the_file_and_line(c_fmus, tmp_path, experiment, expected):
    path = tmp_path / "loop.toml"
    text = two_sums(c_fmus, "k1 = 0.5", "k1 = 0.5", experiment)
    path.write_text(text)
    done = tiers.cli("run", path, "--no-plots", "--out", tmp_path / "out")
    assert done.returncode == 2 and expected in done.stderr and f"{path}:" in done.stderr, done.stderr
    key = expected.split()[0]
    if key.startswith("loop_") and f"\n{key} =" in text:  # the line of the key at fault
        line = text[:text.index(f"\n{key} =")].count("\n") + 2
        assert f"{path}:{line}:" in done.stderr, done.stderr


def test_the_cli_runs_a_loop_and_one_that_stops_converging_exits_1_keeping_the_rows_before(c_fmus, tmp_path):
    """Through the CLI: the metadata holds the solver and each loop's counts.  The relaxed self-loop u = 2 + u2
    - u^3 converges near its root 1; a timed event sets u2 = 100 at 0.2 s, moving the root to 4.6, where the
    relaxed update's factor is 1 - (3 u^2 + 1) / 4 = -15: the run stops at 0.2 s, exit 1, with the rows of
    0 and 0.1 s kept."""
    path = tmp_path / "loop.toml"
    path.write_text(f'connections = ["s.y -> s.u1"]\nrecord = ["s.y"]\n[experiment]\nstop = 0.5\nstep = 0.1\n'
                    'loop_solver = "fixed-point"\nloop_relaxation = 0.25\n'
                    f'[components.s]\nfmu = "{c_fmus["CSum"]}"\nparameters = {{ k1 = 0.0, k2 = 1.0, k3 = -1.0, c = 2.0 }}\n')
    done = tiers.cli("run", path, "--no-plots", "--out", tmp_path / "out")
    assert done.returncode == 0, done.stderr
    meta = json.loads((tmp_path / "out" / "metadata.json").read_text())
    assert meta["loop_solver"] == {"method": "fixed-point", "tolerance": 1e-10, "max_iterations": 50,
                                   "relaxation": 0.25}
    assert meta["algebraic_loops"][0]["connections"] == ["s.y -> s.u1"] and meta["algebraic_loops"][0]["iterations"] > 0
    path.write_text(path.read_text() + '[[events]]\ntime = 0.2\nset = { "s.u2" = 100.0 }\n')
    done = tiers.cli("run", path, "--no-plots", "--out", tmp_path / "out2")
    assert done.returncode == 1 and "algebraic loop s.y -> s.u1 not solved at t = 0.2 s" in done.stderr, done.stderr
    rows = (tmp_path / "out2" / "results.csv").read_text().splitlines()[1:]
    assert [float(r.split(",")[0]) for r in rows] == [0.0, 0.1]
    assert all(math.isclose(float(r.split(",")[1]), 1.0, abs_tol=1e-9) for r in rows)


def robot_with_speed_sensor(c_fmus, k2: float, method: str) -> str:
    """The paper's constant case with the controller's speed read through a sensor (CSum) that the left
    torque leaks into, v_measured = v + k2 tau_l: a feedthrough plant-side output, so the controller's torque
    (feedthrough of its inputs) and the sensor close an algebraic loop."""
    text = (ROOT / "scenarios" / "paper-constant.toml").read_text()
    replaced = [('"plant.v -> controller.v",',
                 '"plant.v -> sensor.u1",\n    "controller.tau_l -> sensor.u2",\n    "sensor.y -> controller.v",'),
                ('algorithm = "gauss-seidel"', f'algorithm = "gauss-seidel"\nloop_solver = "{method}"'),
                ("[components.controller]",
                 f'[components.sensor]\nfmu = "{c_fmus["CSum"]}"\nparameters = {{ k2 = {k2!r} }}\n\n'
                 "[components.controller]"),
                ('    "controller.V",', '    "controller.V",\n    "sensor.y",')]
    for old, new in replaced:
        assert old in text, old
        text = text.replace(old, new)
    return text


def test_the_robot_with_a_feedthrough_speed_sensor_closes_a_loop_that_is_solved_at_every_point(c_fmus):
    """With k2 = 0 the loop's values are the paper run's, bit for bit (the sensor passes v exactly); with
    k2 = 0.01 m/s per N m, fixed point and Newton agree, and at every point the recorded values satisfy the
    loop's equation, v_measured = v + k2 tau_l, to the tolerance."""
    from asmc_cosim.orchestrator.scenario_files import load_scenario
    paper = run(load_scenario(ROOT / "scenarios" / "paper-constant.toml").with_experiment(stop=1.0))
    path = ROOT / "scenarios" / "sensor.toml"  # where the scenario's FMU names resolve (not written)
    plain = run(parse_scenario(robot_with_speed_sensor(c_fmus, 0.0, "fixed-point"), path).with_experiment(stop=1.0))
    for name in paper.signals:
        assert np.array_equal(plain[name], paper[name]), name
    solved = {method: run(parse_scenario(robot_with_speed_sensor(c_fmus, 0.01, method), path)
                          .with_experiment(stop=1.0)) for method in ("fixed-point", "newton")}
    for result in solved.values():
        assert result.status == "completed", result.message
        measured = result["plant.v"] + 0.01 * result["controller.tau_l"]
        assert np.max(np.abs(result["sensor.y"] - measured)) < 1e-9
    assert np.max(np.abs(solved["newton"]["plant.x"] - solved["fixed-point"]["plant.x"])) < 1e-8
    assert np.max(np.abs(solved["newton"]["plant.x"] - paper["plant.x"])) > 1e-4  # the leak changes the run


def test_fixed_point_sweeps_converge_through_three_fmus_as_fast_as_the_loops_gain_says(c_fmus):
    """a -> b -> c -> a with gains 0.5, 1, 1 (a.y = 0.5 c.y + 1): the loop's gain is 0.5, the solution a.y = 2,
    and a Gauss-Seidel sweep halves the error (34 sweeps from 0 to 1e-10; tearing every connection at once
    would need three times as many)."""
    text = (f'connections = ["a.y -> b.u", "b.y -> c.u", "c.y -> a.u1"]\nrecord = ["a.y", "c.y"]\n'
            f'[experiment]\nstop = 0.2\nstep = 0.1\nloop_solver = "fixed-point"\n'
            f'[components.a]\nfmu = "{c_fmus["CSum"]}"\nparameters = {{ k1 = 0.5, c = 1.0 }}\n'
            f'[components.b]\nfmu = "{c_fmus["CGain"]}"\nparameters = {{ k = 1.0 }}\n'
            f'[components.c]\nfmu = "{c_fmus["CGain"]}"\nparameters = {{ k = 1.0 }}\n')
    result = run(parse_scenario(text))
    assert result.status == "completed", result.message
    assert np.allclose(result["a.y"], 2.0, atol=1e-9) and np.allclose(result["c.y"], 2.0, atol=1e-9)
    assert result.metadata["algebraic_loops"][0]["most_iterations_at_a_point"] <= 40


def test_a_newton_iterate_an_fmu_refuses_is_reported_as_that_fmus_error_naming_the_loop(c_fmus):
    """The robot's speed-sensor loop with a strong leak (k2 = 0.1): a Newton iterate takes the controller's
    speed input past its declared range, the controller refuses it; the error names the loop."""
    path = ROOT / "scenarios" / "sensor.toml"
    with pytest.raises(SimulationFailed, match=r"FMU 'controller': fmi2SetReal .*an iterate of the algebraic "
                                               r"loop .*sensor.y -> controller.v.*solved by newton"):
        run(parse_scenario(robot_with_speed_sensor(c_fmus, 0.1, "newton"), path).with_experiment(stop=2.0))


def test_a_nan_inside_a_loop_names_the_connection_that_carries_it(c_fmus):
    """b (CGain) turns NaN at 0.5 s: the loop's failure names b.y's connection, as the exchange would."""
    text = two_sums(c_fmus, "k1 = 0.5, c = 1.0", "k1 = 0.5, c = 2.0").replace("stop = 0.5", "stop = 1.0")
    text = text.replace('connections = ["a.y -> b.u1", "b.y -> a.u1"', 'connections = ["a.y -> b.u1", "b.y -> a.u1"')
    text = text.replace('[components.b]\nfmu = "' + str(c_fmus["CSum"]) + '"\nparameters = { k1 = 0.5, c = 2.0 }',
                        '[components.b]\nfmu = "' + str(c_fmus["CSum"]) + '"\nparameters = { k1 = 0.5, c = 2.0, '
                        'nan_time = 0.5 }')
    with pytest.raises(SimulationFailed, match=r"not solved at t = 0.5 s: its values are no longer finite: "
                                               r"b.y -> a.u1 carries nan"):
        run(parse_scenario(text))
