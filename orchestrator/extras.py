"""Optional dependencies: each command that needs one says so in one line, with the install command.

The base install (``pip install asmc-cosim``) runs, compares, sweeps and exports; the cross-checks
against third-party masters need the ``interop`` extra, Parquet output the ``parquet`` extra.
"""
from __future__ import annotations

import importlib.util
from typing import Sequence

from .errors import InputError

#: The third-party masters ``crosscheck`` drives, and the module each needs (the interop extra).
MASTERS = ("ecospy", "libcosimpy", "ecospy-api", "libcosimpy-api", "fmucontainer")
MASTER_MODULES = {"ecospy": "ecospy", "ecospy-api": "ecospy", "libcosimpy": "libcosimpy",
                  "libcosimpy-api": "libcosimpy", "fmucontainer": "fmu_manipulation_toolbox"}
#: What each extra installs (the import names), as pyproject.toml declares it.
EXTRAS = {"interop": ("scipy", "ecospy", "libcosimpy", "fmu_manipulation_toolbox"), "parquet": ("pyarrow",)}


class MissingDependency(InputError):
    """A command needs an optional dependency that is not installed (exit 2, with the install command)."""


def install_hint(extra: str) -> str:
    return f"pip install 'asmc-cosim[{extra}]' (in a checkout of the repository: pip install -e '.[{extra}]')"


def require(what: str, modules: Sequence[str], extra: str) -> None:
    """Raise :class:`MissingDependency` naming ``what`` and the missing modules unless all can be imported."""
    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    if missing:
        raise MissingDependency(f"{what} needs {', '.join(missing)}, not installed: {install_hint(extra)}")
