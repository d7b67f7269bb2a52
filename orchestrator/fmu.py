"""Loading FMUs and a thin, status-checked layer over fmpy's FMU2Slave.

- :func:`open_fmu` checks an archive before anything is instantiated: the
  file exists, is a zip, has a parseable modelDescription with co-simulation,
  and (after extraction) a resources folder.  pythonfmu binaries crash the
  process without one.
- :class:`Slave` wraps one instance.  Every FMI call goes through
  :meth:`Slave.call`, which checks the status and raises :class:`FmuError`
  naming the FMU, the call and the simulation time.  Log messages go to one
  process-wide logger: fmpy's logger proxy keeps a single static pointer, so
  per-instance callbacks would dangle.  The step loop uses the raw ctypes
  functions (:attr:`Slave.raw`) with preallocated arrays.
"""
from __future__ import annotations

import atexit
import ctypes
import hashlib
import importlib
import itertools
import platform
import re
import shutil
import sys
import tempfile
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional
from xml.parsers import expat

from fmpy import calloc, free, read_model_description
from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
from fmpy.logging import addLoggerProxy

from .errors import InputError
from .fmi import ERROR, FATAL, WARNING, Binding, binding_for, kind_name, status_name
from .fmi.model_exchange import IntegratorSettings, model_exchange_binding
from .stop_signals import deferred

#: Limits for every archive the master opens, FMU or SSP: total uncompressed size (a decompression-bomb
#: guard) and number of entries.
MAX_UNCOMPRESSED_BYTES = 2 * 1024 ** 3
MAX_ENTRIES = 20_000
#: Where an FMU lists the values a String parameter accepts, so that a master refuses any other before it
#: instantiates: (tool name, element).  FMI 2.0: ``VendorAnnotations/Tool[@name]/StringChoices``, FMI 3.0:
#: ``Annotations/Annotation[@type]/StringChoices``; inside, ``<Variable name="algorithm"><Choice value="smc"/>
#: ...</Variable>``.  Our FMUs write it (fmus/build.py, which must not import the master: the pair is
#: written there too, and tests/cli/test_string_choices_checked_before_instantiation.py
#: checks that the two agree); any FMU may.
STRING_CHOICES = ("org.asmc-cosim", "StringChoices")


class FmuLoadError(InputError):
    """An FMU archive that cannot be used (missing, not a zip, bad modelDescription, ...)."""


class FmuUnusableError(FmuLoadError):
    """A well-formed FMU this master cannot load here: no binary for this platform, a binary that is not a
    shared library, no instantiation token.  ``validate`` reports it as a problem found."""


class TerminatedByFmu(Exception):
    """An FMU requested the end of the simulation (FMI 2.0: doStep Discard with fmi2Terminated true;
    FMI 3.0: doStep's terminateSimulation); ``time`` [s] is its last successful time."""

    def __init__(self, component: str, time: float, pythonfmu: bool = False) -> None:
        why = ("its do_step returned False, which pythonfmu reports as a request to end the simulation" if pythonfmu
               else "the FMU requested the end of the simulation")
        super().__init__(f"terminated by FMU {component!r} at t = {time:.9g} s ({why})")
        self.component, self.time = component, time


class FmuError(RuntimeError):
    """An FMI call returned Discard, Error or Fatal (or an Error-status message was logged)."""

    def __init__(self, component: str, call: str, status: int, time: Optional[float], detail: str = "") -> None:
        when = "" if time is None else f" at t = {time:.9g} s"
        text = f"FMU {component!r}: {call} returned {status_name(status)}{when}"
        super().__init__(text + (f": {detail}" if detail else ""))
        self.component, self.call, self.status, self.time, self.detail = component, call, status, time, detail


# --- one logger for the whole process -------------------------------------------------------
_LOG_SINKS: dict[int, Callable[[int, str, str], None]] = {}
PENDING_ERRORS: set[int] = set()  # environments with an Error-status message not yet raised
PENDING_WARNINGS: list = []       # (instance name, Message) of Warning-status messages not yet reported


def errors_logged() -> bool:
    """True when some instance logged an Error-status message that no call has raised yet (cheap)."""
    return bool(PENDING_ERRORS)
_environments = itertools.count(1)


