"""Issue 38 item 4: timed events (``[[events]]``), applied at the communication point at or after their time,
before its exchange; in the metadata; refused, naming file and line, where they could not act."""
import json
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import tiers

from asmc_cosim.fmus.model import Disturbance, ParameterChange, simulate
from asmc_cosim.fmus.model.paper import paper_controller, paper_plant, paper_reference
from asmc_cosim.orchestrator.builder import ScenarioBuilder
from asmc_cosim.orchestrator.errors import SimulationFailed
from asmc_cosim.orchestrator.execution import run
from asmc_cosim.orchestrator.scenario import ScenarioError
from asmc_cosim.orchestrator.scenario_files import load_scenario, parse_scenario
from asmc_cosim.orchestrator.ssp import export_ssp

ROOT = Path(__file__).resolve().parents[2]
PAYLOAD = ROOT / "scenarios" / "payload.toml"


def integrator(c_fmus, events, step=0.1, stop=1.0):
    """An integrator (y' = u, exact for a held input) whose input nothing feeds: the events set it."""
    builder = ScenarioBuilder("events")
    builder.set_experiment(0.0, stop, step)
    builder.add_component("integ", c_fmus["CIntegrator"])
    builder.set_start("integ", "u", 1.0)
    for time, u in events:
        builder.add_event(time, {"integ.u": u})
    return builder.build()


def test_an_input_set_by_events_gives_the_analytic_integral(c_fmus):
    """u = 1, then 2 from 0.25 s (applied at 0.3 s, the first point at or after), then -1 from 0.7 s (on a point
    whose time 7 * 0.1 rounds above 0.7): y is the integral of u held as applied."""
    res = run(integrator(c_fmus, [(0.7, -1.0), (0.25, 2.0)]))  # given out of order: applied in time order
    t = res.time
    u = np.where(t < 0.3 - 1e-12, 1.0, np.where(t < 0.7 - 1e-12, 2.0, -1.0))
    expected = np.concatenate([[0.0], np.cumsum(u[:-1] * 0.1)])
    assert np.abs(res["integ.y"] - expected).max() < 1e-12
    events = res.metadata["events"]
    assert [(e["time"], e["step"], e["applied"], e["set"]) for e in events] == [
        (0.25, 3, True, {"integ.u": 2.0}), (0.7, 7, True, {"integ.u": -1.0})]
    assert events[0]["applied_at"] == pytest.approx(0.3) and events[1]["applied_at"] == pytest.approx(0.7)


def test_events_at_the_start_and_at_the_stop_are_applied_there(c_fmus):
    res = run(integrator(c_fmus, [(0.0, 3.0), (1.0, 5.0)]))
    assert np.abs(res["integ.y"] - 3.0 * res.time).max() < 1e-12  # u = 3 from t0 on; the last point's u acts on no step
    assert [(e["step"], e["applied"]) for e in res.metadata["events"]] == [(0, True), (10, True)]


def test_a_payload_picked_up_equals_the_direct_simulator_doing_the_same():
    """The shipped payload scenario (m 12 -> 18 kg, I 2.5 -> 3.5 kg m^2 at 10 s; the left wheel's disturbance
    0.5 -> 1.5 N m at 15 s): the co-simulation equals the direct simulator given the same changes, within the
    bound that holds without events; before 10 s it is the run without the events, bit for bit; after each, the
    robot moves measurably otherwise."""
    scenario = load_scenario(PAYLOAD)
    cosim = run(scenario, variant="asmc")
    changes = [ParameterChange(10.0, plant={"m": 18.0, "I": 3.5}),
               ParameterChange(15.0, disturbance=Disturbance(constant=(1.5, 2.0)))]
    direct = simulate(paper_plant("constant"), paper_controller("asmc"), paper_reference(), 20.0, 1e-3, changes=changes)
    for signal in ("x", "y", "theta", "v", "w", "tau_l", "tau_r", "tau_d_l", "tau_d_r", "vdot_mean", "wdot_mean"):
        component = "controller" if signal in ("tau_l", "tau_r") else "plant"
        assert np.abs(cosim[f"{component}.{signal}"] - direct[signal]).max() <= 1e-9, signal
    without = run(replace(scenario, events=()), variant="asmc")
    t = cosim.time
    assert np.array_equal(cosim["plant.x"][t <= 10.0], without["plant.x"][t <= 10.0])
    moved = np.abs(cosim["plant.x"] - without["plant.x"])
    assert moved[t <= 15.0].max() > 1e-4 and moved.max() > 1e-2  # each event acts (neither is a no-op)
    assert cosim["plant.tau_d_l"][t < 15.0 - 1e-9].max() == 0.5 and cosim["plant.tau_d_l"][-1] == 1.5
    # the direct simulator gives the parameters back: the plant is as it was
    plant = paper_plant("constant")
    simulate(plant, paper_controller("asmc"), paper_reference(), 15.5, 1e-3, changes=changes)
    assert (plant.params.m, plant.params.I, plant.disturbance) == (12.0, 2.5, Disturbance(constant=(0.5, 2.0)))


