"""Per-call cost of the FMI layer (pythonfmu binary + our guarded slave base) for each FMU.

Run on demand: ``python benchmarks/bench_fmi_overhead.py``.  Each FMU call is
made through fmpy's raw ctypes function with preallocated arrays (no fmpy
Python wrapper), and compared with the same model work called directly in
Python; overhead = FMU call - direct call.  Medians over repeats.  Target:
the FMI layer adds at most 5 us per call.

The floor (issue 16): the same calls, with the same number of values, on NullSlave
(benchmarks/null_slave.py), a pythonfmu FMU whose Python side does nothing; each of our calls' overhead
is also shown as a ratio to that floor, and the per-step floor of the paper scenario (the master's
calls of one step: :func:`paper_call_mix`) is printed.
"""
from __future__ import annotations

import ctypes
import statistics
import subprocess
import sys
import tempfile
import timeit
from pathlib import Path

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from asmc_cosim.fmus.build import build_all
from asmc_cosim.fmus.model import ControllerParams, TrackingController
from asmc_cosim.fmus.model.paper import paper_plant, paper_reference
from asmc_cosim.orchestrator.fmu import guard_pythonfmu_exit

HERE = Path(__file__).resolve().parent

H = 1e-3
TARGET_US = 5.0


def median_us(func, number: int, repeat: int) -> float:
    return statistics.median(timeit.repeat(func, number=number, repeat=repeat)) / number * 1e6


def side_by_side(via_fmi, direct, number: int, repeat: int) -> tuple[float, float, float]:
    """Interleaved batches (the machine is noisy): medians of each and of the per-batch difference [us]."""
    fmi_times, direct_times, diffs = [], [], []
    for _ in range(repeat):
        a = timeit.timeit(via_fmi, number=number) / number * 1e6
        b = timeit.timeit(direct, number=number) / number * 1e6
        fmi_times.append(a), direct_times.append(b), diffs.append(a - b)
    return statistics.median(fmi_times), statistics.median(direct_times), statistics.median(diffs)


class RawSlave:
    """An initialised FMU with raw ctypes callables for doStep, getReal and setReal."""

    def __init__(self, path, start=None):
        md = read_model_description(str(path))
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)),
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bench")
        self.fmu.instantiate()
        guard_pythonfmu_exit(self.fmu.dll)  # a plain pythonfmu binary in this process: defuse its exit
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.component = self.fmu.component
        self._do_step = self.fmu.dll.fmi2DoStep
        self._get = self.fmu.dll.fmi2GetReal
        self._set = self.fmu.dll.fmi2SetReal
        self.time = 0.0

    def arrays(self, names):
        vrs = (ctypes.c_uint * len(names))(*[self.vr[n] for n in names])
        return vrs, (ctypes.c_double * len(names))(), len(names)

    def do_step(self):
        status = self._do_step(self.component, ctypes.c_double(self.time), ctypes.c_double(H), 1)
        assert status == 0, status
        self.time += H

    def get(self, arrays):
        vrs, values, n = arrays
        assert self._get(self.component, vrs, n, values) == 0

    def set(self, arrays):
        vrs, values, n = arrays
        assert self._set(self.component, vrs, n, values) == 0


def build_null_slave(out_dir: Path) -> Path:
    subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(HERE / "null_slave.py"), "-d",
                    str(out_dir)], check=True, capture_output=True, cwd=out_dir)
    return Path(out_dir) / "NullSlave.fmu"


def paper_call_mix() -> list[tuple[str, int]]:
    """The FMI calls of one step of the paper scenario, as our master makes them: ("doStep", 1) per
    component and ("getReal" | "setReal", number of values) per transfer of its exchange plan."""
    from asmc_cosim.orchestrator.algorithms import exchange_plan
    from asmc_cosim.orchestrator.scenario_files import load_scenario
    scenario = load_scenario(HERE.parent / "scenarios" / "paper-constant.toml")
    plan = exchange_plan(scenario, lambda component, variable: "Real")
    calls = [(f"{t.op}Real", len(t.variables)) for t in (*plan.later, *plan.record_after)]
    return calls + [("doStep", 1)] * len(plan.steps)


