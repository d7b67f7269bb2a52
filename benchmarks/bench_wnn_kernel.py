"""What a compiled WNN kernel would give: an experiment for issue 16's ASMC target, not used by the product.

    python benchmarks/bench_wnn_kernel.py [--plant constant] [--variant asmc]

Compiles ``benchmarks/wnn_kernel/wnn_kernel.c`` (gcc) into a temporary folder and puts its two functions
in place of :meth:`WaveletNetwork.evaluate` and :meth:`WaveletNetwork.adapt` (the "sigma" law only) in
this process.  Prints (1) how far the paper's experiment (20 s at 1 ms, direct simulator) moves from the
numpy code's results: the largest difference over every recorded signal, and how many signals stay
bit-identical; (2) the ASMC step, evaluate and adapt, numpy against the kernel, medians of interleaved
batches.
"""
from __future__ import annotations

import argparse
import ctypes
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from bench_control_core import controller_step, per_call_us  # noqa: E402

from asmc_cosim.fmus.model import simulate, wnn  # noqa: E402
from asmc_cosim.fmus.model.paper import STEP, T_STOP, paper_controller, paper_plant, paper_reference  # noqa: E402

NUMPY = (wnn.WaveletNetwork.evaluate, wnn.WaveletNetwork.adapt)


def load_kernel(folder: Path) -> ctypes.CDLL:
    library = folder / "libwnn_kernel.so"
    subprocess.run(["gcc", "-O2", "-ffp-contract=off", "-fPIC", "-shared", "-o", str(library),
                    str(HERE / "wnn_kernel" / "wnn_kernel.c"), "-lm"], check=True)
    return ctypes.CDLL(str(library))


def kernel_methods(lib: ctypes.CDLL):
    """evaluate and adapt for WaveletNetwork, calling the kernel on the network's own buffers."""
    evaluate_c, adapt_c = lib.wnn_evaluate, lib.wnn_adapt_sigma
    evaluate_c.restype, adapt_c.restype = None, ctypes.c_int

    def bind(net) -> None:
        def address(a: np.ndarray) -> ctypes.c_void_p:
            return ctypes.c_void_p(a.ctypes.data)
        net._k = k = {name: np.empty(size) for name, size in (("x", 4), ("g", 2), ("h_lam", 2), ("e", 2),
                                                                ("decay", 2), ("pull", 2))}
        z, z2, gauss, psi, phi = net._pass
        nodes = ctypes.c_int(net.params.nodes)
        net._k_eval = (address(k["x"]), address(net._inv_scale), address(net.theta), nodes, address(z),
                       address(z2), address(gauss), address(psi), address(phi), address(k["g"]))
        net._k_adapt = (address(net.theta), address(net.theta0), nodes, address(z), address(z2), address(gauss),
                        address(psi), address(phi), address(k["h_lam"]), address(k["e"]), address(k["decay"]),
                        address(k["pull"]), ctypes.c_double(net.params.dilation_min), address(net._grad))

    def evaluate(self, inputs):
        if not hasattr(self, "_k_eval"):
            bind(self)
        x = self._k["x"]
        x[0], x[1], x[2], x[3] = inputs
        evaluate_c(*self._k_eval)
        g = self._k["g"]
        return wnn.WnnEvaluation((float(g[0]), float(g[1])), *self._pass)

    def adapt(self, ev, error, h):
        if self.params.adaptation != "sigma":
            raise NotImplementedError("the experiment's kernel has the sigma law only")
        if h != self._step_cached:
            self._cache_step(h)
            self._k["h_lam"][:] = self._h_lambda_floats
            self._k["decay"][:] = self._decay.ravel()
            self._k["pull"][:] = (self._h_lambdas * self.params.sigma).ravel()
        self._k["e"][0], self._k["e"][1] = error
        return bool(adapt_c(*self._k_adapt))
    return evaluate, adapt


def use(methods) -> None:
    wnn.WaveletNetwork.evaluate, wnn.WaveletNetwork.adapt = methods


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plant", default="constant", choices=("constant", "sinusoidal"))
    parser.add_argument("--variant", default="asmc", choices=("asmc", "asmc-literal"))
    parser.add_argument("--repeat", type=int, default=7)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        kernel = kernel_methods(load_kernel(Path(tmp)))
        runs = {}
        for name, methods in (("numpy", NUMPY), ("kernel", kernel)):
            use(methods)
            runs[name] = simulate(paper_plant(args.plant), paper_controller(args.variant), paper_reference(),
                                  T_STOP, STEP)
        reference, moved = runs["numpy"], runs["kernel"]
        worst, where, same = 0.0, "", 0
        for signal in reference.signals:
            a, b = np.asarray(reference[signal], float), np.asarray(moved[signal], float)
            same += np.array_equal(a, b)
            difference = float(np.max(np.abs(a - b)))
            if difference > worst:
                worst, where = difference, signal
        print(f"paper experiment, {args.variant}, {args.plant} disturbance, {T_STOP:g} s at {STEP:g} s, direct:")
        print(f"  largest difference kernel - numpy: {worst:.3e} (in {where}, whose largest value is "
              f"{float(np.max(np.abs(reference[where]))):.4g}); {same} of {len(reference.signals)} signals "
              "bit-identical")
        times = {"numpy": [], "kernel": []}
        for k in range(args.repeat):
            for name, methods in ((("numpy", NUMPY), ("kernel", kernel)) if k % 2 == 0 else
                                  (("kernel", kernel), ("numpy", NUMPY))):
                use(methods)
                times[name].append(per_call_us(controller_step(args.variant), 2000, 3))
        use(NUMPY)
        numpy_us, kernel_us = statistics.median(times["numpy"]), statistics.median(times["kernel"])
        print(f"  ASMC step, 16 nodes (compute + advance): numpy {numpy_us:.1f} us, kernel {kernel_us:.1f} us "
              f"({kernel_us / numpy_us:.2f}); target <= 30 us")


if __name__ == "__main__":
    main()
