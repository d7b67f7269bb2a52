"""One home for the project's native code: find, build, hash-check and load a compiled C library.

Four C sources have compiled twins of Python code: the model's WNN step (``model/wnn_kernel.c``) and plant
step and sliding surface (``model/robot_kernel.c``), used by the FMUs and the direct simulator, and the
master's step loop (``orchestrator/step_loop.c``).  One :class:`NativeCode` per source finds the library a
process uses, once; the first that applies wins:

1. ``<ENV>=<fallback>`` in the environment (``ASMC_COSIM_WNN_KERNEL=numpy``, ``ASMC_COSIM_ROBOT_KERNEL=python``,
   ``ASMC_COSIM_STEP_LOOP=python``): none; the Python code runs (to compare the two, or to rule the library
   out).  Unset, empty or ``auto``: the steps below.  Any other value is taken as the fallback, with a
   warning on stderr (once per process and copy of this module), and :meth:`NativeCode.reason` names it.
2. ``lib<stem>-<hash>.so`` in the code's ``carried`` folder: the one an FMU carries in its resources
   (``fmus/build.py`` compiles it when it builds the FMU), loaded as the code's module is imported.
3. In the installed package only (``asmc_cosim.fmus.native``, not a copy bundled into an FMU): the library
   compiled from the source into the user's cache (:func:`cached_library`), once per source, compiler and
   platform.  Nothing is ever compiled inside an FMU: its host may have no compiler, and must not be made
   to run one.

Where none applies or the library does not load, the Python code runs, with the same results (each C
source says how it keeps them bit-identical).  Every library's name carries the hash of its bytes, checked
before it is loaded (:func:`check_hash`): a file cut short would kill the process that loads it (SIGBUS).

Building: the compiler (:func:`find_compiler`: ``$CC`` where it is set, else ``cc`` or ``gcc``; the FMU
loader's too) runs through :func:`run_build_tool`, as every build tool of the project does, so that an
interrupted build leaves nothing in $TMPDIR; the flags keep IEEE arithmetic as numpy does it (no fused
multiply-add, no fast-math).  Nothing here is specific to the robot: the master's core uses it for its
step loop, and it is bundled into every FMU with the model (its building half imports the FMU cache only
when it runs, which it never does inside an FMU).
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Generic, Iterator, Optional, TypeVar

Loaded = TypeVar("Loaded")
#: True in the installed package, False in a copy bundled into an FMU (which never compiles or caches).
INSTALLED = __name__ == "asmc_cosim.fmus.native"


class LibraryUnavailable(Exception):
    """A compiled library cannot be used here; the message says why."""


class LibraryDamaged(LibraryUnavailable):
    """A library's bytes do not match the hash in its name."""


class KernelNotCompiled(LibraryUnavailable):
    """The library cannot be compiled or cached here; the message says why."""


def hashed_name(stem: str, library: bytes) -> str:
    """``<stem>-<first 16 hex digits of the library's sha256>.so``: the name every library is given."""
    return f"{stem}-{hashlib.sha256(library).hexdigest()[:16]}.so"


def check_hash(path: Path) -> None:
    """Raise :class:`LibraryUnavailable` unless ``path``'s bytes match the hash its name ends with."""
    named = path.name[:-3].rsplit("-", 1)[-1] if path.name.endswith(".so") else ""
    if len(named) != 16:
        raise LibraryUnavailable(f"{path} is not named by the hash of its bytes")
    try:
        data = path.read_bytes()
    except OSError as why:
        raise LibraryUnavailable(f"{path} cannot be read: {why}") from None
    if hashlib.sha256(data).hexdigest()[:16] != named:
        raise LibraryDamaged(f"{path} is damaged: its {len(data)} bytes do not match the hash in its name")


def open_library(path: Path, version: tuple[str, int], size: tuple[str, int], thing: str,
                 functions: tuple[str, ...]) -> tuple[ctypes.PyDLL, list]:
    """The library at ``path``, hash-checked, whose function ``version[0]()`` returns ``version[1]`` and
    ``size[0]()`` the size ``size[1]`` of its ``thing`` (the struct ctypes mirrors), and its ``functions``;
    else :class:`LibraryUnavailable`.  A PyDLL: its calls keep the GIL (each takes a few microseconds,
    releasing the GIL would cost more)."""
    check_hash(path)  # before dlopen, which a file cut short would crash
    try:
        library = ctypes.PyDLL(str(path))
        found_version, found_size = getattr(library, version[0])(), getattr(library, size[0])()
        if (found_version, found_size) != (version[1], size[1]):
            raise LibraryUnavailable(f"{path} is version {found_version} ({found_size}-byte {thing}), this code "
                                     f"needs version {version[1]} ({size[1]}-byte {thing})")
        return library, [getattr(library, name) for name in functions]
    except (OSError, AttributeError) as why:
        raise LibraryUnavailable(f"{path} does not load: {why}") from None


