"""Cross-check result files for each FMU, in the layout of the FMI Cross-Check rules.

    <out>/fmus/2.0/cs/<platform>/asmc-cosim/<version>/<Model>/
        <Model>.fmu         the FMU
        <Model>_in.csv      input signals (plant and controller), "time" first
        <Model>_ref.csv     the reference result: every Real output at every step
        <Model>_ref.opt     StartTime, StopTime, StepSize, RelTol
        ReadMe.md           how the files were made

The FMU runs with its default start values (the rules' convention).  The
input signals come from one closed-loop run of the paper's experiment (ASMC,
constant disturbance, 1 ms), sampled at the files' step.  The reference is
this master's result (Gauss-Seidel; a single FMU has nothing to exchange).
:func:`verify` reruns a folder with this master or with fmpy and compares
against the reference with the cross-check's tolerance band
(``fmpy.cross_check.validate_result``).
"""
from __future__ import annotations

import csv
import platform as _platform
import shutil
from pathlib import Path
from typing import Optional

import numpy as np

from asmc_cosim.fmus.build import cached_fmu

from .builder import ScenarioBuilder
from .errors import InputError
from .execution import run
from .scenario_files import load_scenario

MODELS = ("RobotPlant", "AsmcController", "ReferenceTrajectory")
#: Inputs of each model, taken from the closed loop (component.variable of the paper scenario).
INPUT_SOURCES = {
    "RobotPlant": {"tau_l": "controller.tau_l", "tau_r": "controller.tau_r"},
    "AsmcController": {"x": "plant.x", "y": "plant.y", "theta": "plant.theta", "v": "plant.v", "w": "plant.w",
                       "x_r": "reference.x_r", "y_r": "reference.y_r", "theta_r": "reference.theta_r",
                       "v_r": "reference.v_r", "w_r": "reference.w_r", "vdot_r": "reference.vdot_r",
                       "wdot_r": "reference.wdot_r"},
    "ReferenceTrajectory": {},
}
REL_TOL = 1e-4
PLATFORM = "linux64" if _platform.system() == "Linux" else _platform.system().lower()


def model_folder(out: Path, model: str) -> Path:
    from importlib.metadata import version
    return Path(out) / "fmus" / "2.0" / "cs" / PLATFORM / "asmc-cosim" / version("asmc-cosim") / model


