"""Compile the WNN kernel (``model/wnn_kernel.c``): into a controller FMU when it is built, and into the
user's cache for the installed package (the direct simulator, sweeps, the benchmarks).

Not bundled into any FMU: an FMU only loads the library it was built with (``model/wnn_kernel.py``).
The compiler is the loader's (``$CC`` where it is set, else ``cc`` or ``gcc``); the flags keep IEEE
arithmetic as numpy does it (no fused multiply-add, no fast-math), so that the compiled step's results
are bit-identical to the numpy code's (``model/wnn_kernel.c``).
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

#: The kernel's source (model/wnn_kernel.py loads what is compiled from it; this module imports nothing
#: of the model, which imports it).
SOURCE = Path(__file__).resolve().parent / "model" / "wnn_kernel.c"


class KernelNotCompiled(Exception):
    """The kernel cannot be compiled or cached here; the message says why."""


FLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-fno-fast-math", "-Wall", "-Wextra", "-fPIC", "-shared")


def _source() -> bytes:
    try:
        return SOURCE.read_bytes()
    except OSError as why:
        raise KernelNotCompiled(f"the WNN kernel's source cannot be read: {why}") from None


def compile_kernel() -> bytes:
    """The kernel's shared library for this machine, as bytes; raises :class:`KernelNotCompiled` saying why."""
    if not sys.platform.startswith("linux"):
        raise KernelNotCompiled(f"the kernel is compiled on Linux only (where it is tested), not {sys.platform}")
    compiler = find_compiler()
    if compiler is None:
        raise KernelNotCompiled(no_compiler_reason())
    with tempfile.TemporaryDirectory(prefix="asmc_kernel_") as tmp:
        (Path(tmp) / "wnn_kernel.c").write_bytes(_source())
        # Relative names and the temporary folder as cwd keep the library free of build paths
        # (two builds of an FMU are byte-identical).
        proc = subprocess.run([compiler, *FLAGS, "-o", "wnn_kernel.so", "wnn_kernel.c", "-lm"], cwd=tmp,
                              capture_output=True, text=True)
        if proc.returncode != 0:
            lines = [line.strip() for line in proc.stderr.splitlines() if line.strip()]
            first = next((line for line in lines if "error" in line), lines[0] if lines else "no message")
            raise KernelNotCompiled(f"{compiler} failed to compile the WNN kernel: {first}")
        try:
            library = (Path(tmp) / "wnn_kernel.so").read_bytes()
        except OSError:
            library = b""
        if not library.startswith(b"\x7fELF"):
            raise KernelNotCompiled(f"{compiler} exited 0 but wrote no shared library for the WNN kernel")
        return library


def kernel_folder() -> Path:
    """Where compiled kernels are cached: ``.kernels`` in the FMU cache (:func:`~.cache.cache_root`)."""
    return cache_root() / ".kernels"


def _key() -> str:
    """What the library depends on: the source, the flags, the compiler (path, size, time), the platform."""
    digest = hashlib.sha256(_source())
    compiler = find_compiler() or ""
    try:
        stat = os.stat(os.path.realpath(compiler))
        identity = f"{os.path.realpath(compiler)}:{stat.st_size}:{stat.st_mtime_ns}"
    except OSError:
        identity = compiler
    digest.update(" ".join((*FLAGS, identity, sys.platform, os.uname().machine)).encode())
    return digest.hexdigest()[:16]


def cached_kernel(again: bool = False) -> Path:
    """The path of this machine's compiled kernel, compiled into :func:`kernel_folder` on first use
    (``again``: compiled even if the cache has it, to replace a damaged file).

    The file is named ``wnn_kernel-<key>-<hash of its bytes>.so`` (the loader checks the hash).
    Processes that compile it at once (the workers of a sweep) each write and flush their own file
    and rename it into place: the rename is atomic, every one of them loads a whole library."""
    folder = kernel_folder()
    key = _key()
    found = sorted(folder.glob(f"wnn_kernel-{key}-*.so"))
    if found and not again:
        return found[0]
    library = compile_kernel()
    target = folder / f"wnn_kernel-{key}-{hashlib.sha256(library).hexdigest()[:16]}.so"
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
        raise KernelNotCompiled(f"cannot write the compiled WNN kernel into {folder}: {why}") from None
    _prune(folder)
    return target


#: Compiled kernels kept in the cache (one per source version and compiler; each about 16 kB).
KERNELS_KEPT = 8


def _prune(folder: Path) -> None:
    """All but the newest :data:`KERNELS_KEPT` libraries go (a loaded one stays mapped after its unlink),
    and the partial files of processes killed while they wrote one."""
    def modified(path: Path) -> float:
        try:
            return path.stat().st_mtime
        except OSError:
            return 0.0
    now = time.time()
    stale = [part for part in folder.glob(".part-*.so") if now - modified(part) > STALE_STAGING_S]
    for old in sorted(folder.glob("wnn_kernel-*.so"), key=modified, reverse=True)[KERNELS_KEPT:] + stale:
        try:
            old.unlink()
        except OSError:
            pass
