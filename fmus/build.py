"""Build the project's FMUs with pythonfmu, post-process them, and cache them.

Each FMU bundles a copy of this ``fmus`` package under a name unique to that
FMU and to the source it was built from (pythonfmu makes module names
process-global), a generated entry script, pythonfmu itself (added by
pythonfmu) and ``requirements.txt`` for ``pythonfmu deploy``.

After pythonfmu has written the archive, the C loader (:mod:`fmus.loader`)
becomes the Linux binary, with pythonfmu's own binary beside it, so that the
FMU loads in any FMI host; then the modelDescription is completed
from the adapters' variable tables: units, ranges, descriptions, output
dependencies (none for the plant and the reference, all inputs for the
controller's feedthrough outputs), InitialUnknowns, a default experiment and a
GUID derived from the source hash; the archive is then repacked with fixed
timestamps.  Two builds of the same source are byte-identical.

pythonfmu runs in a child process so that the caller's ``sys.path`` and
module table stay clean.
"""
from __future__ import annotations

import argparse
import hashlib
import importlib
import os
import shutil
import sys
import tempfile
import uuid
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Optional
from xml.etree import ElementTree as ET

from . import loader as c_loader
from .cache import STALE_STAGING_S, cache_root
from .native import find_compiler, run_build_tool

PYTHONFMU_VERSION = "0.7.0"
PACKAGE_ROOT = Path(__file__).resolve().parent
_GUID_NAMESPACE = uuid.UUID("6f1c1f3e-6a43-4b8a-9d61-5b0f0c6f2a11")
_ZIP_DATE = (2020, 1, 1, 0, 0, 0)


@dataclass(frozen=True)
class FmuSpec:
    """One FMU: its model identifier, the adapter module and class, and a short package stem."""

    model_identifier: str
    adapter_module: str
    adapter_class: str
    stem: str
    #: The model's C sources whose compiled library it carries in its resources (model/<name>.c, KERNELS)
    kernels: tuple[str, ...] = ("robot_kernel",)


FMUS = {
    "RobotPlant": FmuSpec("RobotPlant", "robot_plant_fmu", "RobotPlantSlave", "asmc_robot_plant"),
    "AsmcController": FmuSpec("AsmcController", "asmc_controller_fmu", "AsmcControllerSlave", "asmc_controller",
                              kernels=("wnn_kernel", "robot_kernel")),
    "ReferenceTrajectory": FmuSpec("ReferenceTrajectory", "reference_trajectory_fmu", "ReferenceTrajectorySlave",
                                   "asmc_reference_trajectory", kernels=()),
}

#: SI base-unit exponents of every unit the FMUs declare.
UNITS = {
    "1": {}, "m": {"m": 1}, "rad": {"rad": 1}, "s": {"s": 1}, "kg": {"kg": 1},
    "m/s": {"m": 1, "s": -1}, "rad/s": {"rad": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2}, "rad/s2": {"rad": 1, "s": -2}, "1/s": {"s": -1},
    "N.m": {"kg": 1, "m": 2, "s": -2}, "kg.m2": {"kg": 1, "m": 2},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
}


FMI_VERSIONS = ("2.0", "3.0")
PYTHONFMU3_VERSION = "0.3.4"
_FLAVOURS = {"2.0": "flavour.py", "3.0": "flavour3.py"}  # bundled as fmi/flavour.py


def _bundled_sources(spec: FmuSpec, fmi_version: str = "2.0") -> list[tuple[Path, str]]:
    """(file, path inside the bundled package): the model, the FMI layer with its flavour, one adapter."""
    files = [(PACKAGE_ROOT / "__init__.py", "__init__.py"),
             (PACKAGE_ROOT / f"{spec.adapter_module}.py", f"{spec.adapter_module}.py"),
             # model/closed_loop.py's, one rule with the master; the kernels' finder and loader
             (PACKAGE_ROOT / "time_grid.py", "time_grid.py"), (PACKAGE_ROOT / "signals.py", "signals.py"),
             (PACKAGE_ROOT / "native.py", "native.py")]
    files += [(p, f"model/{p.name}") for p in sorted((PACKAGE_ROOT / "model").glob("*.py"))]
    files += [(PACKAGE_ROOT / "model" / f"{kernel}.c", f"model/{kernel}.c") for kernel in spec.kernels]
    files += [(p, f"fmi/{p.name}") for p in sorted((PACKAGE_ROOT / "fmi").glob("*.py"))
              if p.name not in _FLAVOURS.values()]
    files.append((PACKAGE_ROOT / "fmi" / _FLAVOURS[fmi_version], "fmi/flavour.py"))
    return files


