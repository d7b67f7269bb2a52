"""Which compiled library of the model's C code a process uses (``wnn_kernel.c``, ``robot_kernel.c``).

One :class:`CompiledCode` per C source finds its library once per process; the first that applies wins:

1. ``<ENV>=<fallback>`` in the environment (``ASMC_COSIM_WNN_KERNEL=numpy``,
   ``ASMC_COSIM_ROBOT_KERNEL=python``): none; the Python code runs (to compare the two, or to rule the
   library out).  Unset, empty or ``auto``: the steps below.  Any other value is taken as the fallback,
   with a warning on stderr (once per process and copy of this module), and :meth:`CompiledCode.reason`
   names it.
2. ``lib<stem>-<hash>.so`` beside this module: the one an FMU carries in its resources (``fmus/build.py``
   compiles it when it builds the FMU), loaded as the code's module is imported.
3. In the installed package only (``asmc_cosim.fmus.model``): the library compiled from the source into
   the user's cache, once per source, compiler and platform (:mod:`asmc_cosim.fmus.kernel_cache`).
   Nothing is ever compiled inside an FMU: its host may have no compiler, and must not be made to run one.

Where none applies or the library does not load, the Python code runs, with the same results (each C
source says how it keeps them bit-identical).  Every library's name carries the hash of its bytes, checked
before it is loaded: a file cut short would kill the process that loads it (SIGBUS).
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Generic, Iterator, Optional, TypeVar

HERE = Path(__file__).resolve().parent
Loaded = TypeVar("Loaded")


class LibraryUnavailable(Exception):
    """A compiled library cannot be used here; the message says why."""


class LibraryDamaged(LibraryUnavailable):
    """A library's bytes do not match the hash in its name."""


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


class CompiledCode(Generic[Loaded]):
    """The compiled library of one C source beside this module, and which one this process uses.

    ``load(path)`` makes the loaded object (raising :class:`LibraryUnavailable`); ``fallback`` names the
    Python code ("numpy", "python") as the environment variable ``env`` and the reasons say it."""

    def __init__(self, source: str, label: str, env: str, fallback: str, load: Callable[[Path], Loaded]) -> None:
        self.source, self.label, self.env, self.fallback, self._load = source, label, env, fallback, load
        self.stem = source[:-2]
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
        found = sorted(HERE.glob(f"{self.carried_stem}-*.so"))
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
        if __package__ != "asmc_cosim.fmus.model":
            return None, f"this FMU carries no compiled {self.label}"
        from .. import kernel_cache  # the installed package only: never inside an FMU
        try:
            try:
                return self._load(kernel_cache.cached_library(HERE / self.source, self.stem, self.label)), ""
            except LibraryDamaged:  # a cached file cut short (a crash before its data reached the disk)
                return self._load(kernel_cache.cached_library(HERE / self.source, self.stem, self.label,
                                                              again=True)), ""
        except (LibraryUnavailable, kernel_cache.KernelNotCompiled) as why:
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
