"""The exchange plan (orchestrator.algorithms.exchange_plan) and the one executor that runs it."""
import numpy as np
import pytest

from asmc_cosim.orchestrator.algorithms import exchange_plan
from asmc_cosim.orchestrator.builder import ScenarioBuilder
from asmc_cosim.orchestrator.execution import run
from asmc_cosim.orchestrator.scenario_files import load_scenario


def kinds(scenario):
    """The variable types, read from the modelDescriptions (as the master does)."""
    return lambda component, variable: scenario.components[component].archive.variables[variable].type


def ops(transfers):
    return [(t.op, t.component, t.variables) for t in transfers]


def chain(fmus, algorithm: str):
    """integ -> gain -> lag, each output recorded: built with ScenarioBuilder on the FMUs' descriptions
    (``c_fmu_descriptions``: no binary, no gcc; the plan reads nothing else)."""
    builder = ScenarioBuilder("chain")
    builder.set_experiment(0.0, 0.05, 0.01, algorithm)
    for name, model in (("lag", "CLag"), ("gain", "CGain"), ("integ", "CIntegrator")):
        builder.add_component(name, fmus[model])
    builder.set_start("gain", "k", 3.0)
    builder.set_start("integ", "u", 2.0)
    builder.connect("integ", "y", "gain", "u")
    builder.connect("gain", "y", "lag", "u")
    for name in ("integ", "gain", "lag"):
        builder.record(name, "y")
    return builder.build()


def test_gauss_seidel_reads_each_component_after_what_feeds_its_feedthrough(c_fmu_descriptions):
    plan = exchange_plan(sc := chain(c_fmu_descriptions, "gauss-seidel"), kinds(sc))
    # lag and integ have no feedthrough: first; gain (y = k u) after integ has set its input.
    assert ops(plan.first) == [("get", "lag", ("y",)), ("get", "integ", ("y",)), ("set", "gain", ("u",)),
                               ("get", "gain", ("y",)), ("set", "lag", ("u",))]
    assert plan.later == plan.first and plan.record_after == ()
    assert plan.layout["Real"] == (("lag", "y"), ("integ", "y"), ("gain", "y"))
    assert plan.record == (("Real", 1), ("Real", 2), ("Real", 0))
    assert plan.steps == ("lag", "gain", "integ")


def test_jacobi_reads_everything_before_setting_after_a_dependency_ordered_start(c_fmu_descriptions):
    sc = chain(c_fmu_descriptions, "jacobi")
    plan = exchange_plan(sc, kinds(sc))
    assert plan.first == exchange_plan(chain(c_fmu_descriptions, "gauss-seidel"), kinds(sc)).first
    assert [t.op for t in plan.later] == ["get", "get", "get", "set", "set"]
    assert {(t.component, t.slot) for t in plan.later if t.op == "set"} == {(t.component, t.slot) for t in plan.first
                                                                           if t.op == "set"}


def test_a_set_reads_the_slots_its_source_get_filled(c_fmu_descriptions):
    sc = chain(c_fmu_descriptions, "gauss-seidel")
    plan = exchange_plan(sc, kinds(sc))
    for transfer in plan.first:
        if transfer.op == "set":
            (connection,) = transfer.connections
            source = connection.split(" -> ")[0].split(".")
            assert plan.layout["Real"][transfer.slot] == tuple(source)


def cycle(fmus, algorithm: str):
    """a.y -> b.u and b.n_out -> a.n_in, two CGains: ``fmus`` the descriptions (the plan) or the built FMUs."""
    builder = ScenarioBuilder("cycle")
    builder.set_experiment(0.0, 0.05, 0.01, algorithm)
    builder.add_component("a", fmus["CGain"])
    builder.add_component("b", fmus["CGain"])
    for component, variable, value in (("a", "k", 3.0), ("a", "u", 1.0), ("b", "n_in", 4)):
        builder.set_start(component, variable, value)
    builder.connect("a", "y", "b", "u")
    builder.connect("b", "n_out", "a", "n_in")
    for component, variable in (("a", "y"), ("b", "y"), ("a", "n_out"), ("b", "n_out")):
        builder.record(component, variable)
    return builder.build()


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_a_cycle_between_feedthrough_components_exchanges_connection_by_connection(c_fmu_descriptions, algorithm):
    """a.y -> b.u and b.n_out -> a.n_in: both components have feedthrough, no output depends on its own
    input through the other, so there is no algebraic loop but no component order either.  Each
    connection is its own get and set (Real and Integer), and everything recorded is read after."""
    sc = cycle(c_fmu_descriptions, algorithm)
    plan = exchange_plan(sc, kinds(sc))
    assert sorted(ops(plan.first)) == sorted([("get", "a", ("y",)), ("set", "b", ("u",)),
                                              ("get", "b", ("n_out",)), ("set", "a", ("n_in",))])
    assert {t.kind for t in plan.first} == {"Real", "Integer"}
    assert {(t.component, t.kind) for t in plan.record_after} == {("a", "Real"), ("b", "Real"), ("a", "Integer"),
                                                                  ("b", "Integer")}


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_a_cycle_between_feedthrough_components_runs_to_its_consistent_values(c_fmus, algorithm):
    res = run(cycle(c_fmus, algorithm))
    assert np.all(res["a.y"] == 3.0) and np.all(res["b.n_out"] == 8)
    assert np.all(res["a.n_out"] == 16)      # a doubles what b sent (2 * 8), from t0: a consistent start
    assert np.all(res["b.y"] == 6.0)         # b's default k = 2 times a.y


def test_jacobi_exchanges_integers_and_delivers_feedthrough_one_step_late(c_fmus, write_scenario):
    """src (no feedthrough) -> a (y = 2 u, n_out = 2 n_in) -> b: a component order with an Integer segment."""
    text = f'''
connections = ["a.n_out -> b.n_in", "src.y -> a.u"]
record = ["a.n_out", "b.n_out", "a.y"]
[experiment]
stop = 0.05
step = 0.01
algorithm = "jacobi"
[components.src]
fmu = "{c_fmus['CIntegrator']}"
parameters = {{ u = 100.0 }}
[components.a]
fmu = "{c_fmus['CGain']}"
parameters = {{ n_in = 5 }}
[components.b]
fmu = "{c_fmus['CGain']}"
'''
    sc = load_scenario(write_scenario(text))
    assert [t.kind for t in exchange_plan(sc, kinds(sc)).later
            if t.component == "a" and t.op == "get"] == ["Real", "Integer"]
    res = run(sc)
    assert np.all(res["a.n_out"] == 10) and np.all(res["b.n_out"] == 20)
    assert res["a.y"][0] == 0.0 and np.allclose(res["a.y"][1:], 200.0 * res.time[:-1], rtol=1e-12, atol=1e-12)


def test_a_non_finite_exchanged_value_stops_the_run_naming_output_and_time(c_fmus, write_scenario):
    text = f'''
connections = ["a.y -> b.u"]
[experiment]
stop = 0.05
step = 0.01
[components.a]
fmu = "{c_fmus['CGain']}"
parameters = {{ u = 1e308, k = 10.0 }}
[components.b]
fmu = "{c_fmus['CGain']}"
'''
    from asmc_cosim.orchestrator.execution import SimulationFailed
    with pytest.raises(SimulationFailed, match=r"FMU 'a' output 'y' is not finite \(inf\) at t = 0 s"):
        run(load_scenario(write_scenario(text)))
