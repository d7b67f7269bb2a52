"""Where the project caches what it builds: FMUs (:mod:`.build`), compiled kernels (:mod:`.native`)."""
from __future__ import annotations

import os
from pathlib import Path

STALE_STAGING_S = 3600.0  # a staging folder or partial file this old belongs to a process that was killed


def cache_root() -> Path:
    """Where built FMUs are cached: $ASMC_COSIM_CACHE, else ~/.cache/asmc-cosim/fmus."""
    env = os.environ.get("ASMC_COSIM_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "asmc-cosim" / "fmus"
