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
import itertools
import math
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
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
from fmpy.logging import addLoggerProxy

from .errors import InputError
from .stop_signals import deferred

#: Limits for every archive the master opens, FMU or SSP: total uncompressed size (a decompression-bomb
#: guard) and number of entries.
MAX_UNCOMPRESSED_BYTES = 2 * 1024 ** 3
MAX_ENTRIES = 20_000
STATUS_NAMES = {0: "OK", 1: "Warning", 2: "Discard", 3: "Error", 4: "Fatal", 5: "Pending"}
OK, WARNING, DISCARD, ERROR, FATAL = range(5)
#: What an FMI 3.0 doStep's wrapper returns for an OK step whose terminateSimulation output is true
#: (FMI 2.0 says the same with Discard and fmi2Terminated); not an FMI status.
TERMINATION_REQUESTED = -1
_FMI2_LAST_SUCCESSFUL_TIME, _FMI2_TERMINATED = 2, 3  # fmi2StatusKind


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
        text = f"FMU {component!r}: {call} returned {STATUS_NAMES.get(status, status)}{when}"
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

    @property
    def model_identifier(self) -> str:
        return self.model_description.coSimulation.modelIdentifier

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
                cached = {v.name: Fmi3Variable(v) for v in self.model_description.modelVariables
                          if v.causality != "independent"}
            self.__dict__["_variables"] = cached
        return cached


#: FMI 3.0 types and the FMI 2.0 type the master handles them as.
FMI3_TYPES = {"Float64": "Real", "Int32": "Integer", "Boolean": "Boolean", "String": "String"}


class Fmi3Variable:
    """An FMI 3.0 variable of fmpy's modelDescription, with ``type`` as its FMI 2.0 counterpart."""

    def __init__(self, variable) -> None:
        self._variable = variable
        # An FMI 3.0 Enumeration is an Int64, not the FMI 2.0 Integer the master moves: named apart; so is an
        # array, whose calls move all its elements (the master moves scalars)
        self.type = FMI3_TYPES.get(variable.type, "Enumeration (Int64)" if variable.type == "Enumeration"
                                   else variable.type)
        if getattr(variable, "dimensions", None):
            self.type = f"{variable.type} array"
        self.fmi3_type = variable.type

    def __getattr__(self, name: str):
        return getattr(self._variable, name)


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
        with archive.open(expected) as binary:
            magic = binary.read(4)
    if magic != b"\x7fELF":
        raise FmuUnusableError(f"{path}: {expected} is not a loadable shared library (no ELF header)")