def _dispatch(env, instance, status, category, message):
    sink = _LOG_SINKS.get(env or 0)
    text = message.decode("utf-8", "replace") if message else ""
    if sink is not None:
        sink(status, (category or b"").decode("utf-8", "replace"), text)


_LOGGER = fmi2CallbackLoggerTYPE(_dispatch)  # lives as long as the process


def logging_callbacks(sink: Callable[[int, str, str], None]) -> tuple[fmi2CallbackFunctions, int]:
    """FMI callbacks whose logger delivers (status, category, text) to ``sink``.

    Every instance in the process must use callbacks from here: fmpy's logger
    proxy (which formats the variadic message) keeps ONE static pointer to the
    Python logger, so per-instance loggers would overwrite each other and be
    freed while still installed.  Call :func:`release_callbacks` after
    fmi2FreeInstance.
    """
    environment = next(_environments)
    _LOG_SINKS[environment] = sink
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = _LOGGER
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    callbacks.componentEnvironment = environment
    addLoggerProxy(ctypes.byref(callbacks))
    return callbacks, environment


def release_callbacks(environment: int) -> None:
    _LOG_SINKS.pop(environment, None)
    PENDING_ERRORS.discard(environment)


#: What each kind of FMU binary means for the hosts that can load it (``info`` and ``validate`` say it).
BINARY_KINDS = {
    "loader": "pythonfmu behind the asmc-cosim C loader: loads in any FMI host (C, C++ or Python)",
    "plain-pythonfmu": "plain pythonfmu: loads only in a Python host (fmpy, ecospy, libcosimpy, this master)",
    "other": "not a pythonfmu FMU",
}
#: pythonfmu's own binary, shipped beside the loader (fmus/loader).
PYTHONFMU_BINARY = "libpythonfmu-export.so"


def binary_kind(names: list[str], model_identifier: str, generation_tool: str) -> str:
    """Which key of :data:`BINARY_KINDS` an archive with these entries is."""
    for folder in {n.rsplit("/", 1)[0] for n in names if n.startswith("binaries/") and n.count("/") == 2}:
        if f"{folder}/{PYTHONFMU_BINARY}" in names and f"{folder}/{model_identifier}.so" in names:
            return "loader"
    return "plain-pythonfmu" if generation_tool.startswith("PythonFMU") else "other"


@dataclass
class FmuArchive:
    """A checked FMU archive: its path, modelDescription, SHA-256 and kind of binary (:data:`BINARY_KINDS`)."""

    path: Path
    model_description: object
    sha256: str
    kind: str = "other"
    #: the interface the master runs: "co-simulation" (the FMU steps itself) or "model-exchange" (the master
    #: integrates it: :mod:`.fmi.model_exchange`)
    interface: str = "co-simulation"

    @property
    def model_identifier(self) -> str:
        return _interface_of(self.model_description, self.interface).modelIdentifier

    @property
    def model_exchange(self) -> bool:
        return self.interface == MODEL_EXCHANGE

    @property
    def interfaces(self) -> list[str]:
        """The interfaces the FMU has, of :data:`INTERFACES`."""
        return [i for i in INTERFACES if _interface_of(self.model_description, i) is not None]

    @property
    def fmi_version(self) -> str:
        return self.model_description.fmiVersion

    @property
    def variables(self) -> dict:
        """Variables by name; FMI 3.0 types read as the FMI 2.0 ones (Float64 -> Real, Int32 -> Integer)."""
        cached = self.__dict__.get("_variables")
        if cached is None:
            if self.fmi_version == "2.0":
                cached = {v.name: v for v in self.model_description.modelVariables}
            else:
                # an array's extents: fixed in its Dimension, or a structural parameter's start value (the
                # master does not change structural parameters)
                extents = {v.valueReference: v.start for v in self.model_description.modelVariables
                           if v.causality == "structuralParameter"}
                cached = {v.name: Fmi3Variable(v, extents) for v in self.model_description.modelVariables
                          if v.causality != "independent"}
            self.__dict__["_variables"] = cached
        return cached


    @property
    def string_choices(self) -> dict[str, tuple[str, ...]]:
        """The values each String variable accepts, where the modelDescription lists them
        (:data:`STRING_CHOICES`); empty for most FMUs."""
        cached = self.__dict__.get("_choices")
        if cached is None:
            cached = self.__dict__["_choices"] = _string_choices(self.path)
        return cached


