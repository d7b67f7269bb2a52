"""The installed packages carry the project's name: asmc_cosim.fmus and asmc_cosim.orchestrator, never a
top-level "fmus" or "orchestrator" that could collide with another distribution."""
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_the_package_list_names_every_package_folder():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    folders = {"asmc_cosim." + ".".join(p.parent.relative_to(ROOT).parts)
               for top in ("fmus", "orchestrator") for p in (ROOT / top).rglob("__init__.py")}
    assert set(config["packages"]) == folders
    assert config["package-dir"] == {"asmc_cosim.fmus": "fmus", "asmc_cosim.orchestrator": "orchestrator"}


def test_a_built_wheel_installs_only_asmc_cosim(tmp_path):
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
    names = zipfile.ZipFile(wheel).namelist()
    assert {n.split("/", 1)[0] for n in names} == {"asmc_cosim", wheel.name.split("-py")[0] + ".dist-info"}
    assert "asmc_cosim/orchestrator/cli.py" in names and "asmc_cosim/fmus/loader/loader.c" in names
    assert "asmc_cosim/__init__.py" not in names  # a namespace package: nothing else can live in it by accident
    entry = zipfile.ZipFile(wheel).read(wheel.name.split("-py")[0] + ".dist-info/entry_points.txt").decode()
    assert "asmc-cosim = asmc_cosim.orchestrator.cli:main" in entry


def test_the_bare_folder_names_are_not_importable_outside_the_checkout(tmp_path):
    code = ("import importlib.util as u, asmc_cosim.orchestrator.cli, asmc_cosim.fmus.build; "
            "print(u.find_spec('fmus'), u.find_spec('orchestrator'))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.split() == ["None", "None"], proc.stderr
