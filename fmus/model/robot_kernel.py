"""The compiled plant step and sliding surface (``robot_kernel.c``): their bindings, and which library a
process uses.

:func:`default` finds the library once per process, as :mod:`.compiled` says:
``ASMC_COSIM_ROBOT_KERNEL=python`` turns it off; else the library a plant or controller FMU carries beside
this module, or in the installed package the one compiled into the user's cache.  Where none applies or
the library does not load, the Python code of :mod:`.robot` and :mod:`.surface` runs, with bit-identical
results (``robot_kernel.c`` says how); :func:`describe` says which one this process uses and why.
"""
from __future__ import annotations

import ctypes
import functools
import math
import struct
from pathlib import Path
from typing import Callable, Optional

from .. import native

#: The version of the C interface this binding speaks (``ROBOT_KERNEL_VERSION`` in robot_kernel.c).
VERSION = 1
#: The environment variable that turns the library off (value "python").
ENV = "ASMC_COSIM_ROBOT_KERNEL"
HERE = Path(__file__).resolve().parent  # the source, and the library an FMU carries

_double = ctypes.c_double


class PlantStruct(ctypes.Structure):
    """Mirror of ``robot_plant`` in robot_kernel.c."""

    _fields_ = [*((name, _double) for name in ("inv_rm", "R_over_rI", "md_over_I", "d", "b_over_r", "R",
                                               "tau_max")),
                *((name, _double * 2) for name in ("constant", "amplitude", "omega", "phase")),
                ("io", _double * 10)]


class SurfaceStruct(ctypes.Structure):
    """Mirror of ``robot_surface`` in robot_kernel.c."""

    _fields_ = [*((name, _double) for name in ("k0", "k1", "k2", "k3", "eps_e", "eps_t", "rho_min")),
                ("in_", _double * 14), ("out", _double * 10)]