def _string_choices(path: Path) -> dict[str, tuple[str, ...]]:
    from xml.etree import ElementTree as ET
    try:
        with zipfile.ZipFile(path) as archive:
            root = ET.fromstring(archive.read("modelDescription.xml"))  # checked for a DTD at open_fmu
    except (OSError, KeyError, zipfile.BadZipFile, ET.ParseError):
        return {}
    tool, tag = STRING_CHOICES
    tables = root.findall(f"VendorAnnotations/Tool[@name='{tool}']/{tag}") + \
        root.findall(f"Annotations/Annotation[@type='{tool}']/{tag}")
    return {entry.get("name"): tuple(c.get("value") for c in entry.findall("Choice") if c.get("value") is not None)
            for table in tables for entry in table.findall("Variable") if entry.get("name")}


class Fmi3Variable:
    """An FMI 3.0 variable of fmpy's modelDescription, with ``type`` its kind (:func:`.fmi.kind_name`:
    Float64 reads as Real, Int32 as Integer, Enumeration as "Enumeration (Int64)"), or "<type> array" for
    an array; ``fmi3_type`` keeps the modelDescription's name.  An array's ``element_type`` is the kind of
    its elements and ``shape`` its extents (None when an extent cannot be read); a scalar's shape is ()."""

    def __init__(self, variable, extents: Optional[dict] = None) -> None:
        self._variable = variable
        self.type = self.element_type = kind_name(variable.type, fmi3=True)
        self.shape: Optional[tuple[int, ...]] = ()
        if getattr(variable, "dimensions", None):
            self.type = f"{variable.type} array"
            self.shape = _shape(variable.dimensions, extents or {})
        self.fmi3_type = variable.type

    def __getattr__(self, name: str):
        return getattr(self._variable, name)


def _shape(dimensions, extents: dict) -> Optional[tuple[int, ...]]:
    """The extents of an array's Dimension elements: each a start, or the start of the structural parameter
    it references; None when one is neither a positive whole number."""
    shape = []
    for d in dimensions:
        text = d.start if d.start is not None else extents.get(d.valueReference)
        try:
            extent = int(str(text))
        except ValueError:
            return None
        if extent < 1:
            return None
        shape.append(extent)
    return tuple(shape)


def check_archive_entries(path: Path, archive: zipfile.ZipFile, error: type = None) -> None:
    """Every archive, FMU or SSP, gets the same checks: no entry that would land outside the extraction
    folder, no link, at most :data:`MAX_ENTRIES` entries and :data:`MAX_UNCOMPRESSED_BYTES` bytes.
    Raises ``error`` (default :class:`FmuLoadError`) naming the archive and the entry."""
    error = error or FmuLoadError
    infos = archive.infolist()
    if len(infos) > MAX_ENTRIES:
        raise error(f"{path}: refused archive: {len(infos)} entries (at most {MAX_ENTRIES})")
    total = 0
    for info in infos:
        name = info.filename
        if name.startswith(("/", "\\")) or ".." in name.replace("\\", "/").split("/") or ":" in name.split("/")[0]:
            raise error(f"{path}: refused archive entry {name!r}: absolute or outside the extraction folder")
        if (info.external_attr >> 16) & 0o170000 == 0o120000:
            raise error(f"{path}: refused archive entry {name!r}: a symbolic link")
        total += info.file_size
        if total > MAX_UNCOMPRESSED_BYTES:
            raise error(f"{path}: refused archive: more than {MAX_UNCOMPRESSED_BYTES} bytes uncompressed "
                        f"(at entry {name!r})")


class _DtdFound(Exception):
    pass


def declares_dtd(xml: bytes) -> bool:
    """True when an XML document declares a DOCTYPE or an entity, in whatever encoding it is written.

    Expat reads the document (honouring its BOM and encoding declaration) and
    stops at the first declaration; a byte search would miss a UTF-16 file.
    A document expat cannot read is left to the real parser to report.
    """
    parser = expat.ParserCreate()

    def found(*args) -> None:
        raise _DtdFound

    parser.StartDoctypeDeclHandler = found
    parser.EntityDeclHandler = found
    try:
        parser.Parse(xml, True)
    except _DtdFound:
        return True
    except expat.ExpatError:
        return False
    return False


