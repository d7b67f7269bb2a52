"""The compiled robot kernel (issue 16): the plant's RK4 step and the sliding surface in C, bit-identical to
the Python code on random and extreme inputs, raising where the Python code raises; where it comes from,
and that a process without it runs the Python code and says why."""
import copy
import ctypes
import decimal
import functools
import math
import pickle
import random
import struct

import numpy as np
import pytest
from kernel_helpers import describe_in_a_fresh_process, foreign_library

from asmc_cosim.fmus import native
from asmc_cosim.fmus.native import find_compiler
from asmc_cosim.fmus.model import robot_kernel, simulate
from asmc_cosim.fmus.model.control import TrackingController
from asmc_cosim.fmus.model.paper import STEP, T_STOP, paper_controller, paper_plant, paper_reference
from asmc_cosim.fmus.model.robot import Disturbance, PlantOptions, RobotParams, RobotPlant
from asmc_cosim.fmus.model.surface import SurfaceParams, sliding_surface


def _kernel() -> robot_kernel.RobotKernel:
    assert find_compiler() is not None, "CI installs gcc: the kernel must be testable"
    kernel = robot_kernel.default()
    assert kernel is not None, robot_kernel.describe()
    return kernel


def _bits(values) -> list[bytes]:
    return [struct.pack("d", value) for value in values]


def _outcome(function, *args):
    """(the result's bits, None) or (None, the exception's type and message)."""
    try:
        return _bits(function(*args)), None
    except Exception as why:  # the same exception is the point
        return None, (type(why), str(why))


def _value(rng: random.Random) -> float:
    """Mostly ordinary magnitudes, with zeros, angles at the wrap's edges, and extremes that overflow."""
    draw = rng.random()
    if draw < 0.05:
        return rng.choice([0.0, -0.0])
    if draw < 0.08:
        return rng.choice([1e-300, -1e-300, 5e-324, 1e300, -1e300, 1.7e308])
    if draw < 0.11:
        return rng.choice([math.pi, -math.pi, 2.0 * math.pi, math.nextafter(math.pi, 4.0), 7.0, -7.0])
    return rng.uniform(-1.0, 1.0) * 10.0 ** rng.uniform(-6.0, 3.0)


def test_the_installed_package_compiles_the_kernel_once_into_the_cache_and_uses_it():
    kernel = _kernel()
    assert kernel.path.parent == native.kernel_folder() and kernel.path.name.startswith("robot_kernel-")
    assert robot_kernel.describe() == f"compiled {kernel.path}"
    assert RobotPlant().kernel is kernel and TrackingController().kernel is kernel
    with robot_kernel.overridden(None):
        assert RobotPlant().kernel is None and TrackingController().kernel is None


def test_the_kernel_makes_no_sincos_of_a_sin_and_a_cos():
    """glibc's sincos is its own code: the sin and cos of one angle must stay the two calls Python makes."""
    library = _kernel().path.read_bytes()
    assert b"sincos" not in library and b"sin\x00" in library and b"cos\x00" in library


def test_the_surface_is_bit_identical_to_the_python_code_and_raises_where_it_raises():
    rng = random.Random(16)
    raised = 0
    for _ in range(20000):
        params = SurfaceParams(k0=rng.uniform(1.01, 3.0), k1=rng.uniform(0.1, 5.0), k2=rng.uniform(0.1, 5.0),
                               k3=rng.uniform(1e-3, 1.0), eps_e=rng.choice([0.0, 0.05, rng.uniform(1e-3, 1.0)]),
                               eps_t=rng.choice([0.0, 0.05, rng.uniform(1e-3, 1.0)]),
                               rho_min=rng.choice([1e-3, 1e-200, rng.uniform(1e-6, 1.0)]))
        compiled = robot_kernel.surface_function(_kernel(), params, sliding_surface)
        inputs = [_value(rng) for _ in range(12)]
        expected = _outcome(sliding_surface, params, *inputs)
        assert _outcome(compiled, *inputs) == expected, (params, inputs)
        raised += expected[1] is not None
    assert raised > 10  # the extremes reach the Python code's exceptions (rho_min 1e-200: rho^2 is 0)


def test_the_surface_with_non_finite_inputs_is_the_python_codes():
    compiled = robot_kernel.surface_function(_kernel(), SurfaceParams(), sliding_surface)
    for bad in (math.nan, math.inf, -math.inf):
        for where in range(12):
            inputs = [0.3] * 12
            inputs[where] = bad
            got, expected = _outcome(compiled, *inputs), _outcome(sliding_surface, SurfaceParams(), *inputs)
            assert got == expected, (where, bad)


