"""The orchestrator as a generic FMI 2.0 master: FMUs it did not make (C, built here) with analytic answers."""
import math

import numpy as np
import pytest

from asmc_cosim.orchestrator.builder import ScenarioBuilder
from asmc_cosim.orchestrator.execution import run
from asmc_cosim.orchestrator.scenario import ScenarioError
from asmc_cosim.orchestrator.scenario_files import load_scenario


def chain(c_fmus, algorithm="gauss-seidel", step=0.01, stop=2.0, extrapolation="none"):
    """integrator (u = 2) -> gain (k = 3, direct feedthrough) -> first-order lag (T = 0.5, x0 = 1)."""
    builder = ScenarioBuilder("chain")
    builder.set_experiment(0.0, stop, step, algorithm, extrapolation=extrapolation)
    for name, model, starts in (("integ", "CIntegrator", {"u": 2.0}), ("gain", "CGain", {"k": 3.0}),
                                ("lag", "CLag", {"T": 0.5, "x0": 1.0})):
        builder.add_component(name, c_fmus[model])
        for variable, value in starts.items():
            builder.set_start(name, variable, value)
    builder.connect("integ", "y", "gain", "u")
    builder.connect("gain", "y", "lag", "u")
    for name in ("integ", "gain", "lag"):
        builder.record(name, "y")
    return builder.build()


def test_gauss_seidel_gives_the_analytic_sampled_solution(c_fmus):
    res = run(chain(c_fmus))
    t, h, T = res.time, 0.01, 0.5
    assert np.array_equal(t, np.arange(201) * h)  # t_k = t0 + k h exactly; the last time is the stop time
    assert t[-1] == 2.0
    assert np.abs(res["integ.y"] - 2 * t).max() < 1e-12
    assert np.abs(res["gain.y"] - 6 * t).max() < 1e-12  # feedthrough seen at the same instant
    x = [1.0]
    for k in range(200):  # exact discretisation of the lag with its input held over the step
        u = 6 * t[k]
        x.append(u + (x[-1] - u) * math.exp(-h / T))
    assert np.abs(res["lag.y"] - np.array(x)).max() < 1e-12


def test_held_input_converges_to_the_continuous_ramp_response(c_fmus):
    """Lag driven by the ramp 6 t: x(t) = 6 (t - T) + (x0 + 6 T) exp(-t/T); the hold error is first order."""
    errors = []
    for h in (0.04, 0.02, 0.01):
        res = run(chain(c_fmus, step=h))
        exact = 6 * (res.time - 0.5) + (1.0 + 3.0) * np.exp(-res.time / 0.5)
        errors.append(np.abs(res["lag.y"] - exact).max())
    assert errors[0] / errors[1] == pytest.approx(2.0, rel=0.1) and errors[1] / errors[2] == pytest.approx(2.0, rel=0.1)


def test_jacobi_delivers_a_feedthrough_output_one_step_late(c_fmus):
    res = run(chain(c_fmus, algorithm="jacobi"))
    t = res.time
    assert np.abs(res["integ.y"] - 2 * t).max() < 1e-12
    assert res["gain.y"][0] == 0.0  # the gain's input still had its start value
    assert np.abs(res["gain.y"][1:] - 6 * t[:-1]).max() < 1e-12


def test_integer_connections_are_exchanged(c_fmus, write_scenario):
    text = f'''
connections = ["a.n_out -> b.n_in"]
record = ["a.n_out", "b.n_out"]
[experiment]
stop = 0.05
step = 0.01
[components.a]
fmu = "{c_fmus['CGain']}"
parameters = {{ n_in = 5 }}
[components.b]
fmu = "{c_fmus['CGain']}"
'''
    res = run(load_scenario(write_scenario(text)))
    assert np.all(res["a.n_out"] == 10) and np.all(res["b.n_out"] == 20)


def test_an_algebraic_loop_of_feedthrough_outputs_is_rejected_naming_it(c_fmus, write_scenario):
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
    with pytest.raises(ScenarioError, match=r"algebraic loop.*a\.y -> b\.u.*b\.y -> a\.u|algebraic loop.*b\.y -> a\.u.*a\.y -> b\.u"):
        load_scenario(write_scenario(text))


def test_a_loop_through_a_non_feedthrough_component_is_fine(c_fmus, write_scenario):
    text = f'''
connections = ["lag.y -> gain.u", "gain.y -> lag.u"]
record = ["lag.y", "gain.y"]
[experiment]
stop = 1.0
step = 0.01
[components.lag]
fmu = "{c_fmus['CLag']}"
parameters = {{ T = 0.5, x0 = 1.0 }}
[components.gain]
fmu = "{c_fmus['CGain']}"
parameters = {{ k = -1.0 }}
'''
    res = run(load_scenario(write_scenario(text)))  # x' = (-x - x)/T: x decays like exp(-2t/T) when h -> 0
    assert res["lag.y"][-1] == pytest.approx(math.exp(-2 * 1.0 / 0.5), rel=0.05)
    assert np.allclose(res["gain.y"], -res["lag.y"], atol=1e-15)


def test_linear_extrapolation_makes_jacobi_closer_to_the_ramp_response_at_every_step_size(c_fmus):
    """Jacobi on the chain against the continuous answer x(t) = 6 (t - T) + (x0 + 6 T) exp(-t/T): feeding each
    input its value extrapolated to the middle of the step cuts the error (3x here) and keeps its order (1)."""
    errors = {}
    for mode in ("none", "linear"):
        for h in (0.04, 0.02, 0.01):
            res = run(chain(c_fmus, algorithm="jacobi", step=h, extrapolation=mode))
            assert res.metadata["extrapolation"] == mode
            exact = 6 * (res.time - 0.5) + 4.0 * np.exp(-res.time / 0.5)
            errors.setdefault(mode, []).append(np.abs(res["lag.y"] - exact).max())
    for held, extrapolated in zip(errors["none"], errors["linear"]):
        assert extrapolated < 0.5 * held
    orders = {mode: [math.log2(a / b) for a, b in zip(e, e[1:])] for mode, e in errors.items()}
    assert min(orders["linear"]) >= min(orders["none"]) - 0.05 and min(orders["linear"]) > 0.9


def test_extrapolation_is_refused_outside_jacobi_and_unknown_kinds_are_named(c_fmus, write_scenario):
    """In a scenario file, with its file and line (the text is under test here)."""
    text = f"""
[experiment]
stop = 1.0
step = 0.01
algorithm = "gauss-seidel"
extrapolation = "linear"
[components.gain]
fmu = "{c_fmus['CGain']}"
"""
    with pytest.raises(ScenarioError, match=r"scenario.toml:\d+: \[experiment\] extrapolation = 'linear' needs "
                                            r"algorithm = \"jacobi\""):
        load_scenario(write_scenario(text))
    text = text.replace('"gauss-seidel"', '"jacobi"').replace('"linear"', '"cubic"')
    with pytest.raises(ScenarioError, match="extrapolation must be one of none, linear, got 'cubic'"):
        load_scenario(write_scenario(text))
