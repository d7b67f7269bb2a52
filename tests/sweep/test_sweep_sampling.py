"""Sweep sampling plans and sweep-file validation (no FMU is run)."""
import math

import numpy as np
import pytest

from asmc_cosim.orchestrator.cli import main
from asmc_cosim.orchestrator.sweep import SweepError, load_sweep, parse_sweep
from asmc_cosim.orchestrator.sweep.sampling import Dimension, sample_cases
from pathlib import Path

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


def test_latin_hypercube_puts_one_sample_in_every_stratum_of_every_axis():
    dims = [Dimension("a", "uniform", (0.0, 1.0), ("c.a",)), Dimension("b", "uniform", (10.0, 20.0), ("c.b",))]
    cases = sample_cases(dims, "lhs", 50, seed=3)
    a = np.array([c["c.a"] for c in cases])
    b = (np.array([c["c.b"] for c in cases]) - 10.0) / 10.0
    assert sorted(np.floor(a * 50).astype(int)) == list(range(50))
    assert sorted(np.floor(b * 50).astype(int)) == list(range(50))


def test_the_seed_alone_determines_the_cases():
    dims = [Dimension("m", "uniform", (6.0, 18.0), ("p.m",)), Dimension("s", "integers", (0, 9), ("c.seed",))]
    assert sample_cases(dims, "lhs", 20, seed=1) == sample_cases(dims, "lhs", 20, seed=1)
    assert sample_cases(dims, "random", 20, seed=1) == sample_cases(dims, "random", 20, seed=1)
    assert sample_cases(dims, "lhs", 20, seed=1) != sample_cases(dims, "lhs", 20, seed=2)
    assert all(isinstance(c["c.seed"], int) and 0 <= c["c.seed"] <= 9 for c in sample_cases(dims, "random", 200, 5))


def test_grid_is_the_full_product_in_order():
    dims = [Dimension("a", "values", ("smc", "asmc"), ("c.algorithm",)),
            Dimension("b", "linspace", (1.0, 3.0, 3), ("p.m",))]
    cases = sample_cases(dims, "grid", None, seed=0)
    assert [(c["c.algorithm"], c["p.m"]) for c in cases] == [
        ("smc", 1.0), ("smc", 2.0), ("smc", 3.0), ("asmc", 1.0), ("asmc", 2.0), ("asmc", 3.0)]


def test_ring_samples_lie_in_the_annulus_around_the_centre_with_any_heading():
    ring = Dimension("start", "ring", (0.7, -0.3, 2.0, 8.0), ("p.x0", "p.y0", "p.theta0"))
    cases = sample_cases([ring], "lhs", 400, seed=9)
    r = np.array([math.hypot(c["p.x0"] - 0.7, c["p.y0"] + 0.3) for c in cases])
    assert r.min() >= 2.0 and r.max() <= 8.0
    assert np.allclose(r, [c["start.radius"] for c in cases], rtol=0, atol=1e-12)
    heading = np.array([c["p.theta0"] for c in cases])
    assert heading.min() >= -math.pi and heading.max() < math.pi
    angles = np.array([c["start.angle"] for c in cases])
    assert np.histogram(angles, bins=4, range=(0, 2 * math.pi))[0].tolist() == [100] * 4  # stratified


def test_normal_and_loguniform_follow_their_distributions():
    dims = [Dimension("n", "normal", (2.5, 0.5), ("p.I",)), Dimension("l", "loguniform", (0.01, 1.0), ("c.lambda1",))]
    cases = sample_cases(dims, "lhs", 4000, seed=4)
    n = np.array([c["p.I"] for c in cases])
    log_l = np.log10([c["c.lambda1"] for c in cases])
    assert abs(n.mean() - 2.5) < 0.01 and abs(n.std() - 0.5) < 0.01
    assert np.histogram(log_l, bins=2, range=(-2, 0))[0].tolist() == [2000, 2000]


def test_every_shipped_sweep_file_loads_with_all_its_cases_valid():
    files = sorted((SCENARIOS / "sweeps").glob("*.toml"))
    assert {f.stem for f in files} >= {"mass-inertia-constant", "mass-inertia-sinusoidal", "disturbance-amplitude",
                                       "initial-pose-ring", "envelope-constant", "envelope-sinusoidal"}
    for path in files:
        sweep = load_sweep(path)
        assert sweep.variants[0] in ("smc", "asmc") and "asmc" in sweep.variants
        assert len(sweep.cases()) == (sweep.samples or len(sweep.dimensions[0].grid_values()))


