"""The installed packages carry the project's name: asmc_cosim.fmus and asmc_cosim.orchestrator, never a
top-level "fmus" or "orchestrator" that could collide with another distribution."""
import json
import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_the_package_list_names_every_package_folder():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    folders = {"asmc_cosim." + ".".join(p.parent.relative_to(ROOT).parts)
               for top in ("fmus", "orchestrator") for p in (ROOT / top).rglob("__init__.py")}
    assert set(config["packages"]) == folders
    assert config["package-dir"] == {"asmc_cosim.fmus": "fmus", "asmc_cosim.orchestrator": "orchestrator"}


def test_a_built_wheel_installs_only_asmc_cosim(tmp_path):
    wheel = _wheel(tmp_path)
    names = zipfile.ZipFile(wheel).namelist()
    assert {n.split("/", 1)[0] for n in names} == {"asmc_cosim", wheel.name.split("-py")[0] + ".dist-info"}
    assert "asmc_cosim/orchestrator/cli/__init__.py" in names and "asmc_cosim/fmus/loader/loader.c" in names
    assert "asmc_cosim/fmus/model/wnn_kernel.c" in names  # compiled by the installed package and FMU builds
    assert "asmc_cosim/fmus/model/robot_kernel.c" in names
    assert "asmc_cosim/orchestrator/step_loop.c" in names  # the master's step loop, compiled at first use
    assert "asmc_cosim/__init__.py" not in names  # a namespace package: nothing else can live in it by accident
    entry = zipfile.ZipFile(wheel).read(wheel.name.split("-py")[0] + ".dist-info/entry_points.txt").decode()
    assert "asmc-cosim = asmc_cosim.orchestrator.cli:entry" in entry


def test_the_bare_folder_names_are_not_importable_outside_the_checkout(tmp_path):
    code = ("import importlib.util as u, asmc_cosim.orchestrator.cli, asmc_cosim.fmus.build; "
            "print(u.find_spec('fmus'), u.find_spec('orchestrator'))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.split() == ["None", "None"], proc.stderr


def _wheel(tmp_path) -> Path:
    source = tmp_path / "src"
    source.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, source / name)
    for name in ("fmus", "orchestrator"):
        shutil.copytree(ROOT / name, source / name, ignore=shutil.ignore_patterns("__pycache__"))
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation",
                           "--disable-pip-version-check", "-w", str(tmp_path / "dist"), str(source)],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    wheel, = (tmp_path / "dist").glob("asmc_cosim-*.whl")
    return wheel


@pytest.mark.slow
def test_the_base_install_says_in_one_line_which_extra_a_command_needs(tmp_path):
    """Issue 14: after `pip install asmc-cosim` alone (a fresh venv, its dependencies from the registry),
    the commands that need an optional dependency exit 2 with one line naming it and the install command,
    never a traceback; the base commands run."""
    env_dir = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(env_dir)], check=True)
    python = env_dir / "bin" / "python"
    proc = subprocess.run([str(python), "-m", "pip", "install", "--quiet", "--disable-pip-version-check",
                           str(_wheel(tmp_path))], capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for module in ("scipy", "ecospy", "libcosimpy", "fmu_manipulation_toolbox", "pyarrow"):
        found = subprocess.run([str(python), "-c", f"import importlib.util as u; print(u.find_spec({module!r}))"],
                               capture_output=True, text=True).stdout.strip()
        assert found == "None", f"{module} came with the base install"
    cli = [str(env_dir / "bin" / "asmc-cosim")]
    paper = str(ROOT / "scenarios" / "paper-constant.toml")
    cases = {
        "crosscheck": ([*cli, "crosscheck", paper, "--stop", "0.1"], "crosscheck with master 'ecospy' needs ecospy",
                       "interop"),
        "export-crosscheck": ([*cli, "export-crosscheck", "--out", str(tmp_path / "xc")], "needs scipy", "interop"),
        "verify-crosscheck": ([*cli, "verify-crosscheck", str(tmp_path)], "needs scipy", "interop"),
        "--parquet": ([*cli, "run", paper, "--stop", "0.1", "--parquet", "--out", str(tmp_path / "pq")],
                      "Parquet output (--parquet) needs pyarrow", "parquet"),
    }
    for label, (command, message, extra) in cases.items():
        done = subprocess.run(command, capture_output=True, text=True, cwd=tmp_path, timeout=600)
        lines = done.stderr.strip().splitlines()
        assert done.returncode == 2 and len(lines) == 1, (label, done.stderr)
        assert message in lines[0] and f"pip install 'asmc-cosim[{extra}]'" in lines[0], (label, lines)
        assert f"pip install -e '.[{extra}]'" in lines[0]
    done = subprocess.run([*cli, "run", paper, "--stop", "0.1", "--no-plots", "--quiet", "--out", str(tmp_path / "r")],
                          capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert done.returncode == 0 and (tmp_path / "r" / "results.csv").is_file(), done.stderr
    step_loop = json.loads((tmp_path / "r" / "metadata.json").read_text())["profile"]["step_loop"]
    assert step_loop.startswith("compiled ") and "/.kernels/step_loop-" in step_loop, step_loop
    # The installed package compiles the WNN and robot kernels from its own copies of the sources, into the cache
    done = subprocess.run([*cli, "direct", "--stop", "0.1", "--variant", "asmc"], capture_output=True, text=True,
                          cwd=tmp_path, timeout=600, env={**os.environ, "ASMC_COSIM_CACHE": str(tmp_path / "cache")})
    assert done.returncode == 0, done.stderr
    assert f"WNN step: compiled kernel {tmp_path / 'cache' / '.kernels'}/wnn_kernel-" in done.stdout, done.stdout
    assert f"Plant step and sliding surface: compiled {tmp_path / 'cache' / '.kernels'}/robot_kernel-" in done.stdout