#: Where FMI 2.0 and 3.0 put the binary for this machine (Linux on x86-64; elsewhere the check is skipped).
BINARY_FOLDERS = {"2.0": "binaries/linux64", "3.0": "binaries/x86_64-linux"}


def _check_binary(path: Path, names: list[str], fmi_version: str, model_identifier: str) -> None:
    """The shared library the master will load: present, named after the modelIdentifier, an ELF file."""
    if sys.platform != "linux" or platform.machine() not in ("x86_64", "AMD64"):
        return
    expected = f"{BINARY_FOLDERS[fmi_version]}/{model_identifier}.so"
    if expected not in names:
        present = sorted(n for n in names if n.startswith("binaries/") and not n.endswith("/"))
        raise FmuUnusableError(f"{path}: no binary for this platform: {expected} is missing "
                           f"(the archive has {', '.join(present) if present else 'no binaries'}); "
                           "a wrong modelIdentifier or an FMU built for another platform")
    with zipfile.ZipFile(path) as archive:
        size = archive.getinfo(expected).file_size
        with archive.open(expected) as binary:
            header = binary.read(64)
    problem = elf_problem(header, size)
    if problem:
        raise FmuUnusableError(f"{path}: {expected} is not a loadable shared library for this machine: {problem}")


#: What a shared library for Linux on x86-64 says in its ELF header: 64-bit, little-endian, version 1, a
#: shared object (ET_DYN) for the x86-64 machine (EM_X86_64 = 62).
_ELF_CLASS64, _ELF_LITTLE, _ET_DYN, _EM_X86_64 = 2, 1, 3, 62


def elf_problem(header: bytes, size: int) -> str:
    """Why an ELF header (the file's first 64 bytes, of ``size`` bytes in all) is not a loadable x86-64
    shared library's, or "": a binary cut short or made of garbage behind a magic number is refused before
    a host's dlopen meets it."""
    import struct
    if header[:4] != b"\x7fELF":
        return "no ELF header"
    if len(header) < 64:
        return f"the file is {size} bytes, shorter than an ELF header"
    if header[4] != _ELF_CLASS64 or header[5] != _ELF_LITTLE or header[6] != 1:
        return "not a 64-bit little-endian ELF file"
    e_type, e_machine = struct.unpack_from("<HH", header, 16)
    if e_type != _ET_DYN:
        return f"ELF type {e_type}, not a shared object (3)"
    if e_machine != _EM_X86_64:
        return f"built for ELF machine {e_machine}, not x86-64 (62)"
    phoff, = struct.unpack_from("<Q", header, 32)
    phentsize, phnum = struct.unpack_from("<HH", header, 54)
    if phnum == 0 or phentsize < 56 or phoff + phnum * phentsize > size:
        return "its program headers are missing or lie outside the file (a damaged or cut binary)"
    return ""


#: The interfaces an FMU can be run through (``[components.NAME] interface``).
CO_SIMULATION, MODEL_EXCHANGE = "co-simulation", "model-exchange"
INTERFACES = (CO_SIMULATION, MODEL_EXCHANGE)


def _interface_of(md, interface: str):
    """The modelDescription's element of ``interface`` (None when the FMU lacks it)."""
    return md.modelExchange if interface == MODEL_EXCHANGE else md.coSimulation