class NativeCode(Generic[Loaded]):
    """The compiled library of one C source, and which one this process uses (module docstring).

    ``load(path)`` makes the loaded object (raising :class:`LibraryUnavailable`); ``fallback`` names the
    Python code ("numpy", "python") as the environment variable ``env`` and the reasons say it; ``carried``
    is the folder where an FMU carries the library (None: no FMU does)."""

    def __init__(self, source: Path, label: str, env: str, fallback: str, load: Callable[[Path], Loaded],
                 carried: Optional[Path] = None) -> None:
        self.source, self.label, self.env, self.fallback, self._load = Path(source), label, env, fallback, load
        self.carried = carried
        self.stem = self.source.stem
        #: Stem of the library's name where an FMU carries it (not the module's name: Python would import a
        #: ``wnn_kernel*.so`` in place of ``wnn_kernel.py``).
        self.carried_stem = f"lib{self.stem}"
        # An FMU's library is loaded as its package is imported: a host may delete the folder it extracted
        # the FMU into (fmpy does, as that instance is freed) while the imported package serves the FMU's
        # later instances.
        self._carried = self._find_carried() if self.environment()[0] == "auto" else None
        self._found: Optional[tuple[Optional[Loaded], str]] = None

    def environment(self) -> tuple[str, str]:
        """(the fallback or "auto", why) from the environment variable."""
        value = os.environ.get(self.env, "").strip().lower()
        if value in ("", "auto"):
            return "auto", ""
        if value == self.fallback:
            return self.fallback, f"{self.env}={self.fallback}"
        return self.fallback, (f"{self.env}={os.environ[self.env]!r}, taken as {self.fallback!r} "
                               f"(the values are {self.fallback!r} and 'auto')")

    def default(self) -> Optional[Loaded]:
        """The library this process uses, or None (the Python code); found once (module docstring)."""
        if self._found is None:
            self._found = self._find()
        return self._found[0]

    def reason(self) -> str:
        """Why :meth:`default` is None ("" where it is not)."""
        self.default()
        return self._found[1]

    def describe(self, compiled: str) -> str:
        """``<compiled> <the library's path>``, or ``<fallback> (<why>)``: which code runs, and why."""
        loaded = self.default()
        return f"{compiled} {loaded.path}" if loaded is not None else f"{self.fallback} ({self.reason()})"

    def _try(self, path: Path) -> tuple[Optional[Loaded], str]:
        try:
            return self._load(path), ""
        except LibraryUnavailable as why:
            return None, str(why)

    def _find_carried(self) -> Optional[tuple[Optional[Loaded], str]]:
        found = sorted(self.carried.glob(f"{self.carried_stem}-*.so")) if self.carried is not None else []
        return self._try(found[0]) if found else None

    def _find(self) -> tuple[Optional[Loaded], str]:
        choice, why = self.environment()
        if "taken as" in why:  # a mistyped value must not turn the library off unseen
            print(f"asmc-cosim: warning: {why}: the {self.fallback} code runs in place of the compiled {self.label}",
                  file=sys.stderr)
        if choice != "auto":
            return None, why
        if self._carried is not None:
            return self._carried
        if not INSTALLED:
            return None, f"this FMU carries no compiled {self.label}"
        try:
            try:
                return self._load(cached_library(self.source, self.stem, self.label)), ""
            except LibraryDamaged:  # a cached file cut short (a crash before its data reached the disk)
                return self._load(cached_library(self.source, self.stem, self.label, again=True)), ""
        except LibraryUnavailable as why:
            return None, str(why)

    @contextmanager
    def overridden(self, loaded: Optional[Loaded]) -> Iterator[None]:
        """Within the block, :meth:`default` is ``loaded`` (None: the Python code): to compare the two
        implementations in one process (the tests, the benchmarks)."""
        saved, self._found = self._found, (loaded, "overridden")
        try:
            yield
        finally:
            self._found = saved