BASE = f"""
[sweep]
scenario = "{SCENARIOS / 'paper-constant.toml'}"
variants = ["smc", "asmc"]
method = "lhs"
samples = 4
"""


@pytest.mark.parametrize("body, expected", [
    ('"plant.mass" = { uniform = [6.0, 18.0] }', "component 'plant' has no variable 'mass'"),
    ('"robot.m" = { uniform = [6.0, 18.0] }', "unknown component 'robot'"),
    ('"plant.m" = { gaussian = [6.0, 1.0] }', "needs exactly one of"),
    ('"plant.m" = { uniform = [18.0, 6.0] }', "needs low <= high"),
    ('"plant.m" = { uniform = [-4.0, -1.0] }', "case 0 plant.m: parameter 'm' of 'plant' = "),
    ('"plant.m" = { uniform = [6.0] }', "must be a list of 2 finite numbers"),
    ('"experiment.stop" = { values = [1.0] }', "a sweep may sample the experiment's step only, not 'stop'"),
    ('"experiment.step" = { values = [0.001, -0.001] }', "experiment step=-0.001: [experiment] step must be > 0"),
    ('"experiment.step" = { values = [0.3] }', "not a whole number of steps of 0.3 s"),
])
def test_a_bad_parameter_entry_is_named_with_file_and_line(tmp_path, body, expected):
    path = tmp_path / "bad.toml"
    path.write_text(BASE + "\n[parameters]\n" + body + "\n")
    with pytest.raises(SweepError) as err:
        load_sweep(path)
    assert expected in str(err.value)
    assert f"{path}:" in str(err.value)


@pytest.mark.parametrize("change, expected", [
    (('variants = ["smc", "asmc"]', 'variants = ["smc", "fast"]'), "unknown variant 'fast'"),
    (('method = "lhs"', 'method = "sobol"'), "unknown method 'sobol'"),
    (('samples = 4', 'samples = 0'), "samples must be a positive integer"),
    (('method = "lhs"', 'method = "grid"'), "remove samples"),
    (('samples = 4', 'samples = 4\nwibble = 1'), "unknown key 'wibble'"),
])
def test_a_bad_sweep_setting_is_named(tmp_path, change, expected):
    path = tmp_path / "bad.toml"
    path.write_text(BASE.replace(*change) + '\n[parameters]\n"plant.m" = { uniform = [6.0, 18.0] }\n')
    with pytest.raises(SweepError, match=expected):
        load_sweep(path)


def test_also_gives_every_listed_variable_the_entrys_value_in_grids_and_samples(tmp_path):
    body = '\n[parameters]\n"controller.lambda1" = { %s, also = ["controller.lambda2"] }\n'
    grid = load_sweep(_write(tmp_path, BASE.replace('method = "lhs"\nsamples = 4', 'method = "grid"')
                             + body % "values = [0.3, 1.0, 3.0]"))
    assert [(c.values["controller.lambda1"], c.values["controller.lambda2"]) for c in grid.cases()] == [
        (0.3, 0.3), (1.0, 1.0), (3.0, 3.0)]
    assert grid.targets == ["controller.lambda1", "controller.lambda2"]
    lhs = load_sweep(_write(tmp_path, BASE + body % "loguniform = [0.1, 10.0]"))
    assert all(c.values["controller.lambda1"] == c.values["controller.lambda2"] for c in lhs.cases())
    assert len({c.values["controller.lambda1"] for c in lhs.cases()}) == 4


def test_an_also_table_gives_each_variable_the_entrys_value_times_its_factor(tmp_path):
    """Issue 36: the reference's speed scaled at a fixed radius, w = -0.02 v, in one dimension."""
    path = _write(tmp_path, BASE + '\n[parameters]\n"reference.v" = { uniform = [2.5, 10.0], '
                  'also = { "reference.w" = -0.02 } }\n')
    sweep = load_sweep(path)
    assert sweep.targets == ["reference.v", "reference.w"]
    for case in sweep.cases():
        v, w = case.values["reference.v"], case.values["reference.w"]
        assert 2.5 <= v <= 10.0 and w == v * -0.02
    with pytest.raises(SweepError, match="an also table maps"):
        load_sweep(_write(tmp_path, BASE + '\n[parameters]\n"reference.v" = { uniform = [2.5, 10.0], '
                          'also = { "reference.w" = "x" } }\n'))
    with pytest.raises(SweepError, match="needs a real-valued kind"):
        load_sweep(_write(tmp_path, BASE + '\n[parameters]\n"controller.nodes" = { integers = [4, 8], '
                          'also = { "controller.seed" = 2 } }\n'))


