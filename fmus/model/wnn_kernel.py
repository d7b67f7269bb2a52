"""The compiled WNN step (``wnn_kernel.c``): which library a process uses, and its binding to a network.

:func:`default` finds the library once per process; the first that applies wins:

1. ``ASMC_COSIM_WNN_KERNEL=numpy`` in the environment: none; every network uses the numpy code of
   :mod:`.wnn` (to compare the two, or to rule the kernel out).  Unset, empty or ``auto``: the steps
   below.  Any other value is taken as ``numpy``, and :func:`describe` names it.
2. ``libwnn_kernel-<hash>.so`` beside this module: the one a controller FMU carries in its resources
   (``fmus/build.py`` compiles it when it builds the FMU), loaded as this module is imported.
3. In the installed package only (``asmc_cosim.fmus.model``): the library compiled from
   ``wnn_kernel.c`` into the user's cache, once per source, compiler and platform
   (:mod:`asmc_cosim.fmus.kernel_cache`).  Nothing is ever compiled inside an FMU: its host may have no
   compiler, and must not be made to run one.

Where none applies or the library does not load, the numpy code runs; :func:`describe` says which
implementation this process uses and why.  The two give bit-identical results on every CPU (see
``wnn_kernel.c``: the kernel leaves exp and the dot products to numpy).  Every library's name carries
the hash of its bytes, checked before it is loaded: a file cut short would kill the process that loads
it (SIGBUS).
"""
from __future__ import annotations

import ctypes
import hashlib
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Optional

import numpy as np

#: The version of the C interface this binding speaks (``WNN_KERNEL_VERSION`` in wnn_kernel.c).
VERSION = 2
#: The environment variable that turns the kernel off (value "numpy").
ENV = "ASMC_COSIM_WNN_KERNEL"
HERE = Path(__file__).resolve().parent
#: Stem of the compiled library's name where an FMU carries it, beside this module (not "wnn_kernel":
#: Python would import a wnn_kernel*.so in place of this module).
CARRIED_STEM = "libwnn_kernel"
#: The adaptation laws as the kernel's ``law`` field codes them.
LAW_CODES = {"sigma": 0, "e-modification": 0, "projection": 1}

_double, _pointer = ctypes.c_double, ctypes.c_void_p


class StepStruct(ctypes.Structure):
    """Mirror of ``wnn_step`` in wnn_kernel.c (its size is checked against the library's)."""

    _fields_ = [("nodes", ctypes.c_int), ("law", ctypes.c_int), ("x", _double * 4),
                ("h_lambda_e", _double * 2), ("decay", _double * 2), ("pull", _double * 2),
                ("dilation_min", _double), ("dilation_max", _double), ("translation_max", _double),
                *((name, _pointer) for name in ("inv_scale", "theta", "theta0", "z", "z2", "gauss", "psi", "phi",
                                                "grad"))]


class KernelUnavailable(Exception):
    """The compiled kernel cannot be used here; the message says why."""


class KernelDamaged(KernelUnavailable):
    """A library's bytes do not match the hash in its name."""


def hashed_name(stem: str, library: bytes) -> str:
    """``<stem>-<first 16 hex digits of the library's sha256>.so``: the name every library is given."""
    return f"{stem}-{hashlib.sha256(library).hexdigest()[:16]}.so"


def _check_hash(path: Path) -> None:
    named = path.name[:-3].rsplit("-", 1)[-1] if path.name.endswith(".so") else ""
    if len(named) != 16:
        raise KernelUnavailable(f"{path} is not named by the hash of its bytes")
    try:
        data = path.read_bytes()
    except OSError as why:
        raise KernelUnavailable(f"{path} cannot be read: {why}") from None
    if hashlib.sha256(data).hexdigest()[:16] != named:
        raise KernelDamaged(f"{path} is damaged: its {len(data)} bytes do not match the hash in its name")


