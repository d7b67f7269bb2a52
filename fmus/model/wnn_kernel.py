"""The compiled WNN step (``wnn_kernel.c``): its binding to a network, and which library a process uses.

:func:`default` finds the library once per process, as :mod:`.compiled` says: ``ASMC_COSIM_WNN_KERNEL=numpy``
turns it off; else the library a controller FMU carries beside this module, or in the installed package
the one compiled into the user's cache.  Where none applies or the library does not load, the numpy code
of :mod:`.wnn` runs; :func:`describe` says which implementation this process uses and why.  The two give
bit-identical results on every CPU (see ``wnn_kernel.c``: the kernel leaves exp and the dot products to
numpy).
"""
from __future__ import annotations

import ctypes
from pathlib import Path
from typing import Optional

import numpy as np

from .. import native

#: The version of the C interface this binding speaks (``WNN_KERNEL_VERSION`` in wnn_kernel.c).
VERSION = 2
#: The environment variable that turns the kernel off (value "numpy").
ENV = "ASMC_COSIM_WNN_KERNEL"
HERE = Path(__file__).resolve().parent  # the source, and the library an FMU carries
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


KernelUnavailable = native.LibraryUnavailable
KernelDamaged = native.LibraryDamaged
hashed_name = native.hashed_name


class Kernel:
    """A loaded wnn_kernel library: its step functions."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        library, (self.prepare, self.activate, self.adapt) = native.open_library(
            self.path, ("wnn_kernel_version", VERSION), ("wnn_step_size", ctypes.sizeof(StepStruct)), "step",
            ("wnn_prepare", "wnn_activate", "wnn_adapt"))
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


#: The library this process uses (:mod:`asmc_cosim.fmus.native`).
CODE = native.NativeCode(HERE / "wnn_kernel.c", "WNN kernel", ENV, "numpy", Kernel, carried=HERE)


def default() -> Optional[Kernel]:
    """The kernel every new network of this process uses, or None (numpy); found once (:mod:`asmc_cosim.fmus.native`)."""
    return CODE.default()


def describe() -> str:
    """Which WNN implementation this process uses, and why (``asmc-cosim direct``, the benchmarks)."""
    return CODE.describe("compiled kernel")


#: Within the block, networks made with ``kernel="auto"`` use the given kernel (None: numpy): to compare
#: the two implementations in one process (the tests, ``benchmarks/bench_wnn_kernel.py``).
overridden = CODE.overridden