# Building and caching (the installed package only)

FLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-fno-fast-math", "-Wall", "-Wextra", "-fPIC", "-shared")
#: Flags of one source beyond FLAGS: robot_kernel.c's sin and cos of one angle must stay two calls, as in
#: Python (gcc would make them one sincos, which is glibc's own code).
SOURCE_FLAGS = {"robot_kernel.c": ("-fno-builtin-sin", "-fno-builtin-cos")}


def flags(source: Path) -> tuple[str, ...]:
    """The compiler flags of ``source``."""
    return FLAGS + SOURCE_FLAGS.get(source.name, ())


def _source(source: Path, label: str) -> bytes:
    try:
        return source.read_bytes()
    except OSError as why:
        raise KernelNotCompiled(f"the {label}'s source cannot be read: {why}") from None


def find_compiler() -> Optional[str]:
    """The C compiler: ``$CC`` where it is set (None if it names no program: it overrides the others),
    else ``cc`` or ``gcc`` on PATH."""
    chosen = os.environ.get("CC")
    if chosen:
        return shutil.which(chosen)
    return shutil.which("cc") or shutil.which("gcc")


def no_compiler_reason() -> str:
    """Why :func:`find_compiler` found none, for the messages that say what was built without one."""
    chosen = os.environ.get("CC")
    if chosen:
        return f"$CC ({chosen}) names no program, and $CC overrides cc and gcc"
    return "no C compiler found ($CC, cc or gcc)"


def run_build_tool(command: list[str], folder: Path | str, grace_s: float = 5.0) -> subprocess.CompletedProcess:
    """``command`` run in ``folder`` (a temporary folder of ours) with its output captured, as text.

    Its own temporary files go into ``folder`` too (``TMPDIR``), so that nothing it leaves stays in the
    user's $TMPDIR.  It runs in a process group of its own: where this process is interrupted (Ctrl-C, a
    stop signal), the whole group (gcc's driver and its ``cc1``, ``as``, ``ld``) is ended by SIGTERM, on
    which gcc and Python remove their temporary files, and killed after ``grace_s`` seconds; the call
    returns (raising) only once no process of the group runs, so that none writes into ``folder`` as it is
    removed.  (``subprocess.run`` kills the driver alone, at once: its ``cc*.s`` stayed, and its ``as``
    went on writing ``cc*.o`` into a folder being removed.)"""
    with subprocess.Popen(command, cwd=folder, env={**os.environ, "TMPDIR": str(folder)}, stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True, process_group=0) as proc:
        try:
            out, err = proc.communicate()
        except BaseException:
            _end_group(proc, grace_s)
            raise
    return subprocess.CompletedProcess(command, proc.returncode, out, err)


def _end_group(proc: subprocess.Popen, grace_s: float) -> None:
    """SIGTERM to ``proc``'s process group, then SIGKILL after ``grace_s``, until none of it runs."""
    import signal
    for signum in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, signum)
        except ProcessLookupError:
            return
        deadline = time.monotonic() + grace_s
        while time.monotonic() < deadline:
            proc.poll()  # reaps the leader
            if not _group_running(proc.pid):
                return
            time.sleep(0.01)


def _group_running(pgid: int) -> bool:
    """Whether a process of group ``pgid`` runs (zombies aside: an orphan is reaped by PID 1, and a
    container's PID 1 may never reap it).  Without /proc: whether its leader runs."""
    proc_root = Path("/proc")
    if not proc_root.is_dir():
        try:
            os.killpg(pgid, 0)
            return True
        except ProcessLookupError:
            return False
    for stat in proc_root.glob("[0-9]*/stat"):
        try:
            state, _ppid, group = stat.read_text().rsplit(")", 1)[1].split()[:3]
        except (OSError, ValueError, IndexError):
            continue  # ended as we read
        if int(group) == pgid and state != "Z":
            return True
    return False


