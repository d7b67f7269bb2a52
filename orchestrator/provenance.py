"""Run metadata and provenance: what a results folder records about the run that made it."""
from __future__ import annotations

import platform
import uuid
from typing import Optional

from .scenario import Scenario, enumeration_items, unrecordable_outputs


def versions() -> dict[str, str]:
    """Python, platform and the versions of the packages that determine a result."""
    from importlib.metadata import PackageNotFoundError, version
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in ("asmc-cosim", "fmpy", "pythonfmu", "numpy"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def run_metadata(scenario: Scenario, extra: Optional[dict] = None) -> dict:
    """The metadata of one run before it starts: the start values set on top of the scenario (--set),
    scenario, variant, experiment, parameters, FMUs, inputs, versions (and the caller's ``extra`` keys)."""
    exp = scenario.experiment
    return {"run_id": uuid.uuid4().hex, "overrides": {f"{c}.{v}": value for (c, v), value in scenario.overrides.items()}, **(extra or {}),
            "scenario": scenario.name, "scenario_file": str(scenario.path or ""), "variant": scenario.variant, "algorithm": exp.algorithm, "extrapolation": exp.extrapolation,
            "loop_solver": None if exp.loop is None else exp.loop.described(), "start": exp.start, "stop": exp.stop,
            "step": exp.step, "steps": exp.steps,
            # the results hold every output_every-th point (and the last); the metrics are computed from them
            "output_interval": exp.output_interval, "output_every": exp.output_every,
            "parameters": {n: dict(c.parameters) for n, c in scenario.components.items()},
            "fmus": {n: {"path": str(c.archive.path), "sha256": c.archive.sha256,
                         "model_identifier": c.archive.model_identifier,
                         "guid": c.archive.model_description.guid,
                         # which tool built it, and with what (ours: the loader, the compiled kernels)
                         "generation_tool": c.archive.model_description.generationTool or "",
                         # co-simulation, or Model Exchange with the solver the master integrates it with
                         "interface": c.archive.interface,
                         **({"solver": c.integrator.described(c.archive.model_description, exp.start, exp.stop,
                                                              exp.step)} if c.integrator is not None else {})}
                     for n, c in scenario.components.items()},
            "inputs": [{"file": str(i.path), "sha256": i.sha256,
                        "connect": [f"{t.column} -> {t.component}.{t.variable}" for t in i.targets],
                        "held": [f"{t.component}.{t.variable}" for t in i.targets if t.held]} for i in scenario.inputs],
            "events": [event.described(exp) for event in scenario.events],
            "enumerations": enumeration_items(scenario), "not_recordable": unrecordable_outputs(scenario),
            "versions": versions()}
