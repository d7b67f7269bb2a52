"""SSP 1.0: export, import, round trip, a hand-written package, and the Ecos master reading our packages."""
import math
import zipfile
from pathlib import Path

import numpy as np
import pytest
from tiers import require_extra

from asmc_cosim.orchestrator.cli import EXIT_BAD_INPUT, EXIT_OK, main
from asmc_cosim.orchestrator.execution import run
from asmc_cosim.orchestrator.scenario import ScenarioError
from asmc_cosim.orchestrator.scenario_files import load_scenario
from asmc_cosim.orchestrator.ssp import PARAMETER_SET, export_ssp, load_ssp

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "scenarios"


@pytest.fixture
def short_paper(tmp_path):
    text = (ROOT / "scenarios" / "paper-constant.toml").read_text()
    path = tmp_path / "paper.toml"
    path.write_text(text.replace("stop = 20.0", "stop = 2.0").replace("steady_start = 10.0", "steady_start = 1.0"))
    return load_scenario(path)


def test_scenario_to_ssp_and_back_gives_bit_identical_results(short_paper, tmp_path):
    package = export_ssp(short_paper, tmp_path / "paper.ssp", variant="asmc")
    with zipfile.ZipFile(package) as z:
        assert sorted(z.namelist()) == ["SystemStructure.ssd", "resources/AsmcController.fmu",
                                        "resources/ReferenceTrajectory.fmu", "resources/RobotPlant.fmu"]
    loaded = load_ssp(package, cache=tmp_path / "cache")
    assert [str(c) for c in loaded.connections] == [str(c) for c in short_paper.connections]
    assert loaded.record == short_paper.record and loaded.analysis == short_paper.analysis
    direct = run(short_paper, variant="asmc")
    via_ssp = run(loaded)
    assert np.array_equal(direct.time, via_ssp.time)
    for name in direct.signals:
        assert np.array_equal(direct[name], via_ssp[name]), name


def test_cli_export_and_run_an_ssp(short_paper, tmp_path, capsys):
    package = tmp_path / "out" / "paper.ssp"
    package.parent.mkdir()
    assert main(["export-ssp", str(short_paper.path), "-o", str(package), "--variant", "smc"]) == EXIT_OK
    assert main(["run", str(package), "--out", str(tmp_path / "run"), "--quiet", "--no-plots"]) == EXIT_OK
    assert (tmp_path / "run" / "metrics.json").is_file()


HAND_WRITTEN = """<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"
    xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
    xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" version="1.0" name="chain">
  <ssd:System name="chain">
    <ssd:Elements>
      <ssd:Component name="integ" type="application/x-fmu-sharedlibrary" source="resources/CIntegrator.fmu">
        <ssd:Connectors>
          <ssd:Connector name="u" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="y" kind="output"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
        <ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>
          <ssv:ParameterSet version="1.0" name="initial"><ssv:Parameters>
            <ssv:Parameter name="u"><ssv:Real value="2.0"/></ssv:Parameter>
          </ssv:Parameters></ssv:ParameterSet>
        </ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>
      </ssd:Component>
      <ssd:Component name="lag" type="application/x-fmu-sharedlibrary" source="resources/CLag.fmu">
        <ssd:Connectors>
          <ssd:Connector name="u" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="y" kind="output"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
        <ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>
          <ssv:ParameterSet version="1.0" name="initial"><ssv:Parameters>
            <ssv:Parameter name="T"><ssv:Real value="0.25"/></ssv:Parameter>
          </ssv:Parameters></ssv:ParameterSet>
        </ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>
      </ssd:Component>
    </ssd:Elements>
    <ssd:Connections>
      <ssd:Connection startElement="integ" startConnector="y" endElement="lag" endConnector="u"/>
    </ssd:Connections>
  </ssd:System>
  <ssd:DefaultExperiment startTime="0" stopTime="1"/>
</ssd:SystemStructureDescription>
"""


