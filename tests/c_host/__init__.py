"""The minimal C host (c_host.c): build it, describe an FMU to it, run it, read its rows.

The host loads FMUs the way C tools do (dlopen with RTLD_LOCAL); its environment here never has
LD_PRELOAD, and PYTHONPATH only where a test sets it.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import zipfile
from dataclasses import dataclass
from pathlib import Path

import fmpy
from fmpy import read_model_description

HERE = Path(__file__).resolve().parent


def build_c_host(folder: Path) -> Path:
    """Compile c_host.c with gcc against fmpy's FMI headers; return the program's path."""
    program = Path(folder) / "c_host"
    headers = Path(fmpy.__file__).resolve().parent / "c-code"
    subprocess.run(["gcc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-Wno-format-truncation", "-I",
                    str(headers), "-o", str(program), str(HERE / "c_host.c"), "-ldl", "-lpthread"], check=True)
    return program


@dataclass
class HostedFmu:
    """One FMU extracted for the host, with the inputs it gets and the outputs it prints."""

    path: Path
    folder: Path
    model_identifier: str
    token: str
    fmi_version: str
    inputs: dict[int, float]
    outputs: list[int]

    def spec(self, token: str | None = None) -> str:
        ins = ";".join(f"{vr}={value!r}" for vr, value in self.inputs.items()) or "-"
        outs = ";".join(map(str, self.outputs)) or "-"
        return f"{self.folder},{self.model_identifier},{token or self.token},{ins},{outs}"


def hosted(path: Path, folder: Path) -> HostedFmu:
    """Extract ``path`` into ``folder``; inputs get distinct values 0.1, 0.2, ...; every Real output is printed."""
    md = read_model_description(str(path))
    folder = Path(folder)
    shutil.rmtree(folder, ignore_errors=True)
    with zipfile.ZipFile(path) as archive:
        archive.extractall(folder)
    for binary in folder.glob("binaries/*/*.so"):
        binary.chmod(0o755)
    real = ("Real", "Float64")
    inputs = {v.valueReference: 0.1 * (i + 1) for i, v in
              enumerate(v for v in md.modelVariables if v.causality == "input" and v.type in real)}
    outputs = [v.valueReference for v in md.modelVariables if v.causality == "output" and v.type in real]
    token = md.guid if md.fmiVersion == "2.0" else md.instantiationToken
    return HostedFmu(Path(path), folder, md.coSimulation.modelIdentifier, token, md.fmiVersion, inputs, outputs)


def host_environment(**extra: str) -> dict[str, str]:
    """This process's environment without LD_PRELOAD, PYTHONPATH and ASMC_COSIM_LIBPYTHON, plus ``extra``."""
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONPATH", "ASMC_COSIM_LIBPYTHON")}
    env.update(extra)
    return env


def run_host(program: Path, fmus: list[HostedFmu], steps: int, step: float, *options: str, env=None,
             tokens: list[str] | None = None, timeout: float = 300, prefix=()) -> subprocess.CompletedProcess:
    """Run the host on ``fmus`` (``prefix``: e.g. valgrind and its options)."""
    version = fmus[0].fmi_version[0]
    specs = [f.spec(tokens[i] if tokens else None) for i, f in enumerate(fmus)]
    return subprocess.run([*prefix, str(program), *options, version, str(steps), repr(step), *specs], capture_output=True,
                          text=True, timeout=timeout, env=env or host_environment())


def rows(stdout: str) -> dict[tuple[str, str], list[list[float]]]:
    """{(model identifier, run): [[time, outputs...] per step]} from the host's output."""
    table: dict[tuple[str, str], list[list[float]]] = {}
    for line in stdout.splitlines():
        if line.startswith(("LOG", "RSS_KIB", "instantiate", "THREAD_NULL_ARRAYS")):
            continue
        model, run, _, *values = line.split(",")
        table.setdefault((model, run), []).append([float(v) for v in values])
    return table


def log_lines(stdout: str) -> list[str]:
    return [line for line in stdout.splitlines() if line.startswith("LOG")]
