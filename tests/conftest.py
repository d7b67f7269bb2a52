"""Shared fixtures: the paper's experiment runs once per session and feeds many tests."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the c_fmus helper package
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


@pytest.fixture(scope="session")
def c_fmus(tmp_path_factory):
    """The C test FMUs (tests/c_fmus/test_fmu.c), compiled with gcc for this session."""
    from c_fmus.build import MODELS, build_c_fmu
    folder = tmp_path_factory.mktemp("c_fmus")
    return {name: build_c_fmu(name, folder) for name in MODELS}


@pytest.fixture
def write_scenario(tmp_path):
    """Write a scenario text to a file in tmp_path; returns its path."""
    def write(text: str, name: str = "scenario.toml"):
        path = tmp_path / name
        path.write_text(text)
        return path
    return write