def _package(tmp_path, c_fmus, ssd=HAND_WRITTEN, extra=()):
    path = tmp_path / "chain.ssp"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("SystemStructure.ssd", ssd)
        z.write(c_fmus["CIntegrator"], "resources/CIntegrator.fmu")
        z.write(c_fmus["CLag"], "resources/CLag.fmu")
        for name, data in extra:
            z.writestr(name, data)
    return path


def test_a_hand_written_ssp_in_the_standards_form_runs(c_fmus, tmp_path):
    package = _package(tmp_path, c_fmus)
    with pytest.raises(ScenarioError, match="defines no communication step"):
        load_ssp(package, cache=tmp_path / "cache")
    res = run(load_ssp(package, step=0.01, cache=tmp_path / "cache"))
    t = res.time
    assert np.abs(res["integ.y"] - 2 * t).max() < 1e-12
    x = [1.0]
    for k in range(100):
        u = 2 * t[k]
        x.append(u + (x[-1] - u) * math.exp(-0.01 / 0.25))
    assert np.abs(res["lag.y"] - np.array(x)).max() < 1e-12


@pytest.mark.parametrize("case, message", [
    ("dotdot", "outside the extraction folder"),
    ("doctype", "DOCTYPE or entities"),
    ("doctype-utf16", "DOCTYPE or entities"),
    ("no ssd", "no SystemStructure.ssd"),
    ("not a zip", "not a zip archive"),
    ("source-dotdot", "is not an FMU inside the package"),
    ("source-absolute", "is not an FMU inside the package"),
    ("source-uri", "is not an FMU inside the package"),
    ("symlink", "a symbolic link"),
    ("too many entries", "entries (at most 20000)"),
    ("connector kind", "connector 'y' is declared an input, but CLag.fmu's variable 'y' is an output"),
    ("connector type", "connector 'u' is declared ssc:Boolean, but CLag.fmu's variable 'u' is a Real (ssc:Real)"),
    ("connector name", "component 'lag': connector 'v': CLag.fmu has no variable of that name"),
])
def test_bad_packages_are_refused(c_fmus, tmp_path, capsys, case, message):
    """Issue 13 items 8 and 9: every path inside an SSP resolves inside the package (a component's source
    too: an FMU elsewhere on disk is refused even though it exists), and every archive gets the FMU's limits."""
    lag = 'source="resources/CLag.fmu"'
    if case == "dotdot":
        package = _package(tmp_path, c_fmus, extra=[("../evil.txt", "x")])
    elif case == "source-dotdot":
        package = _package(tmp_path, c_fmus, ssd=HAND_WRITTEN.replace(lag, 'source="resources/../../../CLag.fmu"'))
    elif case == "source-absolute":  # an FMU that exists, outside the package
        package = _package(tmp_path, c_fmus, ssd=HAND_WRITTEN.replace(lag, f'source="{c_fmus["CLag"]}"'))
    elif case == "source-uri":
        package = _package(tmp_path, c_fmus, ssd=HAND_WRITTEN.replace(lag, f'source="file://{c_fmus["CLag"]}"'))
    elif case == "symlink":
        link = zipfile.ZipInfo("resources/link.fmu")
        link.external_attr = (0o120777 << 16)
        package = _package(tmp_path, c_fmus)
        with zipfile.ZipFile(package, "a") as z:
            z.writestr(link, str(c_fmus["CLag"]))
    elif case.startswith("connector"):  # issue 39 item 4: the SSD says one thing, the FMU another
        lag_part = HAND_WRITTEN.split('source="resources/CLag.fmu"')
        wrong = {"connector kind": ('name="y" kind="output"', 'name="y" kind="input"'),
                 "connector type": ('name="u" kind="input"><ssc:Real/>', 'name="u" kind="input"><ssc:Boolean/>'),
                 "connector name": ('name="u" kind="input"', 'name="v" kind="input"')}[case]
        ssd = lag_part[0] + 'source="resources/CLag.fmu"' + lag_part[1].replace(*wrong, 1)
        package = _package(tmp_path, c_fmus, ssd=ssd)
    elif case == "too many entries":
        package = _package(tmp_path, c_fmus, extra=[(f"documentation/{k}.txt", "") for k in range(20_000)])
    elif case == "doctype":
        package = _package(tmp_path, c_fmus, ssd='<?xml version="1.0"?>\n<!DOCTYPE x [<!ENTITY e "boom">]>\n<x>&e;</x>')
    elif case == "doctype-utf16":  # no byte of it reads "<!DOCTYPE": the parser, not a byte search, refuses it
        ssd = '<?xml version="1.0" encoding="UTF-16"?>\n<!DOCTYPE x [<!ENTITY e "boom">]>\n<x>&e;</x>'.encode("utf-16")
        assert b"<!DOCTYPE" not in ssd
        package = _package(tmp_path, c_fmus, ssd=ssd)
    elif case == "no ssd":
        package = tmp_path / "empty.ssp"
        with zipfile.ZipFile(package, "w") as z:
            z.writestr("readme.txt", "nothing")
    else:
        package = tmp_path / "text.ssp"
        package.write_text("not a zip")
    assert main(["run", str(package), "--step", "0.1"]) == EXIT_BAD_INPUT
    assert message in capsys.readouterr().err


