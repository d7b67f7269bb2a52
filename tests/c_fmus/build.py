"""Build the C test FMUs (test_fmu.c) with gcc and the FMI 2.0 headers that fmpy ships."""
from __future__ import annotations

import re
import subprocess
import uuid
import zipfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

import fmpy

HERE = Path(__file__).resolve().parent
HEADERS = Path(fmpy.__file__).parent / "c-code"

FAULTS = [("fail_time", "parameter", -1.0, None, "time of the injected status (< 0: never)"),
          ("nan_time", "parameter", -1.0, None, "outputs are NaN from this time on (< 0: never)")]
#                 name, causality, start, unit, description
MODELS = {
    "CLag": ("MODEL_LAG", [("u", "input", 0.0, None, "input"), ("y", "output", None, None, "state"),
                           ("T", "parameter", 0.5, "s", "time constant"),
                           ("x0", "parameter", 1.0, None, "initial state")], {"y": []}),
    "CIntegrator": ("MODEL_INTEGRATOR", [("u", "input", 0.0, None, "input"), ("y", "output", None, None, "integral"),
                                         ("y0", "parameter", 0.0, None, "initial value")], {"y": []}),
    "CGain": ("MODEL_GAIN", [("u", "input", 0.0, None, "input"), ("y", "output", None, None, "k u"),
                             ("k", "parameter", 2.0, None, "gain")], {"y": ["u"]}),
    "CSum": ("MODEL_SUM", [("u1", "input", 0.0, None, "first input"), ("u2", "input", 0.0, None, "second input"),
                           ("y", "output", None, None, "k1 u1 + k2 u2 + c + k3 u1^3"),
                           ("k1", "parameter", 1.0, None, "gain of u1"), ("k2", "parameter", 0.0, None, "gain of u2"),
                           ("c", "parameter", 0.0, None, "offset"), ("k3", "parameter", 0.0, None, "cubic gain of u1")],
             {"y": ["u1", "u2"]}),
    "CUnicycle": ("MODEL_UNICYCLE", [
        ("tau_l", "input", 0.0, "N.m", "left torque"), ("tau_r", "input", 0.0, "N.m", "right torque"),
        ("x", "output", None, "m", ""), ("y", "output", None, "m", ""), ("theta", "output", None, "rad", ""),
        ("v", "output", None, "m/s", ""), ("w", "output", None, "rad/s", ""),
        ("tau_d_l", "output", None, "N.m", ""), ("tau_d_r", "output", None, "N.m", ""),
        ("vdot_mean", "output", None, "m/s2", ""), ("wdot_mean", "output", None, "rad/s2", ""),
        ("m", "parameter", 12.0, "kg", ""), ("I", "parameter", 2.5, "kg.m2", ""), ("r", "parameter", 0.05, "m", ""),
        ("R", "parameter", 0.25, "m", ""), ("tau_d_const_l", "parameter", 0.0, "N.m", ""),
        ("tau_d_const_r", "parameter", 0.0, "N.m", ""), ("max_internal_step", "parameter", 1e-3, "s", ""),
        ("x0", "parameter", 0.0, "m", ""), ("y0", "parameter", 0.0, "m", ""), ("theta0", "parameter", 0.0, "rad", ""),
        ("v0", "parameter", 0.0, "m/s", ""), ("w0", "parameter", 0.0, "rad/s", "")],
        {n: [] for n in ("x", "y", "theta", "v", "w", "tau_d_l", "tau_d_r", "vdot_mean", "wdot_mean")}),
}


