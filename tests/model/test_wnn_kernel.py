"""The compiled WNN kernel (issue 16): where it comes from, that its results are bit-identical to the
numpy code's, and that a process without it runs the numpy code and says so.  Its step against the
plain formulas of each law: test_the_buffered_step_is_bit_identical_to_the_laws_written_plainly in
tests/model/test_wnn.py."""
import copy
import math
import os
import pickle
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest
from kernel_helpers import describe_in_a_fresh_process, foreign_library

from asmc_cosim.fmus import native

from asmc_cosim.fmus.native import find_compiler
from asmc_cosim.fmus.model import WaveletNetwork, WnnParams, simulate, wnn_kernel
from asmc_cosim.fmus.model.paper import STEP, T_STOP, paper_controller, paper_plant, paper_reference


def _kernel() -> wnn_kernel.Kernel:
    assert find_compiler() is not None, "CI installs gcc: the kernel must be testable"
    kernel = wnn_kernel.default()
    assert kernel is not None, wnn_kernel.describe()
    return kernel


def test_the_installed_package_compiles_the_kernel_once_into_the_cache_and_uses_it():
    kernel = _kernel()
    assert kernel.path.parent == native.kernel_folder() and kernel.path.name.startswith("wnn_kernel-")
    assert kernel.path.name == wnn_kernel.hashed_name(kernel.path.name.rsplit("-", 1)[0], kernel.path.read_bytes())
    assert wnn_kernel.describe() == f"compiled kernel {kernel.path}"
    assert WaveletNetwork().kernel is kernel and WaveletNetwork(kernel=None).kernel is None
    code = wnn_kernel.CODE  # found in the cache, not compiled again
    assert native.cached_library(code.source, code.stem, code.label) == kernel.path


#: The paper's variants and the one law they do not cover, each over the paper's 20 s experiment.
VARIANTS = {"asmc (sigma law)": ("asmc", {}), "asmc-literal (sigma, lambda 0.003)": ("asmc-literal", {}),
            "asmc-improved (projection)": ("asmc-improved", {}),
            "asmc with e-modification": ("asmc", {"adaptation": "e-modification"})}


@pytest.mark.slow
@pytest.mark.parametrize("variant", VARIANTS)
def test_the_paper_experiment_with_the_kernel_is_bit_identical_to_numpy(variant):
    """Issue 16: every recorded signal of the 20 s run, both implementations in this process."""
    name, overrides = VARIANTS[variant]
    runs = {}
    for label, kernel in (("numpy", None), ("kernel", _kernel())):
        with wnn_kernel.overridden(kernel):
            controller = paper_controller(name, **overrides)
            assert controller.network.kernel is kernel
            runs[label] = simulate(paper_plant("constant"), controller, paper_reference(), T_STOP, STEP)
    assert len(runs["kernel"].time) == round(T_STOP / STEP) + 1
    for signal in runs["numpy"].signals:
        assert np.array_equal(runs["numpy"][signal], runs["kernel"][signal]), signal


def test_a_non_finite_increment_is_refused_by_the_kernel_and_changes_nothing():
    net = WaveletNetwork(WnnParams(), kernel=_kernel())
    ev = net.evaluate((0.3, -0.2, 1.0, 0.1))
    assert net.adapt(ev, (0.5, 0.1), 1e-3)
    before = net.theta.copy()
    for error in ((float("nan"), 0.0), (0.0, float("inf"))):
        assert not net.adapt(net.evaluate((0.3, -0.2, 1.0, 0.1)), error, 1e-3)
        assert np.array_equal(net.theta, before)


def test_a_copied_or_unpickled_network_steps_on_its_own_buffers():
    """The kernel holds pointers to the network's arrays: a copy must get its own, not the original's."""
    net = WaveletNetwork(WnnParams(seed=5), kernel=_kernel())
    for k in range(20):
        net.adapt(net.evaluate((0.1 * k, -0.2, 1.0, 0.3)), (0.4, -0.3), 1e-3)
    for twin in (copy.deepcopy(net), pickle.loads(pickle.dumps(net))):
        assert twin.kernel is net.kernel and np.array_equal(twin.theta, net.theta)
        original = net.theta.copy()
        ev = twin.evaluate((0.5, 0.5, 2.0, 0.0))
        assert twin.adapt(ev, (1.0, 1.0), 1e-3)
        assert np.array_equal(net.theta, original) and not np.array_equal(twin.theta, original)
        assert np.shares_memory(twin.weights, twin.theta) and not np.shares_memory(twin.theta, net.theta)


def _library(tmp_path, source_text: str):
    return foreign_library(tmp_path, source_text, "libother")


def test_a_library_of_another_version_is_refused_with_its_reason(tmp_path):
    library = _library(tmp_path, "int wnn_kernel_version(void) { return 1; }\nint wnn_step_size(void) { return 8; }\n"
                                 "void wnn_prepare(void *s) {}\nvoid wnn_activate(void *s) {}\n"
                                 "int wnn_adapt(void *s) { return 1; }\n")
    with pytest.raises(wnn_kernel.KernelUnavailable, match=rf"{library.name} is version 1 \(8-byte step\), this "
                                                           rf"code needs version {wnn_kernel.VERSION}"):
        wnn_kernel.Kernel(library)
    without = _library(tmp_path, "int wnn_kernel_version(void) { return 2; }\n")
    with pytest.raises(wnn_kernel.KernelUnavailable, match="does not load: .*undefined symbol: wnn_step_size"):
        wnn_kernel.Kernel(without)


