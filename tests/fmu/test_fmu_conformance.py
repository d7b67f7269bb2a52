"""Each FMU alone in fmpy.simulate_fmu gives the pure core's trajectory (to 1e-12)."""
import math

import numpy as np
import pytest
from fmpy import simulate_fmu

from asmc_cosim.fmus.model import ArcReference, ControllerParams, FigureEightReference, TrackingController, simulate
from asmc_cosim.fmus.model.paper import paper_controller, paper_plant, paper_reference

H = 1e-3


def _signal(time, **columns):
    dtype = [("time", float)] + [(name, float) for name in columns]
    signal = np.zeros(len(time), dtype=dtype)
    signal["time"] = time
    for name, values in columns.items():
        signal[name] = values
    return signal


def test_plant_fmu_equals_the_core_for_the_same_input_torques(fmu_paths):
    n = 2000
    t = np.arange(n + 1) * H  # the grid fmpy uses: start + k h
    tau_l, tau_r = 30 * np.sin(3 * t), 20 + 10 * np.cos(t)
    plant = paper_plant("sinusoidal")
    x0 = plant.initial_state
    start = dict(x0=x0[0], y0=x0[1], theta0=x0[2], tau_d_amp_l=2.0, tau_d_amp_r=2.0, tau_d_omega_l=2.0,
                 tau_d_omega_r=2.0, tau_d_phase_r=-math.pi / 2)
    res = simulate_fmu(str(fmu_paths["RobotPlant"]), stop_time=n * H, step_size=H, output_interval=H,
                       input=_signal(t, tau_l=tau_l, tau_r=tau_r), start_values=start,
                       output=["x", "y", "theta", "v", "w", "tau_d_l", "tau_d_r"])
    states = [plant.state]
    for k in range(n):
        states.append(plant.step(t[k], H, tau_l[k], tau_r[k]))
    states = np.array(states)
    assert np.array_equal(res["time"], t)
    for i, name in enumerate(("x", "y", "theta", "v", "w")):
        assert np.abs(res[name] - states[:, i]).max() <= 1e-12, name
    disturbance = np.array([plant.disturbance.evaluate(tk) for tk in t])
    assert np.abs(res["tau_d_l"] - disturbance[:, 0]).max() <= 1e-12


@pytest.mark.parametrize("trajectory, start, model", [
    ("arc", {}, ArcReference()),
    ("arc", {"v": 2.0, "w": 0.0, "x0": 1.0, "y0": -1.0, "theta0": 0.4}, ArcReference(v=2.0, w=0.0, x0=1.0, y0=-1.0,
                                                                                   theta0=0.4)),
    ("figure_eight", {"omega": 0.5, "amplitude_y": 3.0}, FigureEightReference(omega=0.5, amplitude_y=3.0)),
])
def test_reference_fmu_equals_the_closed_form(fmu_paths, trajectory, start, model):
    res = simulate_fmu(str(fmu_paths["ReferenceTrajectory"]), stop_time=5.0, step_size=0.01, output_interval=0.01,
                       start_values={"trajectory": trajectory, **start})
    names = ("x_r", "y_r", "theta_r", "v_r", "w_r", "vdot_r", "wdot_r")
    for k, tk in enumerate(res["time"]):
        sample = model.evaluate(tk)
        assert [res[n][k] for n in names] == pytest.approx(list(sample), abs=1e-12)
        assert res["rho_r"][k] == pytest.approx(math.hypot(sample.x, sample.y), abs=1e-12)


@pytest.mark.parametrize("variant", ["asmc", "smc"])
def test_controller_fmu_equals_the_core_for_the_same_inputs(fmu_paths, variant):
    """Inputs: a recorded closed-loop run.  fmpy applies inputs at t_k, steps, then samples at t_k+1,
    so a feedthrough output there is computed from the inputs of t_k with the weights of t_k+1."""
    n = 2000
    run = simulate(paper_plant("sinusoidal"), paper_controller(variant), paper_reference(), n * H, H)
    names = ("x", "y", "theta", "v", "w", "x_r", "y_r", "theta_r", "v_r", "w_r")
    columns = {name: run[name] for name in names}
    ref = paper_reference()
    columns["vdot_r"] = np.zeros(n + 1)
    columns["wdot_r"] = np.zeros(n + 1)
    res = simulate_fmu(str(fmu_paths["AsmcController"]), stop_time=n * H, step_size=H, output_interval=H,
                       input=_signal(run.time, **columns), start_values={"algorithm": variant},
                       output=["tau_l", "tau_r", "S1", "S2", "g_hat1", "g_hat2", "W_norm1", "V"])
    ctrl = TrackingController(ControllerParams(algorithm=variant))
    inputs = np.column_stack([columns[n] for n in (*names, "vdot_r", "wdot_r")])
    expected = []
    out = ctrl.compute(*inputs[0])
    expected.append((out.tau_l, out.tau_r, out.surface.S1, out.g_hat1, ctrl.weight_norms()[0], ctrl.lyapunov(out)))
    for k in range(n):
        out = ctrl.compute(*inputs[k])
        ctrl.advance(out, H)
        sampled = ctrl.compute(*inputs[k])
        expected.append((sampled.tau_l, sampled.tau_r, sampled.surface.S1, sampled.g_hat1,
                         ctrl.weight_norms()[0], ctrl.lyapunov(sampled)))
    expected = np.array(expected)
    for i, name in enumerate(("tau_l", "tau_r", "S1", "g_hat1", "W_norm1", "V")):
        assert np.abs(res[name] - expected[:, i]).max() <= 1e-12 * max(1.0, np.abs(expected[:, i]).max()), name
    assert ref.evaluate(1.0).vdot == 0.0


def test_an_adapter_returning_the_wrong_number_of_outputs_is_fatal_not_shifted():
    """compute_outputs is stored by one slice assignment: one value too few would shift every later variable."""
    from asmc_cosim.fmus.robot_plant_fmu import RobotPlantSlave

    class ShortPlant(RobotPlantSlave):
        def compute_outputs(self):
            return super().compute_outputs()[:-1]

    slave = ShortPlant(instance_name="short", resources="/tmp", visible=False)
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    slave.exit_initialization_mode()
    count = len(slave._values)
    with pytest.raises(RuntimeError, match=r"returned 8 values for 9 outputs \(x, y, theta, v, w, tau_d_l, tau_d_r, vdot_mean, wdot_mean\)"):
        slave.get_real([slave.vr["x"]])
    assert len(slave._values) == count and slave._state == "Error"
