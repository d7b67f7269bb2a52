"""``asmc-cosim conform FMU``: the FMI co-simulation conformance checks, for any FMU (FMI 2.0 and 3.0).

- :mod:`.host`: one instance driven call by call, every status returned and every call recorded;
- :mod:`.checks`: the checks, each a plain function of a context;
- :mod:`.runner`: each check in its own child process with a timeout; table, JSON and exit code;
- :mod:`.child`: the child's entry point.
"""
from .runner import CheckReport, exit_code, format_table, report_json, run_checks

__all__ = ["CheckReport", "exit_code", "format_table", "report_json", "run_checks"]