def test_a_library_that_is_cut_short_or_not_named_by_its_hash_is_never_loaded(tmp_path):
    """dlopen of a file cut short kills the process (SIGBUS): the hash in the name is checked first."""
    library = tmp_path / _kernel().path.name
    library.write_bytes(_kernel().path.read_bytes()[:8000])
    with pytest.raises(wnn_kernel.KernelDamaged, match=r"is damaged: its 8000 bytes do not match the hash"):
        wnn_kernel.Kernel(library)
    plain = tmp_path / "libwnn_kernel.so"
    plain.write_bytes(_kernel().path.read_bytes())
    with pytest.raises(wnn_kernel.KernelUnavailable, match="is not named by the hash of its bytes"):
        wnn_kernel.Kernel(plain)


_DESCRIBE = "from asmc_cosim.fmus.model import wnn_kernel, WaveletNetwork; " \
            "print(wnn_kernel.describe(), WaveletNetwork().kernel)"


def _describe_in_a_fresh_process(tmp_path, warning: str = "", **env) -> str:
    return describe_in_a_fresh_process(_DESCRIBE, tmp_path, warning, **env)


def test_the_environment_variable_turns_the_kernel_off(tmp_path):
    assert _describe_in_a_fresh_process(tmp_path, ASMC_COSIM_WNN_KERNEL="numpy") == \
        "numpy (ASMC_COSIM_WNN_KERNEL=numpy) None"
    assert not (tmp_path / "cache").exists()  # nothing compiled
    mistyped = "ASMC_COSIM_WNN_KERNEL='off', taken as 'numpy' (the values are 'numpy' and 'auto')"
    assert _describe_in_a_fresh_process(
        tmp_path, f"asmc-cosim: warning: {mistyped}: the numpy code runs in place of the compiled WNN kernel\n",
        ASMC_COSIM_WNN_KERNEL="off") == f"numpy ({mistyped}) None"
    assert _describe_in_a_fresh_process(tmp_path, ASMC_COSIM_WNN_KERNEL="auto").startswith("compiled kernel ")


def test_without_a_compiler_the_numpy_code_runs_and_says_why(tmp_path):
    assert _describe_in_a_fresh_process(tmp_path, CC=str(tmp_path / "no-such-cc")) == \
        f"numpy ($CC ({tmp_path / 'no-such-cc'}) names no program, and $CC overrides cc and gcc) None"
    assert _describe_in_a_fresh_process(tmp_path, CC="", PATH=str(tmp_path)) == \
        "numpy (no C compiler found ($CC, cc or gcc)) None"
    silent = tmp_path / "silent-cc"  # exits 0 and writes nothing (review of the kernel)
    silent.write_text("#!/bin/sh\nexit 0\n")
    silent.chmod(0o755)
    assert _describe_in_a_fresh_process(tmp_path, CC=str(silent)) == \
        f"numpy ({silent} exited 0 but wrote no shared library for the WNN kernel) None"


def test_an_unwritable_cache_leaves_the_numpy_code_and_names_the_folder(tmp_path):
    (tmp_path / "cache").write_text("a file where the cache folder should be")
    described = _describe_in_a_fresh_process(tmp_path)
    assert described.startswith(f"numpy (cannot write the compiled WNN kernel into {tmp_path / 'cache' / '.kernels'}:")
    assert described.endswith(") None")


def _compile_in_a_fresh_cache(cache: str) -> str:
    return subprocess.run([sys.executable, "-c", _DESCRIBE], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "ASMC_COSIM_CACHE": cache}).stdout.strip()


def test_processes_compiling_at_once_each_load_a_whole_library(tmp_path):
    """The workers of a sweep all start with an empty cache: each writes its own file and renames it."""
    cache = str(tmp_path / "cache")
    with ProcessPoolExecutor(4) as pool:
        described = list(pool.map(_compile_in_a_fresh_cache, [cache] * 4))
    libraries = list((tmp_path / "cache" / ".kernels").iterdir())
    assert [p.name for p in libraries] == [libraries[0].name] and libraries[0].name.startswith("wnn_kernel-")
    assert described == [f"compiled kernel {libraries[0]} Kernel({str(libraries[0])!r})"] * 4


def test_a_damaged_library_in_the_cache_is_compiled_again(tmp_path):
    first = _describe_in_a_fresh_process(tmp_path)
    library, = (tmp_path / "cache" / ".kernels").iterdir()
    library.write_bytes(library.read_bytes()[:1000])  # cut short, as by a full disk
    assert _describe_in_a_fresh_process(tmp_path) == first
    assert library.stat().st_size > 1000


def test_adapting_from_a_pass_outside_the_networks_buffers_uses_that_pass():
    """A copied controller's sample carries its own arrays, and the copy's buffers hold no pass yet: the
    step must be the one the sample describes (the slope's products read the buffers; review finding)."""
    for kernel in (None, _kernel()):
        net = WaveletNetwork(WnnParams(seed=2), kernel=kernel)
        twin = copy.deepcopy(net)
        ev = net.evaluate((0.4, -0.1, 2.0, 0.2))
        foreign = copy.deepcopy(ev)  # the same values in arrays of its own
        assert net.adapt(ev, (0.7, -0.2), 1e-3) and twin.adapt(foreign, (0.7, -0.2), 1e-3)
        assert np.array_equal(net.theta, twin.theta), kernel


def test_an_increment_whose_elements_are_finite_is_taken_even_where_their_sum_overflows():
    """The refusal is element by element in both implementations (a sum's overflow depends on its order)."""
    for kernel in (None, _kernel()):
        net = WaveletNetwork(WnnParams(sigma=0.0), kernel=kernel)
        ev = net.evaluate((0.0, 0.0, 0.0, 0.0))
        assert net.adapt(ev, (5e307, -5e307), 1.0), kernel  # h lambda e Phi_j near 5e307 for each of 16 nodes
        assert np.all(np.isfinite(net.theta)) and math.isinf(sum(net.weights[0].tolist())), kernel