def compile_library(source: Path, label: str) -> bytes:
    """The shared library compiled from the C file ``source`` for this machine, as bytes; raises
    :class:`KernelNotCompiled` saying why (``label`` names it in the messages: "WNN kernel")."""
    if not sys.platform.startswith("linux"):
        raise KernelNotCompiled(f"the {label} is compiled on Linux only (where it is tested), not {sys.platform}")
    compiler = find_compiler()
    if compiler is None:
        raise KernelNotCompiled(no_compiler_reason())
    with tempfile.TemporaryDirectory(prefix="asmc_kernel_") as tmp:
        (Path(tmp) / source.name).write_bytes(_source(source, label))
        # Relative names and the temporary folder as cwd keep the library free of build paths
        # (two builds of an FMU are byte-identical).
        proc = run_build_tool([compiler, *flags(source), "-o", "library.so", source.name, "-lm"], tmp)
        if proc.returncode != 0:
            lines = [line.strip() for line in proc.stderr.splitlines() if line.strip()]
            first = next((line for line in lines if "error" in line), lines[0] if lines else "no message")
            raise KernelNotCompiled(f"{compiler} failed to compile the {label}: {first}")
        try:
            library = (Path(tmp) / "library.so").read_bytes()
        except OSError:
            library = b""
        if not library.startswith(b"\x7fELF"):
            raise KernelNotCompiled(f"{compiler} exited 0 but wrote no shared library for the {label}")
        return library


def kernel_folder() -> Path:
    """Where compiled kernels are cached: ``.kernels`` in the FMU cache (:func:`~.cache.cache_root`)."""
    from .cache import cache_root
    return cache_root() / ".kernels"


def _key(source: Path, label: str) -> str:
    """What the library depends on: the source, the flags, the compiler (path, size, time), the platform."""
    digest = hashlib.sha256(_source(source, label))
    compiler = find_compiler() or ""
    try:
        stat = os.stat(os.path.realpath(compiler))
        identity = f"{os.path.realpath(compiler)}:{stat.st_size}:{stat.st_mtime_ns}"
    except OSError:
        identity = compiler
    digest.update(" ".join((*flags(source), identity, sys.platform, os.uname().machine)).encode())
    return digest.hexdigest()[:16]


def _whole(path: Path) -> bool:
    """Whether the file's bytes match the hash its name ends with (``<stem>-<key>-<hash>.so``)."""
    try:
        check_hash(path)
    except LibraryUnavailable:
        return False
    return True


def cached_library(source: Path, stem: str, label: str, again: bool = False) -> Path:
    """The path of the library compiled from ``source`` for this machine, compiled into
    :func:`kernel_folder` on first use, or when the cached file's bytes do not match its name (a file cut
    short would kill the process that loads it), or (``again``) in any case.

    The file is named ``<stem>-<key>-<hash of its bytes>.so``.  Processes that compile it at once (the
    workers of a sweep) each write and flush their own file and rename it into place: the rename is
    atomic, every one of them loads a whole library."""
    folder = kernel_folder()
    key = _key(source, label)
    found = [path for path in sorted(folder.glob(f"{stem}-{key}-*.so")) if not again and _whole(path)]
    if found:
        return found[0]
    library = compile_library(source, label)
    target = folder / f"{stem}-{key}-{hashlib.sha256(library).hexdigest()[:16]}.so"
    part = None
    try:
        folder.mkdir(parents=True, exist_ok=True)
        handle, part = tempfile.mkstemp(dir=folder, prefix=".part-", suffix=".so")
        with os.fdopen(handle, "wb") as file:
            file.write(library)
            file.flush()
            os.fsync(file.fileno())
        os.chmod(part, 0o644)  # mkstemp's 0600 would keep the other users of a shared cache out
        os.replace(part, target)
    except OSError as why:
        if part is not None and os.path.exists(part):
            os.unlink(part)
        raise KernelNotCompiled(f"cannot write the compiled {label} into {folder}: {why}") from None
    _prune(folder, stem)
    return target


#: Compiled libraries of each stem kept in the cache (one per source version and compiler; each about 16 kB).
KERNELS_KEPT = 8


def _prune(folder: Path, stem: str) -> None:
    """All but the newest :data:`KERNELS_KEPT` libraries of ``stem`` go (a loaded one stays mapped after its
    unlink), and the partial files of processes killed while they wrote one."""
    def modified(path: Path) -> float:
        try:
            return path.stat().st_mtime
        except OSError:
            return 0.0
    from .cache import STALE_STAGING_S
    now = time.time()
    stale = [part for part in folder.glob(".part-*.so") if now - modified(part) > STALE_STAGING_S]
    for old in sorted(folder.glob(f"{stem}-*.so"), key=modified, reverse=True)[KERNELS_KEPT:] + stale:
        try:
            old.unlink()
        except OSError:
            pass