class Kernel:
    """A loaded wnn_kernel library: its step functions."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        _check_hash(self.path)  # before dlopen, which a file cut short would crash
        try:
            # PyDLL: the calls keep the GIL (each is a few microseconds; releasing it costs more)
            library = ctypes.PyDLL(str(self.path))
            version, size = library.wnn_kernel_version(), library.wnn_step_size()
            self.prepare, self.activate, self.adapt = library.wnn_prepare, library.wnn_activate, library.wnn_adapt
        except (OSError, AttributeError) as why:
            raise KernelUnavailable(f"{self.path} does not load: {why}") from None
        if version != VERSION or size != ctypes.sizeof(StepStruct):
            raise KernelUnavailable(f"{self.path} is version {version} ({size}-byte step), this code needs "
                                    f"version {VERSION} ({ctypes.sizeof(StepStruct)}-byte step)")
        self.prepare.restype, self.activate.restype, self.adapt.restype = None, None, ctypes.c_int
        self._library = library  # the functions need it loaded

    def __repr__(self) -> str:
        return f"Kernel({str(self.path)!r})"


class BoundStep:
    """The kernel bound to one network's buffers: the pointers are set once, here.

    ``network`` must keep every array it passes alive and in place (its buffers are never
    reallocated: :meth:`~.wnn.WaveletNetwork.reset` and ``set_state`` write into them)."""

    def __init__(self, kernel: Kernel, nodes: int, law: str, bounds: tuple[float, float, float],
                 arrays: dict[str, np.ndarray]) -> None:
        self.kernel = kernel
        self.struct = step = StepStruct()
        step.nodes, step.law = nodes, LAW_CODES[law]
        step.dilation_min, step.dilation_max, step.translation_max = bounds
        for name, array in arrays.items():
            if array.dtype != np.float64 or not array.flags.c_contiguous:
                raise ValueError(f"the kernel's {name} must be a C-contiguous float64 array")
            setattr(step, name, array.ctypes.data)
        self._arrays = arrays  # the pointers above stay valid while these live
        field = StepStruct.__dict__
        # Views of the struct's scalar fields, made once (reading a field makes a new array object)
        self.x = (_double * 4).from_buffer(step, field["x"].offset)
        self.h_lambda_e = (_double * 2).from_buffer(step, field["h_lambda_e"].offset)
        self.decay = (_double * 2).from_buffer(step, field["decay"].offset)
        self.pull = (_double * 2).from_buffer(step, field["pull"].offset)
        self.reference = ctypes.byref(step)
        self.prepare, self.activate, self.adapt = kernel.prepare, kernel.activate, kernel.adapt


def _load(path: Path) -> tuple[Optional[Kernel], str]:
    try:
        return Kernel(path), ""
    except KernelUnavailable as why:
        return None, str(why)


def _environment() -> tuple[str, str]:
    """("numpy" or "auto", why) from ASMC_COSIM_WNN_KERNEL."""
    value = os.environ.get(ENV, "")
    if value.strip().lower() in ("", "auto"):
        return "auto", ""
    if value.strip().lower() == "numpy":
        return "numpy", f"{ENV}=numpy"
    return "numpy", f"{ENV}={value!r}, taken as 'numpy' (the values are 'numpy' and 'auto')"


def _carried() -> Optional[tuple[Optional[Kernel], str]]:
    """The library an FMU carries beside this module, loaded; None where there is none."""
    found = sorted(HERE.glob(f"{CARRIED_STEM}-*.so"))
    return _load(found[0]) if found else None


# An FMU's library is loaded as its package is imported: a host may delete the folder it extracted the FMU
# into (fmpy does, as that instance is freed) while the imported package serves the FMU's later instances.
_CARRIED = _carried() if _environment()[0] == "auto" else None
_found: Optional[tuple[Optional[Kernel], str]] = None


def default() -> Optional[Kernel]:
    """The kernel every new network of this process uses, or None (numpy); found once (module docstring)."""
    global _found
    if _found is None:
        _found = _find()
    return _found[0]


def describe() -> str:
    """Which WNN implementation this process uses, and why (``asmc-cosim direct``, the benchmarks)."""
    kernel = default()
    return f"compiled kernel {kernel.path}" if kernel is not None else f"numpy ({_found[1]})"


def _find() -> tuple[Optional[Kernel], str]:
    choice, why = _environment()
    if choice == "numpy":
        return None, why
    if _CARRIED is not None:
        return _CARRIED
    if __package__ != "asmc_cosim.fmus.model":
        return None, "this FMU carries no compiled kernel"
    from .. import kernel_cache  # the installed package only: never inside an FMU
    try:
        try:
            return Kernel(kernel_cache.cached_kernel()), ""
        except KernelDamaged:  # a cached file cut short (a crash before its data reached the disk)
            return Kernel(kernel_cache.cached_kernel(again=True)), ""
    except (KernelUnavailable, kernel_cache.KernelNotCompiled) as why:
        return None, str(why)


@contextmanager
def overridden(kernel: Optional[Kernel]) -> Iterator[None]:
    """Within the block, networks made with ``kernel="auto"`` use ``kernel`` (None: numpy): to compare the
    two implementations in one process (the tests, ``benchmarks/bench_wnn_kernel.py``)."""
    global _found
    saved, _found = _found, (kernel, "overridden")
    try:
        yield
    finally:
        _found = saved