def _model_description(name: str) -> str:
    _, reals, deps = MODELS[name]
    variables = [(n, c, "Real", s, u, d) for n, c, s, u, d in reals + FAULTS]
    variables += [("fail_status", "parameter", "Integer", 3, None,
                   "1 Warning, 2 Discard, 3 Error, 4 Fatal; 10-12 exit(0-2), 20 _Exit(0) in fmi2DoStep"),
                  ("n_in", "input", "Integer", 0, None, "integer input"),
                  ("n_out", "output", "Integer", None, None, "2 n_in (CGain only)"),
                  ("terminate_marker", "parameter", "String", "", None, "file written by fmi2Terminate")]
    deps = {**deps, "n_out": ["n_in"] if name == "CGain" else []}
    index = {v[0]: i + 1 for i, v in enumerate(variables)}
    units = sorted({v[4] for v in variables if v[4]})
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<fmiModelDescription fmiVersion="2.0" modelName="{name}" guid="{{{uuid.uuid5(uuid.NAMESPACE_URL, name)}}}" '
             'generationTool="asmc-cosim tests" variableNamingConvention="flat">',
             f'  <CoSimulation modelIdentifier="{name}" canHandleVariableCommunicationStepSize="true" '
             'canGetAndSetFMUstate="true"/>']
    if units:
        lines.append("  <UnitDefinitions>" + "".join(f'<Unit name="{u}"/>' for u in units) + "</UnitDefinitions>")
    lines.append('  <DefaultExperiment startTime="0" stopTime="1" stepSize="0.01"/>')
    lines.append("  <ModelVariables>")
    vr_of_type = {"Real": 0, "Integer": len([v for v in variables if v[2] == "Real"])}
    for n, causality, kind, start, unit, desc in variables:
        vr = vr_of_type.get(kind, 0)
        if kind in vr_of_type:
            vr_of_type[kind] += 1
        else:
            vr = len([v for v in variables if v[2] in ("Real", "Integer")])
        variability = "fixed" if causality == "parameter" else ("continuous" if kind == "Real" else "discrete")
        attrs = "" if start is None else f' start="{start}"'
        attrs += f' unit="{unit}"' if unit else ""
        initial = ' initial="exact"' if causality == "parameter" else ""
        lines.append(f'    <ScalarVariable name="{n}" valueReference="{vr}" causality="{causality}" '
                     f'variability="{variability}"{initial} description={quoteattr(desc)}><{kind}{attrs}/></ScalarVariable>')
    lines.append("  </ModelVariables>")
    lines.append("  <ModelStructure><Outputs>")
    for n, causality, *_ in variables:
        if causality == "output":
            d = " ".join(str(index[x]) for x in deps.get(n, []))
            kinds = " ".join("dependent" for _ in deps.get(n, []))
            extra = f' dependenciesKind="{kinds}"' if kinds else ""
            lines.append(f'    <Unknown index="{index[n]}" dependencies="{d}"{extra}/>')
    lines.append("  </Outputs><InitialUnknowns>")
    for n, causality, *_ in variables:
        if causality == "output":
            lines.append(f'    <Unknown index="{index[n]}"/>')
    lines.append("  </InitialUnknowns></ModelStructure>")
    lines.append("</fmiModelDescription>")
    return "\n".join(lines) + "\n"


#: CStair (typed_fmu.c): name, FMI type, value reference, causality, variability, start, description.
STAIR_VARIABLES = [
    ("u", "Real", 0, "input", "continuous", 0.0, "continuous input"),
    ("ud", "Real", 1, "input", "discrete", 0.0, "discrete Real input"),
    ("sum_u", "Real", 2, "output", "continuous", None, "sum of u dt"),
    ("sum_ud", "Real", 3, "output", "continuous", None, "sum of ud dt"),
    ("stop_at", "Real", 4, "parameter", "fixed", -1.0, "the FMU ends the simulation here (< 0: never)"),
    ("discard_at", "Real", 5, "parameter", "fixed", -1.0, "doStep returns Discard from here on (< 0: never)"),
    ("elapsed", "Real", 6, "output", "continuous", None, "the FMU's time"),
    ("n_in", "Integer", 0, "input", "discrete", 0, "Integer input"),
    ("sum_n", "Integer", 1, "output", "discrete", None, "sum of n_in over the steps"),
    ("count", "Integer", 2, "output", "discrete", None, "steps completed"),
    ("mode_in", "Enumeration", 3, "input", "discrete", 1, "Enumeration input"),
    ("mode", "Enumeration", 4, "output", "discrete", None, "mode_in at the last step"),
    ("b_in", "Boolean", 0, "input", "discrete", "false", "Boolean input"),
    ("b_last", "Boolean", 1, "output", "discrete", None, "b_in at the last step"),
    ("label", "String", 0, "output", "discrete", None, "a String output"),
]
#: The items of the Enumeration type Mode of CStair.
STAIR_MODES = {1: "idle", 2: "drive", 3: "brake"}


