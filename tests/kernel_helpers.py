"""Shared by the compiled kernels' tests (tests/model/test_wnn_kernel.py, test_robot_kernel.py)."""
import os
import subprocess
import sys
from pathlib import Path

from asmc_cosim.fmus.native import find_compiler
from asmc_cosim.fmus.native import hashed_name


def foreign_library(tmp_path: Path, source_text: str, stem: str) -> Path:
    """A shared library compiled from ``source_text``, named ``<stem>-<hash>.so`` as ours are."""
    source = tmp_path / "other.c"
    source.write_text(source_text)
    built = tmp_path / "built.so"
    subprocess.run([find_compiler(), "-shared", "-fPIC", "-o", str(built), str(source)], check=True)
    library = tmp_path / hashed_name(stem, built.read_bytes())
    built.rename(library)
    return library


def describe_in_a_fresh_process(code: str, tmp_path: Path, warning: str = "", **env: str) -> str:
    """What ``python -c code`` prints, in a fresh process with its own FMU cache under ``tmp_path`` and
    ``env``; its stderr must be exactly ``warning``."""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "ASMC_COSIM_CACHE": str(tmp_path / "cache"), **env})
    assert done.returncode == 0, done.stderr
    assert done.stderr == warning
    return done.stdout.strip()