def source_hash(spec: FmuSpec, fmi_version: str = "2.0") -> str:
    """Hash of everything that determines the FMU: bundled sources, this script, the pythonfmu version."""
    digest = hashlib.sha256((PYTHONFMU_VERSION if fmi_version == "2.0" else f"3:{PYTHONFMU3_VERSION}").encode())
    for path, inside in _bundled_sources(spec, fmi_version) + [(Path(__file__).resolve(), "build.py")]:
        digest.update(inside.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def package_name(spec: FmuSpec, fmi_version: str = "2.0") -> str:
    """The unique name the bundled package gets inside this FMU."""
    stem = spec.stem if fmi_version == "2.0" else f"{spec.stem}_fmi3"
    return f"{stem}_{source_hash(spec, fmi_version)[:12]}"


#: References the entry script keeps to its own globals (see _entry_script).
GLOBALS_PINS = 1 << 17


def _entry_script(spec: FmuSpec, package: str, fmi_version: str = "2.0") -> str:
    # The pythonfmu binary picks the class whose MRO reaches a class named Fmi2Slave (pythonfmu3:
    # whose base list in the script names Fmi3Slave), so the adapter is imported under that name.  pythonfmu 0.7.0's findClass also calls
    # Py_DECREF on the module's globals dict, a borrowed reference, at every
    # fmi2Instantiate; the pins keep the dict alive for GLOBALS_PINS instantiations
    # per process (fmi2Reset does not go through findClass).
    base = "Fmi2Slave" if fmi_version == "2.0" else "Fmi3Slave"
    return (f'"""{spec.model_identifier} FMU entry point (generated by fmus/build.py)."""\n'
            f"from {package}.{spec.adapter_module} import {spec.adapter_class} as {base}\n\n"
            f"_GLOBALS_PINS = [globals()] * {GLOBALS_PINS}  # pythonfmu 0.7.0 over-releases this dict\n\n\n"
            f"class {spec.model_identifier}({base}):\n"
            f'    """{spec.model_identifier}: see {spec.adapter_module}.{spec.adapter_class}."""\n')


def build_fmu(name: str, out_dir: Path, fmi_version: str = "2.0", loader: bool = True) -> Path:
    """Build one FMU (FMI 2.0 with pythonfmu, or 3.0 with pythonfmu3) into ``out_dir``; return
    the path of ``<model identifier>.fmu``.

    With ``loader`` (the default) the C loader of :mod:`fmus.loader` becomes the FMU's Linux
    binary, so the FMU loads in any FMI host; where it cannot be compiled, one line on stderr
    says why and the plain pythonfmu FMU (Python hosts only) is built.  ``loader=False`` builds
    the plain one on purpose."""
    if fmi_version not in FMI_VERSIONS:
        raise ValueError(f"FMI version {fmi_version!r}: choose from {', '.join(FMI_VERSIONS)}")
    spec = FMUS[name]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    package = package_name(spec, fmi_version)
    with tempfile.TemporaryDirectory(prefix="asmc_build_") as tmp:
        src = Path(tmp) / "src"
        pkg = src / package
        for path, inside in _bundled_sources(spec, fmi_version):
            target = pkg / inside
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, target)
        kernel_note = " ".join(_put_kernel(pkg / "model", spec, kernel) for kernel in spec.kernels)
        script = src / f"{package}_fmu.py"
        script.write_text(_entry_script(spec, package, fmi_version))
        requirements = src / "requirements.txt"
        requirements.write_text("numpy\n")
        raw = Path(tmp) / "raw"
        if fmi_version == "2.0":
            code = ("import sys; from pythonfmu.builder import FmuBuilder; "
                    "FmuBuilder.build_FMU(sys.argv[1], dest=sys.argv[2], project_files=sys.argv[3:], "
                    "canGetAndSetFMUstate=True, canSerializeFMUstate=True)")
        else:
            code = ("import sys; from pythonfmu3.builder import FmuBuilder; "
                    "FmuBuilder.build_FMU(sys.argv[1], dest=sys.argv[2], project_files=sys.argv[3:], "
                    "canGetAndSetFMUState=True, canSerializeFMUState=True)")
        proc = run_build_tool([sys.executable, "-c", code, str(script), str(raw), str(pkg), str(requirements)], tmp)
        if proc.returncode != 0:
            raise RuntimeError(f"pythonfmu failed to build {name}:\n{proc.stderr.strip()}")
        built = raw / f"{spec.model_identifier}.fmu"
        target = out_dir / f"{spec.model_identifier}.fmu"
        _finish(built, target, spec, fmi_version, loader, kernel_note)
    return target