def _random_plant(rng: random.Random, kernel) -> RobotPlant:
    with robot_kernel.overridden(kernel):
        return RobotPlant(
            RobotParams(m=rng.uniform(1.0, 20.0), I=rng.uniform(0.1, 5.0), r=rng.uniform(0.01, 0.2),
                        R=rng.uniform(0.1, 0.5), d=rng.choice([0.0, rng.uniform(-0.1, 0.1)])),
            Disturbance(constant=(rng.uniform(-2, 2), rng.uniform(-2, 2)), amplitude=(rng.uniform(-2, 2), 0.0),
                        omega=(rng.uniform(0, 5), rng.uniform(0, 5)), phase=(rng.uniform(-3, 3), 1.0)),
            PlantOptions(torque_limit=rng.choice([math.inf, rng.uniform(0.1, 10.0)]),
                         wheel_friction=rng.choice([0.0, rng.uniform(0.0, 1.0)]),
                         max_internal_step=rng.choice([1e-3, rng.uniform(1e-4, 1e-2)])),
            tuple(rng.uniform(-5.0, 5.0) for _ in range(5)))


def test_the_plant_step_is_bit_identical_to_the_python_code_and_raises_where_it_raises():
    rng = random.Random(61)
    raised = 0
    for _ in range(1000):
        seed = rng.random()
        compiled, python = _random_plant(random.Random(seed), _kernel()), _random_plant(random.Random(seed), None)
        assert compiled.kernel is not None and python.kernel is None
        t = rng.uniform(0.0, 100.0)
        for _ in range(20):
            h = rng.choice([1e-3, 0.01, rng.uniform(1e-4, 0.05)])
            torques = (_value(rng), rng.choice([_value(rng), math.nan, math.inf]))
            expected = _outcome(python.step, t, h, *torques)
            assert _outcome(compiled.step, t, h, *torques) == expected
            if expected[1] is not None:  # math.cos of an infinite heading: the Python code raised
                raised += 1
                break
            assert _bits(compiled.state) == _bits(python.state)
            t += h
    assert raised > 10


def test_a_new_disturbance_of_the_plant_is_given_to_the_kernel():
    """The plant FMU's tunable disturbance assigns a new Disturbance between steps."""
    runs = []
    for kernel in (_kernel(), None):
        with robot_kernel.overridden(kernel):
            plant = RobotPlant(disturbance=Disturbance.paper_constant())
        states = [plant.step(0.0, 1e-3, 1.0, 1.0)]
        plant.disturbance = Disturbance.paper_sinusoidal()
        states.append(plant.step(1e-3, 1e-3, 1.0, 1.0))
        runs.append([_bits(state) for state in states])
    assert runs[0] == runs[1]


def test_a_copy_or_an_unpickled_plant_or_controller_is_compiled_or_not_as_the_original_is():
    inputs = (0.5, 0.3, 0.1, 0.2, 0.1, 0.6, 0.35, 0.15, 0.25, 0.12, 0.01, 0.02)
    for kernel in (_kernel(), None):
        with robot_kernel.overridden(kernel):
            plant, controller = paper_plant("sinusoidal"), paper_controller("asmc")
        plant.step(0.0, 1e-3, 1.0, 2.0)
        for twin in (copy.deepcopy(plant), pickle.loads(pickle.dumps(plant))):
            assert twin.kernel is kernel and (twin._compiled is None) is (kernel is None), kernel
            assert twin.state == plant.state and twin == plant
            assert twin.step(1e-3, 1e-3, 1.0, 2.0) == copy.deepcopy(plant).step(1e-3, 1e-3, 1.0, 2.0)
        for twin in (copy.deepcopy(controller), pickle.loads(pickle.dumps(controller))):
            assert twin.kernel is kernel, kernel
            assert isinstance(twin._sliding_surface, functools.partial) is (kernel is None), kernel
            assert _bits(twin.compute(*inputs)[:2]) == _bits(controller.compute(*inputs)[:2])


def test_values_other_than_python_floats_give_exactly_what_the_python_code_gives():
    """numpy's float32 computes in float32 there, a Decimal or None raises, a huge int overflows: the
    compiled path takes only Python floats (review of the kernel)."""
    compiled = robot_kernel.surface_function(_kernel(), SurfaceParams(), sliding_surface)
    inputs = [0.5, 0.3, 0.1, 0.2, 0.1, 0.6, 0.35, 0.15, 0.25, 0.12, 0.01, 0.02]
    for other in (np.float32(0.1), np.float64(0.1), decimal.Decimal("0.1"), None, "0.1", 10 ** 400, 3):
        for where in (0, 2, 4, 11):
            given = inputs[:where] + [other] + inputs[where + 1:]
            assert _outcome(compiled, *given) == _outcome(sliding_surface, SurfaceParams(), *given), (other, where)
    for other in (np.float32(1.3), decimal.Decimal("1.3"), None, 10 ** 400, 3):
        for where in range(3):
            outcomes = []
            for kernel in (_kernel(), None):
                with robot_kernel.overridden(kernel):
                    plant = RobotPlant(options=PlantOptions(torque_limit=5.0))
                arguments = [0.0, 2.0, 1.0][:where] + [other] + [0.0, 2.0, 1.0][where + 1:]
                outcomes.append(_outcome(plant.step, arguments[0], 1e-3, arguments[1], arguments[2]))
            assert outcomes[0] == outcomes[1], (other, where)


