"""Monte-Carlo and grid sweeps of a scenario, run serially or on Dask (see README, "Sweeps")."""
from .engine import SweepOutcome, case_jobs, run_sweep
from .spec import Sweep, SweepError, load_sweep, parse_sweep

__all__ = ["Sweep", "SweepError", "SweepOutcome", "case_jobs", "load_sweep", "parse_sweep", "run_sweep"]