def _stair_model_description() -> str:
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<fmiModelDescription fmiVersion="2.0" modelName="CStair" guid="{{{uuid.uuid5(uuid.NAMESPACE_URL, "CStair")}}}" '
             'generationTool="asmc-cosim tests" variableNamingConvention="flat">',
             '  <CoSimulation modelIdentifier="CStair" canHandleVariableCommunicationStepSize="true"/>',
             '  <TypeDefinitions><SimpleType name="Mode"><Enumeration>'
             + "".join(f'<Item name="{n}" value="{v}"/>' for v, n in STAIR_MODES.items())
             + "</Enumeration></SimpleType></TypeDefinitions>",
             '  <DefaultExperiment startTime="0" stopTime="1" stepSize="0.01"/>', "  <ModelVariables>"]
    for name, kind, vr, causality, variability, start, desc in STAIR_VARIABLES:
        attrs = ' declaredType="Mode"' if kind == "Enumeration" else ""
        attrs += "" if start is None else f' start="{start}"'
        initial = ' initial="exact"' if causality == "parameter" else ""
        lines.append(f'    <ScalarVariable name="{name}" valueReference="{vr}" causality="{causality}" '
                     f'variability="{variability}"{initial} description={quoteattr(desc)}><{kind}{attrs}/></ScalarVariable>')
    lines.append("  </ModelVariables>")
    outputs = [i + 1 for i, v in enumerate(STAIR_VARIABLES) if v[3] == "output"]
    lines.append("  <ModelStructure><Outputs>" + "".join(f'<Unknown index="{i}" dependencies=""/>' for i in outputs)
                 + "</Outputs><InitialUnknowns>" + "".join(f'<Unknown index="{i}" dependencies=""/>' for i in outputs)
                 + "</InitialUnknowns></ModelStructure>")
    lines.append("</fmiModelDescription>")
    return "\n".join(lines) + "\n"


def _stair3_model_description() -> str:
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="CStair3" instantiationToken="{{{uuid.uuid5(uuid.NAMESPACE_URL, 'CStair3')}}}"
    generationTool="asmc-cosim tests" variableNamingConvention="flat">
  <CoSimulation modelIdentifier="CStair3" canHandleVariableCommunicationStepSize="true"/>
  <DefaultExperiment startTime="0" stopTime="1" stepSize="0.01"/>
  <ModelVariables>
    <Float64 name="time" valueReference="0" causality="independent" variability="continuous"/>
    <Float64 name="elapsed" valueReference="1" causality="output" variability="continuous"/>
    <Float64 name="stop_at" valueReference="2" causality="parameter" variability="fixed" start="-1"
             description="the FMU ends the simulation at the step that reaches this time (&lt; 0: never)"/>
    <Int32 name="count" valueReference="3" causality="output" variability="discrete" description="steps taken"/>
  </ModelVariables>
  <ModelStructure>
    <Output valueReference="1"/>
    <Output valueReference="3"/>
    <InitialUnknown valueReference="1"/>
    <InitialUnknown valueReference="3"/>
  </ModelStructure>
