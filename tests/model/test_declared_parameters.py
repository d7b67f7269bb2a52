"""Parameters are declared once (fmus.model.quantity): the model accepts exactly the declared range,
and every FMU declares what its model declares."""
import math
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description

from asmc_cosim.fmus.asmc_controller_fmu import AsmcControllerSlave
from asmc_cosim.fmus.model import ArcReference, ControllerParams, Disturbance, FigureEightReference, PlantOptions, RobotParams
from asmc_cosim.fmus.model.quantity import GREATER_THAN_ZERO, quantities
from asmc_cosim.fmus.reference_trajectory_fmu import ReferenceTrajectorySlave
from asmc_cosim.fmus.robot_plant_fmu import DISTURBANCE_NAMES, RobotPlantSlave
from fmi_helpers import ERROR, LoggedSlave
from asmc_cosim.orchestrator.scenario import ScenarioError, configure
from asmc_cosim.orchestrator.scenario_files import load_scenario

ROOT = Path(__file__).resolve().parents[2]

DECLARING = (RobotParams, PlantOptions, Disturbance, ControllerParams, ArcReference, FigureEightReference)


def _real_fields(cls):
    return [(name, default, q) for name, (default, q) in quantities(cls).items()
            if not q.integer and not isinstance(default, (bool, str))]


#: Cross-field rules (dilation_init >= dilation_min; the projection bounds only bind under that law): the
#: companion value that lets a probe test one bound.
COMPANIONS = {
    (ControllerParams, "dilation_init"): lambda v: {"dilation_min": GREATER_THAN_ZERO},
    (ControllerParams, "dilation_min"): lambda v: {"dilation_init": max(v, 1.0) if math.isfinite(v) else 1.0},
}


def _accepts(cls, name, value) -> bool:
    default = quantities(cls)[name][0]
    if isinstance(default, tuple):
        value = (value, default[1])
    companions = COMPANIONS.get((cls, name), lambda v: {})(value if not isinstance(value, tuple) else value[0])
    try:
        cls(**{name: value, **companions})
    except ValueError:
        return False
    return True


@pytest.mark.filterwarnings("ignore:parameter 'k0'")
@pytest.mark.parametrize("cls", DECLARING, ids=lambda c: c.__name__)
def test_model_accepts_exactly_its_declared_range(cls):
    checked = 0
    for name, _, q in _real_fields(cls):
        low = -math.inf if q.min is None else q.min
        high = math.inf if q.max is None else q.max
        inside = [v for v in (low, high, -1e300, 1e300, 0.0, 1.0) if low <= v <= high and math.isfinite(v)]
        outside = [math.nan, math.inf, -math.inf]
        if q.min is not None:
            outside.append(float(np.nextafter(q.min, -math.inf)))
        if q.max is not None:
            outside.append(float(np.nextafter(q.max, math.inf)))
        for value in inside:
            assert _accepts(cls, name, value), f"{cls.__name__}.{name} = {value!r} is declared but refused"
        for value in outside:
            assert not _accepts(cls, name, value), f"{cls.__name__}.{name} = {value!r} is accepted but not declared"
        checked += 1
    assert checked >= 2


def test_greater_than_zero_is_exactly_positive():
    assert GREATER_THAN_ZERO > 0.0 and np.nextafter(GREATER_THAN_ZERO, -1.0) == 0.0
    assert not _accepts(RobotParams, "m", 0.0) and _accepts(RobotParams, "m", GREATER_THAN_ZERO)


def test_integer_parameters_declare_their_bounds():
    assert quantities(ControllerParams)["nodes"][1].min == 1 and quantities(ControllerParams)["seed"][1].min == 0
    for bad in ({"nodes": 0}, {"seed": -1}):
        with pytest.raises(ValueError):
            ControllerParams(**bad)
    ControllerParams(nodes=1, seed=0)


def _declared_in_fmu(path):
    md = read_model_description(str(path))
    return {v.name: v for v in md.modelVariables if v.causality == "parameter"}


def _expected(slave_class):
    return {v.name: v for v in slave_class.VARIABLES if v.causality == "parameter"}


@pytest.mark.parametrize("name, slave_class, models", [
    ("RobotPlant", RobotPlantSlave, (RobotParams, PlantOptions)),
    ("AsmcController", AsmcControllerSlave, (ControllerParams,)),
    ("ReferenceTrajectory", ReferenceTrajectorySlave, (ArcReference, FigureEightReference)),
])
def test_every_fmu_declares_what_its_model_declares(fmu_paths, name, slave_class, models):
    in_fmu = _declared_in_fmu(fmu_paths[name])
    expected = {}
    for cls in models:
        for field_name, (default, q) in quantities(cls).items():
            if field_name in _expected(slave_class):
                expected[field_name] = (default, q)
    if name == "RobotPlant":
        for field_name, stem in DISTURBANCE_NAMES.items():
            default, q = quantities(Disturbance)[field_name]
            expected[f"{stem}_l"], expected[f"{stem}_r"] = (default[0], q), (default[1], q)
    assert len(expected) >= 9
    for var, (default, q) in expected.items():
        v = in_fmu[var]
        assert (v.unit or None) == q.unit, var
        assert (None if v.min is None else float(v.min)) == (None if q.min is None else float(q.min)), var
        assert (None if v.max is None else float(v.max)) == (None if q.max is None else float(q.max)), var
        assert v.variability == ("tunable" if q.tunable else "fixed"), var
        assert float(v.start) == float(default) if not isinstance(default, (bool, str)) else True, var
        assert v.description.startswith(q.description), var


def test_fmu_and_master_refuse_what_the_model_would(fmu_paths):
    """m = 0 was declared min 0 while the model needs m > 0: the FMU now refuses it at fmi2SetReal,
    and the master refuses it in a scenario before anything is instantiated."""
    plant = LoggedSlave(fmu_paths["RobotPlant"])
    try:
        plant.fmu.setupExperiment(startTime=0.0)
        plant.fmu.enterInitializationMode()
        plant.set(m=GREATER_THAN_ZERO)
        assert not plant.errors()
        assert plant.set_status(m=0.0) == ERROR
        assert "'m'" in plant.errors()[-1] and "is not > 0" in plant.errors()[-1]
    finally:
        plant.close()
    scenario = load_scenario(ROOT / "scenarios" / "paper-constant.toml")
    with pytest.raises(ScenarioError, match=r"'m' of 'plant' = 0.0 is outside its declared range \(0, inf\)"):
        configure(scenario, overrides={("plant", "m"): 0.0})