def test_the_ssp_cache_keeps_the_most_recently_used_packages_only(tmp_path):
    """Issue 13 item 8: caches do not grow without bound (one extraction folder per package seen)."""
    from asmc_cosim.fmus.build import CACHE_ENTRIES_KEPT
    cache = tmp_path / "cache"
    for k in range(CACHE_ENTRIES_KEPT + 6):
        package = tmp_path / f"p{k}.ssp"
        with zipfile.ZipFile(package, "w") as z:
            z.writestr("SystemStructure.ssd", "<x/>")
            z.writestr("resources/data.txt", str(k))
        with pytest.raises(ScenarioError):
            load_ssp(package, cache=cache)
    assert len([e for e in cache.iterdir() if not e.name.startswith(".")]) == CACHE_ENTRIES_KEPT


def test_ecos_runs_our_ssp_and_agrees_with_our_jacobi_master(short_paper, tmp_path):
    """Ecos: step every FMU, transfer cached outputs, set inputs (Jacobi), after a consistent initialisation.

    Our Jacobi starts from a dependency-ordered exchange at t0 too, so the plant states agree to round-off
    (Ecos accumulates time in floating point, we count steps).  Ecos reports a feedthrough output re-read
    after the new inputs; we record the value actually applied over the next step, so torques are not compared.
    """
    EcosSimulation = require_extra("ecospy").EcosSimulation
    package = export_ssp(short_paper, tmp_path / "paper.ssp", variant="asmc")
    names = ("x", "y", "theta", "v", "w")
    sim = EcosSimulation(ssp_path=str(package), step_size=1e-3)
    ecos = []
    try:
        sim.init(parameter_set=PARAMETER_SET)
        assert sim.get_real("controller::lambda1") == 1.0 and sim.get_real("plant::tau_d_const_r") == 2.0
        for _ in range(2000):
            sim.step(1)
            ecos.append([sim.get_real(f"plant::{n}") for n in names])
    finally:
        sim.terminate()
        sim.free()
    ours = run(load_ssp(package, cache=tmp_path / "cache").with_experiment(algorithm="jacobi"))
    assert np.abs(np.array(ecos) - np.column_stack([ours[f"plant.{n}"][1:] for n in names])).max() < 1e-9


def test_libcosim_runs_our_ssp_and_agrees_with_our_jacobi_master(short_paper, tmp_path):
    """libcosim (OSP) loads the SSP, applies its parameter bindings, and exchanges Jacobi-style after a
    consistent initialisation; it keeps time in integer nanoseconds."""
    CosimExecution = require_extra("libcosimpy.CosimExecution").CosimExecution
    CosimObserver = require_extra("libcosimpy.CosimObserver").CosimObserver
    package = export_ssp(short_paper, tmp_path / "paper.ssp", variant="asmc")
    execution = CosimExecution.from_ssp_file(str(package), step_size=1_000_000)  # ns
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    plant = execution.slave_index_from_instance_name("plant")
    refs = {(v.name.decode() if isinstance(v.name, bytes) else v.name): v.reference
            for v in execution.slave_variables(plant)}
    names = ("x", "y", "theta", "v", "w")
    execution.step(2000)
    theirs = observer.last_real_values(plant, [refs[n] for n in names])
    ours = run(load_ssp(package, cache=tmp_path / "cache").with_experiment(algorithm="jacobi"))
    assert np.abs(np.array(theirs) - np.array([ours[f"plant.{n}"][-1] for n in names])).max() < 1e-9


