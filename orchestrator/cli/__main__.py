"""``python -m asmc_cosim.orchestrator.cli``: the program, as the console script runs it."""
from . import entry

entry()