def _write_csv(path: Path, time: np.ndarray, columns: dict[str, np.ndarray]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(["time", *columns])
        for k in range(len(time)):
            writer.writerow([repr(float(time[k])), *(repr(float(v[k])) for v in columns.values())])


def _closed_loop_signals(stop: float) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    scenario = load_scenario(Path(__file__).resolve().parents[1] / "scenarios" / "paper-constant.toml")
    wanted = sorted({s for sources in INPUT_SOURCES.values() for s in sources.values()})
    scenario = scenario.with_experiment(stop=stop).with_record([tuple(s.split(".", 1)) for s in wanted])
    result = run(scenario, variant="asmc")
    return result.time, result.signals


def _folder_scenario(model: str, fmu: Path, inputs: Optional[Path], start: float, stop: float, step: float):
    """The cross-check rules as a scenario: one component "m", the input file, every Real output recorded."""
    builder = ScenarioBuilder(f"{model}-crosscheck", fmu.parent / "crosscheck")
    builder.set_experiment(start, stop, step)
    builder.add_component("m", fmu)
    if inputs is not None:
        builder.add_input_signals("signals", inputs)
    for v in builder.components["m"].archive.model_description.modelVariables:
        if v.causality == "output" and v.type == "Real":
            builder.record("m", v.name)
    return builder.build()


def run_folder(folder: Path, master: str = "asmc-cosim") -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Simulate the FMU of a cross-check folder as the rules say: default start values, the input file,
    the options file's times; every Real output at every step."""
    from fmpy.util import read_ref_opt_file
    model = folder.name
    opt = read_ref_opt_file(str(folder / f"{model}_ref.opt"))
    fmu, inputs = folder / f"{model}.fmu", folder / f"{model}_in.csv"
    inputs = inputs if inputs.is_file() else None
    if master == "fmpy":
        from fmpy import read_model_description, simulate_fmu
        outputs = [v.name for v in read_model_description(str(fmu)).modelVariables
                   if v.causality == "output" and v.type == "Real"]
        signal = np.genfromtxt(inputs, delimiter=",", names=True, deletechars="") if inputs else None
        result = simulate_fmu(str(fmu), start_time=opt["StartTime"], stop_time=opt["StopTime"],
                              step_size=opt["StepSize"], output_interval=opt["StepSize"], input=signal,
                              output=outputs, fmi_type="CoSimulation")
        return result["time"], {name: result[name] for name in outputs}
    if master != "asmc-cosim":
        raise InputError(f"unknown master {master!r} (asmc-cosim or fmpy)")
    result = run(_folder_scenario(model, fmu, inputs, opt["StartTime"], opt["StopTime"], opt["StepSize"]))
    return result.time, {name.split(".", 1)[1]: values for name, values in result.signals.items()}


def export(out: Path, stop: float = 10.0, step: float = 0.01) -> list[Path]:
    """Write the cross-check folders of the three FMUs; returns them."""
    ratio = round(step / 1e-3)
    if abs(ratio * 1e-3 - step) > 1e-12:
        raise InputError("the step must be a whole number of milliseconds (the inputs come from a 1 ms run)")
    time_1ms, loop = _closed_loop_signals(stop)
    folders = []
    for model in MODELS:
        folder = model_folder(out, model)
        folder.mkdir(parents=True, exist_ok=True)
        shutil.copy2(cached_fmu(model), folder / f"{model}.fmu")
        if INPUT_SOURCES[model]:
            _write_csv(folder / f"{model}_in.csv", time_1ms[::ratio],
                       {name: loop[source][::ratio] for name, source in INPUT_SOURCES[model].items()})
        (folder / f"{model}_ref.opt").write_text(f"StartTime, 0.0\nStopTime, {stop!r}\nStepSize, {step!r}\n"
                                                 f"RelTol, {REL_TOL!r}\n")
        time_, outputs = run_folder(folder, "asmc-cosim")
        _write_csv(folder / f"{model}_ref.csv", time_, outputs)
        (folder / "ReadMe.md").write_text(
            f"# {model}\n\nExported by asmc-cosim (pythonfmu 0.7.0). Default start values. "
            + ("The inputs in `_in.csv` are those of one closed-loop run of the paper's experiment (ASMC, constant "
               "disturbance, 1 ms), sampled every {step:g} s; interpolate them linearly. ".format(step=step)
               if INPUT_SOURCES[model] else "The FMU has no inputs. ")
            + "The reference is asmc-cosim's result at the options file's step. "
              "Python-hosted tools load the FMU directly; others need the libpython preload (see the project "
              "README, 'Using the FMUs in other tools').\n")
        folders.append(folder)
    return folders


def verify(folder: Path, master: str) -> Optional[str]:
    """None when ``master`` reproduces the folder's reference within the cross-check band, else the problem."""
    from fmpy.cross_check import validate_result
    from fmpy.util import read_ref_opt_file
    model = folder.name
    opt = read_ref_opt_file(str(folder / f"{model}_ref.opt"))
    reference = np.genfromtxt(folder / f"{model}_ref.csv", delimiter=",", names=True, deletechars="")
    time_, outputs = run_folder(folder, master)
    names = ["time", *outputs]
    result = np.zeros(len(time_), dtype=[(n, float) for n in names])
    result["time"] = time_
    for name, values in outputs.items():
        result[name] = values
    return validate_result(result, reference, opt["StartTime"], opt["StopTime"])
