"""The suite's two tiers and the helpers that let one test serve both (docs/testing.md).

- ``python -m pytest``: the default tier, every test but those marked ``slow``; checks that repeat
  over many fresh processes start a handful.
- ``python -m pytest --full`` (what ``.ci/run`` runs): every test, each repeated check at its full
  count.

:envvar:`ASMC_COSIM_TEST_PROCESSES` sets the count of fresh processes of the repeated checks in
either tier (``conftest.py`` sets it from the tier when it is not set).
"""
from __future__ import annotations

import contextlib
import importlib
import io
import os
import subprocess
import sys
from pathlib import Path
from typing import Optional

import pytest

PROCESSES_ENV = "ASMC_COSIM_TEST_PROCESSES"
#: Fresh processes per repeated check: the full count (CI), and the default tier's handful.
FULL_PROCESSES, DEFAULT_PROCESSES = 50, 3


def fresh_processes() -> int:
    """How many fresh processes a check that repeats over processes starts (exit safety: per FMU)."""
    return int(os.environ[PROCESSES_ENV])


def in_ci() -> bool:
    return os.environ.get("CI") == "true"


#: The Modelica Association's Reference FMUs (FMUs nobody here wrote), beside the checkout in ../shared/.
REFERENCE_FMUS = Path(__file__).resolve().parents[2] / "shared" / "reference-fmus"


def reference_fmu(label: str) -> Path:
    """``REFERENCE_FMUS/<label>.fmu`` ("fmi3/Feedthrough"); missing, the test is skipped, or fails under CI=true
    (CI has ../shared/)."""
    path = REFERENCE_FMUS / f"{label}.fmu"
    if not path.is_file():
        message = f"the Reference FMUs are not beside the checkout ({path} is missing; CI has ../shared/)"
        if in_ci():
            pytest.fail(message, pytrace=False)
        pytest.skip(message)
    return path


def require_extra(module: str):
    """Import ``module`` of an optional extra (pyarrow, ecospy, libcosimpy, fmu_manipulation_toolbox,
    scipy) and return it.  Missing: the test is skipped with the install command, or, under CI=true,
    fails (a skip there would hide a missing install step of .ci/run)."""
    from asmc_cosim.orchestrator.extras import EXTRAS, install_hint
    try:
        return importlib.import_module(module)
    except (ImportError, OSError) as err:  # OSError: ecospy's engine without Debian's libtbb12
        extra = next(e for e, modules in EXTRAS.items() if module.split(".")[0] in modules)
        hint = install_hint(extra) + ("; ecospy also needs Debian's libtbb12" if "libtbb" in str(err) else "")
        message = f"{module} cannot be imported ({err}): {hint}"
        if in_ci():
            pytest.fail(f"CI=true: {message}", pytrace=False)
        pytest.skip(message, allow_module_level=True)


class Completed:
    """What a CLI command did: its exit code and what it printed (as :class:`subprocess.CompletedProcess`)."""

    def __init__(self, returncode: int, stdout: str, stderr: str) -> None:
        self.returncode, self.stdout, self.stderr = returncode, stdout, stderr

    def __iter__(self):  # code, out, err = cli(...)
        return iter((self.returncode, self.stdout, self.stderr))


def cli(*args, cwd: Optional[Path] = None, env: Optional[dict] = None, supervised: bool = False,
        timeout: float = 600) -> Completed:
    """Run ``asmc-cosim ARGS``.  In this process (``run``, ``compare``, ``sweep`` with ``--in-process``) unless
    ``supervised``: then as a whole command in a fresh Python, through its supervised child, for the tests
    of supervision, signals, crashes and the command's own exit code.  ``env``: variables added."""
    argv = [str(a) for a in args]
    if supervised:
        done = subprocess.run([sys.executable, "-m", "asmc_cosim.orchestrator.cli", *argv], capture_output=True,
                              text=True, cwd=cwd, timeout=timeout, env={**os.environ, **(env or {})})
        return Completed(done.returncode, done.stdout, done.stderr)
    from asmc_cosim.orchestrator.cli import SUPERVISED_COMMANDS, main
    if argv and argv[0] in SUPERVISED_COMMANDS and "--in-process" not in argv:
        argv.insert(1, "--in-process")
    out, err = io.StringIO(), io.StringIO()
    with _environment(env or {}), _working_directory(cwd), contextlib.redirect_stdout(out), \
            contextlib.redirect_stderr(err):
        code = main(argv)
    return Completed(code, out.getvalue(), err.getvalue())


@contextlib.contextmanager
def _working_directory(folder: Optional[Path]):
    before = os.getcwd()
    os.chdir(folder or before)  # contextlib.chdir is Python 3.11's; the project supports 3.10
    try:
        yield
    finally:
        os.chdir(before)


@contextlib.contextmanager
def _environment(variables: dict):
    saved = {name: os.environ.get(name) for name in variables}
    os.environ.update({name: str(value) for name, value in variables.items()})
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