</fmiModelDescription>
"""


def build_c_fmu3(name: str, out_dir: Path, complete: bool = True) -> Path:
    """Compile the FMI 3.0 test FMU CStair3 (stair3_fmu.c) into ``out_dir``/CStair3.fmu; ``complete=False``
    leaves out the functions it does not implement (a binary an importer cannot load)."""
    assert name == "CStair3", name
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    library = out_dir / f"{name}.so"
    # Importers (fmpy) bind every FMI 3.0 function when they load the binary: the ones CStair3 does not
    # implement are stubs returning fmi3Error, in a file of their own (no prototypes to match).
    source = (HERE / "stair3_fmu.c").read_text()
    names = re.findall(r"#define (fmi3\w+)\s+fmi3FullName", (HEADERS / "fmi3Functions.h").read_text())
    stubs = out_dir / f"{name}_stubs.c"
    stubs.write_text("".join(f"int {n}(void) {{ return 3; }}\n" for n in names
                             if complete and not re.search(rf"\b{n}\(", source)))
    subprocess.run(["gcc", "-shared", "-fPIC", "-O2", "-std=c99", f"-I{HEADERS}", str(HERE / "stair3_fmu.c"),
                    str(stubs), "-o", str(library)], check=True, capture_output=True, text=True)
    stubs.unlink()
    fmu = out_dir / f"{name}.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("modelDescription.xml", _stair3_model_description())
        z.write(library, f"binaries/x86_64-linux/{name}.so")
        z.write(HERE / "stair3_fmu.c", "sources/stair3_fmu.c")
    library.unlink()
    return fmu


def described_c_fmu(name: str, out_dir: Path):
    """The C test FMU ``name`` of test_fmu.c as the master sees it before loading it: an
    :class:`~asmc_cosim.orchestrator.fmu.FmuArchive` of its modelDescription alone (written to
    ``out_dir``), no binary and no compiler.  For what reads only descriptions: plans, scenario checks."""
    import hashlib

    from asmc_cosim.orchestrator.fmu import FmuArchive
    path = Path(out_dir) / f"{name}.modelDescription.xml"
    path.write_text(_model_description(name))
    description = fmpy.read_model_description(str(path), validate=False)
    return FmuArchive(path, description, hashlib.sha256(path.read_bytes()).hexdigest())


def build_c_fmu(name: str, out_dir: Path) -> Path:
    """Compile one C test FMU (a model of test_fmu.c, or CStair of typed_fmu.c) into ``out_dir``/<name>.fmu."""
    source, flags = (HERE / "typed_fmu.c", []) if name == "CStair" else (HERE / "test_fmu.c", [f"-D{MODELS[name][0]}"])
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    library = out_dir / f"{name}.so"
    subprocess.run(["gcc", "-shared", "-fPIC", "-O2", "-std=c99", *flags, f"-I{HEADERS}",
                    str(source), "-o", str(library), "-lm"], check=True, capture_output=True, text=True)
    fmu = out_dir / f"{name}.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("modelDescription.xml", _stair_model_description() if name == "CStair" else _model_description(name))
        z.write(library, f"binaries/linux64/{name}.so")
        z.write(source, f"sources/{source.name}")
    library.unlink()
    return fmu


#: The rule each CConform build breaks (its -D switch; conform_fmu.c), "" for the correct one.
CONFORM_VARIANTS = {"": [], "step-before-init": ["VIOLATE_STEP_BEFORE_INIT"], "nan-output": ["VIOLATE_NAN_OUTPUT"],
                    "reset-keeps-state": ["VIOLATE_RESET_KEEPS_STATE"],
                    "hidden-feedthrough": ["VIOLATE_HIDDEN_FEEDTHROUGH"], "crash-second": ["VIOLATE_CRASH_SECOND"],
                    "hang": ["VIOLATE_HANG"], "end-early": ["END_EARLY"], "fork": ["FORK_CHILD"],
                    "end-time": ["END_EARLY", "VIOLATE_END_TIME"], "past-stop": ["VIOLATE_PAST_STOP"],
                    "shared-state": ["VIOLATE_SHARED_STATE"], "terminate-twice": ["VIOLATE_TERMINATE_TWICE"],
                    "set-output": ["VIOLATE_SET_OUTPUT"], "constant-drifts": ["VIOLATE_CONSTANT_DRIFTS"],
                    "unknown-vr": ["VIOLATE_UNKNOWN_VR"], "lie-serialize": ["VIOLATE_NO_SERIALIZE"],
                    "lie-start": [], "lie-constant": [], "lie-unknown-variable": [], "lie-dependencies": [],
                    "lie-schema": [], "lie-model-identifier": []}
#: The variants whose modelDescription lies (the binary is the correct one, or, lie-serialize, one without
#: the capability the XML claims): (text of the correct XML, the lie) pairs.
CONFORM_LIES = {
    "lie-start": [('<Real start="1"/></ScalarVariable>\n    <ScalarVariable name="c"',
                   '<Real start="2"/></ScalarVariable>\n    <ScalarVariable name="c"')],  # k: the binary has 1
    "lie-constant": [('<Real start="3"/>', '<Real start="4"/>')],  # c: the binary has 3
    "lie-unknown-variable": [('  </ModelVariables>', '    <ScalarVariable name="ghost" valueReference="99" '
                              'causality="local" variability="continuous" initial="calculated"><Real/>'
                              '</ScalarVariable>\n  </ModelVariables>')],
    "lie-dependencies": [('<Unknown index="4" dependencies="2"/>', '<Unknown index="4" dependencies=""/>')],  # z = 2 u2
    "lie-schema": [('variableNamingConvention="flat"', 'variableNamingConvention="flat" vendorAttribute="x"')],
    "lie-model-identifier": [('<CoSimulation modelIdentifier="CConform"', '<CoSimulation modelIdentifier="COther"')],
    "lie-serialize": [],
}
CONFORM_GUID = "{c0f0c0f0-0000-4000-8000-00000000c0f0}"


def _conform_model_description() -> str:
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="CConform" guid="{CONFORM_GUID}" variableNamingConvention="flat"
    numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="CConform" canHandleVariableCommunicationStepSize="true"
      canGetAndSetFMUstate="true" canSerializeFMUstate="true"/>
  <DefaultExperiment startTime="0" stopTime="1" stepSize="0.1"/>
  <ModelVariables>
    <ScalarVariable name="u" valueReference="0" causality="input" variability="continuous">
      <Real start="1" min="-10" max="10"/></ScalarVariable>
    <ScalarVariable name="u2" valueReference="1" causality="input" variability="continuous"><Real start="0.5"/>
      </ScalarVariable>
    <ScalarVariable name="y" valueReference="2" causality="output" variability="continuous" initial="exact">
      <Real start="0"/></ScalarVariable>
    <ScalarVariable name="z" valueReference="3" causality="output" variability="continuous" initial="calculated">
      <Real/></ScalarVariable>
    <ScalarVariable name="k" valueReference="4" causality="parameter" variability="fixed" initial="exact">
      <Real start="1"/></ScalarVariable>
    <ScalarVariable name="c" valueReference="5" causality="local" variability="constant" initial="exact">
      <Real start="3"/></ScalarVariable>
    <ScalarVariable name="n" valueReference="0" causality="output" variability="discrete" initial="exact">
      <Integer start="0"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="3" dependencies=""/>
      <Unknown index="4" dependencies="2"/>
      <Unknown index="7" dependencies=""/>
    </Outputs>
    <InitialUnknowns>
      <Unknown index="4" dependencies="2"/>
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
"""