def open_fmu(path: Path | str, interface: Optional[str] = CO_SIMULATION) -> FmuArchive:
    """Check an FMU archive and read its modelDescription for ``interface`` (:data:`INTERFACES`; None: the
    co-simulation interface where the FMU has one, else Model Exchange); raise FmuLoadError naming path and
    reason.
    Variables of a type the master does not exchange are no reason to refuse the FMU: they are left out of
    the results (:func:`~.scenario.unrecordable_outputs`), and naming one in a connection, ``--set``,
    ``record`` or an input file is refused there."""
    path = Path(path)
    if not path.exists():
        raise FmuLoadError(f"FMU not found: {path}")
    if not path.is_file():
        raise FmuLoadError(f"FMU path is not a file: {path}")
    if not zipfile.is_zipfile(path):
        raise FmuLoadError(f"not an FMU (not a zip archive): {path}")
    try:
        with zipfile.ZipFile(path) as archive:
            bad = archive.testzip()
            if bad is not None:
                raise FmuLoadError(f"corrupt FMU archive {path}: entry {bad!r} fails its CRC check")
            names = archive.namelist()
            check_archive_entries(path, archive)
            if "modelDescription.xml" not in names:
                raise FmuLoadError(f"not an FMU: {path} has no modelDescription.xml")
            has_resources = any(n.startswith("resources/") for n in names)
            xml = archive.read("modelDescription.xml")
            if declares_dtd(xml):
                # fmpy parses with lxml, which resolves entities: refuse before it sees the file.
                raise FmuLoadError(f"{path}: modelDescription.xml declares a DOCTYPE or entities; refused")
    except (zipfile.BadZipFile, zlib.error, EOFError) as err:  # a damaged deflate stream raises zlib's own error
        raise FmuLoadError(f"corrupt FMU archive {path}: {err}") from None
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as err:
        raise FmuLoadError(f"cannot read the modelDescription of {path}: {err}") from None
    if md.fmiVersion not in ("2.0", "3.0"):
        raise FmuLoadError(f"{path}: FMI {md.fmiVersion} is not supported by this master (FMI 2.0 and 3.0)")
    if interface is None:
        interface = MODEL_EXCHANGE if md.coSimulation is None and md.modelExchange is not None else CO_SIMULATION
    if interface not in INTERFACES:
        raise FmuLoadError(f"{path}: unknown interface {interface!r} (one of {', '.join(INTERFACES)})")
    if _interface_of(md, interface) is None:
        raise FmuLoadError(f"{path}: {_missing_interface(md, interface)}")
    token = md.guid if md.fmiVersion == "2.0" else getattr(md, "instantiationToken", None)
    if not token:
        raise FmuUnusableError(f"{path}: the modelDescription has no "
                               f"{'guid' if md.fmiVersion == '2.0' else 'instantiationToken'}")
    identifier = _interface_of(md, interface).modelIdentifier
    _check_binary(path, names, md.fmiVersion, identifier)
    if (md.generationTool or "").startswith("PythonFMU") and not has_resources:
        # pythonfmu's binary dereferences NULL without it (docs/fmi.md): refuse before instantiating.
        raise FmuLoadError(f"{path}: a pythonfmu FMU needs its resources folder, which is missing")
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    kind = binary_kind(names, identifier, md.generationTool or "")
    return FmuArchive(path, md, digest, kind, interface)


def _missing_interface(md, interface: str) -> str:
    """Why an FMU cannot run through ``interface``, and what it has instead."""
    if interface == MODEL_EXCHANGE:
        return ("the FMU has no Model Exchange interface"
                + (" (it has co-simulation: leave out interface = \"model-exchange\")" if md.coSimulation else ""))
    if md.modelExchange is not None:
        return ("the FMU has no co-simulation interface, only Model Exchange: give its component "
                "interface = \"model-exchange\", and the master integrates it")
    if getattr(md, "scheduledExecution", None) is not None:
        return "the FMU has no co-simulation interface (only ScheduledExecution, which asmc-cosim does not run)"
    return "the FMU has no co-simulation interface"


_EXIT_GUARDED: set[str] = set()  # binaries whose exit-time double release is already defused


def guard_pythonfmu_exit(library: ctypes.CDLL) -> None:
    """Defuse pythonfmu's exit-time heap corruption in this process, for a plain pythonfmu binary.

    pythonfmu 0.7.0 (and pythonfmu3 0.3.4) keep their interpreter state in a namespace-scope
    ``std::shared_ptr``: at exit the C++ runtime destroys it, then the library's destructor assigns
    to the destroyed pointer and releases the freed block again (``corrupted double-linked list``
    at random).  Our loader FMUs prevent this themselves (``fmus/loader/loader.c``); for plain
    pythonfmu binaries, ours built without a compiler or anyone else's, the master empties the
    pointer through the exported ``finalizePythonInterpreter`` at interpreter exit, before the C++
    exit handlers run.  In a Python process this never finalises Python, and instances still
    alive keep their own reference.  Binaries that do not export the function are left alone.
    """
    if library._name in _EXIT_GUARDED or not hasattr(library, "finalizePythonInterpreter"):
        return
    _EXIT_GUARDED.add(library._name)
    pinned = ctypes.CDLL(library._name)  # a reference of our own: mapped until exit whatever fmpy frees
    atexit.register(pinned.finalizePythonInterpreter)