def test_crosscheck_command_agrees_with_every_third_party_master(short_paper, capsys):
    for module in ("ecospy", "libcosimpy", "fmu_manipulation_toolbox"):
        require_extra(module)
    code = main(["crosscheck", str(short_paper.path), "--variant", "asmc", "--stop", "1.0"])
    out = capsys.readouterr().out
    assert code == EXIT_OK, out
    for master in ("ecospy", "libcosimpy", "ecospy-api", "libcosimpy-api", "fmucontainer"):
        assert f"{master}: PASS" in out
    assert "plant.x" in out and "controller.W_norm1" in out
    assert "not compared (direct feedthrough" in out and "controller.tau_l" in out
    assert out.rstrip().splitlines()[-1] == "crosscheck: PASS: 5 of 5 masters agree with asmc-cosim within 1e-09"


def test_crosscheck_reports_a_master_that_cannot_run(short_paper, capsys):
    code = main(["crosscheck", str(short_paper.path), "--stop", "0.1", "--masters", "ecospy,nonexistent"])
    assert code == EXIT_BAD_INPUT and "unknown master 'nonexistent'" in capsys.readouterr().err


@pytest.mark.parametrize("scenario", ["paper-constant", "paper-sinusoidal"])
def test_the_paper_experiment_in_an_fmucontainer_equals_our_jacobi_master(scenario):
    """The whole 20 s paper loop as one container FMU (fmu-manipulation-toolbox) run by fmpy: its parallel
    scheduling is our Jacobi algorithm, and the states agree bit for bit."""
    require_extra("fmu_manipulation_toolbox")
    from asmc_cosim.orchestrator.crosscheck import crosscheck
    from asmc_cosim.orchestrator.scenario_files import load_scenario
    sc = load_scenario(SCENARIOS / f"{scenario}.toml")
    results, compared, _ = crosscheck(sc, variant="asmc", masters=["fmucontainer"])
    container = results[1]
    assert container.error == "" and container.passed
    assert "plant.x" in compared and max(container.max_rel.values()) < 1e-12


def test_ecos_and_libcosim_built_through_their_apis_agree_with_our_jacobi_master(short_paper):
    require_extra("ecospy"), require_extra("libcosimpy")
    from asmc_cosim.orchestrator.crosscheck import crosscheck
    results, compared, _ = crosscheck(short_paper.with_experiment(stop=1.0), variant="smc",
                                      masters=["ecospy-api", "libcosimpy-api"])
    for result in results[1:]:
        assert result.error == "" and result.passed, result.master
        assert max(result.max_rel.values()) < 1e-9


@pytest.mark.parametrize("name", ["paper-constant", "paper-constant-fmi3", "mixed-fmi2-fmi3"])
def test_every_package_we_write_is_valid_ssp_and_connects_declared_connectors(tmp_path, name):
    """Issue 39 item 4: the SSD validates against the SSP 1.0 schemas fmpy ships, and each connection's
    ends are connectors of the element, outputs to inputs (FMI 3.0 Float64 and Int32 variables included)."""
    import zipfile as zf
    from fmpy.ssp.ssd import read_ssd
    package = export_ssp(load_scenario(SCENARIOS / f"{name}.toml"), tmp_path / f"{name}.ssp", variant="asmc")
    ssd = read_ssd(str(package), validate=True)  # raises on a schema violation
    connectors = {(element.name, c.name): c.kind for element in ssd.system.elements for c in element.connectors}
    assert ssd.system.connections
    for c in ssd.system.connections:
        assert connectors.get((c.startElement, c.startConnector)) == "output", (c.startElement, c.startConnector)
        assert connectors.get((c.endElement, c.endConnector)) == "input", (c.endElement, c.endConnector)
    with zf.ZipFile(package) as z:
        assert "SystemStructure.ssd" in z.namelist()


