"""Drive an FMU through fmpy's FMU2Slave with a logger that records (status, message)."""
from __future__ import annotations

from pathlib import Path

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave

OK, WARNING, DISCARD, ERROR, FATAL = range(5)

# One process-wide logger for every instance (see orchestrator.fmu.logging_callbacks).
from asmc_cosim.orchestrator.fmu import logging_callbacks, release_callbacks  # noqa: E402


class LoggedSlave:
    """One instance of an FMU with every log message kept in ``messages``."""

    def __init__(self, fmu_path: Path, unzip_dir: Path | None = None, instance_name: str = "instance",
                 guid: str | None = None, logging_on: bool = True) -> None:
        self.md = read_model_description(str(fmu_path))
        self._owns_unzip_dir = unzip_dir is None
        self.unzip_dir = unzip_dir or extract(str(fmu_path))
        self.messages: list[tuple[int, str]] = []
        self.callbacks, self._environment = logging_callbacks(
            lambda status, category, text: self.messages.append((status, text)))
        self.fmu = FMU2Slave(guid=guid or self.md.guid, unzipDirectory=self.unzip_dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=instance_name)
        self.fmu.instantiate(loggingOn=logging_on, callbacks=self.callbacks)
        self.variables = {v.name: v for v in self.md.modelVariables}
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}

    def status(self, function_name: str, *args, **kwargs) -> int:
        """Call an FMU2Slave method and return the FMI status instead of raising."""
        try:
            getattr(self.fmu, function_name)(*args, **kwargs)
            return OK
        except FMICallException as exc:
            return exc.status

    def initialize(self, start_time: float = 0.0, stop_time: float | None = None, **start_values) -> None:
        self.fmu.setupExperiment(startTime=start_time, stopTime=stop_time)
        self.fmu.enterInitializationMode()
        self.set(**start_values)
        self.fmu.exitInitializationMode()

    def set(self, **values) -> None:
        for name, value in values.items():
            kind = self.variables[name].type
            setter = {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger,
                      "Boolean": self.fmu.setBoolean, "String": self.fmu.setString}[kind]
            setter([self.vr[name]], [value])

    def set_status(self, **values) -> int:
        """Set variables; the worst FMI status instead of raising (for calls that must be refused)."""
        worst = OK
        for name, value in values.items():
            try:
                self.set(**{name: value})
            except FMICallException as exc:
                worst = max(worst, exc.status)
        return worst

    def get(self, *names) -> list:
        return self.fmu.getReal([self.vr[n] for n in names])

    def errors(self) -> list[str]:
        return [m for s, m in self.messages if s >= ERROR]

    def close(self) -> None:
        try:
            self.fmu.freeInstance()
        except Exception:
            pass
        release_callbacks(self._environment)
        if self._owns_unzip_dir:
            import shutil
            shutil.rmtree(self.unzip_dir, ignore_errors=True)
