"""The compiled WNN step (``wnn_kernel.c``): which library a process uses, and its binding to a network.

:func:`default` finds the library once per process; the first that applies wins:

1. ``ASMC_COSIM_WNN_KERNEL=numpy`` in the environment: none; every network uses the numpy code of
   :mod:`.wnn` (to compare the two, or to rule the kernel out).
2. ``libwnn_kernel.so`` beside this module: the one a controller FMU carries in its resources
   (``fmus/build.py`` compiles it when it builds the FMU).
3. In the installed package only (``asmc_cosim.fmus.model``): the library compiled from
   ``wnn_kernel.c`` into the user's cache, once per source, compiler and platform
   (:mod:`asmc_cosim.fmus.kernel_cache`).  Nothing is ever compiled inside an FMU: its host may have no
   compiler, and must not be made to run one.

Where none applies or the library does not load, the numpy code runs; :func:`describe` says which
implementation this process uses and why.  The two agree to rounding (see ``wnn_kernel.c``): over the
paper's 20 s experiment every recorded signal stays within 1e-12 of the numpy code's.
"""
from __future__ import annotations

import ctypes
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Optional

import numpy as np

#: The version of the C interface this binding speaks (``WNN_KERNEL_VERSION`` in wnn_kernel.c).
VERSION = 1
#: The environment variable that turns the kernel off (value "numpy").
ENV = "ASMC_COSIM_WNN_KERNEL"
HERE = Path(__file__).resolve().parent
#: File name of the compiled library where an FMU carries it (beside this module).
LIBRARY_NAME = "libwnn_kernel.so"  # not "wnn_kernel.so": Python would import that in place of this module
#: The adaptation laws as the kernel's ``law`` field codes them.
LAW_CODES = {"sigma": 0, "e-modification": 0, "projection": 1}

_double, _pointer = ctypes.c_double, ctypes.c_void_p


class StepStruct(ctypes.Structure):
    """Mirror of ``wnn_step`` in wnn_kernel.c (its size is checked against the library's)."""

    _fields_ = [("nodes", ctypes.c_int), ("law", ctypes.c_int), ("x", _double * 4), ("g_hat", _double * 2),
                ("h_lambda_e", _double * 2), ("decay", _double * 2), ("pull", _double * 2),
                ("dilation_min", _double), ("dilation_max", _double), ("translation_max", _double),
                ("weight_max", _double),
                *((name, _pointer) for name in ("inv_scale", "theta", "theta0", "z", "z2", "gauss", "psi", "phi",
                                                "grad"))]


class KernelUnavailable(Exception):
    """The compiled kernel cannot be used here; the message says why."""


class Kernel:
    """A loaded wnn_kernel library: its two step functions."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        try:
            # PyDLL: the calls keep the GIL (each is a few microseconds; releasing it costs more)
            library = ctypes.PyDLL(str(self.path))
            version, size = library.wnn_kernel_version(), library.wnn_step_size()
            self.evaluate, self.adapt = library.wnn_evaluate, library.wnn_adapt
        except (OSError, AttributeError) as why:
            raise KernelUnavailable(f"{self.path} does not load: {why}") from None
        if version != VERSION or size != ctypes.sizeof(StepStruct):
            raise KernelUnavailable(f"{self.path} is version {version} ({size}-byte step), this code needs "
                                    f"version {VERSION} ({ctypes.sizeof(StepStruct)}-byte step)")
        self.evaluate.restype, self.adapt.restype = None, ctypes.c_int
        self._library = library  # the functions need it loaded

    def __repr__(self) -> str:
        return f"Kernel({str(self.path)!r})"


class BoundStep:
    """The kernel bound to one network's buffers: the pointers are set once, here.

    ``network`` must keep every array it passes alive and in place (its buffers are never
    reallocated: :meth:`~.wnn.WaveletNetwork.reset` and ``set_state`` write into them)."""

    def __init__(self, kernel: Kernel, nodes: int, law: str, bounds: tuple[float, float, float, float],
                 arrays: dict[str, np.ndarray]) -> None:
        self.kernel = kernel
        self.struct = step = StepStruct()
        step.nodes, step.law = nodes, LAW_CODES[law]
        step.dilation_min, step.dilation_max, step.translation_max, step.weight_max = bounds
        for name, array in arrays.items():
            if array.dtype != np.float64 or not array.flags.c_contiguous:
                raise ValueError(f"the kernel's {name} must be a C-contiguous float64 array")
            setattr(step, name, array.ctypes.data)
        self._arrays = arrays  # the pointers above stay valid while these live
        field = StepStruct.__dict__
        # Views of the struct's scalar fields, made once (reading a field makes a new array object)
        self.x = (_double * 4).from_buffer(step, field["x"].offset)
        self.g_hat = (_double * 2).from_buffer(step, field["g_hat"].offset)
        self.h_lambda_e = (_double * 2).from_buffer(step, field["h_lambda_e"].offset)
        self.decay = (_double * 2).from_buffer(step, field["decay"].offset)
        self.pull = (_double * 2).from_buffer(step, field["pull"].offset)
        self.reference = ctypes.byref(step)
        self.evaluate, self.adapt = kernel.evaluate, kernel.adapt


def _load(path: Path) -> tuple[Optional[Kernel], str]:
    try:
        return Kernel(path), ""
    except KernelUnavailable as why:
        return None, str(why)


# An FMU's library is loaded as its package is imported: a host may delete the folder it extracted the FMU
# into (fmpy does, as that instance is freed) while the imported package serves the FMU's later instances.
_CARRIED = _load(HERE / LIBRARY_NAME) if (HERE / LIBRARY_NAME).is_file() else None
_found: Optional[tuple[Optional[Kernel], str]] = None


def default() -> Optional[Kernel]:
    """The kernel every new network of this process uses, or None (numpy); found once (module docstring)."""
    global _found
    if _found is None:
        _found = _find()
    return _found[0]


def describe() -> str:
    """Which WNN implementation this process uses, and why: for run metadata and ``asmc-cosim info``."""
    kernel = default()
    return f"compiled kernel {kernel.path}" if kernel is not None else f"numpy ({_found[1]})"


def _find() -> tuple[Optional[Kernel], str]:
    if os.environ.get(ENV, "").strip().lower() == "numpy":
        return None, f"{ENV}=numpy"
    if _CARRIED is not None:
        return _CARRIED
    if __package__ != "asmc_cosim.fmus.model":
        return None, "this FMU carries no compiled kernel"
    from .. import kernel_cache  # the installed package only: never inside an FMU
    try:
        return _load(kernel_cache.cached_kernel())
    except kernel_cache.KernelNotCompiled as why:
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