def open_fmu(path: Path | str) -> FmuArchive:
    """Check an FMU archive and read its modelDescription; raise FmuLoadError naming path and reason.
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
    if md.coSimulation is None:
        others = [kind for kind, interface in (("Model Exchange", md.modelExchange),
                                               ("ScheduledExecution", getattr(md, "scheduledExecution", None)))
                  if interface is not None]
        raise FmuLoadError(f"{path}: the FMU has no co-simulation interface"
                           + (f" (only {' and '.join(others)}, which this master does not run)" if others else ""))
    token = md.guid if md.fmiVersion == "2.0" else getattr(md, "instantiationToken", None)
    if not token:
        raise FmuUnusableError(f"{path}: the modelDescription has no "
                               f"{'guid' if md.fmiVersion == '2.0' else 'instantiationToken'}")
    _check_binary(path, names, md.fmiVersion, md.coSimulation.modelIdentifier)
    if (md.generationTool or "").startswith("PythonFMU") and not has_resources:
        # pythonfmu's binary dereferences NULL without it (docs/fmi.md): refuse before instantiating.
        raise FmuLoadError(f"{path}: a pythonfmu FMU needs its resources folder, which is missing")
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    kind = binary_kind(names, md.coSimulation.modelIdentifier, md.generationTool or "")
    return FmuArchive(path, md, digest, kind)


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


@dataclass
class Message:
    status: int
    category: str
    text: str


class Slave:
    """One FMU instance, extracted into its own temporary folder."""

    def __init__(self, archive: FmuArchive, instance_name: str, folder_root: Optional[str] = None) -> None:
        self.archive = archive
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
            if self.fmi3:
                from fmpy.fmi3 import FMU3Slave, fmi3LogMessageCallback
                self._environment = next(_environments)
                # FMI 3.0 logging is not variadic: a per-instance callback is safe (no shared proxy).
                self._log_callback = fmi3LogMessageCallback(
                    lambda env, status, category, message: self._on_message(
                        status, (category or b"").decode("utf-8", "replace"),
                        message.decode("utf-8", "replace") if message else ""))
                self.fmu = FMU3Slave(guid=md.guid, unzipDirectory=self._folder,
                                     modelIdentifier=md.coSimulation.modelIdentifier, instanceName=instance_name)
            else:
                self._callbacks, self._environment = logging_callbacks(self._on_message)
                self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=self._folder,
                                     modelIdentifier=md.coSimulation.modelIdentifier, instanceName=instance_name)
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
    def call(self, method: str, *args, **kwargs):
        """Call an FMU2Slave method (FMI 2.0 names, mapped for FMI 3.0); raise FmuError on Discard/Error/Fatal
        or an Error-status log line."""
        if self._dead:
            raise FmuError(self.name, method, FATAL, None, "the FMU returned Fatal before; it is not called again")
        if self.fmi3:
            if method == "setupExperiment":  # FMI 3.0 passes the times to fmi3EnterInitializationMode
                self._experiment = kwargs
                return None
            if method == "enterInitializationMode":
                kwargs = dict(getattr(self, "_experiment", {}))
            method = _FMI3_METHODS.get(method, method)
        try:
            result = getattr(self.fmu, method)(*args, **kwargs)
        except FMICallException as exc:
            if exc.status >= FATAL:
                self._dead = True
            logged = self.take_logged_error()
            detail = logged.text if logged else ""
            raise FmuError(self.name, self._call_name(method), exc.status, None, detail) from None
        if self.error_logged is not None:
            self._raise_logged_error(self._call_name(method))
        if method in ("terminate", "reset"):
            self.terminated = method == "terminate"  # fmi2Terminate twice is an error: free() must know
        return result

    def _call_name(self, method: str) -> str:
        return f"{'fmi3' if self.fmi3 else 'fmi2'}{method[0].upper()}{method[1:]}"

    def instantiate(self, logging_on: bool = True) -> None:
        try:
            if self.fmi3:
                self.fmu.instantiate(loggingOn=logging_on, logMessage=self._log_callback)
            else:
                self.fmu.instantiate(loggingOn=logging_on, callbacks=self._callbacks)
        except Exception:
            detail = "; ".join(m.text for m in self.messages if m.status >= ERROR)
            raise FmuError(self.name, "fmi2Instantiate", ERROR, None, detail or "the FMU returned NULL") from None
        self._instantiated = True
        guard_pythonfmu_exit(self.fmu.dll)
        self.raw = RawCalls3(self.fmu) if self.fmi3 else RawCalls(self.fmu)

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
                        self.fmu.terminate()
                    except Exception:
                        pass
                if self.fmi3:
                    self.fmu.fmi3FreeInstance(self.fmu.component)
                else:
                    self.fmu.fmi2FreeInstance(self.fmu.component)  # the library stays loaded (pythonfmu)
        finally:
            self._instantiated = False
            release_callbacks(getattr(self, "_environment", -1))
            self._remove_folder()

    def _remove_folder(self) -> None:
        shutil.rmtree(self._folder, ignore_errors=True)

    def mark_dead(self) -> None:
        self._dead = True


#: A C function returning int whose arguments are passed as the ctypes objects given (no conversion)
_PLAIN_INT_FUNCTION = ctypes.CFUNCTYPE(ctypes.c_int)


class RawCalls:
    """The raw ctypes FMI functions of an instance, for the step loop (no per-call wrapper)."""

    def __init__(self, fmu: FMU2Slave) -> None:
        self.component = fmu.component
        dll = fmu.dll
        self.do_step = dll.fmi2DoStep
        self.do_step.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int]
        self.do_step.restype = ctypes.c_int
        self.get_real = dll.fmi2GetReal
        self.set_real = dll.fmi2SetReal
        self.get_integer = dll.fmi2GetInteger
        self.set_integer = dll.fmi2SetInteger
        self.get_boolean = dll.fmi2GetBoolean
        self.set_boolean = dll.fmi2SetBoolean
        for f in (self.get_real, self.set_real, self.get_integer, self.set_integer, self.get_boolean,
                  self.set_boolean):
            f.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p]
            f.restype = ctypes.c_int
        self._dll = dll

    def loop_function(self, name: str):
        """The function ``name`` ("do_step", "get_real", ...) for the step loop, which passes ctypes objects
        only (c_void_p, c_double, the value-reference array, c_size_t, c_int): the same C function without
        argument types, so nothing is converted (measured with callgrind: a quarter fewer instructions
        per call)."""
        return _PLAIN_INT_FUNCTION(self.c_function(name))

    def c_function(self, name: str) -> Optional[int]:
        """The address of the FMI function behind ``name``, for the compiled step loop (orchestrator/step_loop.c)."""
        return ctypes.cast(getattr(self, name), ctypes.c_void_p).value

    def termination(self) -> Optional[float]:
        """After a Discard from doStep: the FMU's last successful time [s] when it asks to end the
        simulation (fmi2Terminated), else None (a status query that fails counts as no)."""
        terminated, last = ctypes.c_int(0), ctypes.c_double(math.nan)
        query = self._dll.fmi2GetBooleanStatus
        query.argtypes, query.restype = [ctypes.c_void_p, ctypes.c_int, ctypes.c_void_p], ctypes.c_int
        if query(self.component, _FMI2_TERMINATED, ctypes.byref(terminated)) != OK or not terminated.value:
            return None
        real = self._dll.fmi2GetRealStatus
        real.argtypes, real.restype = [ctypes.c_void_p, ctypes.c_int, ctypes.c_void_p], ctypes.c_int
        if real(self.component, _FMI2_LAST_SUCCESSFUL_TIME, ctypes.byref(last)) != OK or not math.isfinite(last.value):
            return None
        return last.value


def version_call_name(name: str, fmi3: bool) -> str:
    """An FMI 2.0 function name as an instance of the FMU's version calls it (fmi2SetReal: fmi3SetFloat64)."""
    if not fmi3 or not name.startswith("fmi2"):
        return name
    rest = name[4:]
    if rest[:3] in ("Get", "Set"):
        rest = rest[:3] + {"Real": "Float64", "Integer": "Int32"}.get(rest[3:], rest[3:])
    return "fmi3" + rest