def test_an_fmi3_package_of_every_type_is_valid_ssp_with_a_connector_per_variable(tmp_path):
    """Issue 39 item 4: FMI 3.0 Feedthrough's variables of every type get connectors (SSP 1.0 has FMI 2.0's
    types: a Float32 is an ssc:Real, every integer an ssc:Integer) and the package reads back."""
    from fmpy.ssp.ssd import read_ssd
    fmu = Path(__file__).resolve().parents[2].parent / "shared" / "reference-fmus" / "fmi3" / "Feedthrough.fmu"
    if not fmu.is_file():
        pytest.skip(f"the Reference FMUs are not beside the checkout ({fmu})")
    scenario = tmp_path / "feed.toml"
    scenario.write_text(f'''connections = ["a.UInt64_output -> b.UInt64_input", "a.Float32_continuous_output -> b.Float32_continuous_input"]
[experiment]
stop = 0.2
step = 0.1
[components.a]
fmu = "{fmu}"
parameters = {{ Int16_input = -3 }}
[components.b]
fmu = "{fmu}"
''')
    package = export_ssp(load_scenario(scenario), tmp_path / "feed.ssp")
    read_ssd(str(package), validate=True)  # raises on a schema violation
    import xml.etree.ElementTree as ET
    import zipfile as zf
    with zf.ZipFile(package) as z:
        root = ET.fromstring(z.read("SystemStructure.ssd"))
    ssd_ns = "{http://ssp-standard.org/SSP1/SystemStructureDescription}"
    a = next(e for e in root.iter(f"{ssd_ns}Component") if e.get("name") == "a")
    kinds = {c.get("name"): (c.get("kind"), c[0].tag.rpartition("}")[2]) for c in a.iter(f"{ssd_ns}Connector")}
    assert kinds["UInt64_output"] == ("output", "Integer") and kinds["Float32_continuous_input"] == ("input", "Real")
    assert kinds["Binary_input"] == ("input", "Binary") and kinds["Enumeration_output"] == ("output", "Integer")
    assert len(kinds) == 34  # every variable but time
    back = load_ssp(package, cache=tmp_path / "cache")
    assert [str(c) for c in back.connections] == ["a.UInt64_output -> b.UInt64_input",
                                                  "a.Float32_continuous_output -> b.Float32_continuous_input"]


def test_crosscheck_prints_its_table_not_libcosims_debug_log(short_paper):
    """Issue 35: libcosim logged every FMI call at debug level on the command's stdout (196 lines for 1 s)."""
    import tiers
    for module in ("ecospy", "libcosimpy", "fmu_manipulation_toolbox"):
        require_extra(module)
    done = tiers.cli("crosscheck", short_paper.path, "--variant", "asmc", "--stop", "1.0", "--masters",
                     "libcosimpy,libcosimpy-api", supervised=True)
    assert done.returncode == 0, done.stderr
    assert "[debug]" not in done.stdout + done.stderr and "[info]" not in done.stdout + done.stderr
    assert done.stdout.rstrip().splitlines()[-1].startswith("crosscheck: PASS: 2 of 2 masters agree")


def test_export_into_a_folder_that_does_not_exist_is_refused_and_creates_nothing(short_paper, tmp_path, capsys):
    """Issue 35 item 7: -o a/b/c.ssp with no folder a/b is a typo to report, not folders to create."""
    package = tmp_path / "no" / "such" / "system.ssp"
    assert main(["export-ssp", str(short_paper.path), "-o", str(package)]) == EXIT_BAD_INPUT
    assert f"the folder {package.parent} does not exist" in capsys.readouterr().err
    assert not (tmp_path / "no").exists()