def _variables(spec: FmuSpec):
    module = importlib.import_module(f"{__package__}.{spec.adapter_module}")
    return getattr(module, spec.adapter_class).VARIABLES


#: Appended to pythonfmu's generationTool text: which kind of FMU this is (``asmc-cosim info`` shows it).
LOADER_NOTE = "+ asmc-cosim C loader (loads in any FMI host)"
PLAIN_NOTE = "(plain: no C loader, loads in Python hosts only)"


def instantiation_token(spec: FmuSpec, fmi_version: str = "2.0") -> str:
    """The GUID (FMI 2.0) or instantiation token (FMI 3.0): derived from the source hash."""
    key = f"{spec.model_identifier}:{source_hash(spec)}" if fmi_version == "2.0" else \
        f"{spec.model_identifier}:3:{source_hash(spec, '3.0')}"
    return "{%s}" % uuid.uuid5(_GUID_NAMESPACE, key)


#: Each kernel an FMU may carry: (its name in messages and in generationTool's "+ compiled <name>", what the
#: build says runs without it, generationTool's note then, how much slower that is).
KERNELS = {"wnn_kernel": ("WNN kernel", "its WNN runs in numpy", "(WNN in numpy: no compiled kernel)",
                          "about 2.5x slower"),
           "robot_kernel": ("robot kernel", "its robot model runs in Python",
                            "(robot model in Python: no compiled kernel)",
                            "the co-simulated paper run about 1.4x slower")}


def _put_kernel(model_folder: Path, spec: FmuSpec, kernel: str) -> str:
    """Compile the model's C source ``kernel`` beside the bundled Python module that loads it; return the
    generationTool note.  Where it cannot be compiled, the FMU runs the Python code; one line says so."""
    from . import native
    label, runs, note, slower = KERNELS[kernel]
    try:
        library = native.compile_library(PACKAGE_ROOT / "model" / f"{kernel}.c", label)
    except native.KernelNotCompiled as why:
        print(f"asmc-cosim build: {spec.model_identifier}: {why}; {runs} ({slower}, the same results)",
              file=sys.stderr)
        return note
    (model_folder / native.hashed_name(f"lib{kernel}", library)).write_bytes(library)
    return f"+ compiled {label}"


def _put_loader(entries: dict[str, bytes], spec: FmuSpec, fmi_version: str) -> str:
    """Make the C loader the Linux binary, pythonfmu's beside it; return the generationTool note.
    Where the loader cannot be compiled, leave pythonfmu's binary and say so in one line."""
    binary = f"binaries/{c_loader.PLATFORM_FOLDERS[fmi_version]}/{spec.model_identifier}.so"
    try:
        compiled = c_loader.compile_loader(fmi_version, spec.model_identifier, instantiation_token(spec, fmi_version))
    except c_loader.LoaderUnavailable as why:
        print(f"asmc-cosim build: {spec.model_identifier}: {why}; built the plain pythonfmu FMU, which loads "
              f"in Python hosts only", file=sys.stderr)
        return PLAIN_NOTE
    entries[binary.rsplit("/", 1)[0] + "/" + c_loader.REAL_BINARY] = entries[binary]
    entries[binary] = compiled
    return LOADER_NOTE


