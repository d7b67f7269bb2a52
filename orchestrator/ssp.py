"""SSP 1.0: export a scenario as a System Structure Package, and run an .ssp with this master.

An exported package holds:
- ``SystemStructure.ssd``: the components with their connectors, inline
  parameter bindings (one ``ssv:ParameterSet`` named :data:`PARAMETER_SET`
  per component), the connections and the DefaultExperiment;
- the FMUs under ``resources/``.

SSP 1.0 has no communication step, so the step, the algorithm, the input
extrapolation, the output interval, the recorded variables and the analysis
mapping go into an annotation of type
:data:`ANNOTATION_TYPE`; a package written elsewhere without it needs a step
from the caller.  Third-party masters apply the bindings when the parameter
set is named (ecospy: ``init(parameter_set="scenario")``).
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import tempfile
import zipfile
from dataclasses import replace
from pathlib import Path
from typing import Any, Optional
from xml.etree import ElementTree as ET

from asmc_cosim.fmus.build import cache_root, prune_cache

from .analysis.tracking import check_analysis
from .builder import ScenarioBuilder
from .fmi import KINDS
from .fmu import check_archive_entries, declares_dtd
from .observers import folder_problem, replacing
from .scenario import Scenario, ScenarioError, is_array, is_finite_number, shown

SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
PARAMETER_SET = "scenario"
ANNOTATION_TYPE = "org.asmc-cosim.scenario"
_KINDS = {"input": "input", "output": "output", "parameter": "parameter"}


def connector_type(kind: str) -> Optional[str]:
    """The SSP 1.0 connector type (ssc:Real, ssc:Integer, ...) of a variable of master kind ``kind``: SSP 1.0
    knows FMI 2.0's types only, so an FMI 3.0 Float32 is a Real and every integer an Integer (an Enumeration
    too: an ssc:Enumeration names its SSD type definition, which the package does not carry); None for an
    array, which SSP 1.0 cannot connect."""
    if kind in ("Boolean", "String", "Binary"):
        return kind
    found = KINDS.get(kind)
    if found is None or found.dtype is None:
        return None
    return "Integer" if found.integer else "Real"

for prefix, uri in (("ssd", SSD), ("ssc", SSC), ("ssv", SSV)):
    ET.register_namespace(prefix, uri)


def _q(ns: str, tag: str) -> str:
    return f"{{{ns}}}{tag}"


def export_ssp(scenario: Scenario, path: Path | str, variant: Optional[str] = None) -> Path:
    """Write ``scenario`` (with ``variant`` applied) as an SSP 1.0 package; return its path."""
    sc = scenario.with_variant(variant)
    if sc.inputs:
        raise ScenarioError(f"{sc.path or sc.name}: a scenario with [inputs] signal files cannot be exported as SSP "
                            "(SSP 1.0 describes FMU systems only)")
    if sc.events:
        raise ScenarioError(f"{sc.events[0].where}: a scenario with [[events]] cannot be exported as SSP (SSP 1.0 "
                            "has parameter values for the start only, no changes at a time)")
    exp = sc.experiment
    if exp.loop is not None or exp.step_control is not None:
        raise ScenarioError(f"{sc.path or sc.name}: [experiment] {'loop_solver' if exp.loop is not None else 'step_control'} "
                            "is this master's own setting, which SSP 1.0 cannot hold (an SSP of the system "
                            "would run without it); export a scenario without it")
    integrated = [name for name, comp in sc.components.items() if comp.archive.model_exchange]
    if integrated:
        raise ScenarioError(f"{sc.path or sc.name}: component {integrated[0]!r} is a Model Exchange FMU that this "
                            "master integrates with its own solver settings, which SSP 1.0 cannot hold; "
                            "export a scenario of co-simulation FMUs")
    arrays = [f"{c.src}.{c.src_var} -> {c.dst}.{c.dst_var}" for c in sc.connections
              if is_array(sc.components[c.src].archive.variables[c.src_var])] + \
        [f"{name}.{var}" for name, comp in sc.components.items() for var in comp.parameters
         if is_array(comp.archive.variables[var])]
    if arrays:
        raise ScenarioError(f"{sc.path or sc.name}: SSP 1.0 has no arrays: the array connection or start value "
                            f"{arrays[0]} cannot be exported")
    path = Path(path)
    root = ET.Element(_q(SSD, "SystemStructureDescription"), {"version": "1.0", "name": sc.name})
    system = ET.SubElement(root, _q(SSD, "System"), {"name": sc.name})
    elements = ET.SubElement(system, _q(SSD, "Elements"))
    sources: dict[str, Path] = {}
    for name, comp in sc.components.items():
        source = _resource_name(comp.archive.path, sources)
        element = ET.SubElement(elements, _q(SSD, "Component"),
                                {"name": name, "type": "application/x-fmu-sharedlibrary", "source": source})
        connectors = ET.SubElement(element, _q(SSD, "Connectors"))
        for v in comp.archive.variables.values():
            if v.causality in _KINDS and connector_type(v.type):
                connector = ET.SubElement(connectors, _q(SSD, "Connector"), {"name": v.name, "kind": _KINDS[v.causality]})
                ET.SubElement(connector, _q(SSC, connector_type(v.type)))
        if comp.parameters:
            bindings = ET.SubElement(element, _q(SSD, "ParameterBindings"))
            values = ET.SubElement(ET.SubElement(bindings, _q(SSD, "ParameterBinding")), _q(SSD, "ParameterValues"))
            parameter_set = ET.SubElement(values, _q(SSV, "ParameterSet"), {"version": "1.0", "name": PARAMETER_SET})
            parameters = ET.SubElement(parameter_set, _q(SSV, "Parameters"))
            for var, value in comp.parameters.items():
                kind = connector_type(comp.archive.variables[var].type)  # the SSV types are the connectors'
                parameter = ET.SubElement(parameters, _q(SSV, "Parameter"), {"name": var})
                ET.SubElement(parameter, _q(SSV, kind), {"value": _ssv_value(value, kind)})
    connections = ET.SubElement(system, _q(SSD, "Connections"))
    for c in sc.connections:
        ET.SubElement(connections, _q(SSD, "Connection"), {"startElement": c.src, "startConnector": c.src_var,
                                                            "endElement": c.dst, "endConnector": c.dst_var})
    exp = sc.experiment
    ET.SubElement(root, _q(SSD, "DefaultExperiment"), {"startTime": repr(exp.start), "stopTime": repr(exp.stop)})
    annotations = ET.SubElement(root, _q(SSD, "Annotations"))
    annotation = ET.SubElement(annotations, _q(SSC, "Annotation"), {"type": ANNOTATION_TYPE})
    extra = ET.SubElement(annotation, "{urn:asmc-cosim}Scenario")
    extra.text = json.dumps({"step": exp.step, "algorithm": exp.algorithm, "extrapolation": exp.extrapolation,
                             "output_interval": exp.output_interval, "description": sc.description,
                             "record": [f"{c}.{v}" for c, v in sc.record], "analysis": sc.analysis,
                             "variant": sc.variant})
    ET.indent(root)
    if path.is_dir():
        raise ScenarioError(f"-o {path}: is a folder; give the name of the .ssp file to write")
    problem = folder_problem(path.parent)
    if problem:
        raise ScenarioError(f"-o {path}: cannot write there: {problem}")
    if not path.parent.is_dir():  # a typo in a folder name is not a reason to create folders
        raise ScenarioError(f"-o {path}: the folder {path.parent} does not exist (create it first)")
    with replacing(path) as partial:  # a package is complete under its name, or absent (no partial file left)
        with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("SystemStructure.ssd", b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, "utf-8"))
            for source, fmu in sources.items():
                z.write(fmu, source)
    return path


def _resource_name(fmu: Path, taken: dict[str, Path]) -> str:
    name = f"resources/{fmu.name}"
    if name in taken and taken[name] != fmu:
        stem, n = fmu.stem, 2
        while f"resources/{stem}_{n}.fmu" in taken:
            n += 1
        name = f"resources/{stem}_{n}.fmu"
    taken[name] = fmu
    return name


def _ssv_value(value: Any, kind: str) -> str:
    if kind == "Boolean":
        return "true" if value else "false"
    if kind == "Real":
        return repr(float(value))
    return str(value)


# --- import --------------------------------------------------------------------------------
def load_ssp(path: Path | str, step: Optional[float] = None, cache: Optional[Path] = None) -> Scenario:
    """Read an SSP 1.0 package into a validated :class:`Scenario` (FMUs extracted to a cache folder)."""
    path = Path(path)
    if not path.is_file():
        raise ScenarioError(f"SSP file not found: {path}")
    if not zipfile.is_zipfile(path):
        raise ScenarioError(f"not an SSP (not a zip archive): {path}")
    with zipfile.ZipFile(path) as z:
        check_archive_entries(path, z, ScenarioError)  # the limits and path checks every archive gets
        names = z.namelist()
        if "SystemStructure.ssd" not in names:
            raise ScenarioError(f"{path}: no SystemStructure.ssd in the package")
        ssd = z.read("SystemStructure.ssd")
        folder = _extract_resources(path, z, cache)
    if declares_dtd(ssd):
        raise ScenarioError(f"{path}: SystemStructure.ssd declares a DOCTYPE or entities; refused")
    try:
        root = ET.fromstring(ssd)
    except ET.ParseError as err:
        raise ScenarioError(f"{path}: malformed SystemStructure.ssd: {err}") from None
    if root.tag != _q(SSD, "SystemStructureDescription"):
        raise ScenarioError(f"{path}: SystemStructure.ssd is not an SSP 1.0 SystemStructureDescription")
    return _scenario(root, path, folder, step, ssd.decode("utf-8", "replace"))


def _extract_resources(path: Path, z: zipfile.ZipFile, cache: Optional[Path]) -> Path:
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    folder = (cache or cache_root().parent / "ssp") / digest
    if not folder.is_dir():
        folder.parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=".staging_", dir=folder.parent))
        try:
            for name in z.namelist():
                if name.startswith("resources/") and not name.endswith("/"):
                    target = staging / name
                    target.parent.mkdir(parents=True, exist_ok=True)
                    with z.open(name) as src, open(target, "wb") as dst:
                        shutil.copyfileobj(src, dst)
            os.replace(staging, folder)
        except OSError:
            shutil.rmtree(staging, ignore_errors=True)
            if not folder.is_dir():
                raise
    prune_cache(folder.parent, folder)  # the cache keeps the most recently used packages only
    return folder


def _time_attribute(element: ET.Element, name: str, path: Path) -> Optional[float]:
    """A time attribute of ssd:DefaultExperiment [s]: absent (None, or 0 for startTime) or a finite number."""
    raw = element.get(name)
    if raw is None:
        return 0.0 if name == "startTime" else None
    try:
        value = float(raw)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise ScenarioError(f"{path}: SystemStructure.ssd: DefaultExperiment {name}={shown(raw)} is not a finite "
                            "number of seconds")
    return value


def _inside_package(folder: Path, source: str) -> Optional[Path]:
    """The extracted file a component's ``source`` names, only if it resolves inside the package's folder
    (no absolute path, URI, ``..`` or link may reach a file elsewhere on disk)."""
    if not source or "://" in source or source.startswith(("/", "\\")) or "\0" in source:
        return None
    root = folder.resolve()
    local = (root / source).resolve()
    if not local.is_relative_to(root) or not local.is_file():
        return None
    return local


def _parameter_value(element: ET.Element, where: str) -> Any:
    for kind in ("Real", "Integer", "Boolean", "String", "Enumeration", "Binary"):
        typed = element.find(_q(SSV, kind))
        if typed is not None:
            raw = typed.get("value")
            if raw is None:
                raise ScenarioError(f"{where}: {kind} value missing")
            try:
                if kind == "Real":
                    return float(raw)
                if kind in ("Integer", "Enumeration"):
                    return int(raw)
                if kind == "Boolean":
                    return {"true": True, "false": False, "1": True, "0": False}[raw.strip()]
            except (ValueError, KeyError):
                raise ScenarioError(f"{where}: {kind} value {raw!r} is not valid") from None
            return raw
    raise ScenarioError(f"{where}: no ssv:Real, ssv:Integer, ssv:Boolean, ssv:String or ssv:Binary value")


def _check_connectors(component: ET.Element, archive, where: str) -> None:
    """Each SSD connector of a component names a variable of its FMU, of the same kind (input, output,
    parameter) and type (:func:`connector_type`): a package that says otherwise is refused, naming both."""
    variables = archive.variables
    for connector in component.iter(_q(SSD, "Connector")):
        name, kind = connector.get("name"), connector.get("kind")
        v = variables.get(name)
        if v is None:
            raise ScenarioError(f"{where}: connector {name!r}: {archive.path.name} has no variable of that name")
        if kind in _KINDS and v.causality != kind:
            article = "an" if v.causality[:1] in "aeiou" else "a"
            raise ScenarioError(f"{where}: connector {name!r} is declared an {kind}, but {archive.path.name}'s "
                                f"variable {name!r} is {article} {v.causality}")
        typed = [child.tag.rpartition("}")[2] for child in connector if child.tag.startswith(f"{{{SSC}}}")]
        expected = connector_type(v.type)
        if typed and expected and typed[0] != expected:
            raise ScenarioError(f"{where}: connector {name!r} is declared ssc:{typed[0]}, but {archive.path.name}'s "
                                f"variable {name!r} is a {v.type} (ssc:{expected})")


def _scenario(root: ET.Element, path: Path, folder: Path, step: Optional[float], source: str) -> Scenario:
    """The package's system through the builder; every error names the package."""
    system = root.find(_q(SSD, "System"))
    if system is None:
        raise ScenarioError(f"{path}: SystemStructure.ssd has no ssd:System")
    meta = {}
    for annotation in root.iter(_q(SSC, "Annotation")):
        if annotation.get("type") == ANNOTATION_TYPE:
            extra = annotation.find("{urn:asmc-cosim}Scenario")
            try:
                meta = json.loads(extra.text or "{}") if extra is not None else {}
            except ValueError as err:
                raise ScenarioError(f"{path}: SystemStructure.ssd: the {ANNOTATION_TYPE} annotation is not JSON "
                                    f"({err})") from None
            if not isinstance(meta, dict):
                raise ScenarioError(f"{path}: SystemStructure.ssd: the {ANNOTATION_TYPE} annotation is not a JSON "
                                    "object")
    experiment = root.find(_q(SSD, "DefaultExperiment"))
    start = _time_attribute(experiment, "startTime", path) if experiment is not None else 0.0
    stop = _time_attribute(experiment, "stopTime", path) if experiment is not None else None
    if stop is None:
        raise ScenarioError(f"{path}: the SSP has no DefaultExperiment stopTime")
    chosen_step = step if step is not None else meta.get("step")
    if chosen_step is None:
        raise ScenarioError(f"{path}: the SSP defines no communication step (SSP 1.0 has none); give one "
                            "(run --step H, or load_ssp(path, step=H))")
    where = str(path)
    builder = ScenarioBuilder(system.get("name") or root.get("name") or path.stem, path,
                              str(meta.get("description", "")), source)
    if not is_finite_number(chosen_step):
        raise ScenarioError(f"{path}: the communication step in the package's annotation is not a number: "
                            f"{shown(chosen_step)}")
    interval = meta.get("output_interval")
    if interval is not None and not is_finite_number(interval):
        raise ScenarioError(f"{path}: the output interval in the package's annotation is not a number: "
                            f"{shown(interval)}")
    builder.set_experiment(start, stop, float(chosen_step), meta.get("algorithm", "gauss-seidel"), where,
                           meta.get("extrapolation", "none"), float(interval) if interval is not None else None)
    elements = system.find(_q(SSD, "Elements"))
    for component in (elements if elements is not None else []):
        if component.tag != _q(SSD, "Component"):
            raise ScenarioError(f"{path}: element {component.tag!r} is not supported (components only)")
        name = component.get("name")
        source = component.get("source", "")
        local = _inside_package(folder, source)
        if local is None:
            raise ScenarioError(f"{path}: component {name!r}: source {source!r} is not an FMU inside the package "
                                "(a relative path under resources/)")
        builder.add_component(name, local, str(local), where)
        _check_connectors(component, builder.components[name].archive, f"{path}: component {name!r}")
        for parameter in component.iter(_q(SSV, "Parameter")):
            var = parameter.get("name")
            here = f"{path}: component {name!r} parameter {var!r}"
            builder.set_start(name, var, _parameter_value(parameter, here), where)
    for c in system.iter(_q(SSD, "Connection")):
        builder.connect(c.get("startElement"), c.get("startConnector"), c.get("endElement"), c.get("endConnector"),
                        where)
    for item in meta.get("record") or []:
        comp, _, var = str(item).partition(".")
        builder.reference(comp, var, where, "recorded variable")
        builder.record(comp, var, where)
    analysis = meta.get("analysis") or {}
    builder.set_analysis(analysis)
    scenario = builder.build()
    check_analysis(analysis, scenario, lambda *needles: where, window=False)
    variant = meta.get("variant")  # the variant applied when it was exported: its values are the bindings
    return replace(scenario, variant=variant) if isinstance(variant, str) else scenario