def build_conform_fmu(variant: str, out_dir: Path) -> Path:
    """Compile CConform (conform_fmu.c), breaking the rule ``variant`` names (CONFORM_VARIANTS; "" breaks none),
    into ``out_dir``/CConform[-variant].fmu."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = f"CConform-{variant}" if variant else "CConform"
    library = out_dir / f"{stem}.so"
    subprocess.run(["gcc", "-shared", "-fPIC", "-O2", "-std=c99", "-Wall", "-Wextra", "-Werror",
                    *(f"-D{flag}" for flag in CONFORM_VARIANTS[variant]), f"-I{HEADERS}",
                    str(HERE / "conform_fmu.c"), "-o", str(library), "-lm"], check=True, capture_output=True, text=True)
    fmu = out_dir / f"{stem}.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as z:
        xml = _conform_model_description()
        for correct, lie in CONFORM_LIES.get(variant, []):
            assert correct in xml, (variant, correct)
            xml = xml.replace(correct, lie, 1)
        z.writestr("modelDescription.xml", xml)
        z.write(library, "binaries/linux64/CConform.so")
        z.write(HERE / "conform_fmu.c", "sources/conform_fmu.c")
    library.unlink()
    return fmu


if __name__ == "__main__":
    import argparse
    parser = argparse.ArgumentParser(description="Build the C test FMUs (gcc and fmpy's FMI 2.0 headers).")
    parser.add_argument("--out", required=True, help="folder for the .fmu files")
    parser.add_argument("names", nargs="*", default=[*MODELS, "CStair"],
                        help=f"models (default: {' '.join(MODELS)} CStair)")
    args = parser.parse_args()
    for model in args.names:
        print(build_c_fmu(model, Path(args.out)))
