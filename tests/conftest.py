"""Shared fixtures: the paper's experiment runs once per session and feeds many tests."""
import pytest

from fmus.model import simulate
from fmus.model.paper import STEP, T_STOP, paper_controller, paper_plant, paper_reference


@pytest.fixture(scope="session")
def paper_runs():
    """{(disturbance, variant): ClosedLoopResult} for the paper's 20 s experiment at 1 ms."""
    return {(dist, variant): simulate(paper_plant(dist), paper_controller(variant), paper_reference(), T_STOP, STEP)
            for dist in ("constant", "sinusoidal") for variant in ("smc", "asmc", "asmc-literal")}


@pytest.fixture(scope="session")
def fmu_paths(tmp_path_factory):
    """The three FMUs, freshly built from the working tree for this test session."""
    from fmus.build import build_all
    return build_all(tmp_path_factory.mktemp("fmus"))
