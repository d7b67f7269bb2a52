"""Issue 34 item 3: String and Enumeration start values are checked against what the FMU declares before
anything is instantiated.  Our controller lists the strings its String parameters accept in its
modelDescription (``orchestrator.fmu.STRING_CHOICES``, FMI 2.0 and 3.0), and the master reads them; an
FMI 3.0 Enumeration start value must be one of its items (the Reference FMU Feedthrough)."""
from pathlib import Path

import pytest
import tiers

from asmc_cosim.fmus.model.control import ALGORITHMS
from asmc_cosim.fmus.model.wnn import ADAPTATION_LAWS
from asmc_cosim.orchestrator.fmu import open_fmu

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


@pytest.mark.parametrize("version", ["2.0", "3.0"])
def test_the_controller_lists_the_strings_its_parameters_accept(fmu_paths, fmi3_fmu_paths, version):
    fmu = (fmu_paths if version == "2.0" else fmi3_fmu_paths)["AsmcController"]
    choices = open_fmu(fmu).string_choices
    assert choices == {"algorithm": ALGORITHMS, "adaptation": ADAPTATION_LAWS}
    from fmpy.validation import validate_fmu
    assert validate_fmu(str(fmu)) == []  # the annotation keeps the modelDescription valid against the schema


def test_the_build_writes_the_annotation_where_the_master_reads_it():
    from asmc_cosim.fmus import build
    from asmc_cosim.orchestrator import fmu
    assert build.STRING_CHOICES == fmu.STRING_CHOICES  # two packages, one format (the FMUs never import the master)


@pytest.mark.parametrize("scenario", ["paper-constant.toml", "paper-constant-fmi3.toml"])
def test_an_unknown_algorithm_is_refused_before_the_fmus_start(tmp_path, scenario):
    done = tiers.cli("run", SCENARIOS / scenario, "--set", 'controller.algorithm="pid"', "--out", tmp_path / "out")
    assert done.returncode == 2, done.stderr
    assert ("--set controller.algorithm: parameter 'algorithm' of 'controller' must be one of 'smc', 'asmc' (its "
            "modelDescription says); got 'pid'") in done.stderr, done.stderr
    assert not (tmp_path / "out").exists()  # refused at load: no results folder begun, no FMU instantiated


def test_a_variant_with_an_unknown_adaptation_law_is_refused_naming_the_variant(tmp_path):
    text = (SCENARIOS / "paper-constant.toml").read_text()
    scenario = tmp_path / "paper.toml"
    scenario.write_text(text.replace('[variants.smc]', '[variants.odd]\n"controller.adaptation" = "leaky"\n\n'
                                     '[variants.smc]'))
    # the FMUs are found next to the scenario file by name: run from the repository's scenarios folder
    done = tiers.cli("compare", scenario, "--out", tmp_path / "cmp", cwd=SCENARIOS)
    assert done.returncode == 2 and "variant 'odd'" in done.stderr and "must be one of 'sigma', " \
        "'e-modification', 'projection'" in done.stderr, done.stderr
    assert not (tmp_path / "cmp").exists()


def test_an_enumeration_start_value_outside_its_items_is_refused(tmp_path):
    fmu = tiers.reference_fmu("fmi3/Feedthrough")
    scenario = tmp_path / "feed.toml"
    scenario.write_text(f'[experiment]\nstop = 1.0\nstep = 0.5\n[components.f]\nfmu = "{fmu}"\n')
    done = tiers.cli("run", scenario, "--set", "f.Enumeration_input=7", "--out", tmp_path / "out")
    assert done.returncode == 2 and "is an Enumeration of Option: one of 1 (Option 1), 2 (Option 2); got 7" \
        in done.stderr, done.stderr
    done = tiers.cli("run", scenario, "--set", "f.Enumeration_input=2", "--out", tmp_path / "out", "--no-plots")
    assert done.returncode == 0, done.stderr