#: fmpy's classes of an instance, (FMI 2.0, FMI 3.0), for co-simulation (False) and Model Exchange (True).
_INSTANCE_CLASSES = {False: ("fmi2.FMU2Slave", "fmi3.FMU3Slave"), True: ("fmi2.FMU2Model", "fmi3.FMU3Model")}


def _fmpy_class(name: str):
    module, _, cls = name.partition(".")
    return getattr(importlib.import_module(f"fmpy.{module}"), cls)


@dataclass
class Message:
    status: int
    category: str
    text: str


class Slave:
    """One FMU instance, extracted into its own temporary folder."""

    def __init__(self, archive: FmuArchive, instance_name: str, folder_root: Optional[str] = None,
                 integrator: Optional[IntegratorSettings] = None) -> None:
        """``integrator``: how the master integrates a Model Exchange FMU (default :class:`IntegratorSettings`)."""
        self.archive = archive
        self.integrator = integrator or IntegratorSettings()
        self.name = instance_name
        self.messages: list[Message] = []
        self.error_logged: Optional[Message] = None
        self._instantiated = False
        self._dead = False  # after Fatal: no further call
        self.terminate_allowed = True  # False after Error (FMI: no fmi2Terminate then)
        self.terminated = False
        safe = re.sub(r"[^A-Za-z0-9_-]", "_", instance_name)[:40]  # any instance name (API users) gives a safe prefix
        self._folder = tempfile.mkdtemp(prefix=f"asmc_{safe}_", dir=folder_root)
        try:
            with zipfile.ZipFile(archive.path) as z:
                z.extractall(self._folder)
            md = archive.model_description
            self.fmi3 = md.fmiVersion == "3.0"
            kinds = _INSTANCE_CLASSES[archive.model_exchange]
            if self.fmi3:
                from fmpy.fmi3 import fmi3LogMessageCallback
                self._environment = next(_environments)
                # FMI 3.0 logging is not variadic: a per-instance callback is safe (no shared proxy).
                self._log_callback = fmi3LogMessageCallback(
                    lambda env, status, category, message: self._on_message(
                        status, (category or b"").decode("utf-8", "replace"),
                        message.decode("utf-8", "replace") if message else ""))
                self.fmu = _fmpy_class(kinds[1])(guid=md.guid, unzipDirectory=self._folder,
                                                 modelIdentifier=archive.model_identifier, instanceName=instance_name)
            else:
                self._callbacks, self._environment = logging_callbacks(self._on_message)
                self.fmu = _fmpy_class(kinds[0])(guid=md.guid, unzipDirectory=self._folder,
                                                 modelIdentifier=archive.model_identifier, instanceName=instance_name)
        except AttributeError as missing:  # fmpy binds every FMI function of the version when it loads the binary
            self._remove_folder()
            symbol = str(missing).rpartition("undefined symbol: ")[2] or str(missing)
            raise FmuUnusableError(f"{archive.path}: its binary does not export {symbol}, a function every FMI "
                                   f"{archive.fmi_version} FMU must provide") from None
        except Exception:
            self._remove_folder()
            raise
        self.variables = archive.variables
        self.vr = {name: v.valueReference for name, v in self.variables.items()}
        self._state = ctypes.c_void_p()  # the FMUstate step control saves and restores (made at the first save)

    @property
    def can_roll_back(self) -> bool:
        """Whether the FMU declares canGetAndSetFMUstate (FMI 3.0: canGetAndSetFMUState)."""
        return bool(self.archive.model_description.coSimulation.canGetAndSetFMUstate)

    def save_state(self) -> None:
        """The FMU's state now, kept for :meth:`restore_state` (one state per instance, overwritten)."""
        self.call("get_state", self._state)

    def restore_state(self) -> None:
        self.call("set_state", self._state)

    # --- messages ----------------------------------------------------------------------
    def _on_message(self, status: int, category: str, text: str) -> None:
        message = Message(status, category, text)
        self.messages.append(message)
        if status >= ERROR and self.error_logged is None:
            self.error_logged = message
            PENDING_ERRORS.add(self._environment)
        elif status == WARNING:
            PENDING_WARNINGS.append((self.name, message))  # an FMU may warn by logging while returning OK

    def take_logged_error(self) -> Optional[Message]:
        """The first Error-status message not yet raised (and forget it)."""
        message, self.error_logged = self.error_logged, None
        PENDING_ERRORS.discard(getattr(self, "_environment", -1))
        return message

    def _raise_logged_error(self, call: str) -> None:
        message = self.take_logged_error()
        raise FmuError(self.name, call, message.status, None, message.text)

    # --- calls -------------------------------------------------------------------------
    def call(self, what: str, *args):
        """``what`` of the instance's :class:`~.fmi.Binding` ("setup_experiment", "enter_initialization_mode",
        "exit_initialization_mode", "set", "terminate", "reset"); raise FmuError on Discard, Error or Fatal
        or an Error-status log line.  FMI 3.0 has no setupExperiment: its times are kept for
        fmi3EnterInitializationMode."""
        name = self._call_name(what, *args)
        if self._dead:
            raise FmuError(self.name, name, FATAL, None, "the FMU returned Fatal before; it is not called again")
        if what == "setup_experiment":
            self._experiment = args
        elif what == "enter_initialization_mode":
            args = getattr(self, "_experiment", (0.0, None))
        status = getattr(self.raw, what)(*args)
        if status > WARNING:
            if status >= FATAL:
                self._dead = True
            logged = self.take_logged_error()
            raise FmuError(self.name, name, status, None, logged.text if logged else "")
        if self.error_logged is not None:
            self._raise_logged_error(name)
        if what in ("terminate", "reset"):
            self.terminated = what == "terminate"  # fmi2Terminate twice is an error: free() must know
        return status

    def _call_name(self, what: str, *args) -> str:
        """The FMI function ``what`` makes, for messages (fmi2SetReal, fmi3EnterInitializationMode, ...)."""
        if what == "set":
            return self.raw.value_function_name("Set", args[0])
        return self.raw.function_name(what)

    def instantiate(self, logging_on: bool = True) -> None:
        """fmpy instantiates (it builds the callbacks and the resource location); every call after this goes
        through :attr:`raw`, the instance's :class:`~.fmi.Binding`."""
        try:
            if self.fmi3:
                self.fmu.instantiate(loggingOn=logging_on, logMessage=self._log_callback)
            else:
                self.fmu.instantiate(loggingOn=logging_on, callbacks=self._callbacks)
        except Exception:
            detail = "; ".join(m.text for m in self.messages if m.status >= ERROR)
            call = ("fmi3InstantiateModelExchange" if self.archive.model_exchange else
                    "fmi3InstantiateCoSimulation") if self.fmi3 else "fmi2Instantiate"
            raise FmuError(self.name, call, ERROR, None, detail or "the FMU returned NULL") from None
        self._instantiated = True
        guard_pythonfmu_exit(self.fmu.dll)
        if self.archive.model_exchange:
            self.raw: Binding = model_exchange_binding(self.fmu, self.archive.model_description, self.integrator)
            self.raw.report = lambda text: self._on_message(ERROR, "asmc-cosim", text)
        else:
            self.raw = binding_for(self.archive.fmi_version, self.fmu.dll, self.fmu.component)

    def free(self, terminate: bool) -> None:
        """Terminate (if asked and allowed) and free the instance; never raises; removes the folder.
        Never stops half-way: a stop signal received meanwhile takes effect after it."""
        with deferred():
            self._free(terminate)

    def _free(self, terminate: bool) -> None:
        try:
            if self._instantiated and not self._dead:
                if terminate and self.terminate_allowed and not self.terminated:
                    try:
                        self.raw.terminate()
                    except Exception:
                        pass
                if self._state.value:
                    self.raw.free_state(self._state)
                self.raw.free_instance()  # the library stays loaded (pythonfmu)
        finally:
            self._instantiated = False
            release_callbacks(getattr(self, "_environment", -1))
            self._remove_folder()

    def _remove_folder(self) -> None:
        shutil.rmtree(self._folder, ignore_errors=True)

    def mark_dead(self) -> None:
        self._dead = True