class NullCalls:
    """The floor: NullSlave's raw calls with a given number of values (one instance, arrays made once)."""

    def __init__(self, path: Path) -> None:
        self.slave = RawSlave(path)
        self._arrays = {}

    def call(self, kind: str, n: int = 1):
        """A callable making one ``kind`` call ("doStep", "getReal", "setReal") with ``n`` values."""
        s = self.slave
        if kind == "doStep":
            return s.do_step
        if (kind, n) not in self._arrays:
            self._arrays[(kind, n)] = s.arrays([f"{'y' if kind == 'getReal' else 'u'}{i}" for i in range(n)])
        arrays = self._arrays[(kind, n)]
        return (lambda: s.get(arrays)) if kind == "getReal" else (lambda: s.set(arrays))

    def step(self, mix: list[tuple[str, int]]):
        """A callable making every call of ``mix`` once (one step's floor)."""
        calls = [self.call(kind, n) for kind, n in mix]

        def one_step():
            for call in calls:
                call()
        return one_step


def main() -> None:
    repeat, number = 7, 5000
    with tempfile.TemporaryDirectory() as tmp:
        paths = build_all(tmp)
        rows = []

        # The floor: a pythonfmu FMU that does nothing, called with as many values as each of our calls.
        null = NullCalls(build_null_slave(Path(tmp)))
        floor = {}
        for call, n in (("doStep", 1), ("getReal", 7), ("getReal", 9), ("getReal", 13), ("setReal", 2),
                        ("setReal", 12)):
            floor[(call, n)] = median_us(null.call(call, n), number, repeat)
            rows.append(("NullSlave (floor)", f"{call} ({n} values)" if call != "doStep" else call,
                         floor[(call, n)], 0.0, None))

        # Plant: doStep vs RobotPlant.step; getReal of the 7 outputs vs reading the state; setReal of 2 inputs.
        plant_fmu = RawSlave(paths["RobotPlant"])
        plant = paper_plant("none")
        outs = plant_fmu.arrays(["x", "y", "theta", "v", "w", "tau_d_l", "tau_d_r"])
        ins = plant_fmu.arrays(["tau_l", "tau_r"])
        ins[1][0], ins[1][1] = 1.0, 2.0
        state = {"t": 0.0}

        def direct_plant_step():
            plant.step(state["t"], H, 1.0, 2.0)
            state["t"] += H
        plant_fmu.set(ins)
        plant_fmu.get(outs)
        rows.append(("RobotPlant", "doStep", median_us(plant_fmu.do_step, number, repeat),
                     median_us(direct_plant_step, number, repeat), ("doStep", 1)))
        plant_fmu.get(outs)
        rows.append(("RobotPlant", "getReal (7 outputs)", median_us(lambda: plant_fmu.get(outs), number, repeat),
                     median_us(lambda: (*plant.state, *plant.disturbance.evaluate(0.0)), number, repeat),
                     ("getReal", 7)))
        holder = [0.0, 0.0]
        rows.append(("RobotPlant", "setReal (2 inputs)", median_us(lambda: plant_fmu.set(ins), number, repeat),
                     median_us(lambda: holder.__setitem__(slice(0, 2), (1.0, 2.0)), number, repeat),
                     ("setReal", 2)))

        # Reference: doStep (time only) vs nothing; getReal of 9 outputs (fresh) vs one evaluation.
        ref_fmu = RawSlave(paths["ReferenceTrajectory"])
        ref = paper_reference()
        ref_outs = ref_fmu.arrays(["x_r", "y_r", "theta_r", "v_r", "w_r", "vdot_r", "wdot_r", "rho_r", "phi_r"])
        rows.append(("ReferenceTrajectory", "doStep", median_us(ref_fmu.do_step, number, repeat),
                     median_us(lambda: None, number, repeat), ("doStep", 1)))
        ref_fmu.get(ref_outs)
        rows.append(("ReferenceTrajectory", "getReal (9 outputs)", median_us(lambda: ref_fmu.get(ref_outs), number,
                                                                             repeat),
                     median_us(lambda: tuple(ref.evaluate(1.0)), number, repeat), ("getReal", 9)))

        # Controller: the master's cycle per communication step (setReal of 12 inputs, getReal of all 14
        # outputs, doStep) against the same model work called directly (compute the law, the diagnostics
        # V and |W|, then advance the adaptation).  Overhead per call = cycle overhead / 3.
        ctrl_fmu = RawSlave(paths["AsmcController"])
        ctrl = TrackingController(ControllerParams())
        names = ["x", "y", "theta", "v", "w", "x_r", "y_r", "theta_r", "v_r", "w_r", "vdot_r", "wdot_r"]
        sample = (3.0, 4.0, 0.3, 1.0, 0.1, *paper_reference().evaluate(1.0))
        c_ins = ctrl_fmu.arrays(names)
        for i, value in enumerate(sample):
            c_ins[1][i] = value
        c_outs = ctrl_fmu.arrays(["tau_l", "tau_r", "S1", "S2", "rho_e", "phi_e", "theta_e", "A22", "g_hat1",
                                  "g_hat2", "V", "W_norm1", "W_norm2"])

        def fmu_cycle():
            ctrl_fmu.set(c_ins)
            ctrl_fmu.get(c_outs)
            ctrl_fmu.do_step()

        def direct_cycle():
            out = ctrl.compute(*sample)
            ctrl.lyapunov(out), ctrl.weight_norms()
            ctrl.advance(out, H)
        via, direct, diff = side_by_side(fmu_cycle, direct_cycle, number, 15)
        rows.append(("AsmcController", "cycle set(12)+get(13)+doStep, /3", via / 3, via / 3 - diff / 3,
                     [("setReal", 12), ("getReal", 13), ("doStep", 1)]))
        rows.append(("AsmcController", "setReal (12 inputs)", median_us(lambda: ctrl_fmu.set(c_ins), number, repeat),
                     median_us(lambda: holder.__setitem__(slice(0, 12), sample), number, repeat),
                     ("setReal", 12)))
        ctrl_fmu.get(c_outs)
        rows.append(("AsmcController", "getReal (13 outputs, fresh)", median_us(lambda: ctrl_fmu.get(c_outs), number,
                                                                                 repeat),
                     median_us(lambda: None, number, repeat), ("getReal", 13)))
        mix = paper_call_mix()
        per_step = median_us(null.step(mix), number // 4, repeat)

    print(f"{'FMU':<20} {'call':<34} {'FMU [us]':>9} {'direct [us]':>12} {'overhead [us]':>14} {'/ floor':>8}  "
          "verdict")
    for fmu, call, via_fmi, direct, floor_of in rows:
        overhead = via_fmi - direct
        if isinstance(floor_of, list):  # a cycle of three calls, shown per call
            floor_of = sum(floor[f] for f in floor_of) / 3
        elif floor_of is not None:
            floor_of = floor[floor_of]
        ratio = f"{overhead / floor_of:>8.2f}" if floor_of else f"{'':>8}"
        print(f"{fmu:<20} {call:<34} {via_fmi:>9.2f} {direct:>12.2f} {overhead:>14.2f} {ratio}  "
              f"{'meets' if overhead <= TARGET_US else 'MISSES'} (<= {TARGET_US:g})")
    described = ", ".join(f"{kind}({n})" if kind != "doStep" else kind for kind, n in mix)
    print(f"\nfloor per step of the paper scenario (NullSlave: {described}): {per_step:.1f} us")


if __name__ == "__main__":
    main()