def test_the_payload_run_through_the_command_line_says_in_its_metadata_when_the_event_was_applied(tmp_path):
    out = tmp_path / "run"
    subprocess.run([sys.executable, "-m", "asmc_cosim.orchestrator.cli", "run", str(PAYLOAD), "--variant",
                    "asmc-improved", "--stop", "10.5", "--out", str(out), "--quiet", "--no-plots"], check=True)
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["status"] == "completed"
    assert meta["events"] == [{"time": 10.0, "applied_at": 10.0, "step": 10000, "applied": True,
                               "set": {"plant.m": 18.0, "plant.I": 3.5}},
                              {"time": 15.0, "applied_at": None, "step": None, "applied": False,
                               "set": {"plant.tau_d_const_l": 1.5}}]  # the run asked stops at 10.5 s


def test_an_event_after_the_run_stopped_early_is_not_marked_applied(c_fmus):
    scenario = integrator(c_fmus, [(0.5, 2.0)]).with_overrides({("integ", "fail_time"): 0.25})
    with pytest.raises(SimulationFailed) as failed:
        run(scenario)
    assert failed.value.result.metadata["events"][0]["applied"] is False


PAYLOAD_EVENT = '[[events]]\ntime = 10.0\nset = { "plant.m" = 18.0, "plant.I" = 3.5 }\n'


@pytest.mark.parametrize("event, message", [
    ('[[events]]\ntime = 10.0\nset = { "plant.r" = 0.06 }\n', "'r' of 'plant' is a fixed parameter"),
    ('[[events]]\ntime = 10.0\nset = { "plant.tau_l" = 1.0 }\n',
     "plant.tau_l is an input fed by connection 'controller.tau_l -> plant.tau_l'"),
    ('[[events]]\ntime = 25.0\nset = { "plant.m" = 18.0 }\n', "event time 25.0 s is outside the experiment"),
    ('[[events]]\ntime = 10.0\nset = { "plant.m" = -1.0 }\n', "= -1.0 is outside its declared range (0, inf)"),
    ('[[events]]\ntime = 10.0\nset = { "plant.mass" = 18.0 }\n', "has no variable 'mass'"),
    ('[[events]]\ntime = 10.0\nset = { "plant.x" = 1.0 }\n', "only parameters and inputs take start values"),
    ('[[events]]\ntime = "ten"\nset = { "plant.m" = 18.0 }\n', "event time must be a finite number"),
    ('[[events]]\ntime = 10.0\n', "[[events]] needs time"),
    ('[[events]]\ntime = 10.0\nset = { "plant.m" = 18.0 }\nwhen = 3\n', "unknown key 'when' in [[events]]"),
], ids=["fixed-parameter", "fed-input", "after-stop", "below-min", "unknown-variable", "output", "time-text",
        "no-set", "unknown-key"])
def test_an_event_that_cannot_act_is_refused_naming_its_file_and_line(tmp_path, event, message):
    text = PAYLOAD.read_text().replace(PAYLOAD_EVENT, PAYLOAD_EVENT + "\n" + event)
    path = tmp_path / "events.toml"
    path.write_text(text)
    line = text.splitlines().index("[[events]]", text.splitlines().index("[[events]]") + 1) + 1
    with pytest.raises(ScenarioError) as refused:
        load_scenario(path)
    assert message in str(refused.value) and f"{path}:{line}:" in str(refused.value), str(refused.value)


def test_a_shorter_run_asked_for_leaves_the_later_events_out_and_says_so():
    """--stop (with_experiment) before an event is no error: the event is not reached."""
    scenario = load_scenario(PAYLOAD).with_experiment(stop=0.01)
    assert [e["applied"] for e in run(scenario, variant="asmc").metadata["events"]] == [False, False]


def test_a_scenario_with_events_is_not_exported_as_ssp_which_cannot_hold_them(tmp_path):
    with pytest.raises(ScenarioError, match=r"\[\[events\]\] cannot be exported as SSP"):
        export_ssp(load_scenario(PAYLOAD), tmp_path / "payload.ssp")


