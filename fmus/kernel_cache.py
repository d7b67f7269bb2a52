"""Compile the project's C kernels and cache them: the WNN step (``model/wnn_kernel.c``) and the plant step
and sliding surface (``model/robot_kernel.c``), into the FMUs when they are built and into the user's cache
for the installed package (the direct simulator, sweeps, the benchmarks); and the master's step loop
(``orchestrator/step_loop.c``), into the cache.

Not bundled into any FMU: an FMU only loads the libraries it was built with (``model/compiled.py``).
The compiler is the loader's (``$CC`` where it is set, else ``cc`` or ``gcc``); the flags keep IEEE
arithmetic as numpy does it (no fused multiply-add, no fast-math), so that the compiled step's results
are bit-identical to the numpy code's (``model/wnn_kernel.c``).  Nothing here is specific to the robot:
the master's core uses it for its step loop.
"""
from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from .cache import STALE_STAGING_S, cache_root
from .loader import find_compiler, no_compiler_reason

class KernelNotCompiled(Exception):
    """The kernel cannot be compiled or cached here; the message says why."""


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
        proc = subprocess.run([compiler, *flags(source), "-o", "library.so", source.name, "-lm"], cwd=tmp,
                              capture_output=True, text=True)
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
        return hashlib.sha256(path.read_bytes()).hexdigest()[:16] == path.name[:-3].rsplit("-", 1)[-1]
    except OSError:
        return False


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
    now = time.time()
    stale = [part for part in folder.glob(".part-*.so") if now - modified(part) > STALE_STAGING_S]
    for old in sorted(folder.glob(f"{stem}-*.so"), key=modified, reverse=True)[KERNELS_KEPT:] + stale:
        try:
            old.unlink()
        except OSError:
            pass