def _finish(built: Path, target: Path, spec: FmuSpec, fmi_version: str = "2.0", loader: bool = True,
            kernel_note: str = "") -> None:
    """Put the loader in, complete the modelDescription from the variable table, repack deterministically."""
    with zipfile.ZipFile(built) as zin:
        entries = {info.filename: zin.read(info) for info in zin.infolist() if not info.is_dir()}
    note = _put_loader(entries, spec, fmi_version) if loader else PLAIN_NOTE
    note = f"{kernel_note} {note}" if kernel_note else note
    entries["modelDescription.xml"] = complete_model_description(entries["modelDescription.xml"], spec, note,
                                                                 fmi_version)
    entries.update(_bytecode(entries))
    tmp_target = target.with_suffix(".fmu.part")
    with zipfile.ZipFile(tmp_target, "w", zipfile.ZIP_DEFLATED) as zout:
        for name in sorted(entries):
            info = zipfile.ZipInfo(name, date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = (0o755 if name.startswith("binaries/") else 0o644) << 16
            zout.writestr(info, entries[name])
    os.replace(tmp_target, target)


#: Compiles every ``*.py`` under a folder to a hash-checked pyc beside it (see :func:`_bytecode`).
_COMPILE_ALL = ("import pathlib, py_compile, sys\n"
                "for source in sorted(pathlib.Path(sys.argv[1]).rglob('*.py')):\n"
                "    py_compile.compile(str(source), str(source) + 'c', dfile=source.name, doraise=True,\n"
                "                       invalidation_mode=py_compile.PycInvalidationMode.CHECKED_HASH)\n")


def _bytecode(entries: dict[str, bytes]) -> dict[str, bytes]:
    """The compiled ``__pycache__`` entries of every bundled Python source, for this interpreter.

    A host extracts the FMU afresh for each instantiation, so without them every load compiles the
    bundled package again (a third of the FMU's load time).  They are hash-checked pycs: valid after
    extraction whatever the files' times, ignored by a Python of another version or for an edited source.
    They are compiled in a fresh interpreter: marshal's output depends on the reference counts of
    interned strings, so compiling in this process would make two builds differ."""
    sources = {name: data for name, data in entries.items() if name.startswith("resources/") and name.endswith(".py")}
    tag = sys.implementation.cache_tag
    compiled = {}
    with tempfile.TemporaryDirectory(prefix="asmc_pyc_") as tmp:
        for k, (name, data) in enumerate(sorted(sources.items())):
            (Path(tmp) / f"{k:05d}.py").write_bytes(data)
        done = run_build_tool([sys.executable, "-I", "-c", _COMPILE_ALL, tmp], tmp)
        if done.returncode != 0:
            raise RuntimeError(f"compiling the FMU's Python sources failed:\n{done.stderr.strip()}")
        for k, name in enumerate(sorted(sources)):
            folder, _, file = name.rpartition("/")
            compiled[f"{folder}/__pycache__/{file[:-3]}.{tag}.pyc"] = (Path(tmp) / f"{k:05d}.pyc").read_bytes()
    return compiled


def _set_declared_attributes(element: ET.Element, v) -> None:
    """Unit, range and exact Real start of a variable's XML element, from its table entry."""
    if v.unit:
        element.set("unit", v.unit)
    bound = (lambda x: str(int(x))) if v.type == "Integer" else (lambda x: repr(float(x)))
    if v.min is not None:
        element.set("min", bound(v.min))
    if v.max is not None:
        element.set("max", bound(v.max))
    if v.type == "Real" and v.start is not None:
        element.set("start", repr(float(v.start)))


#: Where the modelDescription lists each String parameter's accepted values: (tool name, element), the
#: format masters read (the master's ``orchestrator.fmu.STRING_CHOICES``, docs/fmi.md).
STRING_CHOICES = ("org.asmc-cosim", "StringChoices")


def _annotate_string_choices(root: ET.Element, variables, fmi_version: str) -> None:
    """The values each String parameter with choices accepts, where a master reads them before it
    instantiates (:data:`STRING_CHOICES`): FMI 2.0 in VendorAnnotations (before
    ModelVariables, the schema's order), FMI 3.0 in the model's Annotations (last)."""
    chosen = [v for v in variables if v.choices]
    if not chosen:
        return
    tool, tag = STRING_CHOICES
    if fmi_version == "2.0":
        holder = ET.Element("VendorAnnotations")
        root.insert(list(root).index(root.find("ModelVariables")), holder)
        table = ET.SubElement(ET.SubElement(holder, "Tool", name=tool), tag)
    else:
        table = ET.SubElement(ET.SubElement(ET.SubElement(root, "Annotations"), "Annotation", type=tool), tag)
    for v in chosen:
        entry = ET.SubElement(table, "Variable", name=v.name)
        for value in v.choices:
            ET.SubElement(entry, "Choice", value=value)


def _stamp(root: ET.Element, tool_note: str) -> None:
    """Version, no build date (builds are byte-identical), and the kind of FMU in generationTool."""
    root.attrib.pop("generationDateAndTime", None)
    root.set("version", _project_version())
    if tool_note:
        root.set("generationTool", f"{root.get('generationTool', 'PythonFMU')} {tool_note}")


@dataclass(frozen=True)
class _DescriptionFlavour:
    """Where FMI 2.0 and 3.0 modelDescriptions differ, as far as the build completes them."""

    token: str                  # attribute of the instantiation token
    variables: str              # path of the variables' elements under ModelVariables
    typed_child: bool           # FMI 2.0: unit and range sit on a typed child of ScalarVariable
    reference: str              # how ModelStructure refers to a variable: 1-based "index" or "valueReference"
    outputs: Optional[str]      # FMI 2.0 wraps the outputs and initial unknowns in Outputs / InitialUnknowns
    initial: Optional[str]
    unknown: tuple[str, str]    # element names of an output and of an initial unknown


_DESCRIPTIONS = {
    "2.0": _DescriptionFlavour("guid", "ScalarVariable", True, "index", "Outputs", "InitialUnknowns", ("Unknown", "Unknown")),
    "3.0": _DescriptionFlavour("instantiationToken", "*", False, "valueReference", None, None, ("Output", "InitialUnknown")),
}


def complete_model_description(xml_bytes: bytes, spec: FmuSpec, tool_note: str = "", fmi_version: str = "2.0") -> bytes:
    """pythonfmu's modelDescription completed from the variable table: units, ranges, exact starts,
    dependencies, initial unknowns, a stable instantiation token and the build's version and note."""
    flavour = _DESCRIPTIONS[fmi_version]
    root = ET.fromstring(xml_bytes)
    variables = _variables(spec)
    root.set(flavour.token, instantiation_token(spec, fmi_version))
    _stamp(root, tool_note)
    if fmi_version == "3.0":
        root.find("CoSimulation").set("canHandleVariableCommunicationStepSize", "true")
    model_vars = root.find("ModelVariables")
    by_name = {v.name: v for v in variables}
    reference = {}
    for i, element in enumerate(model_vars.findall(flavour.variables)):
        name = element.get("name")
        reference[name] = str(i + 1) if flavour.reference == "index" else element.get("valueReference")
        v = by_name.get(name)
        if v is None:
            continue  # FMI 3.0: the independent variable "time"
        _set_declared_attributes(element.find(v.type) if flavour.typed_child else element, v)
    time_var = model_vars.find("Float64[@name='time']")
    if time_var is not None:
        time_var.set("unit", "s")
        time_var.set("description", "simulation time")
    # UnitDefinitions go right after CoSimulation, DefaultExperiment before ModelVariables (schema order).
    used = sorted({v.unit for v in variables if v.unit} | ({"s"} if time_var is not None else set()))
    for old in root.findall("UnitDefinitions"):
        root.remove(old)
    units = ET.Element("UnitDefinitions")
    for name in used:
        unit = ET.SubElement(units, "Unit", name=name)
        ET.SubElement(unit, "BaseUnit", {k: str(e) for k, e in UNITS[name].items()})
    root.insert(list(root).index(root.find("CoSimulation")) + 1, units)
    if root.find("DefaultExperiment") is None:
        root.insert(list(root).index(model_vars),
                    ET.Element("DefaultExperiment", startTime="0.0", stopTime="20.0", stepSize="0.001"))
    structure = root.find("ModelStructure")
    if structure is None:
        structure = ET.SubElement(root, "ModelStructure")
    for child in list(structure):
        structure.remove(child)
    outputs_parent = ET.SubElement(structure, flavour.outputs) if flavour.outputs else structure
    initial_parent = ET.SubElement(structure, flavour.initial) if flavour.initial else structure
    inputs = " ".join(reference[v.name] for v in variables if v.causality == "input")
    outputs = [v for v in variables if v.causality == "output"]
    for v in outputs:
        deps = inputs if v.feedthrough else ""
        attrs = {flavour.reference: reference[v.name], "dependencies": deps}
        if deps:
            attrs["dependenciesKind"] = " ".join("dependent" for _ in deps.split())
        ET.SubElement(outputs_parent, flavour.unknown[0], attrs)
    for v in outputs:
        ET.SubElement(initial_parent, flavour.unknown[1], {flavour.reference: reference[v.name]})
    _annotate_string_choices(root, variables, fmi_version)
    ET.indent(root)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8")


def _project_version() -> str:
    try:
        from importlib.metadata import version
        return version("asmc-cosim")
    except Exception:
        return "0+unknown"


def build_all(out_dir: Path, names: Iterable[str] = tuple(FMUS), fmi_version: str = "2.0",
              loader: bool = True) -> dict[str, Path]:
    """Build the named FMUs (default: all three) into ``out_dir``; return {name: path}."""
    unknown = [n for n in names if n not in FMUS]
    if unknown:
        raise ValueError(f"unknown FMU {', '.join(unknown)}; choose from {', '.join(FMUS)}")
    return {name: build_fmu(name, Path(out_dir), fmi_version, loader) for name in names}


# --- cache -----------------------------------------------------------------------------
#: Entries kept in each cache (built FMUs per source version and kind; extracted SSP packages).
CACHE_ENTRIES_KEPT = 24


def prune_cache(root: Path, in_use: Path, keep: int = CACHE_ENTRIES_KEPT) -> None:
    """Keep a cache from growing without bound: mark ``in_use`` as just used, remove all but the ``keep``
    most recently used entries (never ``in_use``), and staging folders left by killed processes."""
    import time
    now = time.time()
    try:
        os.utime(in_use)
        entries = [e for e in Path(root).iterdir() if e.is_dir()]
    except OSError:
        return
    for entry in entries:
        if entry.name.startswith(".staging_"):
            try:
                if now - entry.stat().st_mtime > STALE_STAGING_S:
                    shutil.rmtree(entry, ignore_errors=True)
            except OSError:
                pass
    def last_used(entry: Path) -> float:
        try:
            return entry.stat().st_mtime
        except OSError:
            return 0.0
    kept = sorted((e for e in entries if not e.name.startswith(".")), key=last_used, reverse=True)
    for entry in kept[keep:]:
        if entry.resolve() != Path(in_use).resolve():
            shutil.rmtree(entry, ignore_errors=True)


def interpreter_key() -> str:
    """The building Python, in the cache key: an FMU points at the environment that built it (its loader
    finds that environment's Python and packages), so two virtual environments never share one."""
    return hashlib.sha256(f"{sys.executable}\0{sys.version}".encode()).hexdigest()[:8]


def cached_fmu(name: str, fmi_version: str = "2.0") -> Path:
    """Path of the named FMU built from the current source, building it on first use."""
    spec = FMUS[name]
    # The kind of FMU is part of the key: installing a compiler later gives the loader FMU.
    kind = f"loader-{c_loader.sources_hash()[:8]}" \
        if c_loader.supported_platform() and find_compiler() else "plain"
    folder = cache_root() / f"{source_hash(spec, fmi_version)[:16]}-{kind}-{interpreter_key()}"
    path = folder / f"{spec.model_identifier}.fmu"
    if path.is_file():
        prune_cache(cache_root(), folder)
        return path
    folder.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".staging_", dir=folder))
    # the first use of these sources takes seconds: say what is happening (once per FMU and source version)
    print(f"asmc-cosim: building the {name} FMU (FMI {fmi_version}{', with its C loader' if kind != 'plain' else ''})"
          f" into {folder}", file=sys.stderr, flush=True)
    try:
        built = build_fmu(name, staging, fmi_version)
        os.replace(built, path)  # atomic: concurrent builders both end with a complete file
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    prune_cache(cache_root(), folder)
    return path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="Build the project's FMUs.")
    parser.add_argument("--out", required=True, help="folder for the .fmu files")
    parser.add_argument("names", nargs="*", default=list(FMUS), help=f"FMUs to build (default: {' '.join(FMUS)})")
    args = parser.parse_args(argv)
    for name, path in build_all(Path(args.out), args.names).items():
        print(f"{name}: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