class RobotKernel:
    """A loaded robot_kernel library: its two functions."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        library, (surface_size, self.plant_step, self.surface) = native.open_library(
            self.path, ("robot_kernel_version", VERSION), ("robot_plant_size", ctypes.sizeof(PlantStruct)),
            "plant struct", ("robot_surface_size", "robot_plant_step", "robot_surface"))
        surface_size = surface_size()
        if surface_size != ctypes.sizeof(SurfaceStruct):
            raise native.LibraryUnavailable(f"{self.path} has a {surface_size}-byte surface struct, this code "
                                              f"needs {ctypes.sizeof(SurfaceStruct)} bytes")
        self.plant_step.restype, self.surface.restype = ctypes.c_int, ctypes.c_int
        self._library = library  # the functions need it loaded

    def __repr__(self) -> str:
        return f"RobotKernel({str(self.path)!r})"

    # A library is loaded once per process: a copy is this one, an unpickled one its process's own.
    def __copy__(self) -> "RobotKernel":
        return self

    def __deepcopy__(self, memo: dict) -> "RobotKernel":
        return self

    def __reduce__(self):
        return default, ()


#: The library this process uses (:mod:`asmc_cosim.fmus.native`).
CODE = native.NativeCode(HERE / "robot_kernel.c", "robot kernel", ENV, "python", RobotKernel, carried=HERE)


def default() -> Optional[RobotKernel]:
    """The library every new plant and controller of this process uses, or None (the Python code)."""
    return CODE.default()


def describe() -> str:
    """Which implementation of the plant step and the surface this process uses, and why."""
    return CODE.describe("compiled")


#: Within the block, new plants and controllers use the given kernel (None: the Python code).
overridden = CODE.overridden


# The values go in and out of the structs through struct's packing, which converts them in C: a ctypes
# array's slice assignment converts each value in Python and costs three times as much.
_PLANT_IN, _STATE_OUT = struct.Struct("10d").pack_into, struct.Struct("5d").unpack_from
_SURFACE_IN, _SURFACE_OUT = struct.Struct("14d").pack_into, struct.Struct("10d").unpack_from


class CompiledPlantStep:
    """The RK4 step of one plant in the kernel: its constants set once (``constants``, from
    :class:`~.robot.RobotPlant`; the disturbance's by :meth:`set_disturbance`)."""

    def __init__(self, kernel: RobotKernel, constants: dict[str, float]) -> None:
        self.kernel = kernel
        self.struct = PlantStruct(**constants)
        self._io = PlantStruct.io.offset
        self._call, self._reference = kernel.plant_step, ctypes.byref(self.struct)

    def set_disturbance(self, disturbance) -> None:
        fields = self.struct
        fields.constant[:], fields.amplitude[:] = disturbance.constant, disturbance.amplitude
        fields.omega[:], fields.phase[:] = disturbance.omega, disturbance.phase

    def __call__(self, state: tuple, t: float, dt: float, n_sub: int, tau_l: float,
                 tau_r: float) -> Optional[tuple]:
        """The state after ``n_sub`` sub-steps of ``dt`` [s] from ``t`` with the torques (saturated here);
        None where it is not finite, or where a value is not a Python float (numpy's float32, a Decimal, an
        int): the Python code then steps, for exactly its result or its exception."""
        x, y, theta, v, w = state
        if not float is type(t) is type(dt) is type(tau_l) is type(tau_r) is type(x) is type(y) is type(theta) \
                is type(v) is type(w):
            return None
        _PLANT_IN(self.struct, self._io, x, y, theta, v, w, t, dt, tau_l, tau_r, n_sub)
        return None if self._call(self._reference) else _STATE_OUT(self.struct, self._io)


def surface_function(kernel: Optional[RobotKernel], params, python: Callable) -> Callable:
    """``python`` (:func:`~.surface.sliding_surface`) bound to ``params``, computed in ``kernel`` where
    it is given: a callable of the twelve inputs that returns the same SurfaceTerms, bit for bit."""
    if kernel is None:
        return functools.partial(python, params)
    return _CompiledSurface(kernel, params, python)


def _surface_again(params, python: Callable) -> Callable:
    return surface_function(default(), params, python)


class _CompiledSurface:
    """The sliding surface of one controller in the kernel: its parameters set once."""

    def __init__(self, kernel: RobotKernel, params, python: Callable) -> None:
        from .surface import SurfaceTerms
        self.kernel, self.params, self._python = kernel, params, python
        self.struct = SurfaceStruct(k0=params.k0, k1=params.k1, k2=params.k2, k3=params.k3, eps_e=params.eps_e,
                                    eps_t=params.eps_t, rho_min=params.rho_min)
        self._in, self._out = SurfaceStruct.in_.offset, SurfaceStruct.out.offset
        self._call, self._reference = kernel.surface, ctypes.byref(self.struct)
        self._terms = SurfaceTerms

    def __reduce__(self):
        # A copy or an unpickled one is compiled with the library of its own process, where there is one
        return _surface_again, (self.params, self._python)

    def __call__(self, x: float, y: float, theta: float, v: float, w: float, x_r: float, y_r: float,
                 theta_r: float, v_r: float, w_r: float, vdot_r: float, wdot_r: float):
        # Python floats only (what the FMUs and the simulator pass): numpy's float32, a Decimal or an int
        # computes otherwise in Python, or raises there
        if float is type(x) is type(y) is type(theta) is type(v) is type(w) is type(x_r) is type(y_r) \
                is type(theta_r) is type(v_r) is type(w_r) is type(vdot_r) is type(wdot_r):
            _SURFACE_IN(self.struct, self._in, x, y, theta, v, w, x_r, y_r, theta_r, v_r, w_r, vdot_r, wdot_r,
                        math.hypot(x, y), math.hypot(x_r, y_r))
            if not self._call(self._reference):
                return tuple.__new__(self._terms, _SURFACE_OUT(self.struct, self._out))
        # Not finite, or where Python raises: the Python code, for exactly its result or its exception
        return self._python(self.params, x, y, theta, v, w, x_r, y_r, theta_r, v_r, w_r, vdot_r, wdot_r)