_FMI3_METHODS = {"setReal": "setFloat64", "getReal": "getFloat64", "setInteger": "setInt32",
                 "getInteger": "getInt32"}


class RawCalls3:
    """The FMI 3.0 functions behind the same call signatures as :class:`RawCalls` (the loops use both).

    fmi3GetFloat64 takes the value count twice and fmi3DoStep returns four
    more values; small wrappers adapt them.  fmi3Boolean is one byte, so
    Boolean values go through a C bool buffer.
    """

    def __init__(self, fmu) -> None:
        self.component = fmu.component
        dll = fmu.dll
        do_step = dll.fmi3DoStep
        do_step.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_bool] + [ctypes.c_void_p] * 4
        do_step.restype = ctypes.c_int
        # The FMU writes these four outputs at every doStep: they must live as long as the instance.
        self._step_outputs = outputs = (ctypes.c_bool(), ctypes.c_bool(), ctypes.c_bool(), ctypes.c_double())
        refs = tuple(ctypes.addressof(x) for x in outputs)

        def step(c, t, h, flag):
            status = do_step(c, t, h, True, *refs)
            return TERMINATION_REQUESTED if status == OK and outputs[1].value else status
        self.do_step = step
        typed = {}
        for name in ("fmi3GetFloat64", "fmi3SetFloat64", "fmi3GetInt32", "fmi3SetInt32", "fmi3GetBoolean",
                     "fmi3SetBoolean"):
            f = getattr(dll, name)
            f.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p, ctypes.c_size_t]
            f.restype = ctypes.c_int
            typed[name] = f
        self.get_real = lambda c, v, n, a, f=typed["fmi3GetFloat64"]: f(c, v, n, a, n)
        self.set_real = lambda c, v, n, a, f=typed["fmi3SetFloat64"]: f(c, v, n, a, n)
        self.get_integer = lambda c, v, n, a, f=typed["fmi3GetInt32"]: f(c, v, n, a, n)
        self.set_integer = lambda c, v, n, a, f=typed["fmi3SetInt32"]: f(c, v, n, a, n)
        self.get_boolean = lambda c, v, n, a: self._booleans(typed["fmi3GetBoolean"], c, v, n, a, read=True)
        self.set_boolean = lambda c, v, n, a: self._booleans(typed["fmi3SetBoolean"], c, v, n, a, read=False)

    def loop_function(self, name: str):
        """The function ``name`` for the step loop (:meth:`RawCalls.loop_function`): the adapters above,
        whose argument types take the loop's ctypes objects as they are."""
        return getattr(self, name)

    def c_function(self, name: str) -> Optional[int]:
        """None: these calls are Python adapters, which the compiled step loop cannot make."""
        return None

    def termination(self) -> Optional[float]:
        """After doStep: lastSuccessfulTime [s] when its terminateSimulation output is true, else None."""
        _, terminate, _, last = self._step_outputs
        return last.value if terminate.value and math.isfinite(last.value) else None

    @staticmethod
    def _booleans(f, component, vrs, n, address, read: bool) -> int:
        count = n.value if isinstance(n, ctypes.c_size_t) else int(n)
        if isinstance(address, ctypes.Array):
            ints = address
        else:
            ints = (ctypes.c_int * count).from_address(address.value if isinstance(address, ctypes.c_void_p)
                                                       else int(address))
        flags = (ctypes.c_bool * count)(*([] if read else [bool(x) for x in ints]))
        status = f(component, vrs, count, flags, count)
        if read:
            for i in range(count):
                ints[i] = int(flags[i])
        return status