def test_the_scenario_text_keeps_its_events_in_time_order():
    text = PAYLOAD.read_text().replace(PAYLOAD_EVENT, PAYLOAD_EVENT + '\n[[events]]\ntime = 4.0\n'
                                       'set = { "controller.p1" = 3.0 }\n')
    scenario = parse_scenario(text, PAYLOAD)
    assert [(e.time, dict(e.values)) for e in scenario.events] == [
        (4.0, {("controller", "p1"): 3.0}), (10.0, {("plant", "m"): 18.0, ("plant", "I"): 3.5}),
        (15.0, {("plant", "tau_d_const_l"): 1.5})]


def test_a_payload_event_on_the_fmi3_build_equals_the_direct_simulator():
    """The same event through FMI 3.0 (fmi3Set on a tunable parameter, the Python step loop)."""
    path = ROOT / "scenarios" / "paper-constant-fmi3.toml"
    scenario = parse_scenario(path.read_text() + "\n" + PAYLOAD_EVENT.replace("10.0", "1.0"), path)
    cosim = run(scenario.with_experiment(stop=1.5), variant="asmc")
    direct = simulate(paper_plant("constant"), paper_controller("asmc"), paper_reference(), 1.5, 1e-3,
                      changes=[ParameterChange(1.0, plant={"m": 18.0, "I": 3.5})])
    assert cosim.metadata["events"][0]["applied"]
    for signal in ("x", "y", "theta", "v", "w"):
        assert np.abs(cosim[f"plant.{signal}"] - direct[signal]).max() <= 1e-9, signal


def test_a_scenario_with_events_is_not_cross_checked_against_masters_that_would_not_apply_them():
    from asmc_cosim.orchestrator.crosscheck import crosscheck
    from asmc_cosim.orchestrator.errors import InputError
    with pytest.raises(InputError, match=r"payload.toml:\d+: crosscheck .* cannot be cross-checked"):
        crosscheck(load_scenario(PAYLOAD), "asmc", masters=["ecospy"])


def test_a_figure_caption_names_the_events():
    from asmc_cosim.orchestrator.analysis.captions import setup_caption
    caption = setup_caption(load_scenario(PAYLOAD), ["asmc"])
    assert "events: at 10 s plant.m = 18, plant.I = 3.5; at 15 s plant.tau_d_const_l = 1.5" in caption, caption


@pytest.mark.parametrize("version", ["2.0", "3.0"])
def test_an_event_on_a_reference_fmu_equals_fmpy_making_the_same_calls(version):
    """The Modelica Association's BouncingBall (a third-party FMU; its restitution e is tunable): e from 0.7 to
    1.0 at 0.5 s, run by this master and by fmpy's own FMU classes stepping the same grid and setting e at the
    same point, before its step: the same heights and velocities, bit for bit; and different from the run
    without the event (the ball bounces back higher after the first bounce at 0.45 s)."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    from fmpy.fmi3 import FMU3Slave
    fmu = tiers.reference_fmu(f"fmi{version[0]}/BouncingBall")
    builder = ScenarioBuilder("ball")
    builder.set_experiment(0.0, 1.5, 0.01)
    builder.add_component("ball", fmu)
    builder.add_event(0.5, {"ball.e": 1.0})
    builder.record("ball", "h")
    builder.record("ball", "v")
    scenario = builder.build()
    ours = run(scenario)
    plain = run(replace(scenario, events=()))
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    folder = extract(str(fmu))
    slave = (FMU2Slave if version == "2.0" else FMU3Slave)(guid=md.guid if version == "2.0" else md.instantiationToken,
                                                          unzipDirectory=folder,
                                                          modelIdentifier=md.coSimulation.modelIdentifier,
                                                          instanceName="ball")
    get = slave.getReal if version == "2.0" else slave.getFloat64
    put = slave.setReal if version == "2.0" else slave.setFloat64
    slave.instantiate()
    if version == "2.0":
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
    else:
        slave.enterInitializationMode(startTime=0.0)
        slave.exitInitializationMode()
    rows = []
    for k in range(151):
        t = k * 0.01 if k < 150 else 1.5
        if k == 50:
            put([vr["e"]], [1.0])
        rows.append(get([vr["h"], vr["v"]]))
        if k < 150:
            slave.doStep(currentCommunicationPoint=t, communicationStepSize=0.01)
    slave.terminate()
    slave.freeInstance()
    shutil.rmtree(folder, ignore_errors=True)
    theirs = np.array(rows)
    assert np.array_equal(ours["ball.h"], theirs[:, 0]) and np.array_equal(ours["ball.v"], theirs[:, 1])
    assert ours.metadata["events"][0]["applied"] and ours.metadata["events"][0]["step"] == 50
    assert np.array_equal(ours["ball.h"][:51], plain["ball.h"][:51])
    assert ours["ball.h"][100:].max() > plain["ball.h"][100:].max() + 0.05  # e = 1 keeps more of the bounce
