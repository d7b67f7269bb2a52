"""Our FMUs under a non-Python host: Ecos's C++ command-line program (shipped in the ecospy wheel).

pythonfmu's binary is not linked to libpython: the host must preload it and find numpy (README)."""
import csv
import os
import subprocess
import sys
import sysconfig
from pathlib import Path

import numpy as np
import pytest

import ecospy
from orchestrator.execution import run
from orchestrator.scenario import load_scenario
from orchestrator.ssp import PARAMETER_SET, export_ssp, load_ssp

ROOT = Path(__file__).resolve().parent.parent
ECOS = Path(ecospy.__file__).parent / "binaries" / "ecos"
LIBPYTHON = Path(sysconfig.get_config_var("LIBDIR")) / sysconfig.get_config_var("LDLIBRARY")


def site_packages_with_numpy() -> str:
    return str(Path(np.__file__).resolve().parent.parent)


@pytest.fixture(scope="module")
def package(tmp_path_factory):
    text = (ROOT / "scenarios" / "paper-constant.toml").read_text()
    folder = tmp_path_factory.mktemp("nph")
    (folder / "paper.toml").write_text(text.replace("stop = 20.0", "stop = 1.0").replace("steady_start = 10.0",
                                                                                         "steady_start = 0.5"))
    return export_ssp(load_scenario(folder / "paper.toml"), folder / "paper.ssp", variant="asmc")


def ecos(package, env_extra):
    ECOS.chmod(0o755)
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONPATH")}
    env.update(env_extra)
    return subprocess.run([str(ECOS), "simulate", "--path", package.name, "--stopTime", "1", "--stepSize", "0.001",
                           "--parameterSet", PARAMETER_SET, "-l", "warn"], cwd=package.parent, env=env,
                          capture_output=True, text=True, timeout=300)


def test_without_the_libpython_preload_the_host_cannot_load_the_fmus(package):
    proc = ecos(package, {})
    assert proc.returncode != 0  # seen: SIGSEGV (139); other hosts report "undefined symbol: _Py_NoneStruct"


def test_with_the_preload_the_ecos_program_runs_our_ssp_like_our_master(package):
    assert LIBPYTHON.is_file(), LIBPYTHON
    proc = ecos(package, {"LD_PRELOAD": str(LIBPYTHON), "PYTHONPATH": site_packages_with_numpy()})
    assert proc.returncode == 0, proc.stderr[-2000:]
    with open(package.parent / "paper.csv", newline="") as f:
        rows = list(csv.reader(f))
    header = [h.strip() for h in rows[0]]
    last = rows[-1]
    ours = run(load_ssp(package, cache=package.parent / "cache").with_experiment(algorithm="jacobi"))
    time = float(last[header.index("time")])
    k = round(time / 1e-3)  # Ecos's last row is written before its final step
    assert k >= 990 and ours.time[k] == pytest.approx(time)
    for name in ("x", "y", "theta", "v"):  # Ecos writes 6 decimals
        value = float(last[header.index(f"plant::{name}[REAL]")])
        assert value == pytest.approx(ours[f"plant.{name}"][k], abs=1e-5)
