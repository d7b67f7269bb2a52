"""Our FMUs under a third-party master: Ecos (ecospy)."""
import math

import numpy as np
import pytest
from tiers import require_extra

ecospy = require_extra("ecospy")  # the whole file runs under Ecos
EcosSimulation, EcosSimulationStructure = ecospy.EcosSimulation, ecospy.EcosSimulationStructure

from asmc_cosim.fmus.model import simulate
from asmc_cosim.fmus.model.paper import ROBOT_START_POLAR, paper_controller, paper_plant, paper_reference
from asmc_cosim.fmus.model.polar import from_polar

PLANT_OUTPUTS = ("x", "y", "theta", "v", "w")
REFERENCE_OUTPUTS = ("x_r", "y_r", "theta_r", "v_r", "w_r", "vdot_r", "wdot_r")


def test_plant_alone_in_ecos_equals_the_core(fmu_paths):
    structure = EcosSimulationStructure()
    structure.add_model("plant", str(fmu_paths["RobotPlant"]))
    structure.add_parameter_set("p", {"plant::v0": 2.0, "plant::w0": -0.3, "plant::tau_d_amp_l": 2.0,
                                      "plant::tau_d_omega_l": 2.0, "plant::tau_d_const_r": 1.0})
    sim = EcosSimulation(structure=structure, step_size=1e-3)
    try:
        sim.init(parameter_set="p")
        sim.step(2000)
        got = [sim.get_real(f"plant::{n}") for n in PLANT_OUTPUTS]
    finally:
        sim.terminate()
        sim.free()
    from asmc_cosim.fmus.model import Disturbance, RobotPlant
    plant = RobotPlant(disturbance=Disturbance(constant=(0.0, 1.0), amplitude=(2.0, 0.0), omega=(2.0, 0.0)),
                       initial_state=(0, 0, 0, 2.0, -0.3))
    for k in range(2000):
        plant.step(k * 1e-3, 1e-3, 0.0, 0.0)
    # Ecos accumulates time in floating point: the disturbance is evaluated at slightly different times.
    assert got == pytest.approx(list(plant.state), abs=1e-9)


def test_paper_loop_in_ecos_tracks_like_the_direct_simulator(fmu_paths):
    structure = EcosSimulationStructure()
    for name, key in (("plant", "RobotPlant"), ("ctrl", "AsmcController"), ("ref", "ReferenceTrajectory")):
        structure.add_model(name, str(fmu_paths[key]))
    for n in PLANT_OUTPUTS:
        structure.make_real_connection(f"plant::{n}", f"ctrl::{n}")
    for n in REFERENCE_OUTPUTS:
        structure.make_real_connection(f"ref::{n}", f"ctrl::{n}")
    for n in ("tau_l", "tau_r"):
        structure.make_real_connection(f"ctrl::{n}", f"plant::{n}")
    x0, y0, theta0 = from_polar(*ROBOT_START_POLAR)
    ref = paper_reference()
    structure.add_parameter_set("paper", {
        "plant::x0": x0, "plant::y0": y0, "plant::theta0": theta0, "plant::tau_d_const_l": 0.5,
        "plant::tau_d_const_r": 2.0, "ref::x0": ref.x0, "ref::y0": ref.y0, "ref::theta0": ref.theta0})
    sim = EcosSimulation(structure=structure, step_size=1e-3)
    error = []
    try:
        sim.init(parameter_set="paper")
        for _ in range(10):
            sim.step(1000)
            error.append(math.hypot(sim.get_real("plant::x") - sim.get_real("ref::x_r"),
                                    sim.get_real("plant::y") - sim.get_real("ref::y_r")))
    finally:
        sim.terminate()
        sim.free()
    direct = simulate(paper_plant("constant"), paper_controller("asmc"), paper_reference(), 10.0, 1e-3)
    direct_error = direct["position_error"][1000::1000]
    # Ecos exchanges values Jacobi-style (a one-sample delay of the feedthrough torque): close, not equal.
    assert np.all(np.isfinite(error))
    assert np.abs(np.array(error) - direct_error).max() < 0.05
    assert error[-1] < 0.2