def test_a_ring_heading_range_bounds_the_heading_and_the_default_is_unchanged():
    """Issue 36: a start heading within 90 degrees of the reference's 1.46 rad; without heading_range the
    cases are those of before (the whole turn), bit for bit."""
    about = Dimension("start", "ring", (0.7, 0.7, 0.0, 2.0), ("p.x0", "p.y0", "p.theta0"),
                      heading=(1.46 - math.pi / 2, 1.46 + math.pi / 2))
    heading = np.array([c["p.theta0"] for c in sample_cases([about], "lhs", 400, seed=9)])
    assert heading.min() >= 1.46 - math.pi / 2 and heading.max() < 1.46 + math.pi / 2
    assert np.histogram(heading, bins=4, range=(1.46 - math.pi / 2, 1.46 + math.pi / 2))[0].tolist() == [100] * 4
    plain = Dimension("start", "ring", (0.7, 0.7, 0.0, 2.0), ("p.x0", "p.y0", "p.theta0"))
    cases = sample_cases([plain], "lhs", 50, seed=9)
    unit = np.random.Generator(np.random.PCG64(9))
    from asmc_cosim.orchestrator.sweep.sampling import unit_samples
    u = unit_samples(3, 50, "lhs", unit)
    assert [c["p.theta0"] for c in cases] == [-math.pi + 2.0 * math.pi * row[2] for row in u]


@pytest.mark.parametrize("also, expected", [
    ('"controller.lambda2"', "also must be a list"),
    ('["controller.gain"]', "component 'controller' has no variable 'gain'"),
    ('["controller.lambda1"]', "'controller.lambda1' is sampled twice"),
])
def test_a_bad_also_list_is_named(tmp_path, also, expected):
    path = _write(tmp_path, BASE + f'\n[parameters]\n"controller.lambda1" = {{ values = [1.0], also = {also} }}\n')
    with pytest.raises(SweepError, match=expected):
        load_sweep(path)


def _write(tmp_path, text: str) -> Path:
    path = tmp_path / "also.toml"
    path.write_text(text)
    return path


def test_a_grid_refuses_a_continuous_distribution(tmp_path):
    text = BASE.replace('method = "lhs"\nsamples = 4', 'method = "grid"') + '\n[parameters]\n"plant.m" = { uniform = [6.0, 18.0] }\n'
    with pytest.raises(SweepError, match="a grid needs values, linspace or integers"):
        parse_sweep(text, tmp_path / "grid.toml")


def test_the_cli_exits_2_on_a_bad_sweep_file_before_running_anything(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(BASE + '\n[parameters]\n"plant.mass" = { uniform = [6.0, 18.0] }\n')
    assert main(["sweep", str(path), "--out", str(tmp_path / "out"), "--workers", "0"]) == 2
    assert "has no variable 'mass'" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_an_error_names_the_entrys_own_line_not_an_earlier_also_that_mentions_it(tmp_path):
    text = BASE + ('\n[parameters]\n"controller.q1" = { values = [1.0], also = ["controller.lambda2"] }\n'
                   '"controller.lambda2" = { values = [] }\n')
    path = _write(tmp_path, text)
    line = text.splitlines().index('"controller.lambda2" = { values = [] }') + 1
    with pytest.raises(SweepError, match=f"also.toml:{line}: values of 'controller.lambda2' must be a non-empty list"):
        load_sweep(path)


def test_a_component_named_experiment_is_refused_where_experiment_names_the_experiment(tmp_path):
    """"experiment.step" is the experiment's step in a sweep file: a component of that name would be read as the
    experiment by the workers, so sampling one is refused, naming why."""
    scenario = tmp_path / "renamed.toml"
    scenario.write_text((SCENARIOS / "paper-constant.toml").read_text().replace("reference", "experiment"))
    path = tmp_path / "bad.toml"
    path.write_text(BASE.replace(str(SCENARIOS / "paper-constant.toml"), str(scenario))
                    + '\n[parameters]\n"experiment.v" = { uniform = [2.5, 10.0] }\n')
    with pytest.raises(SweepError, match="the scenario's component 'experiment' cannot be sampled; rename it"):
        load_sweep(path)
