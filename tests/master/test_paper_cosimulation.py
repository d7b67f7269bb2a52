"""The paper's scenario through the three FMUs: equal to the direct simulator, plant swappable, compare."""
import json
import math

import numpy as np
import pytest

from asmc_cosim.fmus.model import simulate
from asmc_cosim.fmus.model.paper import paper_controller, paper_plant, paper_reference
from asmc_cosim.orchestrator.api import compare_scenario
from asmc_cosim.orchestrator.execution import run
from asmc_cosim.orchestrator.scenario_files import load_scenario

SCENARIOS = {"constant": "scenarios/paper-constant.toml", "sinusoidal": "scenarios/paper-sinusoidal.toml"}
SIGNALS = {"plant.x": "x", "plant.y": "y", "plant.theta": "theta", "plant.v": "v", "plant.w": "w",
           "plant.tau_d_l": "tau_d_l", "plant.tau_d_r": "tau_d_r", "reference.x_r": "x_r", "reference.y_r": "y_r",
           "reference.theta_r": "theta_r", "reference.v_r": "v_r", "reference.w_r": "w_r",
           "controller.tau_l": "tau_l", "controller.tau_r": "tau_r", "controller.S1": "S1", "controller.S2": "S2",
           "controller.rho_e": "rho_e", "controller.phi_e": "phi_e", "controller.theta_e": "theta_e",
           "controller.A22": "A22", "controller.g_hat1": "g_hat1", "controller.g_hat2": "g_hat2",
           "controller.W_norm1": "W_norm1", "controller.W_norm2": "W_norm2", "controller.V": "V",
           "plant.vdot_mean": "vdot_mean", "plant.wdot_mean": "wdot_mean"}
STOP = 4.0


@pytest.mark.parametrize("disturbance", list(SCENARIOS))
@pytest.mark.parametrize("variant", ["asmc", "smc"])
def test_gauss_seidel_cosimulation_equals_the_direct_simulator(disturbance, variant):
    cosim = run(load_scenario(SCENARIOS[disturbance]).with_experiment(stop=STOP), variant=variant)
    direct = simulate(paper_plant(disturbance), paper_controller(variant), paper_reference(), STOP, 1e-3)
    assert np.array_equal(cosim.time, direct.time)
    assert set(SIGNALS) == set(cosim.signals)
    for name, key in SIGNALS.items():
        assert np.abs(cosim[name] - direct[key]).max() <= 1e-9, name


def test_integer_outputs_are_recorded_exactly():
    scenario = load_scenario(SCENARIOS["constant"]).with_experiment(stop=0.5)
    scenario = scenario.with_record([*scenario.record, ("controller", "guard_count")])
    cosim = run(scenario.with_variant("asmc").with_overrides({("controller", "invert_A"): True}))
    direct = simulate(paper_plant("constant"), paper_controller("asmc", invert_A=True), paper_reference(), 0.5, 1e-3)
    assert np.array_equal(cosim["controller.guard_count"], direct["guard_count"])


def test_our_plant_can_be_swapped_for_a_c_unicycle_with_the_same_interface(c_fmus, tmp_path):
    text = open(SCENARIOS["constant"]).read().replace('fmu = "RobotPlant"', f'fmu = "{c_fmus["CUnicycle"]}"')
    (tmp_path / "swapped.toml").write_text(text)
    ours = run(load_scenario(SCENARIOS["constant"]).with_experiment(stop=STOP), variant="asmc")
    theirs = run(load_scenario(tmp_path / "swapped.toml").with_experiment(stop=STOP), variant="asmc")
    assert theirs.metadata["fmus"]["plant"]["model_identifier"] == "CUnicycle"
    # The run metadata names what built each FMU: ours says which compiled kernels it carries
    assert theirs.metadata["fmus"]["plant"]["generation_tool"] == "asmc-cosim tests"
    tools = {name: fmu["generation_tool"] for name, fmu in ours.metadata["fmus"].items()}
    assert " + compiled robot kernel + " in tools["plant"] and "WNN" not in tools["plant"]
    assert " + compiled WNN kernel + compiled robot kernel + " in tools["controller"]
    assert "kernel" not in tools["reference"]
    for name in ("plant.x", "plant.y", "plant.theta", "plant.vdot_mean", "controller.tau_l", "controller.g_hat1"):
        assert np.abs(ours[name] - theirs[name]).max() <= 1e-9, name


def test_jacobi_difference_is_first_order_in_the_step():
    """Jacobi delays the feedthrough torque by one step; the difference to Gauss-Seidel is O(h).

    At h = 4 ms the loop's fast boundary-layer dynamics (about 51 1/s) are not yet resolved, so the
    observed order climbs toward 1 as h shrinks (measured: 0.42, 0.74, 0.89, 0.95)."""
    base = load_scenario(SCENARIOS["constant"])
    differences = []
    for h in (4e-3, 2e-3, 1e-3, 0.5e-3, 0.25e-3):
        gs = run(base.with_experiment(stop=2.0, step=h), variant="smc")
        jac = run(base.with_experiment(stop=2.0, step=h, algorithm="jacobi"), variant="smc")
        differences.append(np.hypot(gs["plant.x"] - jac["plant.x"], gs["plant.y"] - jac["plant.y"]).max())
    orders = [math.log2(differences[i] / differences[i + 1]) for i in range(4)]
    assert all(a < b for a, b in zip(orders, orders[1:])), orders  # approaching the asymptotic order
    assert orders[-1] == pytest.approx(1.0, abs=0.1), orders


@pytest.mark.parametrize("disturbance, limit", [("constant", 0.2), ("sinusoidal", 0.5)])
def test_compare_writes_the_figure_and_a_table_where_asmc_beats_smc(disturbance, limit, tmp_path):
    results = compare_scenario(SCENARIOS[disturbance], out=tmp_path)
    for name in ("smc", "smc-robust", "asmc", "asmc-literal", "asmc-improved"):
        for file in ("results.csv", "metrics.json", "metadata.json", "figure.png"):
            assert (tmp_path / name / file).is_file(), (name, file)
    assert (tmp_path / "comparison.png").stat().st_size > 10_000 and not (tmp_path / "comparison.svg").exists()
    table = json.loads((tmp_path / "metrics.json").read_text())
    assert set(table) == {"smc", "smc-robust", "asmc", "asmc-literal", "asmc-improved"}
    ratio = table["asmc"]["rms_position_error_steady_m"] / table["smc"]["rms_position_error_steady_m"]
    assert ratio < limit
    literal = table["asmc-literal"]["rms_position_error_steady_m"] / table["smc"]["rms_position_error_steady_m"]
    assert abs(literal - 1.0) < 0.05
    assert results["asmc"].metrics == table["asmc"]
    # the projection law, set through the controller FMU's string parameter 'adaptation' (issue 17 targets)
    improved = table["asmc-improved"]["rms_position_error_steady_m"]
    assert improved <= {"constant": 0.02, "sinusoidal": 0.05}[disturbance]
    assert improved < table["asmc"]["rms_position_error_steady_m"] / 3.0