def test_a_nan_result_has_the_python_codes_sign_bit():
    """With eps_t = 0 and a huge k3, s_theta is inf - inf: which NaN wins an operation depends on the order
    of its operands, which C chooses (review of the kernel)."""
    params = SurfaceParams(k3=1e308, eps_t=0.0)
    inputs = (0.0, 0.0, 0.0, 0.0, -1e308, 0.0, 0.0, -3.0, 0.0, 1e308, 0.0, 0.0)
    expected = _outcome(sliding_surface, params, *inputs)
    assert expected[1] is None and any(math.isnan(value) for value in sliding_surface(params, *inputs))
    assert _outcome(robot_kernel.surface_function(_kernel(), params, sliding_surface), *inputs) == expected


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["asmc", "smc", "asmc-improved"])
@pytest.mark.parametrize("disturbance", ["constant", "sinusoidal"])
def test_the_paper_experiment_with_the_kernel_is_bit_identical_to_the_python_code(variant, disturbance):
    runs = {}
    for label, kernel in (("python", None), ("kernel", _kernel())):
        with robot_kernel.overridden(kernel):
            plant, controller = paper_plant(disturbance), paper_controller(variant)
            assert plant.kernel is kernel and controller.kernel is kernel
            runs[label] = simulate(plant, controller, paper_reference(), T_STOP, STEP)
    assert len(runs["kernel"].time) == round(T_STOP / STEP) + 1
    for signal in runs["python"].signals:
        assert np.array_equal(runs["python"][signal], runs["kernel"][signal]), signal


def _library(tmp_path, source_text: str):
    return foreign_library(tmp_path, source_text, "librobot_kernel")


def test_a_library_of_another_version_or_layout_is_refused_with_its_reason(tmp_path):
    sizes = (ctypes.sizeof(robot_kernel.PlantStruct), ctypes.sizeof(robot_kernel.SurfaceStruct))
    functions = "int robot_plant_step(void *p) { return 0; }\nint robot_surface(void *p) { return 0; }\n"
    older = _library(tmp_path, f"int robot_kernel_version(void) {{ return 0; }}\n"
                               f"int robot_plant_size(void) {{ return {sizes[0]}; }}\n{functions}")
    with pytest.raises(robot_kernel.native.LibraryUnavailable,
                       match=rf"is version 0 \({sizes[0]}-byte plant struct\), this code needs version 1"):
        robot_kernel.RobotKernel(older)
    other_surface = _library(tmp_path, f"int robot_kernel_version(void) {{ return 1; }}\n"
                                       f"int robot_plant_size(void) {{ return {sizes[0]}; }}\n"
                                       f"int robot_surface_size(void) {{ return 8; }}\n{functions}")
    with pytest.raises(robot_kernel.native.LibraryUnavailable,
                       match=rf"has a 8-byte surface struct, this code needs {sizes[1]} bytes"):
        robot_kernel.RobotKernel(other_surface)


_DESCRIBE = "from asmc_cosim.fmus.model import robot_kernel, RobotPlant; print(robot_kernel.describe(), " \
            "RobotPlant().kernel)"


def _describe_in_a_fresh_process(tmp_path, warning: str = "", **env) -> str:
    return describe_in_a_fresh_process(_DESCRIBE, tmp_path, warning, **env)


def test_the_environment_variable_turns_the_kernel_off_and_a_process_without_a_compiler_says_why(tmp_path):
    assert _describe_in_a_fresh_process(tmp_path, ASMC_COSIM_ROBOT_KERNEL="python") == \
        "python (ASMC_COSIM_ROBOT_KERNEL=python) None"
    assert not (tmp_path / "cache").exists()  # nothing compiled
    mistyped = "ASMC_COSIM_ROBOT_KERNEL='C', taken as 'python' (the values are 'python' and 'auto')"
    assert _describe_in_a_fresh_process(
        tmp_path, f"asmc-cosim: warning: {mistyped}: the python code runs in place of the compiled robot kernel\n",
        ASMC_COSIM_ROBOT_KERNEL="C") == f"python ({mistyped}) None"
    assert _describe_in_a_fresh_process(tmp_path, CC=str(tmp_path / "no-such-cc")) == \
        f"python ($CC ({tmp_path / 'no-such-cc'}) names no program, and $CC overrides cc and gcc) None"
    described = _describe_in_a_fresh_process(tmp_path, ASMC_COSIM_ROBOT_KERNEL="auto")
    assert described.startswith("compiled ") and described.endswith("')")
    library, = (tmp_path / "cache" / ".kernels").glob("robot_kernel-*.so")
    library.write_bytes(library.read_bytes()[:1000])  # cut short, as by a full disk: compiled again
    assert _describe_in_a_fresh_process(tmp_path) == described and library.stat().st_size > 1000
