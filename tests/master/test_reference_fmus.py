"""The Modelica Association's Reference FMUs (../shared/reference-fmus/, FMUs nobody here wrote) through
`asmc-cosim run`: every co-simulation one runs from its DefaultExperiment (Roberts: a short horizon), exit 0, and equals fmpy's
simulate_fmu on every variable the master records; a ScheduledExecution-only FMU is refused, exit 2,
naming it.  Variables of types the master does not exchange (FMI 3.0 Float32, Int8..UInt64, Binary,
Enumeration, arrays) are left out of the results, said on stderr, never a reason to refuse the FMU."""
import os
from pathlib import Path

import numpy as np
import pytest
import tiers

from asmc_cosim.orchestrator.observers import read_csv

ROOT = Path(__file__).resolve().parents[2]
REFERENCE_FMUS = ROOT.parent / "shared" / "reference-fmus"
CO_SIMULATION = [("2.0", m) for m in ("BouncingBall", "Dahlquist", "Feedthrough", "Resource", "Stair", "VanDerPol")] + \
    [("3.0", m) for m in ("BouncingBall", "Dahlquist", "Feedthrough", "Resource", "Roberts", "Stair", "StateSpace",
                          "VanDerPol")]


def reference_fmu(version: str, model: str) -> Path:
    path = REFERENCE_FMUS / f"fmi{version[0]}" / f"{model}.fmu"
    if not path.is_file():
        message = f"the Reference FMUs are not beside the checkout ({path} is missing; CI has ../shared/)"
        if tiers.in_ci():
            pytest.fail(message, pytrace=False)
        pytest.skip(message)
    return path


#: Roberts' DefaultExperiment runs to 1e8 s with no stepSize, and its co-simulation integrates with fixed
#: 1e-6 s Euler steps (config.h): 1e14 steps, by any master.  Here 400 steps of 2**-13 s from 0, a grid on
#: which fmpy's step (next point - t) and the master's constant step are the same double: with the
#: DefaultExperiment's start of 1e-5 s they differ in the last bit, and Roberts' count of Euler steps in a
#: communication step with them (issue 39 item 6; the master keeps its constant step, docs/fmi.md).
HORIZONS = {"Roberts": (0.0, 400 * 2.0 ** -13, 2.0 ** -13)}
#: FMUs whose every output is of a type the master does not record (StateSpace: Float64 arrays).
NOTHING_RECORDABLE = {"StateSpace": "model.y (Float64 array)"}


def default_experiment(fmu: Path) -> tuple[float, float, float]:
    """(start, stop, step) [s]: the DefaultExperiment's, the step fmpy's default (stop - start) / 500 if none."""
    from fmpy import read_model_description
    if fmu.stem in HORIZONS:
        return HORIZONS[fmu.stem]
    experiment = read_model_description(str(fmu)).defaultExperiment
    start = float(experiment.startTime or 0.0)
    stop = float(experiment.stopTime)
    step = float(experiment.stepSize) if experiment.stepSize else (stop - start) / 500
    return start, stop, step


@pytest.mark.parametrize("version, model", CO_SIMULATION, ids=[f"fmi{v[0]}-{m}" for v, m in CO_SIMULATION])
def test_every_co_simulation_reference_fmu_runs_from_its_default_experiment_and_equals_fmpy(tmp_path, version,
                                                                                           model):
    from fmpy import simulate_fmu
    fmu = reference_fmu(version, model)
    start, stop, step = default_experiment(fmu)
    scenario = tmp_path / f"{model}.toml"
    scenario.write_text(f'[experiment]\nstart = {start!r}\nstop = {stop!r}\nstep = {step!r}\n\n'
                        f'[components.model]\nfmu = "{fmu}"\n')
    done = tiers.cli("run", scenario, "--out", tmp_path / "out", "--no-plots")
    assert done.returncode == 0, done.stderr
    time, ours = read_csv(tmp_path / "out" / "results.csv")
    theirs = simulate_fmu(str(fmu), start_time=start, stop_time=stop, step_size=step, output_interval=step,
                          fmi_type="CoSimulation")
    recorded = [name for name in ours]
    if model in NOTHING_RECORDABLE:
        assert recorded == [] and NOTHING_RECORDABLE[model] in done.stderr, done.stderr
        assert len(time) == round((stop - start) / step) + 1
        return
    assert recorded, f"nothing recorded of {model}"
    rows = min(len(time), len(theirs))  # Stair ends itself: both stop at its last successful time
    assert abs(len(time) - len(theirs)) <= 1 and np.array_equal(time[:rows], theirs["time"][:rows])
    for name in recorded:
        variable = name.split(".", 1)[1]
        assert np.array_equal(ours[name][:rows], theirs[variable][:rows]), name


def test_a_scheduled_execution_only_fmu_is_refused_naming_it(tmp_path):
    fmu = reference_fmu("3.0", "Clocks")
    scenario = tmp_path / "clocks.toml"
    scenario.write_text(f'[experiment]\nstop = 1.0\nstep = 0.1\n\n[components.clocks]\nfmu = "{fmu}"\n')
    done = tiers.cli("run", scenario)
    assert done.returncode == 2 and "no co-simulation interface (only ScheduledExecution" in done.stderr, done.stderr


def test_outputs_of_types_the_master_does_not_exchange_are_named_not_a_refusal(tmp_path):
    fmu = reference_fmu("3.0", "Feedthrough")
    scenario = tmp_path / "feedthrough.toml"
    scenario.write_text(f'[experiment]\nstop = 0.1\nstep = 0.01\n\n[components.feed]\nfmu = "{fmu}"\n')
    done = tiers.cli("run", scenario, "--out", tmp_path / "out", "--no-plots")
    assert done.returncode == 0, done.stderr
    _, columns = read_csv(tmp_path / "out" / "results.csv")
    assert {"feed.Float64_continuous_output", "feed.Int32_output", "feed.Boolean_output"} <= set(columns)
    assert "feed.Float32_continuous_output" not in columns and "feed.UInt64_output" not in columns
    assert "not recorded, of a type that cannot be: feed.Float32_continuous_output (Float32)" in done.stderr
    connected = tmp_path / "connected.toml"
    connected.write_text(f'connections = ["feed.UInt64_output -> other.UInt64_input"]\n' + scenario.read_text()
                         + f'\n[components.other]\nfmu = "{fmu}"\n')
    refused = tiers.cli("run", connected)
    assert refused.returncode == 2 and "UInt64" in refused.stderr, refused.stderr
